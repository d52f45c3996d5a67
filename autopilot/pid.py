"""The PID controller: one implementation for the autopilot and the tuner.

A gain means one thing everywhere. The attitude PIDs take an angle error in
rad and produce a normalised moment (quad) or deflection (fixed wing)
command in -1..1, so ``kp = 1.5`` means "full command for 0.67 rad of
error", in flight and in the tuner's surrogate alike.

The same class runs on Python floats (the autopilot, one loop at a time,
with no numpy overhead) and on numpy arrays (the tuner, one lane per DE
candidate): gains, setpoints and measurements broadcast together.

Form (parallel, discrete, sample time ``dt`` in s)::

    e  = sp - y                          (wrapped to [-pi, pi] if angle_wrap)
    P  = kp * e
    I += ki * e * dt                     (held while saturated the same way)
    D  = -kd * lowpass(dy/dt)            (derivative on measurement)
    u  = clip(P + I + D + ff, out_min, out_max)

Why these choices:

* derivative on measurement: a setpoint step gives no derivative kick;
* the integrator stores ``sum(ki e dt)`` rather than ``sum(e dt)``, so a
  change of ``ki`` does not move the output; :meth:`set_gains` also moves
  the integrator to absorb the change of P and D, so a gain change is
  bumpless (the output is continuous across it);
* anti-windup by conditional integration (clamping) plus an integrator
  limit, the scheme of PX4 and ArduPilot's rate PIDs.
"""

from __future__ import annotations

import math
from typing import Any, Union

import numpy as np

ArrayLike = Union[float, np.ndarray]

_TWO_PI = 2.0 * math.pi


def wrap_pi(x: ArrayLike) -> ArrayLike:
    """An angle or array of angles, rad, wrapped to [-pi, pi)."""
    if isinstance(x, float):
        return (x + math.pi) % _TWO_PI - math.pi
    return np.mod(np.asarray(x) + math.pi, _TWO_PI) - math.pi


def clip(x: ArrayLike, lo: ArrayLike, hi: ArrayLike) -> ArrayLike:
    """``x`` limited to ``lo`` .. ``hi``: by comparison for floats (the
    autopilot's loops), elementwise for arrays (the tuner's lanes)."""
    if isinstance(x, float) and isinstance(lo, float) and isinstance(hi, float):
        return lo if x < lo else (hi if x > hi else x)
    # two ufuncs cost a third of np.clip on the tuner's small lane arrays
    return np.minimum(np.maximum(x, lo), hi)


def _as_param(x: Any) -> ArrayLike:
    """Scalars become floats (fast path), sequences become float arrays."""
    if isinstance(x, (int, float, np.floating, np.integer)) or np.ndim(x) == 0:
        return float(x)
    return np.asarray(x, dtype=float)


