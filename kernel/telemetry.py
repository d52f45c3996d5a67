"""Formats the autopilot publishes and everything downstream reads: flight
mode numbers, test-signal codes, and the layout of the per-step control
record.

Every control step the autopilot sends one ``DEBUG_FLOAT_ARRAY`` named
``CTRL_NAME`` whose ``data`` holds :data:`CTRL_FIELDS` in order (unused tail
zero). It carries the input and output of every identified channel, the
setpoints, the injected test signal and the gains that flew, so a log alone
is enough to identify the plant and re-simulate the closed loop. Readers
index it with :func:`ctrl_index` and never hard-code positions.

Units: angles rad, rates rad/s, speeds m/s, altitude m; ``*_cmd`` and
``*_pid`` are normalised (moment or deflection, -1..1; thrust 0..1).
"""

from __future__ import annotations

from enum import IntEnum


class FlightMode(IntEnum):
    """The autopilot's mode, sent as HEARTBEAT ``custom_mode``."""

    DISARMED = 0
    TAKEOFF = 1
    HOVER = 2
    TRANSITION = 3
    CRUISE = 4
    BACK_TRANSITION = 5
    LAND = 6
    FAILSAFE = 7


class Regime(IntEnum):
    """Which effectors fly the vehicle: the three flight modes of the paper."""

    QUAD = 0
    TRANSITION = 1
    FW = 2


REGIME_NAMES = {Regime.QUAD: "quad", Regime.TRANSITION: "transition", Regime.FW: "fw"}


def regime_from_name(name: str) -> Regime:
    """``"quad" | "transition" | "fw"`` (also "fixed-wing", "hover") to Regime."""
    key = name.strip().lower().replace("_", "-")
    aliases = {"quad": 0, "hover": 0, "mc": 0, "transition": 1, "tran": 1,
               "fw": 2, "fixed-wing": 2, "fixedwing": 2, "cruise": 2}
    if key not in aliases:
        raise ValueError(f"unknown flight mode {name!r}: expected quad, transition or fw")
    return Regime(aliases[key])


class Axis(IntEnum):
    NONE = -1
    ROLL = 0
    PITCH = 1
    YAW = 2


class Signal(IntEnum):
    NONE = 0
    STEP = 1
    DOUBLET = 2
    SWEEP = 3


class Injection(IntEnum):
    """Where a test signal is added while the loops stay closed."""

    SETPOINT = 0  # to the attitude setpoint (rad)
    OUTPUT = 1  # to the attitude controller's output (normalised)


CTRL_NAME = "ctrl"
CTRL_ARRAY_ID = 1

CTRL_FIELDS: tuple[str, ...] = (
    "mode",          # FlightMode
    "regime",        # Regime
    "blend",         # 0 = all lift rotors .. 1 = all surfaces
    "roll_sp",       # attitude setpoints as flown, test signal included (rad)
    "pitch_sp",
    "yaw_sp",
    "test_id",       # increments per test; 0 = none yet
    "test_axis",     # Axis
    "test_signal",   # Signal
    "test_injection",  # Injection
    "test_value",    # injected value this step (rad or normalised)
    "roll_pid",      # attitude PID outputs alone (normalised)
    "pitch_pid",
    "yaw_pid",
    "roll_cmd",      # PID output + injected signal: the plant input (normalised)
    "pitch_cmd",
    "yaw_cmd",
    "thrust_cmd",    # collective lift thrust fraction 0..1
    "pusher_cmd",    # 0..1
    "aileron",       # surface commands after blending (-1..1)
    "elevator",
    "rudder",
    "roll",          # attitude the controller saw: the estimate (AHRS_SRC 1) or the truth (rad)
    "pitch",
    "yaw",
    "p",             # body rates (rad/s)
    "q",
    "r",
    "airspeed",      # m/s
    "alt",           # altitude above home (m)
    "alt_sp",
    "airspeed_sp",
    "roll_kp",       # attitude gains that flew this step
    "roll_ki",
    "roll_kd",
    "pitch_kp",
    "pitch_ki",
    "pitch_kd",
    "yaw_kp",
    "yaw_ki",
    "yaw_kd",
    "roll_damp",     # fixed rate-damper gains of the inner loop
    "pitch_damp",
    "yaw_damp",
    "roll_true",     # the truth beside it (HIL_STATE_QUATERNION), for judging the estimate (rad)
    "pitch_true",
    "yaw_true",
    "p_true",        # true body rates (rad/s)
    "q_true",
    "r_true",
)

_INDEX = {name: i for i, name in enumerate(CTRL_FIELDS)}


def ctrl_index(name: str) -> int:
    """Position of ``name`` in the ``ctrl`` array (KeyError if unknown)."""
    return _INDEX[name]
