"""What qpsil needs to know of ArduPlane to fly it through MAVLink: its flight
modes, how a stick position becomes a demand, and when it is ready to arm.

Sticks are RC_CHANNELS_OVERRIDE values on channels 1-4 (roll, pitch,
throttle, yaw) with the ranges of the shipped parameter file: 1000..2000 us
about 1500 and no dead zone, throttle 1000..2000. Then (ArduPlane's
ModeQStabilize and RC_Channel, integer arithmetic as the firmware's):

* QSTABILIZE roll demand = (pwm - 1500)/500 x min(ROLL_LIMIT_DEG, Q_ANGLE_MAX);
  pitch demand = (pwm - 1500)/500 x min(PTCH_LIM_MAX_DEG, Q_ANGLE_MAX) up,
  x min(-PTCH_LIM_MIN_DEG, Q_ANGLE_MAX) down;
* throttle in QSTABILIZE: mid stick (1500) is the hover throttle
  (Q_THROTTLE_EXPO > 0); in QLOITER/QHOVER mid stick holds the altitude;
* CRUISE: the throttle stick sets the target airspeed, AIRSPEED_MIN at
  1000 to AIRSPEED_MAX at 2000.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

from kernel.dialect import mavlink

#: ArduPlane's custom_mode numbers (Plane's mode enum).
MODES: dict[str, int] = {
    "MANUAL": 0, "CIRCLE": 1, "STABILIZE": 2, "TRAINING": 3, "ACRO": 4, "FBWA": 5, "FBWB": 6,
    "CRUISE": 7, "AUTOTUNE": 8, "AUTO": 10, "RTL": 11, "LOITER": 12, "TAKEOFF": 13, "AVOID_ADSB": 14,
    "GUIDED": 15, "INITIALISING": 16, "QSTABILIZE": 17, "QHOVER": 18, "QLOITER": 19, "QLAND": 20,
    "QRTL": 21, "QAUTOTUNE": 22, "QACRO": 23, "THERMAL": 24, "LOITER_ALT_QLAND": 25,
}
MODE_NAMES: dict[int, str] = {v: k for k, v in MODES.items()}
VTOL_MODES = frozenset({MODES[m] for m in ("QSTABILIZE", "QHOVER", "QLOITER", "QLAND", "QRTL", "QAUTOTUNE",
                                             "QACRO")})

STICK_MIN, STICK_TRIM, STICK_MAX = 1000, 1500, 2000
ROLL, PITCH, THROTTLE, YAW = 0, 1, 2, 3  # RC channel - 1
#: Parameters the stick mapping reads (name: ArduPlane's default).
STICK_PARAMS: dict[str, float] = {"Q_ANGLE_MAX": 3000.0, "ROLL_LIMIT_DEG": 45.0, "PTCH_LIM_MAX_DEG": 20.0,
                                  "PTCH_LIM_MIN_DEG": -25.0, "AIRSPEED_MIN": 14.0, "AIRSPEED_MAX": 25.0,
                                  "AIRSPEED_CRUISE": 18.0}


def mode_name(custom_mode: int | None) -> str:
    """ArduPlane's name of a custom mode number ("-" for None)."""
    if custom_mode is None:
        return "-"
    return MODE_NAMES.get(custom_mode, str(custom_mode))


