"""ArduPilot's multicopter attitude controller (QuadPlane's ``Q_A_*``) on one
axis, closed around an identified rate model, vectorised over lanes.

The firmware's chain in QSTABILIZE with input shaping off
(``Q_A_RATE_FF_ENAB 0``: AC_AttitudeControl puts the stick's attitude
straight into its target), per loop period ``dt = 1 / SCHED_LOOP_RATE``:

1. angle error ``e = target - attitude`` (rad);
2. rate demand ``sqrt_controller(e, ANG_P, clamp(ACCEL_MAX / 2, 40, 720
   deg/s^2), dt)`` (``update_ang_vel_target_from_att_error``), limited to
   ``RATE_MAX`` (``ang_vel_limit``; 0 = none);
3. the rate PID (``AC_PID``, :class:`tuner.apfilters.AcPid`) on that demand
   and the gyro after the IMU's low-pass (``INS_GYRO_FILTER``), its
   I term held while the mixer saturates (``motors.limit``), P and D
   through the slew limiter (``SMAX``); its output plus FF x target plus
   D_FF x d(target)/dt is the mixer input (``set_roll`` + ``set_roll_ff``);
4. the mixer: ArduPilot's roll or pitch input in its own units (factors
   +-0.5 of thrust, AP_MotorsMatrix), the unit the rate model was
   identified in (:mod:`qpsil.apdata`), limited to what the motors can give
   at hover thrust (``mix_limit``).

The plant is any :class:`sysid.narx.NarxModel` from the mixer input
(deviation from trim) to the body rate (rad/s); the attitude is the rate
integrated (trapezoidal; small angles, one axis at a time, which is how the
steps are flown). ``u[k]`` is computed from the state at ``k`` and acts
from there, as the data it was identified from define it. A lane whose
attitude leaves ``divergence_bound`` or stops being finite is frozen and
flagged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from .apfilters import AcPid, Biquad, sqrt_controller
from .errors import TunerError

ACCEL_MIN_RADSS = math.radians(40.0)  # AC_ATTITUDE_ACCEL_RP_CONTROLLER_MIN_RADSS
ACCEL_MAX_RADSS = math.radians(720.0)  # AC_ATTITUDE_ACCEL_RP_CONTROLLER_MAX_RADSS
#: The parameters of one axis, by ArduPilot's suffix (Q_A_RAT_RLL_<x>, Q_A_ANG_RLL_P, ...).
RATE_TERMS = ("P", "I", "D", "FF", "D_FF", "IMAX", "PDMX", "FLTT", "FLTE", "FLTD", "SMAX")
_SHORT = {"roll": ("RLL", "R"), "pitch": ("PIT", "P")}


def param_names(axis: str) -> dict[str, str]:
    """Model key -> ArduPilot parameter name for ``axis`` (roll|pitch)."""
    short, letter = _SHORT[axis]
    names = {f"rate_{t.lower()}": f"Q_A_RAT_{short}_{t}" for t in RATE_TERMS}
    names.update(angle_p=f"Q_A_ANG_{short}_P", accel_max=f"Q_A_ACCEL_{letter}_MAX",
                 rate_max=f"Q_A_RATE_{letter}_MAX")
    return names


#: ArduPlane's defaults for what a vehicle's parameters leave out.
DEFAULTS = {"rate_p": 0.135, "rate_i": 0.135, "rate_d": 0.0036, "rate_ff": 0.0, "rate_d_ff": 0.0,
            "rate_imax": 0.5, "rate_pdmx": 0.0, "rate_fltt": 20.0, "rate_flte": 0.0, "rate_fltd": 20.0,
            "rate_smax": 0.0, "angle_p": 4.5, "accel_max": 110000.0, "rate_max": 0.0}


@dataclass(frozen=True)
class CopterConfig:
    """What does not vary across lanes: loop period ``dt`` (s), the IMU gyro
    filter (Hz), the mixer's limit (ArduPilot units), the divergence bound
    (rad), the slew limiter's tau (s)."""

    dt: float
    gyro_filter_hz: float = 20.0
    mix_limit: float = 0.9
    divergence_bound: float = 1.5
    slew_tau: float = 1.0
    delay: int = 0

    @classmethod
    def of(cls, params: Mapping[str, float]) -> "CopterConfig":
        loop = float(params.get("SCHED_LOOP_RATE", 300.0))
        hover = float(params.get("Q_M_THST_HOVER", 0.5))
        return cls(dt=1.0 / loop, gyro_filter_hz=float(params.get("INS_GYRO_FILTER", 20.0)),
                   mix_limit=2.0 * min(hover, 1.0 - hover))


