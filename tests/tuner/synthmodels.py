"""Model files for the tuner's and the CLI's tests, made with sysid's own
training on sysid's synthetic attitude plants (no SIL flight needed).

:func:`write_model_file` fits, for each requested ``MODE/AXIS`` key, an
RBF-NNARX model (or an ARX model) to a 30 s frequency sweep flown through
the synthetic plant of that mode and axis, and saves them in one model
file with ``sysid.modelfile.save``.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from sysid import modelfile
from sysid.arx import fit_arx
from sysid.narx import RegressorLayout
from sysid.rbf import RbfStructure
from sysid.signals import Sweep
from sysid.synthetic import FW_PITCH, FW_ROLL, HOVER_ROLL, AttitudePlant
from sysid.training import train_rbf

DT = 0.01
#: Hover pitch: the hover roll plant with more inertia.
HOVER_PITCH = AttitudePlant(tau=3.0, b=7.0, ws=0.0, k_damp=0.15, sat=0.4, kp=2.0)
PLANTS = {("quad", "roll"): (HOVER_ROLL, 0.05), ("quad", "pitch"): (HOVER_PITCH, 0.1),
          ("transition", "roll"): (FW_ROLL, 0.1), ("transition", "pitch"): (FW_PITCH, 0.14),
          ("fw", "roll"): (FW_ROLL, 0.2), ("fw", "pitch"): (FW_PITCH, 0.2)}


@lru_cache(maxsize=None)
def sweep_data(mode: str, axis: str, seconds: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """(y (N, 1) rad, u (N, 1) normalised) of a Table-2-sized sweep through the plant."""
    plant, amplitude = PLANTS[(mode, axis)]
    t = np.arange(int(round(seconds / DT))) * DT
    y, u = plant.fly(Sweep(amplitude, duration_s=seconds).values(t), DT)
    y.setflags(write=False)
    u.setflags(write=False)
    return y[:, None], u[:, None]


@lru_cache(maxsize=None)
def fitted(mode: str, axis: str, kind: str) -> Any:
    """An RBF (kind "rbf") or ARX (kind "arx") model of ``mode``/``axis``."""
    lay = RegressorLayout((axis,), (axis + "_cmd",), 2, 1, DT)
    data = sweep_data(mode, axis)
    if kind == "arx":
        return fit_arx(data, lay)
    return train_rbf(data, RbfStructure(lay, 5), 0).model


def write_model_file(path: Path, keys: Mapping[str, str], *, meta: Mapping[str, Any] | None = None,
                     training: Mapping[str, Mapping[str, Any]] | None = None) -> Path:
    """Save models ``{"quad/roll": "rbf", "fw/roll": "arx", ...}`` to ``path``;
    ``training`` adds per-key training records (e.g. ``{"damp": 0.15}``)."""
    entries = {}
    for key, kind in keys.items():
        mode, axis = key.split("/")
        plant_mode = "fw" if mode == "unified" else mode
        entries[key] = modelfile.ModelEntry(fitted(plant_mode, axis, kind), dict((training or {}).get(key, {})))
    return modelfile.save(path, entries, meta=dict(meta or {"tool": "tests"}))
