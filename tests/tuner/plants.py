"""Small NarxModel-compatible plants for the tuner's tests.

Linear ARX models from ZOH-discretised continuous attitude dynamics, in the
regressor layout of CONTRACTS.md, so the tuner is tested without sysid:

* :func:`roll_plant`: damped double integrator, roll'' = -a roll' + b u
  (quad roll: moment command -> angle, rate damper inside the plant);
* :func:`rate_integrator_plant`: first-order roll rate + integrator
  (fixed-wing aileron -> roll rate -> roll), the same structure written as
  rate time constant tau and rate gain K;
* :func:`lagged_plant`: the roll plant behind a first-order actuator lag
  (third order: a finite ultimate gain for Ziegler-Nichols);
* :class:`JointPlant`: roll and pitch with cross-coupling and an airspeed
  input that scales control effectiveness (a scheduling input).
"""

from __future__ import annotations

import numpy as np
from scipy.signal import cont2discrete


class LinearNarx:
    """y(t) = theta^T phi(t) + bias, the CONTRACTS regressor layout."""

    def __init__(self, theta: np.ndarray, ny: int, nu: int, dt: float,
                 output_names: tuple[str, ...], input_names: tuple[str, ...], bias=None):
        self.theta = np.asarray(theta, dtype=float).reshape(len(theta), len(output_names))
        self.ny, self.nu, self.dt = ny, nu, dt
        self.output_names, self.input_names = output_names, input_names
        self.bias = np.zeros(len(output_names)) if bias is None else np.asarray(bias, dtype=float)
        assert self.theta.shape[0] == len(output_names) * ny + len(input_names) * nu

    def predict(self, phi: np.ndarray) -> np.ndarray:
        return phi @ self.theta + self.bias


def arx_from_tf(num, den, dt: float, output="roll", input_="roll_cmd") -> LinearNarx:
    """ZOH-discretised SISO transfer function num/den as a LinearNarx."""
    numd, dend, _ = cont2discrete((num, den), dt, method="zoh")
    numd = np.atleast_2d(numd)[0]
    dend = np.asarray(dend, dtype=float)
    n = len(dend) - 1
    a = dend[1:] / dend[0]
    b = numd[1:] / dend[0]  # strictly proper: numd[0] == 0, one-sample delay
    theta = np.concatenate([-a, b])
    return LinearNarx(theta, n, len(b), dt, (output,), (input_,))


def roll_plant(a: float = 8.0, b: float = 20.0, dt: float = 0.01) -> LinearNarx:
    """roll'' = -a roll' + b u: G(s) = b / (s (s + a))."""
    return arx_from_tf([b], [1.0, a, 0.0], dt)


def rate_integrator_plant(tau: float = 0.15, gain: float = 3.0, dt: float = 0.01) -> LinearNarx:
    """p' = (gain u - p) / tau, roll' = p: G(s) = gain / (s (tau s + 1))."""
    return arx_from_tf([gain], [tau, 1.0, 0.0], dt)


def lagged_plant(a: float = 8.0, b: float = 20.0, lag: float = 0.05, dt: float = 0.01) -> LinearNarx:
    """The roll plant behind an actuator lag 1 / (lag s + 1)."""
    return arx_from_tf([b], np.polymul([lag, 1.0], [1.0, a, 0.0]), dt)


class JointPlant:
    """Roll and pitch double integrators with coupling and airspeed scheduling.

    Inputs ``(roll_cmd, pitch_cmd, airspeed)``; control effectiveness scales
    as (airspeed / 18)^2 (dynamic pressure), a pitch command leaks into roll
    through ``coupling``.
    """

    ny, nu = 2, 1
    output_names = ("roll", "pitch")
    input_names = ("roll_cmd", "pitch_cmd", "airspeed")

    def __init__(self, dt: float = 0.01, coupling: float = 0.1):
        self.dt = dt
        self.coupling = coupling
        roll = roll_plant(8.0, 20.0, dt)
        pitch = roll_plant(6.0, 12.0, dt)
        # ny = 2, nu = 1 keeps b1 only (a one-lag input approximation).
        self._a = np.array([roll.theta[:2, 0], pitch.theta[:2, 0]])
        self._b = np.array([roll.theta[2:, 0].sum(), pitch.theta[2:, 0].sum()])

    def predict(self, phi: np.ndarray) -> np.ndarray:
        q = (phi[..., 6] / 18.0) ** 2
        roll = phi[..., 0:2] @ self._a[0] + q * self._b[0] * (phi[..., 4] + self.coupling * phi[..., 5])
        pitch = phi[..., 2:4] @ self._a[1] + q * self._b[1] * phi[..., 5]
        return np.stack([roll, pitch], axis=-1)
