"""The autopilot's parameter table and the frozen configuration built from it.

:data:`PARAMS` is the ordered table of every MAVLink parameter of qpsil's
autopilot (the order is the PARAM_VALUE index and never changes while a
process runs). :func:`build_config` turns a snapshot of the values into one
frozen :class:`AutopilotConfig`, validated once; the process rebuilds it
whenever the store's version changes and hands it to the control law,
which applies it at the next control step (gains bumplessly).

Units: angles rad, rates rad/s, speeds m/s, heights m, times s (simulated
unless the name says wall), thrust as a fraction of one rotor's maximum
thrust, throttle 0..1, ``norm`` a normalised command (-1..1).

What an attitude gain means (``Q_``, ``T_``, ``F_`` = quad, transition,
fixed wing; ``RLL``, ``PIT``, ``YAW``): ``*_P`` is normalised command per
rad of attitude error, ``*_I`` per rad s, ``*_D`` per rad/s of the measured
angle's rate; ``*_DAMP`` is the fixed rate damper (normalised command per
rad/s of body rate) that is part of the plant. In quad flight a unit roll
command moves each lift rotor's thrust by ``Q_MIX_RLL`` of its maximum
(pitch ``Q_MIX_PIT``, yaw ``Q_MIX_YAW``); in fixed-wing flight it is a full
surface deflection; in transition both, the rotors weighted by airspeed
(``T_BLEND_LO`` .. ``T_BLEND_HI``). See ``autopilot.attitude`` and
``autopilot.mixer``.

:func:`params_markdown` writes the parameter table of docs/parameters.md from
:data:`PARAMS`, so the documentation cannot drift from the code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

from autopilot.errors import AutopilotError
from autopilot.params import ParamSpec, ParamStore
from kernel.errors import ParamError
from kernel.gains import Gains
from kernel.params import AXIS_CODE, REGIME_PREFIX, Number, ParamType, format_value, param_base
from kernel.telemetry import Axis, Regime
from sysid.signals import (
    DEFAULT_DELAY_S,
    DEFAULT_DOUBLET_HALF_S,
    DEFAULT_DOUBLET_S,
    DEFAULT_FADE_S,
    DEFAULT_STEP_S,
    DEFAULT_SWEEP_S,
    OMEGA_MAX,
    OMEGA_MIN,
    SETPOINT_EXCITATION_RAD,
    SETPOINT_STEP_RAD,
    TABLE2_AMPLITUDE,
)

from .attitude import RegimeGains
from .estimator import EstimatorGains
from .guidance import ClimbGains, FixedWingGains, PositionGains

_DEG = math.pi / 180.0
#: Default yaw test amplitude on the controller output in every regime (not
#: in Table 2, which excites roll and pitch only).
_YAW_TEST_AMPLITUDE = 0.10
_T2 = TABLE2_AMPLITUDE


def _p(name: str, default: float, lo: float, hi: float, units: str, description: str,
       ptype: ParamType = ParamType.REAL32) -> ParamSpec:
    return ParamSpec(name, ptype, default, lo, hi, units, description)


# -- attitude gains ------------------------------------------------------------

_REGIME_TEXT = {Regime.QUAD: "quad", Regime.TRANSITION: "transition", Regime.FW: "fixed-wing"}

#: Default attitude gains (kp, ki, kd, damp) per regime and axis. The
#: tuner's job is to improve roll and pitch; these fly the acceptance tests.
DEFAULT_ATTITUDE: dict[Regime, dict[Axis, tuple[float, float, float, float]]] = {
    Regime.QUAD: {
        Axis.ROLL: (2.5, 0.5, 0.35, 0.10),
        Axis.PITCH: (2.5, 0.5, 0.35, 0.10),
        Axis.YAW: (1.5, 0.1, 0.0, 1.5),
    },
    Regime.TRANSITION: {
        Axis.ROLL: (2.5, 0.5, 0.2, 0.10),
        Axis.PITCH: (3.0, 1.0, 0.2, 0.10),
        Axis.YAW: (1.5, 0.1, 0.0, 1.5),
    },
    Regime.FW: {
        Axis.ROLL: (2.5, 0.5, 0.05, 0.05),
        Axis.PITCH: (3.0, 1.5, 0.1, 0.05),
        Axis.YAW: (1.0, 0.2, 0.0, 0.3),
    },
}


def _attitude_specs() -> list[ParamSpec]:
    specs = []
    for regime in REGIME_PREFIX:
        for axis in AXIS_CODE:
            kp, ki, kd, damp = DEFAULT_ATTITUDE[regime][axis]
            what = f"{_REGIME_TEXT[regime]} {axis.name.lower()}"
            if regime is Regime.FW and axis is Axis.YAW:
                err = "ball-angle error (turn coordination)"
            elif axis is Axis.YAW:
                err = "heading error"
            else:
                err = f"{axis.name.lower()} angle error"
            base = param_base(regime, axis)
            specs += [
                _p(f"{base}_P", kp, 0.0, 10.0, "norm/rad", f"{what} PID proportional gain on the {err}"),
                _p(f"{base}_I", ki, 0.0, 10.0, "norm/(rad s)", f"{what} PID integral gain"),
                _p(f"{base}_D", kd, 0.0, 2.0, "norm/(rad/s)",
                   f"{what} PID derivative gain (on the measured angle, 20 Hz low-pass)"),
                _p(f"{base}_DAMP", damp, 0.0, 2.0, "norm/(rad/s)",
                   f"{what} fixed rate damper after the PID (part of the identified plant)"),
            ]
    return specs


PARAMS: tuple[ParamSpec, ...] = tuple(_attitude_specs() + [
    # -- quad mixer --------------------------------------------------------
    _p("Q_MIX_RLL", 0.2, 0.01, 0.5, "thrust/norm",
       "thrust fraction moved per rotor by a unit roll moment command (defines the quad roll unit)"),
    _p("Q_MIX_PIT", 0.2, 0.01, 0.5, "thrust/norm",
       "thrust fraction moved per rotor by a unit pitch moment command (defines the quad pitch unit)"),
    _p("Q_MIX_YAW", 0.4, 0.01, 0.5, "thrust/norm",
       "thrust fraction moved per rotor by a unit yaw moment command"),
    _p("Q_THR_MIN", 0.04, 0.0, 0.3, "thrust", "lowest rotor thrust fraction in flight (rotors keep spinning)"),
    _p("Q_THR_MAX", 1.0, 0.5, 1.0, "thrust", "highest rotor thrust fraction"),
    _p("Q_SPIN_ARM", 0.1, 0.0, 0.3, "ESC cmd", "rotor command while armed on the ground (idle spin)"),
    # -- hover outer loops -------------------------------------------------
    _p("Q_HOVER_THR", 0.49, 0.05, 0.9, "thrust", "collective thrust fraction that holds the vehicle in hover"),
    _p("Q_ALT_P", 1.0, 0.0, 5.0, "(m/s)/m", "hover altitude error to climb-rate setpoint"),
    _p("Q_VZ_P", 0.15, 0.0, 2.0, "thrust/(m/s)", "hover climb-rate loop proportional gain"),
    _p("Q_VZ_I", 0.10, 0.0, 2.0, "thrust/m", "hover climb-rate loop integral gain"),
    _p("Q_VZ_UP_MAX", 2.0, 0.2, 5.0, "m/s", "largest climb rate in hover and takeoff"),
    _p("Q_VZ_DN_MAX", 1.0, 0.2, 5.0, "m/s", "largest descent rate in hover and landing"),
    _p("Q_POS_P", 0.8, 0.0, 5.0, "(m/s)/m", "hover horizontal position error to velocity setpoint"),
    _p("Q_VEL_P", 1.5, 0.0, 10.0, "(m/s^2)/(m/s)", "hover horizontal velocity loop proportional gain"),
    _p("Q_VEL_I", 0.3, 0.0, 5.0, "(m/s^2)/m", "hover horizontal velocity loop integral gain"),
    _p("Q_VEL_MAX", 3.0, 0.2, 10.0, "m/s", "largest horizontal speed the hover position loop asks for"),
    _p("Q_ACC_MAX", 3.0, 0.2, 8.0, "m/s^2", "largest horizontal acceleration in hover"),
    _p("Q_ANG_MAX", 25.0 * _DEG, 5.0 * _DEG, 45.0 * _DEG, "rad", "largest roll or pitch setpoint in hover"),
    _p("Q_TKO_ALT", 10.0, 1.0, 100.0, "m", "takeoff height when the command gives none"),
    _p("Q_LAND_VZ", 0.5, 0.1, 2.0, "m/s", "descent rate of the final landing phase"),
    _p("Q_LAND_ALT", 3.0, 0.5, 20.0, "m", "height below which a landing descends at Q_LAND_VZ"),
    _p("DISARM_DLY", 10.0, 0.0, 120.0, "s", "disarm after this long armed on the ground without a takeoff (0 = never)"),
    # -- transition ----------------------------------------------------------
    _p("T_BLEND_LO", 8.0, 0.0, 30.0, "m/s", "airspeed up to which the lift rotors get the whole attitude command"),
    _p("T_BLEND_HI", 15.0, 1.0, 40.0, "m/s", "airspeed from which the lift rotors get none (surfaces only)"),
    _p("T_ASPD", 17.0, 5.0, 40.0, "m/s", "airspeed that completes a forward transition"),
    _p("T_THR", 0.8, 0.1, 1.0, "throttle", "pusher throttle during a forward transition"),
    _p("T_PIT_SP", 0.0, -10.0 * _DEG, 15.0 * _DEG, "rad", "pitch setpoint during transitions"),
    _p("T_ALT_MIN", 5.0, 0.0, 100.0, "m", "lowest height at which a forward transition may start"),
    _p("T_TMO", 30.0, 5.0, 120.0, "s", "abort a forward transition not complete after this long"),
    _p("T_BT_PIT", 10.0 * _DEG, 0.0, 20.0 * _DEG, "rad",
       "highest pitch setpoint while a back-transition slows down on the wing"),
    _p("T_BT_SPD", 2.0, 0.3, 10.0, "m/s", "ground speed that completes a back-transition"),
    _p("T_BT_TMO", 40.0, 5.0, 120.0, "s", "give up braking and hover after this long in a back-transition"),
    _p("T_RAMP", 2.0, 0.0, 10.0, "s", "lift-rotor ramp-down time on entering fixed-wing cruise"),
    _p("T_HOLD_TOL", 1.0, 0.1, 5.0, "m/s", "airspeed tolerance of a held transition"),
    # -- fixed wing ----------------------------------------------------------
    _p("F_ASPD", 18.0, 10.0, 35.0, "m/s", "cruise airspeed setpoint"),
    _p("F_ASPD_MIN", 13.0, 5.0, 35.0, "m/s", "lowest airspeed setpoint accepted in cruise"),
    _p("F_ASPD_MAX", 26.0, 10.0, 40.0, "m/s", "highest airspeed setpoint accepted in cruise"),
    _p("F_ASPD_P", 0.08, 0.0, 1.0, "throttle/(m/s)", "airspeed loop proportional gain (pusher)"),
    _p("F_ASPD_I", 0.04, 0.0, 1.0, "throttle/m", "airspeed loop integral gain (pusher)"),
    _p("F_THR_TRIM", 0.68, 0.0, 1.0, "throttle", "pusher throttle that holds the cruise airspeed in level flight"),
    _p("F_THR_MIN", 0.0, 0.0, 1.0, "throttle", "lowest pusher throttle in cruise"),
    _p("F_THR_MAX", 1.0, 0.0, 1.0, "throttle", "highest pusher throttle in cruise"),
    _p("F_ALT_P", 0.05, 0.0, 1.0, "rad/m", "cruise altitude error to pitch setpoint"),
    _p("F_ALT_I", 0.005, 0.0, 1.0, "rad/(m s)", "cruise altitude loop integral gain"),
    _p("F_ALT_D", 0.05, 0.0, 1.0, "rad/(m/s)", "cruise altitude loop damping on the climb rate"),
    _p("F_PIT_TRIM", 0.037, -10.0 * _DEG, 15.0 * _DEG, "rad", "pitch attitude of level cruise"),
    _p("F_PIT_MIN", -15.0 * _DEG, -30.0 * _DEG, 0.0, "rad", "lowest pitch setpoint in cruise"),
    _p("F_PIT_MAX", 15.0 * _DEG, 0.0, 30.0 * _DEG, "rad", "highest pitch setpoint in cruise"),
    _p("F_HDG_P", 1.0, 0.0, 5.0, "rad/rad", "cruise heading error to bank setpoint"),
    _p("F_RLL_MAX", 30.0 * _DEG, 5.0 * _DEG, 50.0 * _DEG, "rad", "largest bank setpoint in cruise"),
    # -- attitude tests (ArduPilot SID_* style) --------------------------------
    _p("SID_AXIS", 0, 0, 2, "", "test axis when the command gives none (NaN): 0 roll, 1 pitch, 2 yaw",
       ParamType.UINT8),
    _p("SID_MAGNITUDE", 0.0, 0.0, 1.0, "norm or rad",
       "test amplitude when the command gives none, in the injection's unit (0 = the SID_*_A defaults)"),
    _p("SID_W_MIN", OMEGA_MIN, 0.01, 100.0, "rad/s", "sweep start frequency (Table 2)"),
    _p("SID_W_MAX", OMEGA_MAX, 0.1, 200.0, "rad/s", "sweep end frequency (Table 2)"),
    _p("SID_T_REC", DEFAULT_SWEEP_S, 2.0, 600.0, "s", "sweep record time T_rec (the default sweep window)"),
    _p("SID_T_FADE_IN", DEFAULT_FADE_S, 0.0, 30.0, "s", "sweep fade-in time (inside the window)"),
    _p("SID_T_FADE_OUT", DEFAULT_FADE_S, 0.0, 30.0, "s", "sweep fade-out time (inside the window)"),
    _p("SID_DBL_T", DEFAULT_DOUBLET_HALF_S, 0.02, 10.0, "s", "doublet pulse width (each half)"),
    _p("SID_DBL_WIN", DEFAULT_DOUBLET_S, 1.0, 60.0, "s", "default doublet window: 1 s quiet, the pulses, then settling"),
    _p("SID_STEP_WIN", DEFAULT_STEP_S, 1.5, 120.0, "s", "default step window: 1 s quiet, then the step held"),
    _p("SID_STEP_A", SETPOINT_STEP_RAD, 0.0, 1.0, "rad", "default step size on the attitude setpoint (the paper's 0.2 rad)"),
    _p("SID_SP_A", SETPOINT_EXCITATION_RAD, 0.0, 1.0, "rad", "default sweep or doublet amplitude on the attitude setpoint"),
    _p("SID_Q_RLL_A", _T2[(Regime.QUAD, Axis.ROLL)], 0.0, 1.0, "norm", "quad roll sweep/doublet amplitude on the controller output (Table 2)"),
    _p("SID_Q_PIT_A", _T2[(Regime.QUAD, Axis.PITCH)], 0.0, 1.0, "norm", "quad pitch sweep/doublet amplitude on the controller output (Table 2)"),
    _p("SID_Q_YAW_A", _YAW_TEST_AMPLITUDE, 0.0, 1.0, "norm", "quad yaw sweep/doublet amplitude on the controller output"),
    _p("SID_T_RLL_A", _T2[(Regime.TRANSITION, Axis.ROLL)], 0.0, 1.0, "norm", "transition roll amplitude on the controller output"),
    _p("SID_T_PIT_A", _T2[(Regime.TRANSITION, Axis.PITCH)], 0.0, 1.0, "norm", "transition pitch amplitude on the controller output"),
    _p("SID_T_YAW_A", _YAW_TEST_AMPLITUDE, 0.0, 1.0, "norm", "transition yaw amplitude on the controller output"),
    _p("SID_F_RLL_A", _T2[(Regime.FW, Axis.ROLL)], 0.0, 1.0, "norm", "fixed-wing roll amplitude on the controller output (Table 2)"),
    _p("SID_F_PIT_A", _T2[(Regime.FW, Axis.PITCH)], 0.0, 1.0, "norm", "fixed-wing pitch amplitude on the controller output (Table 2)"),
    _p("SID_F_YAW_A", _YAW_TEST_AMPLITUDE, 0.0, 1.0, "norm", "fixed-wing yaw amplitude on the controller output"),
    _p("SID_FW_THR", -2.0, -2.0, 1.0, "throttle",
       "pusher throttle held during fixed-wing tests (-1 = its mean over the last 3 s before the test; "
       "-2 = none: the airspeed loop keeps flying)"),
    _p("SID_ABORT_ANG", 45.0 * _DEG, 5.0 * _DEG, 90.0 * _DEG, "rad",
       "a test stops at once if roll or pitch exceeds this"),
    # -- failsafes -------------------------------------------------------------
    _p("FS_GCS_ACT", 0, 0, 2, "", "ground-link loss action once a GCS was seen (in lockstep: after the release): 0 continue, 1 hover, 2 land",
       ParamType.UINT8),
    _p("FS_GCS_TMO", 5.0, 1.0, 120.0, "s wall", "ground link is lost after this long without a GCS heartbeat"),
    _p("FS_SIL_TMO", 5.0, 0.5, 120.0, "s wall",
       "the flight process is lost after this long without a message once states flowed"),
    _p("FS_FW_ALT", 4.0, 0.0, 100.0, "m",
       "height floor of transition and fixed-wing flight: below it the mission and any test fail and "
       "the vehicle goes back to hover (0 = off)"),
    # -- attitude estimation (autopilot.estimator) ------------------------------
    _p("AHRS_SRC", 1, 0, 1, "", "attitude and rates from: 0 the truth (HIL_STATE_QUATERNION), "
       "1 the estimator on HIL_SENSOR", ParamType.UINT8),
    _p("AHRS_RP_P", 0.2, 0.01, 5.0, "1/s", "estimator roll/pitch correction gain (ArduPilot AHRS_RP_P)"),
    _p("AHRS_YAW_P", 0.2, 0.01, 5.0, "1/s", "estimator heading correction gain (ArduPilot AHRS_YAW_P)"),
])

_SPEC = {s.name: s for s in PARAMS}


# -- the frozen configuration -------------------------------------------------


@dataclass(frozen=True)
class MixerSettings:
    roll_gain: float
    pitch_gain: float
    yaw_gain: float
    thrust_min: float
    thrust_max: float
    spin_arm: float


@dataclass(frozen=True)
class TransitionSettings:
    blend_lo: float
    blend_hi: float
    airspeed: float
    throttle: float
    pitch_sp: float
    alt_min: float
    timeout: float
    bt_pitch: float
    bt_speed: float
    bt_timeout: float
    ramp: float
    hold_tol: float


@dataclass(frozen=True)
class HoverSettings:
    takeoff_alt: float
    land_vz: float
    land_alt: float
    disarm_delay: float


@dataclass(frozen=True)
class CruiseSettings:
    airspeed: float
    airspeed_min: float
    airspeed_max: float


@dataclass(frozen=True)
class TestSettings:
    axis: int
    magnitude: float
    w_min: float
    w_max: float
    t_rec: float
    fade_in: float
    fade_out: float
    doublet_half: float
    doublet_window: float
    step_window: float
    step_amplitude: float
    setpoint_amplitude: float
    output_amplitude: dict[tuple[Regime, Axis], float]
    fw_throttle: float
    abort_angle: float


@dataclass(frozen=True)
class FailsafeSettings:
    gcs_action: int
    gcs_timeout: float
    sil_timeout: float


@dataclass(frozen=True)
class NavSettings:
    """Where the attitude comes from and the height floor of forward flight."""

    ahrs_src: int
    estimator: EstimatorGains
    fw_floor: float


@dataclass(frozen=True)
class AutopilotConfig:
    """Everything the control law reads, built from one parameter snapshot."""

    attitude: dict[Regime, RegimeGains]
    mixer: MixerSettings
    climb: ClimbGains
    position: PositionGains
    fixed_wing: FixedWingGains
    transition: TransitionSettings
    hover: HoverSettings
    cruise: CruiseSettings
    test: TestSettings
    failsafe: FailsafeSettings
    nav: NavSettings


def _fail(message: str) -> AutopilotError:
    return AutopilotError(f"parameters inconsistent: {message}")


def build_config(values: Mapping[str, float]) -> AutopilotConfig:
    """The configuration for a {name: value} snapshot (missing names take
    their defaults). Cross-parameter rules are checked here; a violation
    raises AutopilotError naming the parameters (:class:`CheckedParamStore`
    checks a candidate snapshot before accepting a write)."""
    v = {s.name: float(values.get(s.name, s.default)) for s in PARAMS}

    def gains(regime: Regime) -> RegimeGains:
        trio = []
        for axis in (Axis.ROLL, Axis.PITCH, Axis.YAW):
            b = param_base(regime, axis)
            trio.append(Gains(v[b + "_P"], v[b + "_I"], v[b + "_D"], v[b + "_DAMP"]))
        return RegimeGains(*trio)

    if not v["Q_THR_MIN"] < v["Q_HOVER_THR"] < v["Q_THR_MAX"]:
        raise _fail(f"need Q_THR_MIN < Q_HOVER_THR < Q_THR_MAX, got {v['Q_THR_MIN']:g}, "
                    f"{v['Q_HOVER_THR']:g}, {v['Q_THR_MAX']:g}")
    if not v["T_BLEND_LO"] < v["T_BLEND_HI"]:
        raise _fail(f"need T_BLEND_LO < T_BLEND_HI, got {v['T_BLEND_LO']:g} >= {v['T_BLEND_HI']:g}")
    if not v["F_ASPD_MIN"] <= v["F_ASPD"] <= v["F_ASPD_MAX"]:
        raise _fail(f"need F_ASPD_MIN <= F_ASPD <= F_ASPD_MAX, got {v['F_ASPD_MIN']:g}, "
                    f"{v['F_ASPD']:g}, {v['F_ASPD_MAX']:g}")
    if not v["F_THR_MIN"] <= v["F_THR_TRIM"] <= v["F_THR_MAX"]:
        raise _fail(f"need F_THR_MIN <= F_THR_TRIM <= F_THR_MAX, got {v['F_THR_MIN']:g}, "
                    f"{v['F_THR_TRIM']:g}, {v['F_THR_MAX']:g}")
    if not v["F_PIT_MIN"] <= v["F_PIT_TRIM"] <= v["F_PIT_MAX"]:
        raise _fail(f"need F_PIT_MIN <= F_PIT_TRIM <= F_PIT_MAX, got {v['F_PIT_MIN']:g}, "
                    f"{v['F_PIT_TRIM']:g}, {v['F_PIT_MAX']:g}")
    if not v["SID_W_MIN"] < v["SID_W_MAX"]:
        raise _fail(f"need SID_W_MIN < SID_W_MAX, got {v['SID_W_MIN']:g} >= {v['SID_W_MAX']:g}")
    if v["SID_T_FADE_IN"] + v["SID_T_FADE_OUT"] > v["SID_T_REC"]:
        raise _fail("SID_T_FADE_IN + SID_T_FADE_OUT exceed SID_T_REC")
    if v["SID_DBL_WIN"] < DEFAULT_DELAY_S + 2.0 * v["SID_DBL_T"]:
        raise _fail(f"SID_DBL_WIN is shorter than {DEFAULT_DELAY_S:g} s + two SID_DBL_T pulses")

    amp = {}
    for regime in REGIME_PREFIX:
        for axis in AXIS_CODE:
            amp[(regime, axis)] = v[f"SID_{param_base(regime, axis)}_A"]

    return AutopilotConfig(
        attitude={r: gains(r) for r in (Regime.QUAD, Regime.TRANSITION, Regime.FW)},
        mixer=MixerSettings(v["Q_MIX_RLL"], v["Q_MIX_PIT"], v["Q_MIX_YAW"], v["Q_THR_MIN"],
                            v["Q_THR_MAX"], v["Q_SPIN_ARM"]),
        climb=ClimbGains(alt_p=v["Q_ALT_P"], vz_p=v["Q_VZ_P"], vz_i=v["Q_VZ_I"],
                         hover_thrust=v["Q_HOVER_THR"], vz_up_max=v["Q_VZ_UP_MAX"],
                         vz_dn_max=v["Q_VZ_DN_MAX"], thrust_min=v["Q_THR_MIN"],
                         thrust_max=v["Q_THR_MAX"]),
        position=PositionGains(pos_p=v["Q_POS_P"], vel_p=v["Q_VEL_P"], vel_i=v["Q_VEL_I"],
                               vel_max=v["Q_VEL_MAX"], acc_max=v["Q_ACC_MAX"], tilt_max=v["Q_ANG_MAX"]),
        fixed_wing=FixedWingGains(alt_p=v["F_ALT_P"], alt_i=v["F_ALT_I"], alt_d=v["F_ALT_D"],
                                  pitch_trim=v["F_PIT_TRIM"], pitch_min=v["F_PIT_MIN"],
                                  pitch_max=v["F_PIT_MAX"], aspd_p=v["F_ASPD_P"], aspd_i=v["F_ASPD_I"],
                                  thr_trim=v["F_THR_TRIM"], thr_min=v["F_THR_MIN"],
                                  thr_max=v["F_THR_MAX"], hdg_p=v["F_HDG_P"], roll_max=v["F_RLL_MAX"]),
        transition=TransitionSettings(
            blend_lo=v["T_BLEND_LO"], blend_hi=v["T_BLEND_HI"], airspeed=v["T_ASPD"],
            throttle=v["T_THR"], pitch_sp=v["T_PIT_SP"], alt_min=v["T_ALT_MIN"], timeout=v["T_TMO"],
            bt_pitch=v["T_BT_PIT"], bt_speed=v["T_BT_SPD"], bt_timeout=v["T_BT_TMO"], ramp=v["T_RAMP"],
            hold_tol=v["T_HOLD_TOL"]),
        hover=HoverSettings(takeoff_alt=v["Q_TKO_ALT"], land_vz=v["Q_LAND_VZ"],
                            land_alt=v["Q_LAND_ALT"], disarm_delay=v["DISARM_DLY"]),
        cruise=CruiseSettings(airspeed=v["F_ASPD"], airspeed_min=v["F_ASPD_MIN"],
                              airspeed_max=v["F_ASPD_MAX"]),
        test=TestSettings(
            axis=int(v["SID_AXIS"]), magnitude=v["SID_MAGNITUDE"], w_min=v["SID_W_MIN"], w_max=v["SID_W_MAX"], t_rec=v["SID_T_REC"],
            fade_in=v["SID_T_FADE_IN"], fade_out=v["SID_T_FADE_OUT"], doublet_half=v["SID_DBL_T"],
            doublet_window=v["SID_DBL_WIN"], step_window=v["SID_STEP_WIN"],
            step_amplitude=v["SID_STEP_A"], setpoint_amplitude=v["SID_SP_A"],
            output_amplitude=amp, fw_throttle=v["SID_FW_THR"], abort_angle=v["SID_ABORT_ANG"]),
        failsafe=FailsafeSettings(gcs_action=int(v["FS_GCS_ACT"]), gcs_timeout=v["FS_GCS_TMO"],
                                  sil_timeout=v["FS_SIL_TMO"]),
        nav=NavSettings(ahrs_src=int(v["AHRS_SRC"]),
                        estimator=EstimatorGains(kp_tilt=v["AHRS_RP_P"], kp_yaw=v["AHRS_YAW_P"]),
                        fw_floor=v["FS_FW_ALT"]),
    )


class CheckedParamStore(ParamStore):
    """A ParamStore with the table's cross-parameter rules
    (:func:`build_config` decides: T_BLEND_LO below T_BLEND_HI, trims inside
    their limits, ...): a write that breaks one is refused with the rule as
    its reason, as a rejected PARAM_SET must be, and a parameter file that
    breaks one is not loaded (the store's ``load`` keeps the defaults and
    moves the file aside to ``.rejected``).

    :meth:`config` is the configuration of the current values; the one a
    write or a load was checked with is kept, so an accepted write builds it
    once.
    """

    _checked: tuple[dict[str, Number], AutopilotConfig] | None = None

    def check_table(self, values: Mapping[str, Number]) -> None:  # type: ignore[override]
        try:
            cfg = build_config(values)
        except AutopilotError as exc:
            raise ParamError(str(exc).removeprefix("parameters inconsistent: ")) from None
        self._checked = (dict(values), cfg)

    def set(self, name: str, value: object) -> Number:  # type: ignore[override]
        v = self.check(name, value)
        trial = self.values()
        trial[name] = v
        try:
            self.check_table(trial)
        except ParamError as exc:
            raise ParamError(f"{name} = {format_value(v)}: {exc}") from None
        return super().set(name, value)

    def config(self) -> AutopilotConfig:
        """The configuration of the current values (built only if no check
        has built it for exactly these values)."""
        values = self.values()
        checked = self._checked
        if checked is None or checked[0] != values:
            checked = self._checked = (values, build_config(values))
        return checked[1]


def default_config() -> AutopilotConfig:
    """The configuration of an untouched parameter table."""
    return build_config({})


def attitude_param_names(regime: Regime, axis: Axis) -> tuple[str, str, str]:
    """The ``(kp, ki, kd)`` parameter names of one attitude loop, e.g.
    ``("Q_RLL_P", "Q_RLL_I", "Q_RLL_D")`` (for ``qpsil push`` and the tuner)."""
    base = param_base(regime, axis)
    return (base + "_P", base + "_I", base + "_D")


def params_markdown() -> str:
    """The parameter table of docs/parameters.md (Markdown), generated from :data:`PARAMS`."""
    lines = ["| name | type | default | min | max | units | meaning |",
             "|---|---|---|---|---|---|---|"]

    def fmt(x: float) -> str:
        return f"{x:.4g}"

    for s in PARAMS:
        lines.append(f"| `{s.name}` | {s.type.name} | {fmt(s.default)} | {fmt(s.min)} | "
                     f"{fmt(s.max)} | {s.units} | {s.description} |")
    return "\n".join(lines) + "\n"


README_UNITS = """\
### What an attitude gain means

