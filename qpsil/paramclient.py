"""A MAVLink parameter-protocol client: read, set and verify parameters of any autopilot.

:class:`ParamClient` is a MAVLink parameter-protocol client on one
:class:`sil.wire.link.Link` or, for ``tcp:``, ``tcpin:`` and serial ports,
one :class:`sil.wire.stream.StreamLink` (system 255, component 190, as every
qpsil tool):

* :meth:`ParamClient.connect` opens the link for any connection string of
  :mod:`sil.wire.endpoints`: *to* an address (``udp:``/``udpout:``: the
  autopilot listens there; we send from an ephemeral port, with a GCS
  HEARTBEAT so it learns us), *listening* on one (``udpin:`` or
  ``--listen``: the autopilot sends its telemetry there, as PX4 SITL and
  ArduPilot do to 14550; we answer the source of its HEARTBEAT), or over a
  stream (``tcp:127.0.0.1:5760``, ArduPilot SITL's SERIAL0; a serial port). It waits for the autopilot's
  HEARTBEAT (a clear timeout naming the address otherwise) and picks the
  integer encoding: PX4 byte-wise, ArduPilot C-cast, any other autopilot
  what its AUTOPILOT_VERSION capabilities announce, else C-cast.
* :meth:`ParamClient.read` reads by name (PARAM_REQUEST_READ, index -1),
  all names in flight at once, re-requesting the missing ones on timeout.
* :meth:`ParamClient.write` sends PARAM_SET and verifies the echoed
  PARAM_VALUE: same name, same type, and a value equal within float32
  precision (an echo with the name alone verifies nothing; pymavlink's
  ``mavparm`` accepts that). A consistently different echo is a rejection
  (the target echoes its unchanged value), with the STATUSTEXT it sent as
  the reason.
* :meth:`ParamClient.list_all` streams PARAM_REQUEST_LIST and re-requests
  gaps by index.

The pure parts (encoding choice, planning, value comparison, the result)
are functions of their inputs; the I/O is the client.
"""

from __future__ import annotations

import ipaddress
import math
import socket
import time
from dataclasses import dataclass, field
from enum import Enum
from typing import Callable, Iterable, Sequence

from kernel.dialect import Message, mavlink
from kernel.errors import ConfigError, ParamError
from kernel.params import Number, ParamType, float32, format_value
from sil.wire.endpoints import parse, udp_address
from sil.wire.ids import GCS_COMPONENT, GCS_SYSTEM
from sil.wire.link import Address, Link, format_endpoint
from sil.wire.params import (
    STATUSTEXT_LEN,
    Encoding,
    decode_value,
    encode_value,
    param_id_bytes,
    param_id_text,
)
from sil.wire.signing import Signing
from sil.wire.stream import StreamLink

from .errors import AppError

_HEARTBEAT_PERIOD_S = 1.0
_F32_REL_TOL = 2.0**-22  # two float32 ulps


class PushError(AppError):
    """A push or parameter operation could not be done (names what and where)."""


class PushTimeout(PushError, TimeoutError):
    """The target stayed silent past the configured waits."""


@dataclass(frozen=True)
class ClientConfig:
    """Waits and retries of a :class:`ParamClient`.

    ``timeout_s`` is the wait for each reply before a request is resent;
    ``retries`` the number of attempts per request (rollback writes get
    twice as many); ``heartbeat_timeout_s`` the wait for the target's
    HEARTBEAT; ``mismatch_limit`` how many echoes of the same wrong value
    make a rejection (one could be a stale reply); ``heartbeat_period_s``
    our HEARTBEAT's period once the target answered, or None for none after
    the ones that announce us (a push to a paused lockstep session, whose
    log should not hold how long the push took on the wall clock).
    """

    timeout_s: float = 1.0
    retries: int = 5
    heartbeat_timeout_s: float = 5.0
    heartbeat_period_s: float | None = _HEARTBEAT_PERIOD_S
    mismatch_limit: int = 2
    system_id: int = GCS_SYSTEM
    component_id: int = GCS_COMPONENT

    def __post_init__(self) -> None:
        for name in ("timeout_s", "heartbeat_timeout_s", "heartbeat_period_s"):
            v = getattr(self, name)
            if v is None and name == "heartbeat_period_s":
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise PushError(f"{name} must be a positive number of seconds, got {v!r}")
        if not (isinstance(self.retries, int) and self.retries >= 1):
            raise PushError(f"retries must be an integer >= 1, got {self.retries!r}")
        if not (isinstance(self.mismatch_limit, int) and self.mismatch_limit >= 1):
            raise PushError(f"mismatch_limit must be an integer >= 1, got {self.mismatch_limit!r}")


