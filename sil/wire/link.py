"""One MAVLink 2 endpoint on one UDP socket: the only place frames are built.

Every qpsil process talks through :class:`Link`. It binds a UDP socket
(127.0.0.1 by default), packs outgoing messages with its own system and
component id, splits each incoming datagram into frames itself (so a broken
frame never swallows the next datagram), and counts what it drops instead of
raising: a malformed frame is counted in ``stats.rx_bad`` and skipped, an
unknown message id in ``stats.rx_unknown``.

Several messages passed to one :meth:`Link.send` travel in one datagram;
MAVLink parsers accept concatenated frames, and one ``sendto`` per control
step is what keeps lockstep fast.

A link can *tap* its traffic: every datagram it sends (and, with
``tap_rx=True``, every datagram it receives) is copied unchanged to a tap
address, which is how the logger process sees both links without sitting in
the middle of either.

For the per-step path of lockstep, :meth:`Link.pack_fields` and
:meth:`Link.fast_decode` pack and decode a few hot message types with their
``struct`` directly (:class:`FrameCodec`): byte-identical to pymavlink and
about 4x faster each way.
"""

from __future__ import annotations

import errno
import select
import socket
import struct
import time
from dataclasses import asdict, dataclass
from typing import Any, Iterable, Sequence

from kernel.dialect import Message, mavlink

from .codec import V2_MAGIC, V2_SIGNED, FrameCodec, split_frames
from .endpoints import udp_address
from .errors import LinkError
from .signing import OK as _SIG_OK
from .signing import REPLAYED as _SIG_REPLAYED
from .signing import UNSIGNED as _SIG_UNSIGNED
from .signing import UNSIGNED_OK as _SIG_UNSIGNED_OK
from .signing import Signing

Address = tuple[str, int]

_MAX_LEARNED = 16  # learned peers kept at once; the longest silent one makes room
_PEER_IDLE_S = 10.0  # a learned peer silent this long is forgotten
_DRAIN_LIMIT = 256  # datagrams read per recv() call at most


def parse_endpoint(text: str, *, what: str = "endpoint") -> Address:
    """Parse a UDP connection string (``udp:HOST:PORT``, ``udpin:``,
    ``udpout:`` or ``HOST:PORT``) into an address tuple, with the one parser
    of :mod:`sil.wire.endpoints`.

    Raises :class:`ConfigError` naming ``what`` and the text on bad input.
    """
    return udp_address(text, what=what)


def resolve(addr: Address, *, what: str = "endpoint") -> Address:
    """``addr`` with its host name resolved to an IPv4 address, once.

    ``sendto`` with a host name would resolve it on every datagram; compose
    networks name hosts (``flight``, ``logger``), so links resolve at start.
    """
    host, port = addr
    try:
        return socket.gethostbyname(host), port
    except OSError as exc:
        raise LinkError(f"{what}: cannot resolve host {host!r}: {exc}") from None


def format_endpoint(addr: Address) -> str:
    """The inverse of :func:`parse_endpoint`."""
    return f"udp:{addr[0]}:{addr[1]}"


@dataclass
class LinkStats:
    """Counters of one link; all are totals since the link was opened."""

    tx_msgs: int = 0
    tx_datagrams: int = 0
    tx_bytes: int = 0
    tx_errors: int = 0
    rx_datagrams: int = 0
    rx_msgs: int = 0
    rx_bytes: int = 0
    rx_bad: int = 0
    rx_unknown: int = 0
    rx_filtered: int = 0
    rx_unsigned: int = 0  # with a signing key: frames without a signature, dropped
    rx_bad_signature: int = 0  # with a signing key: wrong signature (another key, a changed byte)
    rx_replayed: int = 0  # with a signing key: a good signature on an old timestamp
    last_error: str = ""

    def as_dict(self) -> dict[str, int | str]:
        return asdict(self)


