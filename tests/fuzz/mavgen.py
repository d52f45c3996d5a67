"""Hypothesis strategies for valid MAVLink 2 frames with arbitrary field values.

:func:`messages` builds any message class of the dialect from its own field
table (type, array length): integers over the whole range of their wire
type, floats over every float32 (NaN, infinities, subnormals, the extremes),
char arrays as arbitrary bytes up to their length. Fields whose name says
what they are (``command``, ``param_id``, ``target_system``, ``time_usec``
...) also draw from the values the handlers branch on, so the fuzz reaches
past the first "not for us" test. :func:`frame` packs a message as a real
MAVLink 2 frame from any source ids, the bytes a peer would send.
"""

from __future__ import annotations

import struct

from hypothesis import strategies as st

from autopilot.config import PARAMS
from kernel.dialect import Message, mavlink
from kernel.telemetry import FlightMode

M = mavlink

_INT_RANGES = {
    "uint8_t": (0, 2**8 - 1), "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1), "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1), "int64_t": (-(2**63), 2**63 - 1),
}

COMMANDS = [M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_VTOL_TAKEOFF,
            M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_VTOL_LAND, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_DO_VTOL_TRANSITION,
            M.MAV_CMD_USER_1, M.MAV_CMD_USER_2, M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_DO_CHANGE_ALTITUDE,
            M.MAV_CMD_MISSION_START, M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
            M.MAV_CMD_DO_PAUSE_CONTINUE, M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME,
            M.MAV_CMD_NAV_DELAY, M.MAV_CMD_CONDITION_DELAY]
_NAMES = [s.name.encode() for s in PARAMS]
_INTERESTING_FLOATS = [0.0, -0.0, 1.0, -1.0, 0.5, 2.0, 3.0, 4.0, 20.0, 100.0, 21196.0, 2.0**31, -(2.0**31),
                       2.0**24 + 1, 3.4028234663852886e38, -3.4028234663852886e38, 1e-45,
                       float("nan"), float("inf"), float("-inf")]


def float32s() -> st.SearchStrategy[float]:
    """Every float32 value, NaN and the infinities included, plus the ones
    the handlers compare against."""
    return st.one_of(st.sampled_from(_INTERESTING_FLOATS),
                     st.floats(width=32, allow_nan=True, allow_infinity=True))


def _int(ctype: str) -> st.SearchStrategy[int]:
    lo, hi = _INT_RANGES[ctype]
    edges = sorted({lo, hi, 0, 1, min(hi, 2), max(lo, -1)})
    return st.one_of(st.sampled_from(edges), st.integers(lo, hi))


def _special(name: str, ctype: str) -> st.SearchStrategy | None:
    """Values a handler branches on, for fields known by name."""
    full = _int(ctype) if ctype in _INT_RANGES else None
    pick = {
        "target_system": [0, 1, 2, 255],
        "target_component": [0, 1, 25, 190],
        "command": COMMANDS,
        "param_type": list(range(0, 12)),
        "frame": [0, 1, 2, 3, 5, 6, 10, 11],
        "mission_type": [0, 1, 2, 255],
        "seq": [0, 1, 2, 3],
        "count": [0, 1, 2, 3, 4, 100, 65535],
        "param_index": [-1, 0, 1, len(PARAMS) - 1, len(PARAMS)],
        "custom_mode": [int(m) for m in FlightMode],
        "base_mode": [0, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 129, 255],
        "time_usec": [0, 10_000, 20_000, 2**32, 2**62, 2**64 - 1],
        "type": [M.MAV_TYPE_GCS, M.MAV_TYPE_QUADROTOR, 22, 0],
        "mode": [0, M.MAV_MODE_FLAG_SAFETY_ARMED],
        "flags": [0, M.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP],
        "confirmation": [0, 1],
    }.get(name)
    if pick is None or full is None:
        return None
    return st.one_of(st.sampled_from(pick), full)


def field_strategy(name: str, ctype: str, length: int) -> st.SearchStrategy:
    if ctype == "char":
        if name == "param_id":
            return st.one_of(st.sampled_from(_NAMES), st.binary(max_size=length))
        return st.binary(max_size=length)
    special = _special(name, ctype)
    one = special if special is not None else (float32s() if ctype in ("float", "double") else _int(ctype))
    if length > 1:
        return st.lists(one, min_size=length, max_size=length)
    return one


def messages(cls: type[Message]) -> st.SearchStrategy[Message]:
    """Instances of ``cls`` with arbitrary field values."""
    args = []
    for i, name in enumerate(cls.fieldnames):
        length = cls.array_lengths[cls.orders[i]]
        args.append(field_strategy(name, cls.fieldtypes[i], length))
    return st.tuples(*args).map(lambda a: cls(*a))


def senders() -> st.SearchStrategy[tuple[int, int]]:
    """(system, component) of a frame: qpsil's ground tools, the vehicle, anyone."""
    return st.tuples(st.one_of(st.sampled_from([255, 1, 42, 250]), st.integers(0, 255)),
                     st.one_of(st.sampled_from([190, 1, 25]), st.integers(0, 255)))


_MAV = mavlink.MAVLink(None)


def frame(msg: Message, src: tuple[int, int], seq: int = 0) -> bytes:
    """``msg`` as the MAVLink 2 frame a peer with ids ``src`` would send."""
    _MAV.srcSystem, _MAV.srcComponent = src
    _MAV.seq = seq & 0xFF
    try:
        return msg.pack(_MAV)
    except struct.error:  # a value its own type cannot hold: never generated, but say so
        raise AssertionError(f"the strategy made an unpackable {msg.get_type()}: {msg}") from None


def by_id(*ids: int) -> list[type[Message]]:
    return [mavlink.mavlink_map[i] for i in ids]


__all__ = ["COMMANDS", "float32s", "field_strategy", "messages", "senders", "frame", "by_id"]
