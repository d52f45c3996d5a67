"""ArduPlane's fixed-wing attitude controllers (AP_RollController,
AP_PitchController over AP_FW_Controller) on one axis, closed around an
identified rate model, vectorised over lanes; and the transition, where
ArduPlane's fixed-wing angle loop drives its multicopter rate loop too.

Fixed wing (FBWA), per loop period ``dt``:

1. angle error in degrees; desired rate ``e / TCONST`` deg/s, limited to
   ``RMAX`` (roll: ``RLL2SRV_RMAX``; pitch: ``PTCH2SRV_RMAX_UP/DN``; 0 =
   none) (``get_servo_out``; at zero bank the pitch loop's turn
   coordination adds nothing);
2. the rate PID run in radians on ``desired x s^2`` and ``gyro x s^2``,
   ``s = SCALING_SPEED / airspeed`` (the speed scaler, held at the test's
   airspeed, limited as Plane::calc_speed_scaler), its P, I, D in degrees
   (x 180/pi), FF = ``FF x filtered desired x s`` (deg; ``eas2tas`` 1);
   the I term held while the output is at +-45 deg or the aircraft is below
   its underspeed (roll: ``AIRSPEED_MIN``, pitch: half of it), slew limiter
   scaled by 45 (``AP_FW_Controller``);
3. output = FF + P + I + D (deg), limited to +-45: the surface command is
   ``output / 45`` (-1..1 of travel, the unit the model was identified in);
   a model that takes the rudder gets ``KFF_RDDRMIX`` x that command
   (Plane's aileron-to-rudder mix; the shipped file's yaw damper is off,
   ``YAW2SRV_DAMP`` 0, and is not modelled).

Transition (ArduPlane's TRANSITION_AIRSPEED_WAIT, held below
``AIRSPEED_MIN``): the same angle loop and surface rate loop, their I
reset every loop (quadplane.cpp resets the fixed-wing integrators while
waiting for airspeed), and the *desired rate* also goes to the multicopter
rate PID (``Q_A_RAT_*``, input_rate_bf_roll_pitch_yaw_no_shaping) whose
output is the mixer input: the plant then has two inputs, surface and
mixer (:class:`TransitionLoop`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from .apcopter import NarxPlant, Response, _freeze, _lanes, level_then_step
from .apfilters import AcPid, Biquad
from .errors import TunerError

DEG = 180.0 / math.pi
FW_OUT_MAX_DEG = 45.0  # AP_FW_Controller: +-4500 centidegrees
FW_SLEW_SCALE = 45.0  # AP_FW_Controller: rate_pid.set_slew_limit_scale(45)
RATE_TERMS = ("P", "I", "D", "FF", "D_FF", "IMAX", "PDMX", "FLTT", "FLTE", "FLTD", "SMAX")
#: ArduPlane's AC_PID defaults of the two rate loops (AP_RollController.cpp, AP_PitchController.cpp).
DEFAULTS = {
    "roll": {"tconst": 0.5, "rmax": 0.0, "rmax_dn": 0.0, "rate_p": 0.08, "rate_i": 0.15, "rate_d": 0.0,
             "rate_ff": 0.345, "rate_d_ff": 0.0, "rate_imax": 0.666, "rate_pdmx": 0.0, "rate_fltt": 3.0,
             "rate_flte": 0.0, "rate_fltd": 12.0, "rate_smax": 150.0},
    "pitch": {"tconst": 0.5, "rmax": 0.0, "rmax_dn": 0.0, "rate_p": 0.04, "rate_i": 0.15, "rate_d": 0.0,
              "rate_ff": 0.345, "rate_d_ff": 0.0, "rate_imax": 0.666, "rate_pdmx": 0.0, "rate_fltt": 3.0,
              "rate_flte": 0.0, "rate_fltd": 12.0, "rate_smax": 150.0},
}


def param_names(axis: str) -> dict[str, str]:
    """Model key -> ArduPlane parameter name for ``axis`` (roll|pitch)."""
    pre, srv = ("RLL", "RLL2SRV") if axis == "roll" else ("PTCH", "PTCH2SRV")
    names = {f"rate_{t.lower()}": f"{pre}_RATE_{t}" for t in RATE_TERMS}
    names["tconst"] = f"{srv}_TCONST"
    if axis == "roll":
        names.update(rmax="RLL2SRV_RMAX", rmax_dn="RLL2SRV_RMAX")
    else:
        names.update(rmax="PTCH2SRV_RMAX_UP", rmax_dn="PTCH2SRV_RMAX_DN")
    return names


def axis_params(axis: str, params: Mapping[str, float]) -> dict[str, float]:
    """The axis's model keys from a vehicle's parameters (ArduPlane's defaults where absent)."""
    names = param_names(axis)
    return {k: float(params.get(names[k], v)) for k, v in DEFAULTS[axis].items()}


def speed_scaler(airspeed: float, params: Mapping[str, float]) -> float:
    """Plane::calc_speed_scaler at ``airspeed`` (m/s) out of VTOL modes."""
    ref = float(params.get("SCALING_SPEED", 15.0))
    a_min = max(float(params.get("AIRSPEED_MIN", 9.0)), 5.0)
    a_max = float(params.get("AIRSPEED_MAX", 22.0))
    lo, hi = min(0.5, ref / (2.0 * a_max)), max(2.0, ref / (0.7 * a_min))
    return min(hi, max(lo, ref / airspeed)) if airspeed > 1e-4 else hi


@dataclass(frozen=True)
class FixedWingConfig:
    """What does not vary across lanes: loop period (s), gyro filter (Hz),
    the speed scaler of the test point, whether its I term is held
    (underspeed), whether it is reset every loop (the transition's airspeed
    wait), the divergence bound (rad), the aileron-to-rudder mix
    (``KFF_RDDRMIX``, fed to a model that takes the rudder)."""

    dt: float
    scaler: float
    gyro_filter_hz: float = 20.0
    hold_i: bool = False
    reset_i: bool = False
    divergence_bound: float = 1.5
    slew_tau: float = 1.0
    rudder_mix: float = 0.0

    @classmethod
    def of(cls, axis: str, airspeed: float, params: Mapping[str, float], *, transition: bool = False
           ) -> "FixedWingConfig":
        a_min = float(params.get("AIRSPEED_MIN", 9.0))
        under = airspeed <= (a_min if axis == "roll" else 0.5 * a_min)
        return cls(dt=1.0 / float(params.get("SCHED_LOOP_RATE", 300.0)), scaler=speed_scaler(airspeed, params),
                   gyro_filter_hz=float(params.get("INS_GYRO_FILTER", 20.0)), hold_i=under, reset_i=transition,
                   rudder_mix=float(params.get("KFF_RDDRMIX", 0.5)))


class _FwAxis:
    """The fixed-wing angle and rate loop of one axis for S lanes."""

    def __init__(self, g: Mapping[str, np.ndarray], cfg: FixedWingConfig, lanes: int) -> None:
        self.g, self.cfg = g, cfg
        self.pid = AcPid(lanes, cfg.dt, kp=g["rate_p"], ki=g["rate_i"], kd=g["rate_d"], kff=g["rate_ff"],
                         kdff=g["rate_d_ff"], imax=g["rate_imax"], pdmax=g["rate_pdmx"], fltt=g["rate_fltt"],
                         flte=g["rate_flte"], fltd=g["rate_fltd"], smax=g["rate_smax"], slew_tau=cfg.slew_tau,
                         slew_scale=FW_SLEW_SCALE)
        self.last_out = np.zeros(lanes)
        self.tau = np.maximum(g["tconst"], 0.05)

    def desired_rate(self, err_rad: np.ndarray) -> np.ndarray:
        """deg/s from the angle error (rad)."""
        rate = err_rad * DEG / self.tau
        up, dn = self.g["rmax"], self.g["rmax_dn"]
        rate = np.where((dn > 0) & (rate < -dn), -dn, rate)
        return np.where((up > 0) & (rate > up), up, rate)

    def surface(self, desired_degs: np.ndarray, gyro: np.ndarray) -> np.ndarray:
        """The surface command (-1..1) of one period."""
        s2 = self.cfg.scaler ** 2
        limit = (np.abs(self.last_out) >= FW_OUT_MAX_DEG) | self.cfg.hold_i
        old_i = self.pid.integrator
        pid = self.pid.update(np.radians(desired_degs) * s2, gyro * s2, limit)
        if self.cfg.hold_i:
            self.pid.integrator = old_i
            pid = self.pid.P + self.pid.D + old_i
        if self.cfg.reset_i:
            self.pid.integrator = np.zeros_like(old_i)
            pid = self.pid.P + self.pid.D
        ff = DEG * self.pid.ff / self.cfg.scaler
        out = ff + DEG * pid
        self.last_out = out
        return np.clip(out, -FW_OUT_MAX_DEG, FW_OUT_MAX_DEG) / FW_OUT_MAX_DEG


class FixedWingLoop:
    """ArduPlane's fixed-wing loop of one axis around ``model`` (module doc).

    ``model``: a NarxModel whose outputs include the body rate (``rate``,
    default the first) and whose inputs include the surface command
    (``control``, default the first) and may include the attitude (an
    input named ``roll`` or ``pitch``: the loop feeds it the attitude it
    integrates), and may include the rudder (an input named ``rudder``: the
    loop feeds it ``FixedWingConfig.rudder_mix`` x the surface command, as
    ArduPlane mixes it); ``base``: the vehicle's values of the model keys
    (:func:`axis_params`), which a run overrides per lane.
    """

    def __init__(self, model, base: Mapping[str, float], config: FixedWingConfig, *, rate: str | None = None,
                 control: str | None = None) -> None:
        self.model, self.base, self.config = model, dict(base), config
        outs = tuple(str(n) for n in model.output_names)
        ins = tuple(str(n) for n in model.input_names)
        try:
            self.rate_index = 0 if rate is None else outs.index(rate)
            self.input_index = 0 if control is None else ins.index(control)
        except ValueError as exc:
            raise TunerError(f"the model (outputs {outs}, inputs {ins}) lacks a signal: {exc}") from None
        # the attitude, where the model takes it (named roll or pitch): fed back as the loop integrates it
        self.attitude_index = next((ins.index(n) for n in ("roll", "pitch") if n in ins), None)
        # the rudder, where the model takes it: ArduPlane's aileron-to-rudder mix of the controller's output
        self.rudder_index = ins.index("rudder") if "rudder" in ins else None
        if abs(float(model.dt) - config.dt) > 1e-6 * config.dt:
            raise TunerError(f"the rate model's dt {model.dt} s is not the loop period {config.dt} s")

    def run(self, setpoint: np.ndarray, gains: Mapping[str, np.ndarray | float] | None = None, *,
            injection: np.ndarray | None = None, exogenous: np.ndarray | None = None,
            lanes: int | None = None, plant_gain: np.ndarray | float = 1.0) -> Response:
        """As :meth:`tuner.apcopter.CopterLoop.run`; ``injection`` in surface units."""
        return _run(self, setpoint, gains, None, injection, exogenous, lanes, plant_gain=plant_gain)

    def step(self, amplitude: float, duration_s: float, gains: Mapping[str, np.ndarray | float] | None = None,
             lanes: int | None = None, plant_gain: np.ndarray | float = 1.0, **kw) -> Response:
        """The step test after :data:`tuner.apcopter.LEVEL_S` of level flight."""
        return level_then_step(self.run, self.config.dt, amplitude, duration_s, gains=gains, lanes=lanes,
                               plant_gain=plant_gain, **kw)


class TransitionLoop(FixedWingLoop):
    """The held transition (module doc): the fixed-wing loop on the surface
    input and the multicopter rate PID (``copter`` gains: the model keys of
    :mod:`tuner.apcopter`, ``rate_*``) on the mixer input (``mixer``)."""

    def __init__(self, model, base: Mapping[str, float], copter: Mapping[str, float], config: FixedWingConfig,
                 *, rate: str | None = None, control: str | None = None, mixer: str = "mix_roll",
                 mix_limit: float = 0.9) -> None:
        super().__init__(model, base, config, rate=rate, control=control)
        self.copter = dict(copter)
        self.mix_limit = mix_limit
        ins = tuple(str(n) for n in model.input_names)
        if mixer not in ins:
            raise TunerError(f"the transition model's inputs {ins} lack the mixer input {mixer!r}")
        self.mixer_index = ins.index(mixer)

    def run(self, setpoint: np.ndarray, gains: Mapping[str, np.ndarray | float] | None = None, *,
            injection: np.ndarray | None = None, exogenous: np.ndarray | None = None,
            lanes: int | None = None, copter: Mapping[str, np.ndarray | float] | None = None,
            mixer_injection: np.ndarray | None = None, plant_gain: np.ndarray | float = 1.0) -> Response:
        """``copter`` overrides the multicopter rate gains per lane;
        ``mixer_injection`` (N,) is added to the mixer input (a physics-side
        signal on the lift motors)."""
        return _run(self, setpoint, gains, {**self.copter, **dict(copter or {})}, injection, exogenous, lanes,
                    mixer_injection, plant_gain)


def _run(loop: FixedWingLoop, setpoint, gains, copter, injection, exogenous, lanes, mixer_injection=None,
         plant_gain: np.ndarray | float = 1.0) -> Response:
    sp = np.asarray(setpoint, dtype=float)
    n = len(sp)
    g = {**loop.base, **dict(gains or {})}
    sizes = [np.size(v) for v in g.values()] + [np.size(v) for v in (copter or {}).values()] + [1]
    S = lanes or max(sizes)
    g = _lanes(g, S)
    cfg = loop.config
    dt = cfg.dt
    axis = _FwAxis(g, cfg, S)
    qpid = None
    if copter is not None:
        c = _lanes(copter, S)
        qpid = AcPid(S, dt, kp=c["rate_p"], ki=c["rate_i"], kd=c["rate_d"], kff=c["rate_ff"],
                     kdff=c.get("rate_d_ff", 0.0), imax=c["rate_imax"], pdmax=c.get("rate_pdmx", 0.0),
                     fltt=c["rate_fltt"], flte=c["rate_flte"], fltd=c["rate_fltd"], smax=c["rate_smax"],
                     slew_tau=cfg.slew_tau)
        mix_idx = loop.mixer_index  # type: ignore[attr-defined]
        mix_lim = loop.mix_limit  # type: ignore[attr-defined]
    gyro = Biquad(1.0 / dt, cfg.gyro_filter_hz, S)
    plant = NarxPlant(loop.model, S)
    att = np.zeros(S)
    rate_prev = np.zeros(S)
    q_limited = np.zeros(S, dtype=bool)
    A, R, T, U = (np.zeros((S, n)) for _ in range(4))
    sat = np.zeros((S, n), dtype=bool)
    inputs = np.zeros((S, plant.n_in))
    ex = None if exogenous is None else np.asarray(exogenous, dtype=float)
    inj = None if injection is None else np.asarray(injection, dtype=float)
    pg = np.broadcast_to(np.asarray(plant_gain, dtype=float), (S,))
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(n):
            y = plant.predict()
            rate = y[:, loop.rate_index]
            att = att + 0.5 * dt * (rate + rate_prev)
            rate_prev = rate
            meas = gyro(rate)
            desired = axis.desired_rate(sp[k] - att)
            u = axis.surface(desired, meas)
            u_fw = u  # the firmware's command (the rudder mix is of it, not of a physics-side signal)
            if inj is not None:
                u = np.clip(u + inj[k], -1.0, 1.0)
            if ex is not None:
                inputs[:] = ex[k]
            inputs[:, loop.input_index] = u * pg
            if loop.rudder_index is not None:
                inputs[:, loop.rudder_index] = cfg.rudder_mix * u_fw * pg
            if loop.attitude_index is not None:
                inputs[:, loop.attitude_index] = att
            if qpid is not None:
                out = qpid.update(np.radians(desired), meas, q_limited) + qpid.ff
                if mixer_injection is not None:
                    out = out + mixer_injection[k]
                mix = np.clip(out, -mix_lim, mix_lim)
                q_limited = np.abs(out) >= mix_lim
                inputs[:, mix_idx] = mix * pg
            plant.push(y, inputs)
            A[:, k], R[:, k], T[:, k], U[:, k] = att, rate, np.radians(desired), u
            sat[:, k] = np.abs(axis.last_out) >= FW_OUT_MAX_DEG
    return _freeze(np.arange(n) * dt, A, R, T, U, sat, cfg.divergence_bound)


__all__ = ["FixedWingLoop", "TransitionLoop", "FixedWingConfig", "axis_params", "param_names", "speed_scaler",
           "DEFAULTS"]