@dataclass(frozen=True)
class Sticks:
    """The stick mapping of one vehicle (its parameters, see the module doc)."""

    angle_max_cd: float = 3000.0
    roll_limit_deg: float = 45.0
    pitch_max_deg: float = 20.0
    pitch_min_deg: float = -25.0
    airspeed_min: float = 14.0
    airspeed_max: float = 25.0

    @classmethod
    def of(cls, params: Mapping[str, float]) -> "Sticks":
        p = {**STICK_PARAMS, **{k: v for k, v in params.items() if k in STICK_PARAMS}}
        return cls(p["Q_ANGLE_MAX"], p["ROLL_LIMIT_DEG"], p["PTCH_LIM_MAX_DEG"], p["PTCH_LIM_MIN_DEG"],
                   p["AIRSPEED_MIN"], p["AIRSPEED_MAX"])

    def angle_scale_cd(self, axis: str, positive: bool) -> float:
        """Centidegrees of demand at full stick for ``axis`` (roll|pitch), one direction."""
        if axis == "roll":
            return min(self.roll_limit_deg * 100.0, self.angle_max_cd)
        if positive:
            return min(self.pitch_max_deg * 100.0, self.angle_max_cd)
        return min(-self.pitch_min_deg * 100.0, self.angle_max_cd)

    def angle_pwm(self, axis: str, angle_rad: float) -> tuple[int, float]:
        """(stick pwm, the demand it makes in rad) for an attitude demand in
        QSTABILIZE: the nearest whole microsecond. ValueError past full stick."""
        scale = self.angle_scale_cd(axis, angle_rad >= 0)
        cd = math.degrees(angle_rad) * 100.0
        if abs(cd) > scale:
            raise ValueError(f"{axis} demand {angle_rad:g} rad is beyond full stick ({scale / 100:g} deg)")
        delta = round(cd / scale * (STICK_MAX - STICK_TRIM))
        return STICK_TRIM + delta, self.stick_angle(axis, STICK_TRIM + delta)

    def stick_angle(self, axis: str, pwm: int) -> float:
        """The QSTABILIZE demand (rad) of a stick pwm: RC_Channel's integer
        control_in (4500 x offset / 500), then the mode's scaling."""
        control_in = int(4500 * (pwm - STICK_TRIM) / (STICK_MAX - STICK_TRIM))  # C truncation
        cd = control_in / 4500.0 * self.angle_scale_cd(axis, control_in >= 0)
        return math.radians(cd / 100.0)

    def fbwa_pwm(self, axis: str, angle_rad: float) -> tuple[int, float]:
        """(stick pwm, the demand it makes in rad) in FBWA: roll = norm x
        ROLL_LIMIT_DEG, pitch = norm x PTCH_LIM_MAX_DEG up, x -PTCH_LIM_MIN_DEG
        down (ModeFBWA, RC_Channel::norm_input: a float, no dead zone; the
        centidegrees truncated as ArduPlane's int32 nav_roll_cd/nav_pitch_cd).
        ValueError past full stick."""
        if axis == "roll":
            scale = self.roll_limit_deg * 100.0
        else:
            scale = self.pitch_max_deg * 100.0 if angle_rad >= 0 else -self.pitch_min_deg * 100.0
        cd = math.degrees(angle_rad) * 100.0
        if abs(cd) > scale:
            raise ValueError(f"{axis} demand {angle_rad:g} rad is beyond full stick ({scale / 100:g} deg)")
        delta = round(cd / scale * (STICK_MAX - STICK_TRIM))
        flown = int(delta / (STICK_MAX - STICK_TRIM) * scale)  # C truncation toward zero
        return STICK_TRIM + delta, math.radians(flown / 100.0)

    def airspeed_pwm(self, airspeed_mps: float) -> int:
        """The throttle stick that asks CRUISE for ``airspeed_mps``
        (clamped to AIRSPEED_MIN..MAX)."""
        lo, hi = self.airspeed_min, self.airspeed_max
        frac = 0.0 if hi <= lo else min(1.0, max(0.0, (airspeed_mps - lo) / (hi - lo)))
        return round(STICK_MIN + frac * (STICK_MAX - STICK_MIN))


def ready_to_arm(sensors_health: int | None, gps_fix: int | None, has_position: bool) -> bool:
    """Pre-arm checks healthy (SYS_STATUS), a 3D GPS fix, and an EKF position
    (ArduPilot sends LOCAL_POSITION_NED only once its EKF origin is set;
    EKF_STATUS_REPORT itself is not in the common dialect)."""
    if sensors_health is None or gps_fix is None:
        return False
    return bool(sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK) and gps_fix >= 3 and has_position


__all__ = ["MODES", "MODE_NAMES", "VTOL_MODES", "Sticks", "mode_name", "ready_to_arm"]