def axis_params(axis: str, params: Mapping[str, float]) -> dict[str, float]:
    """The axis's model keys from a vehicle's parameters (defaults where absent)."""
    names = param_names(axis)
    return {k: float(params.get(names[k], DEFAULTS[k])) for k in DEFAULTS}


@dataclass(frozen=True, eq=False)
class Response:
    """A closed-loop run of S lanes over N periods: ``t`` (N,) s; ``attitude``,
    ``rate``, ``rate_target``, ``u`` (S, N); ``diverged`` (S,)."""

    t: np.ndarray
    attitude: np.ndarray
    rate: np.ndarray
    rate_target: np.ndarray
    u: np.ndarray
    saturated: np.ndarray
    diverged: np.ndarray


def _lanes(values: Mapping[str, np.ndarray | float], lanes: int) -> dict[str, np.ndarray]:
    return {k: np.broadcast_to(np.asarray(v, dtype=float), (lanes,)).copy() for k, v in values.items()}


class NarxPlant:
    """A model stepped one period at a time for S lanes, its regressor (``ny``
    lags of each output, ``nu`` of each input) kept per lane. The caller
    gives the inputs applied from each period: the controller's command, the
    attitude it integrated (where the model takes it, e.g. the tilt that
    accelerates a hover sideways), anything exogenous."""

    def __init__(self, model, lanes: int) -> None:
        self.model = model
        self.ny, self.nu = int(model.ny), int(model.nu)
        self.n_out, self.n_in = len(model.output_names), len(model.input_names)
        self.y = np.zeros((lanes, self.n_out, self.ny))
        self.u = np.zeros((lanes, self.n_in, self.nu))

    def predict(self) -> np.ndarray:
        """(S, n_out) outputs of this period."""
        S = self.y.shape[0]
        phi = np.concatenate([self.y.reshape(S, -1), self.u.reshape(S, -1)], axis=1)
        return np.asarray(self.model.predict(phi), dtype=float).reshape(S, self.n_out)

    def push(self, y: np.ndarray, u: np.ndarray) -> None:
        """Record this period's outputs (S, n_out) and the inputs (S, n_in) applied from it."""
        self.y = np.concatenate([y[:, :, None], self.y[:, :, :-1]], axis=2)
        self.u = np.concatenate([u[:, :, None], self.u[:, :, :-1]], axis=2)