class Link:
    """A MAVLink 2 endpoint bound to one UDP socket.

    Parameters
    ----------
    name:
        Short name used in errors and logs ("sil", "gcs", ...).
    bind:
        Local address; port 0 picks a free port (see :attr:`address`).
    peers:
        Addresses :meth:`send` writes to when no ``to=`` is given.
    learn_peers:
        Add the source of every valid incoming datagram to the peers, as
        PX4 SITL answers whichever ground station writes to it. A learned
        peer silent for ``peer_idle_s`` is forgotten, and when
        :data:`_MAX_LEARNED` are known the one silent longest makes room
        for a new one, so every live ground station gets the telemetry;
        the ``peers`` given are kept for good.
    system_id, component_id:
        MAVLink source ids stamped on every frame sent.
    tap, tap_rx:
        Copy every sent datagram (and received, with ``tap_rx``) to ``tap``.
    accept_ids:
        Decode only frames with these message ids; others are skipped
        undecoded and counted in ``stats.rx_filtered`` (a monitor that wants
        HEARTBEAT and STATUSTEXT need not pay for 100 Hz telemetry).
    signing:
        MAVLink 2 signing (:mod:`sil.wire.signing`): every frame sent is
        signed, and a received frame is decoded only if its signature is
        good and new (or it is one of the few messages allowed unsigned);
        the others are counted in ``rx_unsigned``, ``rx_bad_signature``,
        ``rx_replayed`` and dropped.
    """

    def __init__(
        self,
        name: str,
        bind: Address = ("127.0.0.1", 0),
        *,
        peers: Iterable[Address] = (),
        learn_peers: bool = False,
        system_id: int = 1,
        component_id: int = 1,
        tap: Address | None = None,
        tap_rx: bool = False,
        rcvbuf: int = 4 << 20,
        accept_ids: Iterable[int] | None = None,
        signing: Signing | None = None,
        peer_idle_s: float = _PEER_IDLE_S,
    ) -> None:
        self.name = name
        self.signing = signing
        self.stats = LinkStats()
        self.peers: list[Address] = [resolve(a, what=f"link {name!r} peer") for a in peers]
        self.learn_peers = learn_peers
        self.peer_idle_s = peer_idle_s
        self._fixed_peers = frozenset(self.peers)
        self._learned: dict[Address, float] = {}  # learned peer -> when last heard (monotonic s)
        self._next_sweep = 0.0
        self._verified = False  # the last datagram decoded held a frame signed with our key
        self.tap = resolve(tap, what=f"link {name!r} tap") if tap is not None else None
        self.tap_rx = tap_rx and tap is not None
        self.accept_ids: frozenset[int] | None = (
            frozenset(accept_ids) if accept_ids is not None else None
        )
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self._codecs: dict[type, FrameCodec] = {}
        self._fast: dict[int, FrameCodec] = {}  # message id -> codec, see fast_decode()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
            sock.bind(bind)
        except OSError as exc:
            sock.close()
            raise LinkError(
                f"link {name!r}: cannot bind {format_endpoint(bind)}: {exc.strerror or exc}"
            ) from None
        sock.setblocking(False)
        self.sock = sock
        self.address: Address = sock.getsockname()

    # -- sending ---------------------------------------------------------
    def pack(self, msg: Message) -> bytes:
        """Encode one message with this link's ids and the next sequence number.

        ``msg.pack(mav)`` alone does not advance pymavlink's sequence (its
        ``send`` does), so every frame would carry seq 0 and receivers could
        not count losses; the link advances it per frame.
        """
        mav = self.mav
        data = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        if self.signing is not None:
            data = self.signing.sign(data)
        return data

    def send(self, *msgs: Message, to: Address | Sequence[Address] | None = None) -> None:
        """Send ``msgs`` as one datagram to ``to`` (default: every peer)."""
        pack = self.pack
        data = b"".join([pack(m) for m in msgs])
        self.stats.tx_msgs += len(msgs)
        self.send_raw(data, to)

    def codec(self, msg_cls: type[Message]) -> FrameCodec:
        """The (cached) :class:`FrameCodec` of one message class."""
        c = self._codecs.get(msg_cls)
        if c is None:
            c = self._codecs[msg_cls] = FrameCodec(msg_cls)
        return c

    def pack_fields(self, msg_cls: type[Message], *args: Any) -> bytes:
        """Encode ``msg_cls(*args)`` without building the message object.

        Byte-identical to ``self.pack(msg_cls(*args))`` and about 4x faster:
        the per-step path of lockstep. Send the result with
        ``send_raw(data, msgs=n)``.
        """
        mav = self.mav
        c = self._codecs.get(msg_cls) or self.codec(msg_cls)
        seq = mav.seq
        mav.seq = (seq + 1) & 0xFF
        frame = c.frame(c.payload(*args), seq, mav.srcSystem, mav.srcComponent)
        return frame if self.signing is None else self.signing.sign(frame)

    def fast_decode(self, *msg_classes: type[Message]) -> None:
        """Decode these message types with :class:`FrameCodec` instead of
        pymavlink (same messages, same counters, about 4x faster). MAVLink 1
        frames, and signed ones on a link without a key (which cannot check
        them), still go through pymavlink."""
        for cls in msg_classes:
            self._fast[cls.id] = self.codec(cls)

    def send_raw(
        self, data: bytes, to: Address | Sequence[Address] | None = None, *, msgs: int = 0
    ) -> None:
        """Send already-encoded frames (used by relays and replay, and with
        :meth:`pack_fields`); ``msgs`` frames are added to ``stats.tx_msgs``."""
        self.stats.tx_msgs += msgs
        if to is None:
            targets: Sequence[Address] = self.peers
        elif isinstance(to[0], str):
            targets = (to,)  # type: ignore[assignment]
        else:
            targets = to  # type: ignore[assignment]
        sendto = self.sock.sendto
        for addr in targets:
            try:
                sendto(data, addr)
                self.stats.tx_datagrams += 1
                self.stats.tx_bytes += len(data)
            except OSError as exc:
                # A vanished peer or a full buffer must not stop the sender;
                # the loss is counted and visible in the stats.
                self.stats.tx_errors += 1
                self.stats.last_error = f"send to {format_endpoint(addr)}: {exc}"
        if self.tap is not None:
            try:
                sendto(data, self.tap)
            except OSError:
                self.stats.tx_errors += 1

    # -- receiving -------------------------------------------------------
    def recv(self, timeout: float | None = 0.0, max_datagrams: int = _DRAIN_LIMIT) -> list[Message]:
        """Messages from the datagrams waiting now, or within ``timeout`` s
        (at most ``max_datagrams`` datagrams read; the rest wait for the
        next call).

        Returns an empty list on timeout. ``timeout=None`` waits forever.
        """
        return [m for m, _ in self._recv(timeout, max_datagrams)]

    def recv_from(self, timeout: float | None = 0.0,
                  max_datagrams: int = _DRAIN_LIMIT) -> list[tuple[Message, Address]]:
        """Like :meth:`recv`, with the sender address of each message."""
        return self._recv(timeout, max_datagrams)

    def _recv(self, timeout: float | None, max_datagrams: int = _DRAIN_LIMIT) -> list[tuple[Message, Address]]:
        sock = self.sock
        out: list[tuple[Message, Address]] = []
        for _ in range(max_datagrams):
            try:
                data, addr = sock.recvfrom(65536)
            except BlockingIOError:
                if out or timeout == 0.0:
                    return out
                ready, _, _ = select.select([sock], [], [], timeout)
                if not ready:
                    return out
                timeout = 0.0
                continue
            except OSError as exc:
                # ECONNREFUSED from an earlier send to a closed port: not an
                # input error, keep reading.
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue
                raise LinkError(f"link {self.name!r}: receive failed: {exc}") from None
            self.stats.rx_datagrams += 1
            self.stats.rx_bytes += len(data)
            if self.tap_rx:
                try:
                    sock.sendto(data, self.tap)  # type: ignore[arg-type]
                except OSError:
                    self.stats.tx_errors += 1
            n_before = len(out)
            for msg in self.decode_datagram(data):
                out.append((msg, addr))
            if len(out) > n_before and self.learn_peers and addr not in self._fixed_peers \
                    and (self.signing is None or self._verified):  # a key: only key holders are peers
                self._learn(addr)
        return out

    def _learn(self, addr: Address) -> None:
        now = time.monotonic()
        learned = self._learned
        if addr not in learned:
            if addr in self.peers:  # added by hand: kept as a given peer
                return
            if now >= self._next_sweep:
                self._next_sweep = now + 1.0
                for a, seen in list(learned.items()):
                    if now - seen > self.peer_idle_s:
                        self.forget(a)
            if len(learned) >= _MAX_LEARNED:
                self.forget(min(learned, key=learned.__getitem__))
            self.peers.append(addr)
        learned[addr] = now

    def forget(self, addr: Address) -> None:
        """Stop sending to a learned peer (the given peers stay)."""
        if self._learned.pop(addr, None) is not None:
            self.peers.remove(addr)

    def expire_peers(self, now: float | None = None) -> list[Address]:
        """Forget the learned peers silent for more than ``peer_idle_s``;
        returns them. :meth:`recv` does this as new peers arrive; a sender
        calls it now and then so a silent table empties too."""
        now = time.monotonic() if now is None else now
        gone = [a for a, seen in self._learned.items() if now - seen > self.peer_idle_s]
        for a in gone:
            self.forget(a)
        return gone

    def decode_datagram(self, data: bytes) -> list[Message]:
        """Split one datagram into frames and decode each.

        Malformed frames are counted in ``stats.rx_bad`` (reason kept in
        ``stats.last_error``), unknown ids in ``stats.rx_unknown``; neither
        raises.
        """
        msgs: list[Message] = []
        stats = self.stats
        decode = self.mav.decode
        accept = self.accept_ids
        fast = self._fast
        known = mavlink.mavlink_map
        signing = self.signing
        self._verified = False
        for i, flen, msgid in split_frames(data, self._bad):
            verified = False
            if signing is not None:
                verdict = signing.check(data, i, flen, msgid)
                if verdict == _SIG_OK:
                    verified = self._verified = True
                elif verdict != _SIG_UNSIGNED_OK:
                    if verdict == _SIG_UNSIGNED:
                        stats.rx_unsigned += 1
                    elif verdict == _SIG_REPLAYED:
                        stats.rx_replayed += 1
                    else:
                        stats.rx_bad_signature += 1
                    continue
            if accept is not None and msgid not in accept:
                if msgid in known:
                    stats.rx_filtered += 1
                else:  # not in the dialect: unknown whether or not it was wanted
                    stats.rx_unknown += 1
                continue
            if fast and data[i] == V2_MAGIC and (verified or not data[i + 2] & V2_SIGNED):
                codec = fast.get(msgid)
                if codec is not None:
                    try:
                        msgs.append(codec.decode_split(data[i : i + flen]))
                    except (ValueError, struct.error) as exc:
                        self._bad(str(exc))
                    else:
                        stats.rx_msgs += 1
                    continue
            try:
                msg = decode(bytearray(data[i : i + flen]))
            except Exception as exc:  # MAVError, struct.error: malformed frame
                self._bad(str(exc))
            else:
                if isinstance(msg, mavlink.MAVLink_unknown):
                    stats.rx_unknown += 1
                else:
                    stats.rx_msgs += 1
                    msgs.append(msg)
        return msgs

    def _bad(self, reason: str) -> None:
        self.stats.rx_bad += 1
        self.stats.last_error = reason

    # -- lifetime --------------------------------------------------------
    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> "Link":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Link({self.name!r}, {format_endpoint(self.address)}, peers={self.peers})"
