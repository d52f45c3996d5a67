"""Synthetic attitude data for the sysid tests (plants in sysid.synthetic)."""

from __future__ import annotations

import numpy as np
import pytest

from sysid.signals import Doublet, Sweep
from sysid.synthetic import FW_ROLL, HOVER_ROLL, AttitudePlant

DT = 0.01


def closed_loop_r2(model, y: np.ndarray, u_ext: np.ndarray, kp: float, schedule: tuple[float, ...] = ()) -> float:
    """R2 of the model flown in the same P loop as the data (what tuning
    relies on); ``schedule``: constant values of further inputs (airspeed)."""
    from sysid.metrics import r2
    from sysid.narx import layout_of

    lay = layout_of(model)
    p = lay.lag
    ys = np.zeros(len(u_ext))
    ys[:p] = y[:p]
    us = -kp * ys + u_ext
    extra = np.broadcast_to(np.asarray(schedule, dtype=float), (p, len(schedule)))
    for t in range(p, len(u_ext)):
        phi = lay.initial_phi(ys[t - p:t, None], np.hstack([us[t - p:t, None], extra]))
        ys[t] = model.predict(phi)[0]
        us[t] = -kp * ys[t] + u_ext[t]
    return r2(y[p:], ys[p:])


def _dataset(plant: AttitudePlant, amplitude: float):
    t = np.arange(6000) * DT
    y, u = plant.fly(Sweep(amplitude).values(t), DT)
    tv = np.arange(800) * DT
    # Validation doublets inside the range the sweep covered (the Gaussians
    # do not extrapolate; the linear term does, but the plant saturates).
    signals = [Doublet(0.7 * amplitude).values(tv), Doublet(-0.5 * amplitude, half_period_s=0.8).values(tv)]
    val = [plant.fly(s, DT) for s in signals]
    return {"train": (y[:, None], u[:, None]),
            "val": [(yv[:, None], uv[:, None]) for yv, uv in val],
            "val_signals": signals, "kp": plant.kp}


@pytest.fixture(scope="session")
def fw_roll():
    """60 s fixed-wing roll sweep (training) and two doublets (validation)."""
    return _dataset(FW_ROLL, 0.2)


@pytest.fixture(scope="session")
def hover_roll():
    """60 s hover roll sweep (training) and two doublets (validation)."""
    return _dataset(HOVER_ROLL, 0.05)