class CopterLoop:
    """The multicopter attitude controller of one axis around ``model`` (module doc).

    ``model``: a NarxModel whose outputs include the body rate (``rate``,
    default its first output, rad/s) and whose inputs include the mixer input
    of this axis (``control``, default its first); where it also takes the
    attitude as an input (``attitude``, e.g. ``roll``), the loop feeds it the
    attitude it integrates; ``drift``: a model from the attitude to a
    velocity whose value (or signed square, for an input named ``<v>_sq``)
    the rate model takes. ``base``: the vehicle's values of the model keys
    (:func:`axis_params`), which each run may override per lane.
    """

    def __init__(self, model, base: Mapping[str, float], config: CopterConfig, *, rate: str | None = None,
                 control: str | None = None, attitude: str | None = None, drift=None) -> None:
        self.model = model
        self.drift = drift
        self.base = {**DEFAULTS, **dict(base)}
        self.config = config
        outs = tuple(str(n) for n in model.output_names)
        ins = tuple(str(n) for n in model.input_names)
        try:
            self.rate_index = 0 if rate is None else outs.index(rate)
            self.input_index = 0 if control is None else ins.index(control)
            self.attitude_index = None if attitude is None or attitude not in ins else ins.index(attitude)
        except ValueError as exc:
            raise TunerError(f"the model (outputs {outs}, inputs {ins}) lacks a signal: {exc}") from None
        if abs(float(model.dt) - config.dt) > 1e-6 * config.dt:
            raise TunerError(f"the rate model's dt {model.dt} s is not the loop period {config.dt} s")

    def run(self, setpoint: np.ndarray, gains: Mapping[str, np.ndarray | float] | None = None, *,
            injection: np.ndarray | None = None, exogenous: np.ndarray | None = None,
            lanes: int | None = None, plant_gain: np.ndarray | float = 1.0,
            drift_gain: np.ndarray | float = 1.0) -> Response:
        """Fly ``setpoint`` (N,) rad (the attitude target, deviation from the
        level before) with ``gains`` (model keys -> (S,) arrays or scalars,
        over :attr:`base`); ``injection`` (N,) mixer units added to the
        controller's output (a physics-side test signal); ``exogenous`` (N,
        n_in) values of the model's other inputs (deviations);
        ``plant_gain`` (S,) scales the command into the plant (a robustness
        variant of the identified control effectiveness), ``drift_gain``
        (S,) the drift's moment (of the identified sideslip coupling)."""
        sp = np.asarray(setpoint, dtype=float)
        n = len(sp)
        g = {**self.base, **dict(gains or {})}
        S = lanes or max([np.size(v) for v in g.values()] + [1])
        g = _lanes(g, S)
        cfg = self.config
        dt = cfg.dt
        pid = AcPid(S, dt, kp=g["rate_p"], ki=g["rate_i"], kd=g["rate_d"], kff=g["rate_ff"], kdff=g["rate_d_ff"],
                    imax=g["rate_imax"], pdmax=g["rate_pdmx"], fltt=g["rate_fltt"], flte=g["rate_flte"],
                    fltd=g["rate_fltd"], smax=g["rate_smax"], slew_tau=cfg.slew_tau)
        gyro = Biquad(1.0 / dt, cfg.gyro_filter_hz, S)
        accel = np.clip(np.radians(g["accel_max"] / 100.0) / 2.0, ACCEL_MIN_RADSS, ACCEL_MAX_RADSS)
        accel = np.where(g["accel_max"] > 0, accel, 0.0)
        rate_max = np.radians(g["rate_max"])
        plant = NarxPlant(self.model, S)
        drift = None
        if self.drift is not None:
            # the tilt's translation: a model from the attitude to a velocity
            # that the rate model takes as an input
            drift = NarxPlant(self.drift, S)
            d_in = np.zeros((S, drift.n_in))
            names = tuple(str(x) for x in self.model.input_names)
            vel = str(self.drift.output_names[0])
            squared = vel not in names  # the rate model takes v |v| (named <v>_sq)
            vel_index = names.index(f"{vel}_sq" if squared else vel)
        att = np.zeros(S)
        rate_prev = np.zeros(S)
        limited = np.zeros(S, dtype=bool)
        A = np.zeros((S, n))
        R = np.zeros((S, n))
        T = np.zeros((S, n))
        U = np.zeros((S, n))
        sat = np.zeros((S, n), dtype=bool)
        inputs = np.zeros((S, plant.n_in))
        ex = None if exogenous is None else np.asarray(exogenous, dtype=float)
        inj = None if injection is None else np.asarray(injection, dtype=float)
        lim = cfg.mix_limit
        pg = np.broadcast_to(np.asarray(plant_gain, dtype=float), (S,))
        dg = np.broadcast_to(np.asarray(drift_gain, dtype=float), (S,))
        seen = [(att, rate_prev)] * cfg.delay  # what the controller measures: ``delay`` periods old
        with np.errstate(over="ignore", invalid="ignore"):
            for k in range(n):
                y = plant.predict()
                rate = y[:, self.rate_index]
                att = att + 0.5 * dt * (rate + rate_prev)
                rate_prev = rate
                seen.append((att, rate))
                att_m, rate_m = seen.pop(0)
                err = sp[k] - att_m
                target = sqrt_controller(err, g["angle_p"], accel, dt)
                target = np.where(rate_max > 0, np.clip(target, -rate_max, rate_max), target)
                out = pid.update(target, gyro(rate_m), limited) + pid.ff
                if inj is not None:
                    out = out + inj[k]
                u = np.clip(out, -lim, lim)
                limited = np.abs(out) >= lim
                if ex is not None:
                    inputs[:] = ex[k]
                inputs[:, self.input_index] = u * pg
                if self.attitude_index is not None:
                    inputs[:, self.attitude_index] = att
                if drift is not None:
                    v = drift.predict()
                    d_in[:, 0] = att
                    drift.push(v, d_in)
                    inputs[:, vel_index] = dg * (v[:, 0] * np.abs(v[:, 0]) if squared else v[:, 0])
                plant.push(y, inputs)
                A[:, k], R[:, k], T[:, k], U[:, k], sat[:, k] = att, rate, target, u, limited
        return _freeze(np.arange(n) * dt, A, R, T, U, sat, cfg.divergence_bound)

    def step(self, amplitude: float, duration_s: float, gains: Mapping[str, np.ndarray | float] | None = None,
             lanes: int | None = None, plant_gain: np.ndarray | float = 1.0,
            drift_gain: np.ndarray | float = 1.0) -> Response:
        """The step test: the target steps to ``amplitude`` rad at t = 0,
        after :data:`LEVEL_S` of level flight (:func:`level_then_step`)."""
        return level_then_step(self.run, self.config.dt, amplitude, duration_s, gains=gains, lanes=lanes,
                               plant_gain=plant_gain, drift_gain=drift_gain)


