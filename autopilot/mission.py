"""Missions: the MAVLink mission upload server and the executor that flies them.

A mission is how a scenario runs deterministically: every item starts at a
simulated instant decided here, never when a command happened to cross the
loopback. Items are the flight commands of :meth:`autopilot.control.Autopilot.command`
plus ``MAV_CMD_NAV_LOITER_TIME`` (param1 s: hold whatever the mode holds,
for that long), ``MAV_CMD_DO_CHANGE_SPEED`` and ``MAV_CMD_DO_CHANGE_ALTITUDE``
(param1 m above home, param2 frame 3; reached when held within 1 m).

Upload (MAVLink mission protocol, mission type MISSION only):
``MISSION_COUNT`` -> ``MISSION_REQUEST_INT`` (seq 0..n-1, each answered by
``MISSION_ITEM_INT`` or legacy ``MISSION_ITEM``) -> ``MISSION_ACK``. A
missing item is re-requested every :data:`RETRY_S` wall seconds up to
:data:`RETRIES` times, then the upload is cancelled
(``MAV_MISSION_OPERATION_CANCELLED``); an unsupported command or frame
rejects the whole upload and keeps the old mission. ``MISSION_REQUEST_LIST``
downloads the mission, ``MISSION_CLEAR_ALL`` clears it (and stops a running
mission). An upload while a mission runs is denied (``MAV_MISSION_DENIED``).

Item parameters: param1..4 and z (param7) are floats. ``x``, ``y`` carry
param5, param6: in ``MAV_FRAME_MISSION`` as the plain integer (PX4's
reading), in global frames as degE7, in local frames as m x 1e4; a legacy
``MISSION_ITEM`` carries them as floats. Positions are not flown (take off,
hover and land happen where the vehicle is).

Execution (``MAV_CMD_MISSION_START``, param1 first item, param2 last item):
each item is executed as its command in simulated time; it is *reached* when
its end condition holds (armed, height reached, time elapsed, test finished,
transition held or complete, back in hover, landed and disarmed), reported
with ``MISSION_ITEM_REACHED``, and the next one starts in the same control
step. A refused command or an item that can no longer complete (a test
aborted, a transition abandoned, a failsafe) stops the mission with an
ERROR STATUSTEXT naming the item and the reason. ``MISSION_CURRENT`` goes
out on every change and once per simulated second.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from kernel.dialect import Message, mavlink
from kernel.telemetry import FlightMode

from .modes import ERROR, INFO, Outcome

RETRY_S = 0.5
RETRIES = 10
MAX_ITEMS = 1000

_NAN = float("nan")
_M = mavlink
LOITER_TIME = _M.MAV_CMD_NAV_LOITER_TIME
CLIMB_TOL_M = 1.0  # a DO_CHANGE_ALTITUDE item is reached within this, m
CLIMB_RATE_TOL = 0.5  # and at a vertical speed below this, m/s

#: Commands a mission item may carry.
SUPPORTED_COMMANDS = frozenset({
    _M.MAV_CMD_COMPONENT_ARM_DISARM, _M.MAV_CMD_NAV_TAKEOFF, _M.MAV_CMD_NAV_VTOL_TAKEOFF,
    _M.MAV_CMD_NAV_LAND, _M.MAV_CMD_NAV_VTOL_LAND, _M.MAV_CMD_DO_SET_MODE,
    _M.MAV_CMD_DO_VTOL_TRANSITION, _M.MAV_CMD_USER_1, _M.MAV_CMD_USER_2,
    _M.MAV_CMD_NAV_LOITER_TIME, _M.MAV_CMD_DO_CHANGE_SPEED, _M.MAV_CMD_DO_CHANGE_ALTITUDE,
})

_GLOBAL_FRAMES = frozenset({_M.MAV_FRAME_GLOBAL, _M.MAV_FRAME_GLOBAL_INT,
                            _M.MAV_FRAME_GLOBAL_RELATIVE_ALT, _M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                            _M.MAV_FRAME_GLOBAL_TERRAIN_ALT, _M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})
_LOCAL_FRAMES = frozenset({_M.MAV_FRAME_LOCAL_NED, _M.MAV_FRAME_LOCAL_ENU,
                           _M.MAV_FRAME_LOCAL_OFFSET_NED, _M.MAV_FRAME_BODY_NED,
                           _M.MAV_FRAME_BODY_OFFSET_NED, _M.MAV_FRAME_LOCAL_FRD, _M.MAV_FRAME_LOCAL_FLU})
_FRAMES = _GLOBAL_FRAMES | _LOCAL_FRAMES | {_M.MAV_FRAME_MISSION}


def int_params(frame: int, x: int, y: int) -> tuple[float, float]:
    """param5, param6 from the integer ``x``, ``y`` of MISSION_ITEM_INT or
    COMMAND_INT: degE7 in global frames, m x 1e4 in local frames, the plain
    integer otherwise (MAV_FRAME_MISSION)."""
    if frame in _GLOBAL_FRAMES:
        return x * 1e-7, y * 1e-7
    if frame in _LOCAL_FRAMES:
        return x * 1e-4, y * 1e-4
    return float(x), float(y)


def command_name(command: int) -> str:
    entry = _M.enums["MAV_CMD"].get(command)
    return entry.name.replace("MAV_CMD_", "") if entry is not None else str(command)


@dataclass(frozen=True)
class Item:
    """One stored mission item: its command, frame and param1..param7."""

    command: int
    frame: int
    params: tuple[float, float, float, float, float, float, float]
    x: int = 0  # the wire integers, kept for an exact download
    y: int = 0

    @classmethod
    def from_message(cls, msg: Message) -> "Item":
        """From MISSION_ITEM_INT or MISSION_ITEM (see the module docstring)."""
        frame = msg.frame
        if msg.get_type() == "MISSION_ITEM":
            p5, p6 = float(msg.x), float(msg.y)
            scale = 1e7 if frame in _GLOBAL_FRAMES else (1e4 if frame in _LOCAL_FRAMES else 1.0)
            x, y = (int(round(v * scale)) if math.isfinite(v) else 0 for v in (p5, p6))
        else:
            x, y = int(msg.x), int(msg.y)
            p5, p6 = int_params(frame, x, y)
        return cls(int(msg.command), int(frame),
                   (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
                    p5, p6, float(msg.z)), x, y)

    def to_message(self, seq: int, target_system: int, target_component: int, current: int = 0) -> Message:
        p = self.params
        x, y = self.x, self.y
        return _M.MAVLink_mission_item_int_message(
            target_system, target_component, seq, self.frame, self.command, current, 1,
            p[0], p[1], p[2], p[3], x, y, p[6], _M.MAV_MISSION_TYPE_MISSION)


def _ack(sysid: int, compid: int, result: int) -> Message:
    return _M.MAVLink_mission_ack_message(sysid, compid, result, _M.MAV_MISSION_TYPE_MISSION)


class MissionServer:
    """The upload / download side of the mission protocol (no socket).

    :meth:`handle` takes one message and the wall time, and returns the
    replies for its sender; :meth:`poll` returns retries due, with the
    address to send them to. ``on_new_mission(items)`` is called when an
    upload completes (or the mission is cleared, with ``[]``); it returns ""
    or a reason to refuse (the runner refuses while a mission runs).
    """

    def __init__(self, on_new_mission: Callable[[list[Item]], str], system_id: int = 1,
                 component_id: int = 1) -> None:
        self.items: list[Item] = []
        self.on_new_mission = on_new_mission
        self.sysid = system_id
        self.compid = component_id
        self._upload: list[Item] | None = None
        self._count = 0
        self._peer: tuple[int, int] = (0, 0)
        self._addr: object = None
        self._last_request = 0.0
        self._retries = 0
        self.stats = {"uploads": 0, "rejected": 0, "cancelled": 0, "downloads": 0}

    @property
    def uploading(self) -> bool:
        return self._upload is not None

    def _request(self, seq: int) -> Message:
        return _M.MAVLink_mission_request_int_message(self._peer[0], self._peer[1], seq,
                                                      _M.MAV_MISSION_TYPE_MISSION)

    def handle(self, msg: Message, now: float, addr: object = None) -> list[Message]:
        """Replies to one mission-protocol message (wall time ``now`` s)."""
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = getattr(msg, "mission_type", 0)
        if kind in ("MISSION_COUNT", "MISSION_CLEAR_ALL", "MISSION_REQUEST_LIST") \
                and mtype != _M.MAV_MISSION_TYPE_MISSION:
            return [_M.MAVLink_mission_ack_message(src[0], src[1], _M.MAV_MISSION_UNSUPPORTED, mtype)]
        if kind == "MISSION_COUNT":
            return self._on_count(msg, src, now, addr)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._on_item(msg, src, now)
        if kind == "MISSION_REQUEST_LIST":
            self.stats["downloads"] += 1
            return [_M.MAVLink_mission_count_message(src[0], src[1], len(self.items),
                                                     _M.MAV_MISSION_TYPE_MISSION)]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if mtype != _M.MAV_MISSION_TYPE_MISSION:
                return [_M.MAVLink_mission_ack_message(src[0], src[1], _M.MAV_MISSION_UNSUPPORTED, mtype)]
            if 0 <= msg.seq < len(self.items):
                return [self.items[msg.seq].to_message(msg.seq, src[0], src[1])]
            return [_ack(src[0], src[1], _M.MAV_MISSION_INVALID_SEQUENCE)]
        if kind == "MISSION_CLEAR_ALL":
            self._upload = None
            why = self.on_new_mission([])
            if why:
                return [_ack(src[0], src[1], _M.MAV_MISSION_DENIED)]
            self.items = []
            return [_ack(src[0], src[1], _M.MAV_MISSION_ACCEPTED)]
        return []

    def _on_count(self, msg: Message, src: tuple[int, int], now: float, addr: object) -> list[Message]:
        n = int(msg.count)
        if n > MAX_ITEMS:
            self.stats["rejected"] += 1
            return [_ack(src[0], src[1], _M.MAV_MISSION_NO_SPACE)]
        if n == 0:
            why = self.on_new_mission([])
            if why:
                return [_ack(src[0], src[1], _M.MAV_MISSION_DENIED)]
            self.items = []
            self._upload = None
            return [_ack(src[0], src[1], _M.MAV_MISSION_ACCEPTED)]
        self._upload = []
        self._count = n
        self._peer = src
        self._addr = addr
        self._last_request = now
        self._retries = 0
        return [self._request(0)]

    def _on_item(self, msg: Message, src: tuple[int, int], now: float) -> list[Message]:
        up = self._upload
        if up is None or src != self._peer:
            return []
        if getattr(msg, "mission_type", 0) != _M.MAV_MISSION_TYPE_MISSION:
            return self._reject(_M.MAV_MISSION_UNSUPPORTED)
        expected = len(up)
        if msg.seq != expected:
            # a duplicate or an item out of order: ask again for the one we need
            self._last_request = now
            return [self._request(expected)]
        if msg.command not in SUPPORTED_COMMANDS:
            return self._reject(_M.MAV_MISSION_UNSUPPORTED)
        if msg.frame not in _FRAMES:
            return self._reject(_M.MAV_MISSION_UNSUPPORTED_FRAME)
        item = Item.from_message(msg)
        if not all(math.isfinite(v) or math.isnan(v) for v in item.params):
            return self._reject(_M.MAV_MISSION_INVALID)
        up.append(item)
        self._retries = 0
        self._last_request = now
        if len(up) < self._count:
            return [self._request(len(up))]
        self._upload = None
        why = self.on_new_mission(up)
        if why:
            self.stats["rejected"] += 1
            return [_ack(src[0], src[1], _M.MAV_MISSION_DENIED)]
        self.items = up
        self.stats["uploads"] += 1
        return [_ack(src[0], src[1], _M.MAV_MISSION_ACCEPTED)]

    def _reject(self, result: int) -> list[Message]:
        peer = self._peer
        self._upload = None
        self.stats["rejected"] += 1
        return [_ack(peer[0], peer[1], result)]

    def poll(self, now: float) -> tuple[list[Message], object]:
        """Retries due at wall time ``now``: (messages, address of the uploader)."""
        if self._upload is None or now - self._last_request < RETRY_S:
            return [], None
        self._retries += 1
        self._last_request = now
        if self._retries > RETRIES:
            self._upload = None
            self.stats["cancelled"] += 1
            return [_ack(self._peer[0], self._peer[1], _M.MAV_MISSION_OPERATION_CANCELLED)], self._addr
        return [self._request(len(self._upload))], self._addr


class MissionRunner:
    """Executes the stored mission against an :class:`autopilot.control.Autopilot`.

    :meth:`step` runs once per control step (after the control law), in
    simulated time. Messages to send (MISSION_CURRENT, MISSION_ITEM_REACHED)
    collect in :attr:`outbox`; events go to the autopilot's event queue.
    """

    def __init__(self, ap) -> None:
        self.ap = ap
        self.items: list[Item] = []
        self.running = False
        self.pending_start: tuple[int, int] | None = None
        self.current = 0
        self.last = -1
        self.state = _M.MISSION_STATE_NO_MISSION
        self.outbox: list[Message] = []
        self._started = False
        self._t0 = 0.0
        self._mark = 0
        self._last_current_t = -1e9

    # -- mission management ------------------------------------------------
    def replace(self, items: list[Item]) -> str:
        """A new mission from the server; "" or why it is refused."""
        if self.running or self.pending_start is not None:
            if not items:
                self.stop("mission cleared")
            else:
                return "a mission is running"
        self.items = list(items)
        self.current = 0
        self.state = _M.MISSION_STATE_NOT_STARTED if items else _M.MISSION_STATE_NO_MISSION
        self.send_current()
        return ""

    def start(self, first: float, last: float) -> Outcome:
        """MAV_CMD_MISSION_START; the mission starts at the next control step."""
        n = len(self.items)
        if n == 0:
            return Outcome(_M.MAV_RESULT_DENIED, "no mission uploaded")
        if self.running:
            return Outcome(_M.MAV_RESULT_DENIED, "a mission is already running")
        try:
            a = 0 if math.isnan(first) else int(first)
            b = n - 1 if (math.isnan(last) or int(last) < 0) else int(last)
        except (ValueError, OverflowError):
            return Outcome(_M.MAV_RESULT_DENIED, f"mission start items {first!r}..{last!r} invalid")
        if not 0 <= a <= b < n:
            return Outcome(_M.MAV_RESULT_DENIED, f"mission items {a}..{b} outside 0..{n - 1}")
        self.pending_start = (a, b)
        return Outcome(_M.MAV_RESULT_ACCEPTED)

    def stop(self, reason: str, severity: int = INFO) -> None:
        if self.running or self.pending_start is not None:
            self.ap.modes.event(severity, f"mission stopped at item {self.current}: {reason}")
        self.running = False
        self.pending_start = None
        self.state = _M.MISSION_STATE_PAUSED if self.items else _M.MISSION_STATE_NO_MISSION
        self.send_current()

    def send_current(self) -> None:
        """Queue MISSION_CURRENT (the current item, the mission's size and
        state) in :attr:`outbox`."""
        n = len(self.items)
        seq = min(self.current, max(n - 1, 0))
        self.outbox.append(_M.MAVLink_mission_current_message(seq, n, self.state, 0))

    # -- per step ----------------------------------------------------------
    def step(self, t: float) -> None:
        """Advance the mission at simulated time ``t`` s."""
        if self.pending_start is not None:
            self.current, self.last = self.pending_start
            self.pending_start = None
            self.running = True
            self._started = False
            self.state = _M.MISSION_STATE_ACTIVE
            self.ap.modes.event(INFO, f"mission start: items {self.current}..{self.last}")
            self.send_current()
        if not self.running:
            if self.items and t - self._last_current_t >= 1.0:
                self._last_current_t = t
                self.send_current()
            return
        for _ in range(len(self.items) + 1):  # instant items run in the same step
            item = self.items[self.current]
            if not self._started:
                why = self._begin(item, t)
                if why:
                    self.stop(f"item {self.current} ({command_name(item.command)}) refused: {why}", ERROR)
                    return
                self._started = True
            status, why = self._status(item, t)
            if status < 0:
                self.stop(f"item {self.current} ({command_name(item.command)}) failed: {why}", ERROR)
                return
            if status == 0:
                break
            self.outbox.append(_M.MAVLink_mission_item_reached_message(self.current))
            if self.current >= self.last:
                self.running = False
                self.state = _M.MISSION_STATE_COMPLETE
                self.ap.modes.event(INFO, "mission complete")
                self.send_current()
                return
            self.current += 1
            self._started = False
            self.send_current()
            self._last_current_t = t
        if t - self._last_current_t >= 1.0:
            self._last_current_t = t
            self.send_current()

    def _begin(self, item: Item, t: float) -> str:
        self._t0 = t
        ap = self.ap
        if item.command == LOITER_TIME:
            d = item.params[0]
            if not (math.isfinite(d) and d >= 0.0):
                return f"loiter time {d!r} s invalid"
            if not ap.modes.armed:
                return "not armed"
            return ""
        if item.command == _M.MAV_CMD_USER_1:
            self._mark = ap.test.test_id
        if item.command == _M.MAV_CMD_DO_VTOL_TRANSITION or item.command == _M.MAV_CMD_USER_2:
            self._mark = ap.modes.transition_aborted
        out = ap.command(item.command, item.params)
        return "" if out.ok else (out.reason or f"MAV_RESULT {out.result}")

    def _status(self, item: Item, t: float) -> tuple[int, str]:
        """(1 reached | 0 not yet | -1 failed, reason)."""
        ap = self.ap
        modes = ap.modes
        mode = modes.mode
        cmd = item.command
        p = item.params
        if mode == FlightMode.FAILSAFE:
            return -1, f"FAILSAFE ({modes.failsafe_reason})"
        if modes.crash_reason:
            return -1, modes.crash_reason
        if cmd == _M.MAV_CMD_COMPONENT_ARM_DISARM:
            return (1, "") if modes.armed == (p[0] == 1.0) else (0, "")
        if cmd in (_M.MAV_CMD_NAV_TAKEOFF, _M.MAV_CMD_NAV_VTOL_TAKEOFF):
            if mode == FlightMode.TAKEOFF:
                return 0, ""
            if mode == FlightMode.HOVER and not modes.landed:
                return 1, ""
            return -1, f"takeoff ended in {mode.name}"
        if cmd in (_M.MAV_CMD_NAV_LAND, _M.MAV_CMD_NAV_VTOL_LAND):
            return (1, "") if mode == FlightMode.DISARMED else (0, "")
        if cmd == LOITER_TIME:
            if not modes.armed:
                return -1, "disarmed while holding"
            return (1, "") if t - self._t0 >= p[0] - 1e-9 else (0, "")
        if cmd == _M.MAV_CMD_USER_1:
            test = ap.test
            if test.active:
                return 0, ""
            if test.test_id == self._mark:
                return 1, ""  # a stop command (param1 = -1)
            reason = test.finished_reason
            return (1, "") if reason == "complete" else (-1, f"test {reason}")
        if cmd == _M.MAV_CMD_USER_2:
            if p[0] == 0.0:
                return self._transition_status(FlightMode.CRUISE)
            if modes.transition_aborted != self._mark:
                return -1, "transition aborted"
            if mode != FlightMode.TRANSITION:
                return -1, f"transition hold ended in {mode.name}"
            return (1, "") if modes.hold_reached else (0, "")
        if cmd == _M.MAV_CMD_DO_VTOL_TRANSITION:
            if modes.transition_aborted != self._mark:
                return -1, "transition aborted"
            if p[0] == _M.MAV_VTOL_STATE_FW:
                return self._transition_status(FlightMode.CRUISE)
            if mode == FlightMode.BACK_TRANSITION:
                return 0, ""
            return (1, "") if mode in (FlightMode.HOVER, FlightMode.LAND) else (-1, f"ended in {mode.name}")
        if cmd == _M.MAV_CMD_DO_CHANGE_ALTITUDE:
            # done when the altitude is held: within 1 m and nearly level
            nav = ap.nav
            if abs(nav.alt - p[0]) <= CLIMB_TOL_M and abs(nav.climb) <= CLIMB_RATE_TOL:
                return 1, ""
            return 0, ""
        return 1, ""  # DO_SET_MODE, DO_CHANGE_SPEED: done once accepted

    def _transition_status(self, target: FlightMode) -> tuple[int, str]:
        mode = self.ap.modes.mode
        if mode == target:
            return 1, ""
        if mode == FlightMode.TRANSITION:
            return 0, ""
        return -1, f"transition ended in {mode.name}"
