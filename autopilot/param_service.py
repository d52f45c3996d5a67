"""The MAVLink parameter microservice of the autopilot, on a :class:`sil.wire.link.Link`.

Implements mavlink.io's parameter protocol over a :class:`~autopilot.params.ParamStore`:

* ``PARAM_REQUEST_LIST``: every parameter is streamed as ``PARAM_VALUE``
  with ``param_index``/``param_count``, paced by a token bucket
  (``rate_hz`` values per second, at most ``burst`` at once) so a slow link
  is not flooded; the stream advances in :meth:`ParamService.tick`. One
  stream per requesting address; a new request from the same address
  restarts its stream. A client re-requests what it missed by index.
* ``PARAM_REQUEST_READ``: by name (``param_index = -1``) or by index.
  Unknown names and indexes get a ``STATUSTEXT`` (the spec's
  recommendation) and no ``PARAM_VALUE``.
* ``PARAM_SET``: answered with ``PARAM_VALUE`` carrying the new value, or on
  rejection the unchanged value plus a ``STATUSTEXT`` (severity WARNING)
  whose text names the parameter and the reason (unknown name, wrong type,
  NaN/inf, out of bounds). An accepted change is also sent to the link's
  other peers (the spec says *broadcast*, so every ground station's cache
  stays right). A value accepted but not persisted adds an ERROR STATUSTEXT.

Replies go to the sender's address. Requests whose ``target_system`` /
``target_component`` is neither ours nor 0 (broadcast) are not consumed.

Integer encoding
----------------
``PARAM_VALUE``/``PARAM_SET`` carry every value in one float32 field.
*C-cast* (ArduPilot, and qpsil's autopilot, which announces
``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST``) sends ``(float)value``;
*byte-wise* (PX4, ``..._PARAM_ENCODE_BYTEWISE``) copies the integer's
little-endian bytes into the float's bytes. :func:`encode_value` and
:func:`decode_value` implement both, for this service and for clients
(:mod:`qpsil.paramclient`). Two traps they guard: C-cast is exact only up to
2**24; and pymavlink keeps the field as a Python float, so a byte-wise
integer whose bits form a *signalling* NaN (int32 in 2139095041..2143289343
or -8388607..-4194305) is silently changed in transit: refused with a
clear error.

PARAM_SET type rules (our side): a REAL32 parameter refuses a write typed
as an integer (its float field would be misread); an integer parameter
accepts a write typed REAL32 (pymavlink's ``param_set_send`` default) or
another integer type, read as a number; the value must then be integral
and in bounds.

Integration in the autopilot process
------------------------------------
::

    store = ParamStore(config.PARAMS, path=...); store.load()
    params = ParamService(gcs_link, store)          # C-cast, as announced
    capabilities |= params.capabilities             # into AUTOPILOT_VERSION
    while running:
        for msg, addr in gcs_link.recv_from(timeout):
            if params.handle(msg, addr):
                continue
            ...                                     # commands, missions
        params.tick(time.monotonic())               # paces list streams
        if store.version != applied: ...            # new gains next step

:class:`ParamServer` is exactly that loop, with a HEARTBEAT and
AUTOPILOT_VERSION, as a stand-alone autopilot-like server (tests, demos).
"""

from __future__ import annotations

import threading
import time
from dataclasses import asdict, dataclass
from typing import Callable, Iterable

from autopilot.params import ParamStore
from kernel.dialect import Message, mavlink
from kernel.errors import ParamError
from kernel.params import Number, ParamType
from sil.wire.link import Address, Link
from sil.wire.params import (
    ChunkIds,
    Encoding,
    decode_value,
    encode_value,
    param_id_bytes,
    param_id_text,
)

