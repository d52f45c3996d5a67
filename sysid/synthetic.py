"""Synthetic attitude plants: known systems to test, benchmark and demonstrate
identification without flying the SIL.

One axis (roll or pitch) from a normalised command, closed around a
proportional attitude controller as the autopilot flies its tests
(u = kp (setpoint - angle) + injected signal), with the fixed rate damper
and a saturating effector inside the plant, as in qpsil's regime loops::

    rate' = -rate / tau - ws^2 angle + b sat tanh((u - k_damp rate) / sat)
    angle' = rate

Integrated with RK4 (``substeps`` per control period), the command held
over each period (zero-order hold, as the SIL's lockstep does). Not a
model of the quadplane: a plant of the same shape whose answer is known.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import DataError


@dataclass(frozen=True)
class AttitudePlant:
    """Parameters of the synthetic loop (see module doc).

    ``tau`` s (rate time constant), ``b`` rad/s^2 per unit command,
    ``ws`` rad/s (restoring frequency; 0: no restoring moment),
    ``k_damp`` command per rad/s (rate damper), ``sat`` (effector
    saturation, command units), ``kp`` command per rad (the P controller).
    """

    tau: float
    b: float
    ws: float
    k_damp: float
    sat: float
    kp: float

    def __post_init__(self) -> None:
        for name in ("tau", "b", "sat"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise DataError(f"AttitudePlant.{name} must be > 0, got {v!r}")
        for name in ("ws", "k_damp", "kp"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise DataError(f"AttitudePlant.{name} must be >= 0, got {v!r}")

    def fly(self, injected: np.ndarray, dt: float = 0.01, substeps: int = 4
            ) -> tuple[np.ndarray, np.ndarray]:
        """Angle (rad) and plant input u (normalised), each (N,), for the
        signal ``injected`` (N,) added to the controller output; from rest."""
        tau, b, ws2, kd, sat, kp = self.tau, self.b, self.ws ** 2, self.k_damp, self.sat, self.kp

        def f(a: float, r: float, u: float) -> tuple[float, float]:
            return r, -r / tau - ws2 * a + b * sat * math.tanh((u - kd * r) / sat)

        h = dt / substeps
        n = len(injected)
        angle = np.empty(n)
        cmd = np.empty(n)
        x0 = x1 = 0.0
        for k in range(n):
            angle[k] = x0
            u = -kp * x0 + float(injected[k])
            cmd[k] = u
            for _ in range(substeps):
                a0, a1 = f(x0, x1, u)
                b0, b1 = f(x0 + h / 2 * a0, x1 + h / 2 * a1, u)
                c0, c1 = f(x0 + h / 2 * b0, x1 + h / 2 * b1, u)
                d0, d1 = f(x0 + h * c0, x1 + h * c1, u)
                x0 += h / 6 * (a0 + 2 * b0 + 2 * c0 + d0)
                x1 += h / 6 * (a1 + 2 * b1 + 2 * c1 + d1)
        return angle, cmd


#: Fixed-wing roll: fast rate response, weak restoring moment (just stable open loop).
FW_ROLL = AttitudePlant(tau=0.3, b=12.0, ws=0.3, k_damp=0.1, sat=0.4, kp=1.0)
#: Fixed-wing pitch: stiff (short-period-like restoring moment).
FW_PITCH = AttitudePlant(tau=0.2, b=8.0, ws=2.0, k_damp=0.1, sat=0.4, kp=1.0)
#: Transition roll (a held transition): between the two, both effectors blended.
TRANSITION_ROLL = AttitudePlant(tau=0.8, b=11.0, ws=0.1, k_damp=0.12, sat=0.4, kp=1.5)
#: Hover roll: little rate damping, no restoring moment (a damped double integrator).
HOVER_ROLL = AttitudePlant(tau=3.0, b=10.0, ws=0.0, k_damp=0.15, sat=0.4, kp=2.0)