Every attitude PID takes the angle error in rad and outputs a normalised
command (-1..1); a fixed rate damper (`*_DAMP`, command per rad/s of body
rate) is subtracted after it, and the result drives the effectors:

    cmd    = clip(PID(setpoint - angle) + test signal, -1, 1)   (roll_cmd: the identified plant input)
    moment = clip(cmd - DAMP * body rate, -1, 1)

* **quad** (`Q_*`): a unit roll command moves each lift rotor's thrust by
  `Q_MIX_RLL` = 0.2 of its maximum (25 N): 4 x 0.2 x 25 N x 0.45 m = 9 N m,
  an angular acceleration of 22.5 rad/s^2 (Ixx 0.40 kg m^2); pitch
  4 x 0.2 x 25 N x 0.40 m / 0.35 kg m^2 = 22.9 rad/s^2. The mixer works in
  thrust fractions and sends `sqrt(fraction)` to the ESCs (rotor thrust grows
  with the square of the command), so the moment is linear in the command;
  at saturation roll and pitch keep priority (the collective is shifted,
  yaw is clipped).
* **fixed wing** (`F_*`): a unit command is full deflection (+-20 deg).
* **transition** (`T_*`): one command drives both: the surfaces in full, the
  rotors weighted by airspeed, 1 up to `T_BLEND_LO` and 0 from `T_BLEND_HI`,
  linear in between (the ctrl record's `blend` = 1 - rotor weight).

Why the paper's manual gains (Table 7: roll kp 1.50, ki 0.08; pitch kp 0.50,
ki 0.08; kd 0) mean something here: in hover the attitude dynamics are
about phi'' = a (cmd - D phi') - c phi' with a = 22.5 rad/s^2 per unit
command, the damper D = 0.1 and the rotors' own inflow damping c = 1.9 1/s.
With a P gain the loop has omega_n = sqrt(a kp) and zeta = (a D + c) / (2
omega_n). `Q_MIX_RLL` = 0.2 was chosen so that kp = 1.5 gives omega_n = 5.8
rad/s, well inside what the 0.05 s rotor lag and the 10 ms control period
allow, and a full command never saturates a rotor at the hover thrust (0.49
+- 0.2); the damper was then chosen so that zeta(kp = 1.5) is about 0.35.
So Table 7's roll gains are stable but ring (the rotor lag and the sample
delay take more damping away: the flown 0.2 rad step overshoots by about
half), Table 7's pitch gain (omega_n 3.4 rad/s, zeta 0.6) is stable but
sluggish, and ki = 0.08 is too small to remove an offset within a test. In
fixed wing the wing damps roll by itself and pitch kp 0.5 is weak against
the static stability, so the manual gains are stable and slow. The default
gains (quad kp 2.5, ki 0.5, kd 0.35) fly a well-damped step; the tuner's job
is to do better than the manual gains on the identified plant.
"""


def readme_section() -> str:
    """The README's autopilot-parameter section: units, then the table."""
    return README_UNITS + "\n### Parameters\n\n" + params_markdown()


PARAMS_DOC_BEGIN, PARAMS_DOC_END = "<!-- generated: begin -->", "<!-- generated: end -->"


def params_doc(text: str) -> str:
    """``text`` (docs/parameters.md) with the table between its markers
    replaced by :func:`params_markdown`."""
    head, sep, rest = text.partition(PARAMS_DOC_BEGIN)
    _, sep2, tail = rest.partition(PARAMS_DOC_END)
    if not (sep and sep2):
        raise ValueError(f"no {PARAMS_DOC_BEGIN} ... {PARAMS_DOC_END} block")
    return f"{head}{PARAMS_DOC_BEGIN}\n{params_markdown()}{PARAMS_DOC_END}{tail}"


if __name__ == "__main__":  # pragma: no cover
    # python -m autopilot.config [--markdown [DOC]]: print the parameter table,
    # or rewrite it in DOC (docs/parameters.md) between its markers
    import sys as _sys
    from pathlib import Path as _Path

    _args = _sys.argv[1:]
    if len(_args) == 2 and _args[0] == "--markdown":
        _doc = _Path(_args[1])
        _doc.write_text(params_doc(_doc.read_text()))
    else:
        print(params_markdown(), end="")