MAV_TYPE_VTOL_FIXEDROTOR = 22  # qpsil's airframe (VTOL_RESERVED2 in pymavlink 2.4.50)
@dataclass
class ParamServiceStats:
    """Counters of a parameter service (for the process's ``--stats``)."""

    list_requests: int = 0
    read_requests: int = 0
    read_unknown: int = 0
    sets_accepted: int = 0
    sets_rejected: int = 0
    sets_refused: int = 0  # from a sender not trusted to write (autopilot.gcsguard)
    values_sent: int = 0
    not_for_us: int = 0
    inexact_values: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class ParamService:
    """The parameter microservice over ``store`` on ``link``.

    Parameters
    ----------
    link:
        The ground-station link. Its MAVLink ids are this component's ids.
    store:
        The parameter table and values.
    encoding:
        Integer encoding spoken on the wire (announce it with
        :attr:`capabilities`).
    rate_hz, burst:
        Pacing of list streams: PARAM_VALUEs per second, and at most this
        many in one :meth:`tick`.
    broadcast_changes:
        Also send the PARAM_VALUE of an accepted change to the link's other
        peers.
    chunk_ids:
        The link's STATUSTEXT chunk-id counter, shared with whatever else
        sends texts on it (default: one of its own, for a link it has alone).
    """

    def __init__(
        self,
        link: Link,
        store: ParamStore,
        *,
        encoding: Encoding = Encoding.C_CAST,
        rate_hz: float = 200.0,
        burst: int = 20,
        broadcast_changes: bool = True,
        max_streams: int = 8,
        chunk_ids: ChunkIds | None = None,
    ) -> None:
        if not rate_hz > 0 or burst < 1:
            raise ParamError(f"parameter stream pacing: rate_hz {rate_hz} and burst {burst} must be > 0")
        self.link = link
        self.store = store
        self.encoding = Encoding(encoding)
        self.rate_hz = float(rate_hz)
        self.burst = int(burst)
        self.broadcast_changes = broadcast_changes
        self.max_streams = max_streams
        self.system_id: int = link.mav.srcSystem
        self.component_id: int = link.mav.srcComponent
        self.stats = ParamServiceStats()
        self._streams: dict[Address, int] = {}  # address -> next index to send
        self._tokens = float(burst)
        self._last_tick: float | None = None
        self.chunk_ids = chunk_ids if chunk_ids is not None else ChunkIds()

    @property
    def capabilities(self) -> int:
        """MAV_PROTOCOL_CAPABILITY bits this service needs announced."""
        return self.encoding.capability

    @property
    def streaming(self) -> bool:
        """True while a PARAM_REQUEST_LIST stream is still being sent."""
        return bool(self._streams)

    # -- entry points --------------------------------------------------------
    def handle(self, msg: Message, addr: Address) -> bool:
        """Serve ``msg`` from ``addr`` if it is a parameter request for us.

        Returns True when the message was consumed (the caller routes
        everything else).
        """
        kind = msg.get_type()
        if kind not in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            return False
        if msg.target_system not in (0, self.system_id) or msg.target_component not in (
            0,
            self.component_id,
        ):
            self.stats.not_for_us += 1
            return False
        if kind == "PARAM_REQUEST_LIST":
            self._request_list(addr)
        elif kind == "PARAM_REQUEST_READ":
            self._request_read(msg, addr)
        else:
            self._set(msg, addr)
        return True

    def tick(self, now: float) -> int:
        """Advance list streams by what the pacing allows at time ``now`` (s,
        any monotonic clock). Returns how many PARAM_VALUEs were sent."""
        if self._last_tick is None:
            self._last_tick = now
        elapsed = max(0.0, now - self._last_tick)
        self._last_tick = now
        self._tokens = min(float(self.burst), self._tokens + elapsed * self.rate_hz)
        sent = 0
        n = len(self.store)
        while self._streams and self._tokens >= 1.0:
            for addr in list(self._streams):
                if self._tokens < 1.0:
                    break
                index = self._streams[addr]
                self._send_value(index, [addr])
                self._tokens -= 1.0
                sent += 1
                if index + 1 >= n:
                    del self._streams[addr]
                else:
                    self._streams[addr] = index + 1
        return sent

    def value_message(self, index: int) -> Message:
        """The PARAM_VALUE for the parameter at ``index``."""
        spec = self.store.spec(index)
        value = self.store.get(spec.name)
        try:
            wire = encode_value(value, spec.type, self.encoding)
        except ParamError:
            # A value the wire cannot carry exactly (e.g. int32 > 2**24 in
            # C-cast): send the nearest and count it rather than stay silent.
            self.stats.inexact_values += 1
            wire = encode_value(value, spec.type, self.encoding, exact=False)
        return mavlink.MAVLink_param_value_message(
            param_id_bytes(spec.name), wire, int(spec.type), len(self.store), index
        )

    # -- requests ------------------------------------------------------------
    def _request_list(self, addr: Address) -> None:
        self.stats.list_requests += 1
        if addr not in self._streams and len(self._streams) >= self.max_streams:
            # Too many concurrent lists: drop the oldest, the newest asker is alive.
            del self._streams[next(iter(self._streams))]
        self._streams[addr] = 0

    def _request_read(self, msg: Message, addr: Address) -> None:
        self.stats.read_requests += 1
        if msg.param_index >= 0:
            if msg.param_index >= len(self.store):
                self.stats.read_unknown += 1
                self._statustext(
                    mavlink.MAV_SEVERITY_WARNING,
                    f"PARAM_REQUEST_READ: no index {msg.param_index} (count {len(self.store)})",
                    addr,
                )
                return
            self._send_value(msg.param_index, [addr])
            return
        name = param_id_text(msg.param_id)
        if name not in self.store:
            self.stats.read_unknown += 1
            self._statustext(mavlink.MAV_SEVERITY_WARNING, f"PARAM_REQUEST_READ: unknown {name}", addr)
            return
        self._send_value(self.store.index(name), [addr])

    def _set(self, msg: Message, addr: Address) -> None:
        name = param_id_text(msg.param_id)
        if name not in self.store:
            self.stats.sets_rejected += 1
            self._statustext(mavlink.MAV_SEVERITY_WARNING, f"PARAM_SET: unknown parameter {name}", addr)
            return
        index = self.store.index(name)
        try:
            value = self._incoming_value(msg, name)
            self.store.set(name, value)
        except ParamError as exc:
            self.stats.sets_rejected += 1
            self._send_value(index, [addr])
            self._statustext(mavlink.MAV_SEVERITY_WARNING, f"rejected {exc}", addr)
            return
        self.stats.sets_accepted += 1
        targets = [addr]
        if self.broadcast_changes:
            targets += [p for p in self.link.peers if p != addr]
        self._send_value(index, targets)
        if self.store.save_error:
            self._statustext(mavlink.MAV_SEVERITY_ERROR, f"{name} not saved: {self.store.save_error}", addr)

    def refuse(self, msg: Message, addr: Address) -> None:
        """Refuse a PARAM_SET the caller does not trust: the sender gets the
        unchanged PARAM_VALUE (the protocol's "not set"), nothing changes."""
        self.stats.sets_refused += 1
        name = param_id_text(msg.param_id)
        if name in self.store:
            self._send_value(self.store.index(name), [addr])

    def _incoming_value(self, msg: Message, name: str) -> Number:
        """The number a PARAM_SET carries for ``name`` (ParamError if its type is wrong)."""
        spec = self.store.spec(name)
        try:
            claimed = ParamType(msg.param_type)
        except ValueError:
            raise ParamError(f"{name}: invalid param_type {msg.param_type}") from None
        if claimed in (ParamType.UINT64, ParamType.INT64, ParamType.REAL64):
            raise ParamError(f"{name}: param_type {claimed.name} cannot travel in PARAM_SET")
        if not spec.type.is_integer:
            if claimed.is_integer:
                raise ParamError(f"{name}: is REAL32, PARAM_SET says {claimed.name}")
            return float(msg.param_value)
        if claimed is ParamType.REAL32 or self.encoding is Encoding.C_CAST:
            return float(msg.param_value)  # a number; integrality is checked by the spec
        return decode_value(msg.param_value, claimed, Encoding.BYTEWISE)

    # -- sending -------------------------------------------------------------
    def _send_value(self, index: int, targets: list[Address]) -> None:
        if not targets:
            return
        msg = self.value_message(index)
        self.link.send(msg, to=targets)
        self.stats.values_sent += 1

    def _statustext(self, severity: int, text: str, addr: Address) -> None:
        for m in self.chunk_ids.messages(severity, text):
            self.link.send(m, to=addr)