@dataclass(frozen=True)
class ParamReading:
    """One PARAM_VALUE as decoded: name, value, type, index and count."""

    name: str
    value: Number
    type: ParamType
    index: int
    count: int


@dataclass(frozen=True)
class Target:
    """The autopilot a client talks to and how integers travel to it."""

    address: Address
    system_id: int
    component_id: int
    autopilot: int
    vehicle_type: int
    encoding: Encoding
    encoding_reason: str
    endpoint: str = ""  # the connection string, where it is not a UDP address

    @property
    def where(self) -> str:
        """The target's connection string (``tcp:127.0.0.1:5760``, ``udp:...``)."""
        return self.endpoint or format_endpoint(self.address)

    @property
    def autopilot_name(self) -> str:
        entry = mavlink.enums["MAV_AUTOPILOT"].get(self.autopilot)
        return entry.name if entry is not None else f"MAV_AUTOPILOT {self.autopilot}"

    def describe(self) -> str:
        return (
            f"{self.where} system {self.system_id} component "
            f"{self.component_id}, {self.autopilot_name}, {self.encoding.value} integers "
            f"({self.encoding_reason})"
        )


# -- pure logic -------------------------------------------------------------
def encoding_for(autopilot: int, capabilities: int | None) -> tuple[Encoding, str]:
    """The integer encoding to use with an autopilot, and why.

    PX4 encodes byte-wise and ArduPilot C-cast whatever they announce;
    others are asked (``capabilities`` from AUTOPILOT_VERSION, None if it
    never came) and default to C-cast.
    """
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return Encoding.BYTEWISE, "PX4 heartbeat"
    if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return Encoding.C_CAST, "ArduPilot heartbeat"
    if capabilities is None:
        return Encoding.C_CAST, "no AUTOPILOT_VERSION reply: C-cast assumed"
    if capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE:
        return Encoding.BYTEWISE, "AUTOPILOT_VERSION announces byte-wise"
    if capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST:
        return Encoding.C_CAST, "AUTOPILOT_VERSION announces C-cast"
    return Encoding.C_CAST, "AUTOPILOT_VERSION announces no encoding: C-cast assumed"


def values_equal(a: Number, b: Number, ptype: ParamType) -> bool:
    """Equal as parameter values: integers exactly, REAL32 within float32 precision."""
    if ParamType(ptype).is_integer:
        return int(a) == int(b) and float(a) == int(a) and float(b) == int(b)
    fa, fb = float(a), float(b)
    if not (math.isfinite(fa) and math.isfinite(fb)):
        return False
    try:
        fa, fb = float32(fa), float32(fb)
    except OverflowError:
        return False
    return fa == fb or abs(fa - fb) <= _F32_REL_TOL * max(abs(fa), abs(fb))


class WriteOutcome(str, Enum):
    VERIFIED = "verified"
    REJECTED = "rejected"
    TIMEOUT = "timeout"


@dataclass(frozen=True)
class WriteResult:
    name: str
    requested: Number
    outcome: WriteOutcome
    echoed: Number | None  # the last value the target echoed, if any
    reason: str = ""
    attempts: int = 0


