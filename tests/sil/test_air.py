"""`qpsil run hover --turbulence light`: the hover holds its height in
MIL-F-8785C light turbulence for every seed tried, and the logged airspeed
varies as the specification says, not more (JSBSim's own Dryden model grew
to 8-9 m/s mean airspeed in this hover for some seeds).

The specification's airspeed spread here: the vehicle holds its position in
a 1.8 m/s wind, so its airspeed is |W + g| with g ~ N(0, diag(sigma_u^2,
sigma_v^2, sigma_w^2)), sigma from MIL-F-8785C at 10 m (computed below
from the formulas, not from sil.turbulence). Over one minute the slow u
and v gusts (L/V = 37 s) barely vary, so one run's standard deviation sits
below the ensemble's (benchmarks/bench_air.py measures long runs): per
seed, the std must be at most 20 % above the specification's ensemble std
(a finite window lowers it on average, it does not raise it) and above 40 %
of it.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from kernel.telemetry import FlightMode, ctrl_index
from sil.log.reader import LogReader

pytestmark = pytest.mark.sil

KNOT = 1852.0 / 3600.0


def spec_sigmas(h_m: float, w20_kt: float = 15.0) -> tuple[float, float, float]:
    """MIL-F-8785C 3.7.3.4 low-altitude intensities (m/s) at ``h_m``."""
    h = max(h_m / 0.3048, 10.0)
    sw = 0.1 * w20_kt * KNOT
    su = sw / (0.177 + 0.000823 * h) ** 0.4
    return su, su, sw


def spec_airspeed_std(wind: float, sig: tuple[float, float, float]) -> float:
    g = np.random.default_rng(0).standard_normal((400_000, 3)) * np.array(sig)
    return float(np.linalg.norm(g + np.array([wind, 0.0, 0.0]), axis=1).std())


@pytest.mark.parametrize("seed", [77, 1234])
def test_hover_in_light_turbulence_holds_10_m_and_the_airspeed_spread(tmp_path, seed):
    out = tmp_path / f"h{seed}"
    p = subprocess.run([sys.executable, "-m", "qpsil.cli", "run", "hover", "--turbulence", "light",
                        "--wind=1.8,0,0", "--seed", str(seed), "--out", str(out), "--no-gcs", "--quiet"],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    log = LogReader(out / "session.mcap")
    t, c = log.ctrl()
    mode = c[:, ctrl_index("mode")]
    t_hover = t[mode == FlightMode.HOVER]
    t0, t1 = t[np.argmax((mode == FlightMode.HOVER) & (t > 1.0))] + 1.0, t[mode == FlightMode.LAND][0]
    hover = (t > t0) & (t < t1)
    assert t1 - t0 > 55.0 and len(t_hover)
    alt = c[hover, ctrl_index("alt")]
    assert np.abs(alt - 10.0).max() < 1.5, (alt.min(), alt.max())
    air = np.array([(r.log_time_ns * 1e-9, r.data["true_airspeed"] * 0.01)
                    for r in log.messages(["mavlink/HIL_STATE_QUATERNION"])])
    v = air[(air[:, 0] > t0) & (air[:, 0] < t1), 1]
    spec = spec_airspeed_std(1.8, spec_sigmas(10.0))
    print(f"\nseed {seed}: height {alt.min():.2f}..{alt.max():.2f} m; airspeed mean {v.mean():.2f}, std "
          f"{v.std():.2f} m/s (specification's ensemble std {spec:.2f}), max {v.max():.2f}")
    assert 0.4 * spec < v.std() < 1.2 * spec  # JSBSim's Dryden: 2.45 m/s and more for seed 77
    assert v.max() < 1.8 + 6.0 * max(spec_sigmas(10.0))
    assert math.isfinite(v.mean()) and abs(v.mean() - 2.6) < 1.5  # |W + g| averages 2.6 m/s here