class ParamServer:
    """A stand-alone autopilot-like parameter server: Link + ParamService +
    HEARTBEAT, answering AUTOPILOT_VERSION requests with the encoding's
    capability bit.

    ``autopilot`` is the MAV_AUTOPILOT announced in the heartbeat; the
    encoding follows it unless given (PX4 byte-wise, everything else
    C-cast). Used by the tests as the target of real UDP clients; also the
    reference for wiring the service into a process (see the module doc).
    Not thread-safe beyond "one thread runs it, others read the store".
    """

    def __init__(
        self,
        store: ParamStore,
        bind: Address = ("127.0.0.1", 0),
        *,
        system_id: int = 1,
        component_id: int = 1,
        autopilot: int = mavlink.MAV_AUTOPILOT_GENERIC,
        vehicle_type: int = MAV_TYPE_VTOL_FIXEDROTOR,
        encoding: Encoding | None = None,
        heartbeat_hz: float = 1.0,
        answer_version: bool = True,
        rate_hz: float = 200.0,
        targets: Iterable[Address] = (),
        on_message: Callable[[Message, Address], None] | None = None,
    ) -> None:
        if encoding is None:
            encoding = Encoding.BYTEWISE if autopilot == mavlink.MAV_AUTOPILOT_PX4 else Encoding.C_CAST
        self.store = store
        self.autopilot = autopilot
        self.vehicle_type = vehicle_type
        self.heartbeat_period = 1.0 / heartbeat_hz
        self.answer_version = answer_version
        self.on_message = on_message
        self.link = Link(
            "gcs",
            bind,
            peers=targets,
            learn_peers=True,
            system_id=system_id,
            component_id=component_id,
        )
        self.service = ParamService(self.link, store, encoding=encoding, rate_hz=rate_hz)
        self._next_heartbeat = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def address(self) -> Address:
        return self.link.address

    def poll(self, timeout: float = 0.01, now: float | None = None) -> None:
        """Serve what arrives within ``timeout`` s, pace streams, beat."""
        for msg, addr in self.link.recv_from(timeout):
            if self.on_message is not None:
                self.on_message(msg, addr)
            if self.service.handle(msg, addr):
                continue
            if msg.get_type() == "COMMAND_LONG" and self.answer_version:
                self._command(msg, addr)
        now = time.monotonic() if now is None else now
        self.service.tick(now)
        if now >= self._next_heartbeat and self.link.peers:
            self._next_heartbeat = now + self.heartbeat_period
            self.link.send(
                mavlink.MAVLink_heartbeat_message(
                    self.vehicle_type, self.autopilot, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
                )
            )

    def _command(self, msg: Message, addr: Address) -> None:
        wants_version = (
            msg.command == mavlink.MAV_CMD_REQUEST_MESSAGE
            and int(msg.param1) == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        ) or msg.command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
        if msg.target_system not in (0, self.service.system_id) or not wants_version:
            return
        ack = mavlink.MAVLink_command_ack_message(
            msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        version = mavlink.MAVLink_autopilot_version_message(
            self.service.capabilities, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0
        )
        self.link.send(ack, version, to=addr)

    # -- threading -----------------------------------------------------------
    def serve_forever(self) -> None:
        while not self._stop.is_set():
            self.poll(0.005)

    def start(self) -> "ParamServer":
        self._thread = threading.Thread(target=self.serve_forever, name="param-server", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.link.close()

    def __enter__(self) -> "ParamServer":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