@dataclass
class _Inbox:
    values: list[ParamReading] = field(default_factory=list)
    texts: list[tuple[int, str]] = field(default_factory=list)  # (severity, text)
    others: list[Message] = field(default_factory=list)


def _bind_for(peer: Address) -> Address:
    """Loopback peers are answered from loopback; anyone else needs 0.0.0.0."""
    try:
        loop = ipaddress.ip_address(peer[0]).is_loopback
    except ValueError:
        loop = peer[0] == "localhost"
    return ("127.0.0.1", 0) if loop else ("0.0.0.0", 0)


def _resolve(addr: Address, what: str) -> Address:
    try:
        info = socket.getaddrinfo(addr[0], addr[1], socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror as exc:
        raise PushError(f"{what} {format_endpoint(addr)}: cannot resolve host: {exc.strerror}") from None
    return info[0][4][0], addr[1]


class ParamClient:
    """A MAVLink parameter client bound to one target (see the module doc).

    Build one with :meth:`connect`. ``on_event`` receives one-line progress
    notes (resends, rejections) for the command line to show.
    """

    def __init__(
        self,
        link: Link | StreamLink,
        target: Target,
        config: ClientConfig = ClientConfig(),
        on_event: Callable[[str], None] | None = None,
    ) -> None:
        self.link = link
        self.target = target
        self.config = config
        self.on_event = on_event
        self._next_heartbeat = 0.0
        self._chunks: dict[int, list[str]] = {}
        self.sent_sets = 0

    # -- connection ----------------------------------------------------------
    @classmethod
    def connect(
        cls,
        *,
        to: str | None = None,
        listen: str | None = None,
        config: ClientConfig = ClientConfig(),
        target_system: int | None = None,
        target_component: int | None = None,
        encoding: Encoding | None = None,
        on_event: Callable[[str], None] | None = None,
        signing_key: bytes | None = None,
    ) -> "ParamClient":
        """Open the link and wait for the target's HEARTBEAT.

        Exactly one of ``to`` ("udp:HOST:PORT" the autopilot listens on) and
        ``listen`` ("udp:HOST:PORT" the autopilot sends to) is required.
        ``target_system``/``target_component`` pick one vehicle when several
        talk on the link; ``encoding`` overrides the automatic choice;
        ``signing_key`` (32 bytes) signs every frame sent and hears only
        frames signed with it (MAVLink 2 signing).
        Raises PushTimeout naming the address if no HEARTBEAT comes.
        """
        if (to is None) == (listen is None):
            raise PushError("give exactly one of --to ENDPOINT or --listen udp:HOST:PORT")
        stream = ""
        try:
            ep = parse(to, what="--to") if to is not None else None
            if ep is not None and ep.is_stream:
                if signing_key is not None:
                    raise PushError(f"--signing-key over {ep.kind}: qpsil signs on UDP links only "
                                    "(docs/security.md); use a udp: endpoint")
                # tcp:, tcpin:, a serial port: one peer, no addresses to learn
                link: Link | StreamLink = StreamLink("push", ep, system_id=config.system_id,
                                                     component_id=config.component_id,
                                                     connect_timeout_s=config.heartbeat_timeout_s)
                stream = str(ep)
                peer: Address | None = link.peer if link.connected else None
                where = f"{'on' if ep.kind == 'tcpin' else 'from'} {stream}"
            else:
                if ep is not None and ep.kind != "udpin":  # udp:, udpout:, HOST:PORT: we write first
                    peer = _resolve(ep.address, "--to")
                    bind = _bind_for(peer)
                    where = f"from {format_endpoint(peer)}"
                else:  # udpin: or --listen: the autopilot writes first, we answer its source
                    bind = ep.address if ep is not None else udp_address(listen, what="--listen")  # type: ignore[arg-type]
                    peer = None
                    where = f"on {format_endpoint(bind)}"
                link = Link(
                    "push",
                    bind,
                    peers=[peer] if peer else [],
                    system_id=config.system_id,
                    component_id=config.component_id,
                    signing=Signing(signing_key) if signing_key is not None else None,
                )
        except ConfigError as exc:
            raise PushError(str(exc)) from None
        except OSError as exc:  # LinkError
            raise PushError(str(exc)) from None
        try:
            heartbeat, addr = cls._wait_heartbeat(link, config, target_system, target_component, where)
            if peer is None and isinstance(link, Link):
                link.peers.append(addr)
            peer = addr if peer is None else peer
            client = cls(
                link,
                Target(
                    peer,
                    heartbeat.get_srcSystem(),
                    heartbeat.get_srcComponent(),
                    heartbeat.autopilot,
                    heartbeat.type,
                    Encoding.C_CAST,
                    "",
                    stream,
                ),
                config,
                on_event,
            )
            if encoding is not None:
                enc, why = Encoding(encoding), "forced by the caller"
            elif heartbeat.autopilot in (mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA):
                enc, why = encoding_for(heartbeat.autopilot, None)
            else:
                enc, why = encoding_for(heartbeat.autopilot, client._request_capabilities())
            client.target = Target(
                peer, client.target.system_id, client.target.component_id,
                heartbeat.autopilot, heartbeat.type, enc, why, stream,
            )
        except BaseException:
            link.close()
            raise
        return client

    @staticmethod
    def _wait_heartbeat(
        link: Link | StreamLink,
        config: ClientConfig,
        target_system: int | None,
        target_component: int | None,
        where: str,
    ) -> tuple[Message, Address]:
        deadline = time.monotonic() + config.heartbeat_timeout_s
        next_beat = 0.0
        while True:
            now = time.monotonic()
            if now >= deadline:
                raise PushTimeout(
                    f"no autopilot HEARTBEAT {where} within {config.heartbeat_timeout_s:g} s "
                    "(is the autopilot running, and is this its MAVLink address?)"
                )
            if link.peers and now >= next_beat:
                # Our heartbeat is how the autopilot learns where we are: on a
                # lossy link, repeat it as often as we would repeat a request.
                link.send(_gcs_heartbeat())
                next_beat = now + min(_HEARTBEAT_PERIOD_S, max(config.timeout_s, 0.1))
            for msg, addr in link.recv_from(min(0.05, deadline - now)):
                if msg.get_type() != "HEARTBEAT":
                    continue
                if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID or msg.type == mavlink.MAV_TYPE_GCS:
                    continue  # a ground station, camera, gimbal...: not an autopilot
                if target_system is not None and msg.get_srcSystem() != target_system:
                    continue
                if target_component is not None and msg.get_srcComponent() != target_component:
                    continue
                return msg, addr

    def _request_capabilities(self) -> int | None:
        """AUTOPILOT_VERSION.capabilities, or None if the target never answers."""
        t = self.target
        asks = (
            mavlink.MAVLink_command_long_message(
                t.system_id, t.component_id, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0,
            ),
            mavlink.MAVLink_command_long_message(
                t.system_id, t.component_id, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0,
                1, 0, 0, 0, 0, 0, 0,
            ),
        )
        for _ in range(min(self.config.retries, 3)):
            self.link.send(*asks)
            deadline = time.monotonic() + self.config.timeout_s
            while time.monotonic() < deadline:
                inbox = self._pump(deadline)
                for msg in inbox.others:
                    if msg.get_type() == "AUTOPILOT_VERSION":
                        return int(msg.capabilities)
        return None

    def close(self) -> None:
        self.link.close()

    def __enter__(self) -> "ParamClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- receiving -----------------------------------------------------------
    def _pump(self, deadline: float) -> _Inbox:
        """Messages from the target that arrive before ``deadline`` (returns
        at the first datagram batch), keeping our HEARTBEAT going."""
        inbox = _Inbox()
        now = time.monotonic()
        if now >= self._next_heartbeat:
            self.link.send(_gcs_heartbeat())
            period = self.config.heartbeat_period_s
            self._next_heartbeat = now + period if period is not None else math.inf
        t = self.target
        for msg in self.link.recv(max(0.0, min(deadline - now, 0.1))):
            if msg.get_srcSystem() != t.system_id or msg.get_srcComponent() != t.component_id:
                continue
            kind = msg.get_type()
            if kind == "PARAM_VALUE":
                reading = self._decode_value(msg)
                if reading is not None:
                    inbox.values.append(reading)
            elif kind == "STATUSTEXT":
                text = self._statustext(msg)
                if text is not None:
                    inbox.texts.append((msg.severity, text))
            else:
                inbox.others.append(msg)
        return inbox

    def _decode_value(self, msg: Message) -> ParamReading | None:
        try:
            ptype = ParamType(msg.param_type)
            value = decode_value(msg.param_value, ptype, self.target.encoding)
        except (ValueError, ParamError):
            return None  # a value we cannot interpret verifies nothing
        return ParamReading(param_id_text(msg.param_id), value, ptype, msg.param_index, msg.param_count)

    def _statustext(self, msg: Message) -> str | None:
        text = param_id_text(msg.text)
        if not msg.id:
            return text
        parts = self._chunks.setdefault(msg.id, [])
        parts.append(text)
        if len(text) < STATUSTEXT_LEN:
            return "".join(self._chunks.pop(msg.id))
        return None

    def _note(self, line: str) -> None:
        if self.on_event is not None:
            self.on_event(line)

    # -- operations ----------------------------------------------------------
    def read(self, names: Iterable[str]) -> tuple[dict[str, ParamReading], tuple[str, ...]]:
        """Read ``names`` by name; returns (readings, names never answered).

        All requests are in flight at once; the unanswered ones are resent
        after each ``timeout_s``, ``retries`` times in all.
        """
        pending = list(dict.fromkeys(names))
        got: dict[str, ParamReading] = {}
        t = self.target
        for attempt in range(self.config.retries):
            if not pending:
                break
            if attempt:
                self._note(f"resending {len(pending)} read request(s) (attempt {attempt + 1})")
            for name in pending:
                self.link.send(
                    mavlink.MAVLink_param_request_read_message(
                        t.system_id, t.component_id, param_id_bytes(name), -1
                    )
                )
            deadline = time.monotonic() + self.config.timeout_s
            while pending and time.monotonic() < deadline:
                for reading in self._pump(deadline).values:
                    if reading.name in pending:
                        got[reading.name] = reading
                        pending.remove(reading.name)
        return got, tuple(pending)

    def write(
        self, name: str, value: Number, ptype: ParamType, *, retries: int | None = None
    ) -> WriteResult:
        """PARAM_SET ``name`` and wait for a PARAM_VALUE that verifies it.

        Resent on timeout, and at once after an echo of another value (it
        may be a stale reply); ``mismatch_limit`` echoes of the same other
        value make a rejection. Raises PushError if the value cannot be
        encoded exactly for the target (nothing is sent then).
        """
        t = self.target
        try:
            wire = encode_value(value, ptype, t.encoding)
        except ParamError as exc:
            raise PushError(f"{name}: {exc}") from None
        msg = mavlink.MAVLink_param_set_message(
            t.system_id, t.component_id, param_id_bytes(name), wire, int(ptype)
        )
        retries = self.config.retries if retries is None else retries
        wrong: list[Number] = []
        reasons: list[str] = []
        for attempt in range(1, retries + 1):
            self.link.send(msg)
            self.sent_sets += 1
            deadline = time.monotonic() + self.config.timeout_s
            answered = False
            while not answered and time.monotonic() < deadline:
                inbox = self._pump(deadline)
                for severity, text in inbox.texts:
                    if name in text or severity <= mavlink.MAV_SEVERITY_WARNING:
                        reasons.append(text)
                for reading in inbox.values:
                    if reading.name != name:
                        continue
                    if reading.type == ptype and values_equal(reading.value, value, ptype):
                        return WriteResult(name, value, WriteOutcome.VERIFIED, reading.value, "", attempt)
                    wrong.append(reading.value if reading.type == ptype else math.nan)
                    answered = True
                    break
            if len(wrong) >= self.config.mismatch_limit and _same(wrong[-self.config.mismatch_limit :]):
                echoed = wrong[-1]
                reason = _reason(name, reasons) or f"target kept {format_value(echoed)}"
                self._note(f"{name}: rejected by the target: {reason}")
                return WriteResult(name, value, WriteOutcome.REJECTED, echoed, reason, attempt)
            if attempt < retries:
                why = f"echoed {format_value(wrong[-1])}" if answered else "no PARAM_VALUE"
                self._note(f"{name}: {why}, resending (attempt {attempt + 1})")
        echoed = wrong[-1] if wrong else None
        reason = _reason(name, reasons)
        if wrong:
            return WriteResult(
                name, value, WriteOutcome.REJECTED, echoed,
                reason or f"target echoed {format_value(echoed)}", retries,
            )
        return WriteResult(
            name, value, WriteOutcome.TIMEOUT, None,
            reason or f"no PARAM_VALUE after {retries} attempt(s) of {self.config.timeout_s:g} s",
            retries,
        )

    def list_all(self) -> tuple[dict[int, ParamReading], int, tuple[int, ...]]:
        """Every parameter: (readings by index, param_count, indexes still missing).

        PARAM_REQUEST_LIST first; the stream is over when nothing new comes
        for ``timeout_s``; gaps are then re-requested by index in rounds.
        """
        t = self.target
        got: dict[int, ParamReading] = {}
        count = -1
        request = mavlink.MAVLink_param_request_list_message(t.system_id, t.component_id)
        for attempt in range(self.config.retries):
            self.link.send(request)
            idle_until = time.monotonic() + self.config.timeout_s
            while time.monotonic() < idle_until:
                for r in self._pump(idle_until).values:
                    if r.index < r.count and r.index not in got:
                        got[r.index] = r
                        count = r.count
                        idle_until = time.monotonic() + self.config.timeout_s
            if count >= 0:
                break
            self._note(f"no reply to PARAM_REQUEST_LIST, resending (attempt {attempt + 2})")
        if count < 0:
            raise PushTimeout(
                f"no PARAM_VALUE from {t.where} after "
                f"{self.config.retries} PARAM_REQUEST_LIST of {self.config.timeout_s:g} s"
            )
        for attempt in range(self.config.retries):
            missing = [i for i in range(count) if i not in got]
            if not missing:
                break
            self._note(f"re-requesting {len(missing)} missing parameter(s) by index")
            for i in missing:
                self.link.send(
                    mavlink.MAVLink_param_request_read_message(t.system_id, t.component_id, b"", i)
                )
            deadline = time.monotonic() + self.config.timeout_s
            while time.monotonic() < deadline and len(got) < count:
                for r in self._pump(deadline).values:
                    if r.index < count and r.index not in got:
                        got[r.index] = r
        missing = tuple(i for i in range(count) if i not in got)
        return got, count, missing


def _gcs_heartbeat() -> Message:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
    )


def _same(values: Sequence[Number]) -> bool:
    first = values[0]
    return all(
        (isinstance(v, float) and math.isnan(v) and isinstance(first, float) and math.isnan(first))
        or v == first
        for v in values
    )


def _reason(name: str, texts: Sequence[str]) -> str:
    """The target's own words about ``name``, if it said anything."""
    about = [t for t in texts if name in t]
    chosen = about or list(texts)
    return chosen[-1] if chosen else ""


# -- all or nothing ---------------------------------------------------------
