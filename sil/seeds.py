"""One seed, independent random streams: what ``--seed`` drives.

Each source of randomness of a run gets its own generator, spawned from
the run's seed and a fixed stream key, so turning one on or off (sensor
noise, say) never changes the draws of another (the turbulence), and the
same seed gives the same flight.
"""

from __future__ import annotations

import numpy as np

from kernel.state import check_seed

#: Stream keys (fixed: changing one changes every flight of that seed).
STREAMS = {"sensors": 0x5E75, "turbulence": 0x7B1E, "airframe": 0xA1F0}


def rng_for(seed: int, stream: str) -> np.random.Generator:
    """The generator of ``stream`` (a :data:`STREAMS` key) for run ``seed``."""
    check_seed(seed)
    return np.random.default_rng(np.random.SeedSequence([seed, STREAMS[stream]]))


__all__ = ["rng_for", "STREAMS"]