class PID:
    """Parallel PID with derivative on measurement, clamping anti-windup,
    output limits and bumpless gain changes.

    Parameters
    ----------
    kp, ki, kd:
        Gains: output units per rad, per rad*s, per rad/s. Floats, or arrays
        (one per lane) for a vectorised controller.
    dt:
        Sample time, s (the autopilot's control period).
    out_min, out_max:
        Output limits (normalised command).
    i_max:
        Integrator magnitude limit; defaults to the output half-range.
    d_cutoff_hz:
        Cut-off of the first-order low-pass on the measured derivative, Hz;
        0 disables the filter.
    angle_wrap:
        Wrap the error and the measurement difference to [-pi, pi] (heading).
    """

    def __init__(
        self,
        kp: ArrayLike,
        ki: ArrayLike = 0.0,
        kd: ArrayLike = 0.0,
        *,
        dt: float,
        out_min: float = -1.0,
        out_max: float = 1.0,
        i_max: float | None = None,
        d_cutoff_hz: float = 20.0,
        angle_wrap: bool = False,
    ) -> None:
        if not dt > 0.0 or not math.isfinite(dt):
            raise ValueError(f"PID dt must be a positive finite time in s, got {dt!r}")
        if not out_min < out_max:
            raise ValueError(f"PID output limits inverted: out_min={out_min} >= out_max={out_max}")
        self.dt = float(dt)
        self.out_min = float(out_min)
        self.out_max = float(out_max)
        self.i_max = float(i_max) if i_max is not None else 0.5 * (self.out_max - self.out_min)
        if self.i_max < 0.0:
            raise ValueError(f"PID i_max must be >= 0, got {i_max}")
        self.d_cutoff_hz = float(d_cutoff_hz)
        # First-order low-pass coefficient, exact discretisation of 1/(tau s + 1).
        self._d_alpha = (
            1.0 - math.exp(-_TWO_PI * self.d_cutoff_hz * self.dt) if self.d_cutoff_hz > 0.0 else 1.0
        )
        self.angle_wrap = angle_wrap
        self.kp: ArrayLike = _as_param(kp)
        self.ki: ArrayLike = _as_param(ki)
        self.kd: ArrayLike = _as_param(kd)
        self.reset()

    # -- state -----------------------------------------------------------
    def reset(self, integrator: ArrayLike = 0.0) -> None:
        """Forget the past: integrator to ``integrator``, derivative to 0."""
        self.integrator: ArrayLike = _as_param(integrator)
        self.d_filtered: ArrayLike = 0.0
        self.prev_measurement: ArrayLike | None = None
        self.last_error: ArrayLike = 0.0
        self.last_output: ArrayLike = 0.0

    def set_gains(self, kp: ArrayLike, ki: ArrayLike, kd: ArrayLike) -> None:
        """Change gains without a bump in the output.

        The integrator absorbs the change of the P and D terms at the last
        error, so the next output continues from the last one.
        """
        kp, ki, kd = _as_param(kp), _as_param(ki), _as_param(kd)
        old = self.kp * self.last_error - self.kd * self.d_filtered
        new = kp * self.last_error - kd * self.d_filtered
        self.integrator = clip(self.integrator + (old - new), -self.i_max, self.i_max)
        self.kp, self.ki, self.kd = kp, ki, kd

    def set_limits(self, out_min: float, out_max: float, shift: ArrayLike = 0.0) -> None:
        """New output limits, and ``shift`` added to the integrator.

        For a loop that flies around a trim (``output = trim + PID``): when
        the trim moves by ``d``, its limits move by ``-d`` and ``shift = -d``
        keeps the total output where it was. The integrator limit stays
        (set :attr:`i_max` if it should follow).
        """
        if not out_min <= out_max:
            raise ValueError(f"PID output limits inverted: out_min={out_min} > out_max={out_max}")
        self.out_min = float(out_min)
        self.out_max = float(out_max)
        self.integrator = self.integrator + shift

    # -- one sample ------------------------------------------------------
    def update(self, setpoint: ArrayLike, measurement: ArrayLike, feedforward: ArrayLike = 0.0) -> ArrayLike:
        """One control step: the command for ``setpoint`` given ``measurement``.

        Units: setpoint and measurement rad (or the loop's input unit);
        feedforward and the result in output units.
        """
        dt = self.dt
        error = setpoint - measurement
        prev = self.prev_measurement
        if prev is None:
            dy = 0.0 * measurement
        else:
            dy = measurement - prev
        if self.angle_wrap:
            error = wrap_pi(error)
            dy = wrap_pi(dy)
        self.d_filtered = self.d_filtered + self._d_alpha * (dy / dt - self.d_filtered)
        self.prev_measurement = measurement

        base = self.kp * error - self.kd * self.d_filtered
        if not (isinstance(feedforward, float) and feedforward == 0.0):
            base = base + feedforward
        i_new = self.integrator + self.ki * error * dt
        trial = base + i_new
        # Clamp: stop integrating while the output is saturated and the
        # error would drive it further into saturation.
        if isinstance(trial, float) and isinstance(error, float):
            if (trial > self.out_max and error > 0.0) or (trial < self.out_min and error < 0.0):
                i_new = self.integrator
        else:
            # (where the error is 0 the integrator does not move either way)
            hold = np.where(error > 0.0, trial > self.out_max, trial < self.out_min)
            i_new = np.where(hold, self.integrator, i_new)
        self.integrator = clip(i_new, -self.i_max, self.i_max)
        out = clip(base + self.integrator, self.out_min, self.out_max)
        self.last_error = error
        self.last_output = out
        return out

    def __repr__(self) -> str:
        return (f"PID(kp={self.kp}, ki={self.ki}, kd={self.kd}, dt={self.dt}, "
                f"out=[{self.out_min}, {self.out_max}], i_max={self.i_max})")
