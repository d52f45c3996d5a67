"""ArduPilot's JSON physics link in the log: the servo frames and the state
replies of ``python -m sil.flight --backend ardupilot-json``, on topics of
their own beside the MAVLink ones.

The flight process copies each frame and its reply, as one datagram (the
binary servo frame, then the newline-framed JSON), to the logger's ``json``
tap. :class:`JsonLinkEncoder` turns it into two records:

* ``ardupilot/servo``: ``{"frame_rate", "frame_count", "pwm": [16 or 32],
  "_link": "json"}``, stamped with the time of the state it answers (the
  previous reply's timestamp: the outputs ArduPilot computed from it);
* ``ardupilot/state``: the reply's own fields (``timestamp`` s, ``imu.gyro``,
  ``imu.accel_body``, ``position``, ``velocity``, ``quaternion``,
  ``airspeed``) and ``"_link": "json"``, stamped with its ``timestamp``;
* ``ardupilot/injection``, while a physics-side test signal runs
  (:mod:`sil.ardupilot.injection`: a third line in the datagram):
  ``{"inject": test id, "value": the signal, "u": [the 8 commands flown]}``,
  stamped as the servo record (the step the commands were applied over).

It has the interface of :class:`sil.log.records.RecordEncoder` (records
with ``seq`` -1: not MAVLink, no sequence to account for) and counts what
it cannot read instead of raising.
"""

from __future__ import annotations

import json
import math
from typing import Any

from sil.wire.apjson import SIZES, FrameError, parse_servo

from .records import EncodedRecord

SERVO_TOPIC = "ardupilot/servo"
STATE_TOPIC = "ardupilot/state"
INJECTION_TOPIC = "ardupilot/injection"
VEHICLE_SYSID = 1  # the physics is the vehicle's own: its timestamps are simulation time

SERVO_SCHEMA: dict[str, Any] = {
    "type": "object", "title": "ArduPilot JSON servo frame",
    "properties": {"frame_rate": {"type": "integer", "description": "Hz"},
                   "frame_count": {"type": "integer"},
                   "pwm": {"type": "array", "items": {"type": "integer"}, "description": "us"},
                   "_link": {"type": "string"}},
}
_VEC3 = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
STATE_SCHEMA: dict[str, Any] = {
    "type": "object", "title": "ArduPilot JSON physics state",
    "properties": {"timestamp": {"type": "number", "description": "s, physics time"},
                   "imu": {"type": "object", "properties": {
                       "gyro": {**_VEC3, "description": "rad/s, body"},
                       "accel_body": {**_VEC3, "description": "m/s^2, specific force, body"}}},
                   "position": {**_VEC3, "description": "m, NED from home"},
                   "velocity": {**_VEC3, "description": "m/s, NED"},
                   "quaternion": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4,
                                  "description": "w x y z, body to NED"},
                   "airspeed": {"type": "number", "description": "m/s, indicated"},
                   "_link": {"type": "string"}},
}


INJECTION_SCHEMA: dict[str, Any] = {
    "type": "object", "title": "Physics-side test signal",
    "properties": {"inject": {"type": "integer", "description": "test id"},
                   "value": {"type": "number", "description": "the injected signal"},
                   "u": {"type": "array", "items": {"type": "number"}, "minItems": 8, "maxItems": 8,
                         "description": "the 8 actuator commands flown (PWM-derived + injection)"},
                   "_link": {"type": "string"}},
}


class _Topic:
    """A codec-like handle for the logger: topic, name, schema, channel cache."""

    __slots__ = ("topic", "name", "schema", "channel")

    def __init__(self, topic: str, name: str, schema: dict[str, Any]) -> None:
        self.topic, self.name, self.schema, self.channel = topic, name, schema, -1


class JsonLinkEncoder:
    """Datagrams of the json tap to log records (see the module doc)."""

    def __init__(self, link: str = "json") -> None:
        self.link = link
        self.frames = 0
        self.msgs = 0
        self.bad = 0
        self.unknown = 0
        self.last_error = ""
        self.servo = _Topic(SERVO_TOPIC, "SERVO", SERVO_SCHEMA)
        self.state = _Topic(STATE_TOPIC, "STATE", STATE_SCHEMA)
        self.injection = _Topic(INJECTION_TOPIC, "INJECTION", INJECTION_SCHEMA)
        self._tail = (',"_link":"%s"}' % link).encode()
        self._t_ns = 0
        self.watched: list[tuple[int, tuple, int, int]] = []  # the logger's derived channels: none from here

    def _bad(self, reason: str) -> None:
        self.bad += 1
        self.last_error = reason

    def datagram(self, data: bytes) -> list[EncodedRecord]:
        """The servo record and the state record of one tapped datagram."""
        self.frames += 1
        magic = data[0] | (data[1] << 8) if len(data) >= 2 else 0
        size = SIZES.get(magic)
        if size is None:
            self._bad(f"json tap: not a servo frame (magic {magic})")
            return []
        try:
            frame = parse_servo(data[:size])
        except FrameError as exc:
            self._bad(f"json tap: {exc}")
            return []
        servo = ('{"frame_rate":%d,"frame_count":%d,"pwm":[%s],"_link":"%s"}'
                 % (frame.frame_rate, frame.frame_count, ",".join(map(str, frame.pwm)), self.link)).encode()
        out = [EncodedRecord(self.servo, servo, self._t_ns, VEHICLE_SYSID, 0, -1)]
        text, _, extra = data[size:].strip().partition(b"\n")
        if extra.startswith(b'{"inject":') and extra.endswith(b"}"):
            out.append(EncodedRecord(self.injection, extra[:-1] + self._tail, self._t_ns, VEHICLE_SYSID, 0, -1))
        elif extra:
            self._bad("json tap: unreadable third line")
        if text:
            try:
                t_s = _timestamp(text)
            except ValueError as exc:
                self._bad(f"json tap: unreadable state reply ({exc})")
            else:
                self._t_ns = round(t_s * 1e9)
                out.append(EncodedRecord(self.state, text[:-1] + self._tail, self._t_ns, VEHICLE_SYSID, 0, -1))
        self.msgs += len(out)
        return out


def _timestamp(text: bytes) -> float:
    """The ``timestamp`` of a state reply; the reply must be one JSON object."""
    if text.startswith(b'{"timestamp":'):  # the flight's own format: no parse needed
        end = text.find(b",", 13)
        try:
            t = float(text[13:end])
        except ValueError:
            t = math.nan
        if math.isfinite(t) and text.endswith(b"}"):
            return t
    obj = json.loads(text)
    if not isinstance(obj, dict) or not isinstance(obj.get("timestamp"), (int, float)):
        raise ValueError("no numeric timestamp")
    return float(obj["timestamp"])


__all__ = ["JsonLinkEncoder", "SERVO_TOPIC", "STATE_TOPIC", "INJECTION_TOPIC"]