#: s of level flight the model flies before a step, as the firmware does: its
#: filters reset to their first sample (AC_PID's ``_reset_filter``, the gyro
#: filter), so a step at the first period would skip the target filter and
#: rise late and overshoot (measured on hover pitch at QAUTOTUNE's gains:
#: 2.2 % from the first period, 0 % after the lead-in and on the firmware).
LEVEL_S = 0.5


def level_then_step(run, dt: float, amplitude: float, duration_s: float, **kw) -> Response:
    """``run`` (a loop's run) on a setpoint level for :data:`LEVEL_S`, then at
    ``amplitude`` for ``duration_s``; the Response from the step on (t = 0 there)."""
    pre = int(round(LEVEL_S / dt))
    n = int(round(duration_s / dt))
    r = run(np.r_[np.zeros(pre), np.full(n, float(amplitude))], kw.pop("gains", None), **kw)
    cut = slice(pre, pre + n)
    return Response(np.arange(n) * dt, r.attitude[:, cut], r.rate[:, cut], r.rate_target[:, cut], r.u[:, cut],
                    r.saturated[:, cut], r.diverged)


def _freeze(t, A, R, T, U, sat, bound) -> Response:
    bad = ~(np.abs(A) <= bound)
    diverged = bad.any(axis=1)
    if diverged.any():
        first = np.argmax(bad, axis=1)
        for s in np.nonzero(diverged)[0]:
            k = max(int(first[s]) - 1, 0)
            for arr in (A, R, T, U):
                arr[s, k:] = arr[s, k] if np.isfinite(arr[s, k]) else 0.0
    return Response(t, A, R, T, U, sat, diverged)


__all__ = ["CopterLoop", "CopterConfig", "NarxPlant", "Response", "axis_params", "param_names", "DEFAULTS",
           "LEVEL_S", "level_then_step"]
