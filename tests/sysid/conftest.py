"""Synthetic attitude plants for the sysid tests.

Roll from a normalised command, closed around a proportional attitude
controller as in flight (u = kp (0 - phi) + test signal), with a rate
damper and a saturating effector inside the plant::

    p' = -p / tau - ws^2 phi + b sat tanh((u - k_damp p) / sat),   phi' = p

fixed wing: fast rate response (tau 0.3 s) and a weak restoring term, so
the open-loop attitude is (just) stable; hover: slow rate damping (tau 3 s)
and no restoring term, a damped double integrator. RK4 with 4 sub-steps,
input held over the control period.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sysid.signals import Doublet, Sweep

DT = 0.01
FW = dict(tau=0.3, b=12.0, ws=0.3, k_damp=0.1, sat=0.4, kp=1.0)
HOVER = dict(tau=3.0, b=10.0, ws=0.0, k_damp=0.15, sat=0.4, kp=2.0)


def attitude_loop(u_ext: np.ndarray, *, tau: float, b: float, ws: float, k_damp: float, sat: float,
                  kp: float, dt: float = DT, sub: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """(roll (N,), plant input u (N,)) for the injected signal u_ext (N,)."""
    h = dt / sub

    def f(x0: float, x1: float, u: float) -> tuple[float, float]:
        return x1, -x1 / tau - ws * ws * x0 + b * sat * math.tanh((u - k_damp * x1) / sat)

    n = len(u_ext)
    phi = np.empty(n)
    uu = np.empty(n)
    x0 = x1 = 0.0
    for k in range(n):
        phi[k] = x0
        u = -kp * x0 + float(u_ext[k])
        uu[k] = u
        for _ in range(sub):
            a0, a1 = f(x0, x1, u)
            b0, b1 = f(x0 + h / 2 * a0, x1 + h / 2 * a1, u)
            c0, c1 = f(x0 + h / 2 * b0, x1 + h / 2 * b1, u)
            d0, d1 = f(x0 + h * c0, x1 + h * c1, u)
            x0 += h / 6 * (a0 + 2 * b0 + 2 * c0 + d0)
            x1 += h / 6 * (a1 + 2 * b1 + 2 * c1 + d1)
    return phi, uu


def closed_loop_r2(model, y: np.ndarray, u_ext: np.ndarray, kp: float) -> float:
    """R2 of the model flown in the same closed loop (what tuning relies on)."""
    from sysid.metrics import r2
    from sysid.narx import layout_of

    lay = layout_of(model)
    p = lay.lag
    ys = np.zeros(len(u_ext))
    ys[:p] = y[:p]
    us = -kp * ys + u_ext
    for t in range(p, len(u_ext)):
        phi = lay.initial_phi(ys[t - p:t, None], us[t - p:t, None])
        ys[t] = model.predict(phi)[0]
        us[t] = -kp * ys[t] + u_ext[t]
    return r2(y[p:], ys[p:])


def _dataset(plant: dict, amplitude: float):
    t = np.arange(6000) * DT
    train = attitude_loop(Sweep(amplitude).values(t), **plant)
    tv = np.arange(800) * DT
    # Validation doublets inside the range the sweep covered (the Gaussians
    # do not extrapolate; the linear term does, but the plant saturates).
    signals = [Doublet(0.7 * amplitude).values(tv), Doublet(-0.5 * amplitude, half_period_s=0.8).values(tv)]
    val = [attitude_loop(s, **plant) for s in signals]
    return {"train": (train[0][:, None], train[1][:, None]),
            "val": [(y[:, None], u[:, None]) for y, u in val],
            "val_signals": signals, "kp": plant["kp"]}


@pytest.fixture(scope="session")
def fw_roll():
    """60 s fixed-wing roll sweep (training) and two doublets (validation)."""
    return _dataset(FW, 0.2)


@pytest.fixture(scope="session")
def hover_roll():
    """60 s hover roll sweep (training) and two doublets (validation)."""
    return _dataset(HOVER, 0.05)
