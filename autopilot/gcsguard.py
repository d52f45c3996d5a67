"""Who may drive the vehicle over the ground link.

Reading is open to every ground station: telemetry, parameter and mission
downloads, AUTOPILOT_VERSION. *Driving* (any command but a message request,
SET_MODE, PARAM_SET, a mission upload or clear) needs a sender we trust:

* with a signing key (``--signing-key``) the link itself drops every frame
  that is not signed with it (:mod:`sil.wire.signing`), so what reaches
  this guard is authenticated and any system id may drive;
* without one, only the system ids of the allow-list (``--gcs-allow``,
  default qpsil's own ground id 255, which the supervisor, ``push``,
  ``params``, MAVProxy and QGroundControl use) may drive. That keeps
  another program on the host from flying the aircraft by accident or by
  a careless script; it is not authentication (a sender can claim any id),
  which only the key gives (docs/security.md).

A refused message is answered as its protocol refuses (COMMAND_ACK
DENIED, MISSION_ACK DENIED, the unchanged PARAM_VALUE), counted per
message type, and reported once per system id as a WARNING.

Only a trusted ground station's HEARTBEAT counts for the ground-link
failsafe, so a stranger's heartbeat cannot hide a lost ground station.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable

from kernel.dialect import Message, mavlink
from kernel.errors import ConfigError
from sil.wire.ids import AP_COMPONENT, AP_SYSTEM, GCS_SYSTEM

DEFAULT_ALLOW: tuple[int, ...] = (GCS_SYSTEM,)

#: Message types that change the vehicle (COMMAND_LONG/INT: see READ_COMMANDS).
DRIVING = frozenset({"COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET", "MISSION_COUNT",
                     "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT"})
#: Commands that only ask for a message: open to everyone, as telemetry is.
READ_COMMANDS = frozenset({mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES})


def parse_allow(text: str, *, what: str = "--gcs-allow") -> tuple[int, ...]:
    """``"255,254"`` as system ids (ConfigError naming ``what`` if bad)."""
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            n = int(part)
        except ValueError:
            raise ConfigError(f"{what}: {part!r} is not a system id") from None
        if not 1 <= n <= 255:
            raise ConfigError(f"{what}: system id {n} outside 1..255")
        out.append(n)
    if not out:
        raise ConfigError(f"{what}: no system id given")
    return tuple(dict.fromkeys(out))


@dataclass
class GuardStats:
    refused: dict[str, int] = field(default_factory=dict)  # message type -> count
    refused_senders: list[int] = field(default_factory=list)  # system ids refused at least once

    @property
    def total(self) -> int:
        return sum(self.refused.values())


class GroundGuard:
    """The decision for one ground link: ``signed`` (the link checks a key)
    or an allow-list of system ids."""

    def __init__(self, allow: Iterable[int] = DEFAULT_ALLOW, *, signed: bool = False) -> None:
        self.allow = frozenset(allow)
        self.signed = signed
        self.stats = GuardStats()

    def trusted(self, msg: Message) -> bool:
        """The sender may drive (and its HEARTBEAT counts for the failsafe)."""
        return self.signed or msg.get_srcSystem() in self.allow

    def may(self, msg: Message, kind: str) -> bool:
        """``msg`` (of type ``kind``) may be acted on."""
        if kind not in DRIVING or self.trusted(msg):
            return True
        if kind in ("COMMAND_LONG", "COMMAND_INT") and msg.command in READ_COMMANDS:
            return True
        return False

    def refuse(self, msg: Message, kind: str) -> str | None:
        """Count a refusal; the warning text the first time this system id
        is refused, else None."""
        st = self.stats
        st.refused[kind] = st.refused.get(kind, 0) + 1
        sysid = msg.get_srcSystem()
        if sysid in st.refused_senders:
            return None
        st.refused_senders.append(sysid)
        allowed = ",".join(str(s) for s in sorted(self.allow))
        return (f"ignoring {kind} from system {sysid}: not a trusted ground station "
                f"(--gcs-allow {allowed}; a signing key lets any signed sender drive)")


def refusal(msg: Message, kind: str) -> list[Message]:
    """The replies that refuse an untrusted sender's driving ``msg`` the way
    its protocol refuses (none for a message not addressed to us).
    PARAM_SET is the parameter service's to refuse (the unchanged value)."""
    src = (msg.get_srcSystem(), msg.get_srcComponent())
    m = mavlink
    if kind in ("COMMAND_LONG", "COMMAND_INT"):
        if msg.target_system in (0, AP_SYSTEM) and msg.target_component in (0, AP_COMPONENT):
            return [m.MAVLink_command_ack_message(msg.command, m.MAV_RESULT_DENIED, 0, 0, *src)]
    elif kind == "SET_MODE":
        if msg.target_system in (0, AP_SYSTEM):
            return [m.MAVLink_command_ack_message(m.MAVLINK_MSG_ID_SET_MODE, m.MAV_RESULT_DENIED, 0, 0, *src)]
    elif kind in DRIVING and getattr(msg, "target_system", 0) in (0, AP_SYSTEM):  # mission upload, clear
        return [m.MAVLink_mission_ack_message(*src, m.MAV_MISSION_DENIED, getattr(msg, "mission_type", 0))]
    return []


__all__ = ["DEFAULT_ALLOW", "DRIVING", "READ_COMMANDS", "parse_allow", "GuardStats", "GroundGuard",
           "refusal"]
