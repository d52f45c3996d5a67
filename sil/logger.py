"""The logger process: records every MAVLink message of a session to MCAP.

``python -m sil.logger --out DIR/session.mcap [--metadata FILE.json]``

It binds two tap sockets, ``sil`` and ``gcs`` (port file keys ``tap_sil``,
``tap_gcs``). The autopilot copies every datagram it sends or receives on
its two links, raw, to the matching tap, so the logger sits in the middle of
neither link and a slow logger can never stall the lockstep loop: it can
only fall behind, into its (large) socket buffers, and catch up. A third,
``json`` (``tap_json``), takes ArduPilot's JSON physics link from the flight
process's ardupilot-json backend (:mod:`sil.log.jsonlink`: topics
``ardupilot/servo`` and ``ardupilot/state``).

Each frame becomes one JSON message on topic ``mavlink/<NAME>`` (format in
:mod:`sil.log`), stamped with the session's epoch plus simulation time
(``--epoch``, :mod:`sil.log.clock`; the ``clock`` metadata record, written
first, holds it). From the vehicle's HIL_STATE_QUATERNION it also writes
Foxglove's FrameTransform, PoseInFrame and LocationFix channels
(:mod:`sil.log.foxglove`; ``--no-foxglove`` leaves them out). Time fields are trusted
only from the vehicle's own components (system ``--vehicle-sysid``, 1:
autopilot and flight), so a ground station's clock never moves the log's
time axis; everything else gets the simulation time of the latest
time-carrying message that arrived before it. The two taps are merged in
kernel arrival order (SO_TIMESTAMPNS), so the log keeps the order in which
the autopilot saw things; ``publish_time`` is the arrival time, or with
``--reproducible`` (lockstep sessions) the log time, so that one seed gives one
file byte for byte: the wall-clock facts (start, duration, tap addresses,
path) then stay beside the log (``session.meta.json``, ``--stats``), and
what came before the vehicle's first state (ground stations talking to the
paused autopilot on the wall clock) is written in a canonical order, each
sender's messages in its own order.

Crash safety: chunks are small (64 KiB) and the open chunk is closed and
handed to the OS every ``--flush-interval`` s (0.5), so a SIGKILL loses at
most about half a second (with ``--reproducible``, chunks close every
``--flush-interval`` of simulated time instead, so their boundaries are the
same in every run: a lockstep session loses at most that much simulated
time); ``qpsil log recover`` rebuilds the index. The
session metadata (``--metadata``, a flat JSON dict of strings the
supervisor may write after the logger started) is polled, mirrored beside
the log as ``session.meta.json`` for recovery, and written into the MCAP as
the ``session`` record at the end, with the software versions.

It wakes at most every ``--batch`` s (20 ms): one drain of both sockets,
then a sleep while datagrams queue in the (large) socket buffers, so it
takes a few percent of a lockstep session's speed rather than a context
switch per datagram.

SIGTERM or SIGINT: drain what is queued, finish the file, write ``--stats``,
exit 0. Loss is counted, never hidden: MAVLink sequence gaps per sender and
link, malformed frames, and the kernel's drop counter of each tap socket.
"""

from __future__ import annotations

import argparse
import errno
import gc
import json
import os
import select
import signal
import socket
import struct
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from kernel.errors import ConfigError, QpsilError
from kernel.files import write_json_atomic
from sil.log.clock import CLOCK_METADATA, FIXED_EPOCH_NS, clock_metadata, parse_epoch
from sil.log.format import (
    CHUNK_SIZE,
    COMPRESSIONS,
    LOGGER_METADATA,
    SESSION_FILE,
    SESSION_METADATA,
    UNKNOWN_SCHEMA,
    UNKNOWN_TOPIC,
    message_schema,
    meta_path,
    software_versions,
)
from sil.log.jsonlink import JsonLinkEncoder
from sil.log.records import RecordEncoder, SequenceTracker
from sil.log.writer import LogWriter
from sil.wire.ids import LOGGER_COMPONENT, LOGGER_SYSTEM
from sil.wire.link import Address, Link, format_endpoint, parse_endpoint

LINK_NAMES = ("sil", "gcs", "json")
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux value where Python lacks it
_SCM_TIMESTAMPNS = _SO_TIMESTAMPNS
_TS = struct.Struct("@qq")  # struct timespec
_ANC_SIZE = socket.CMSG_SPACE(_TS.size)
_DRAIN_BATCH = 8192  # datagrams read from one socket before looking at the other
_METADATA_POLL_S = 1.0
_FINAL_DRAIN_S = 2.0
# Session facts of the wall clock, kept out of a reproducible log (in session.meta.json).
_WALL_SESSION_KEYS = ("log", "logger_started_unix_s")


@dataclass(frozen=True)
class LoggerConfig:
    """What the logger records, where, and how.

    ``rcvbuf`` is requested for each tap socket (the kernel may cap it;
    the granted size is in the stats).
    """

    out: Path
    bind_sil: Address = ("127.0.0.1", 0)
    bind_gcs: Address = ("127.0.0.1", 0)
    bind_json: Address = ("127.0.0.1", 0)
    metadata: Path | None = None
    compression: str = "zstd"
    chunk_size: int = CHUNK_SIZE
    flush_interval_s: float = 0.5
    rcvbuf: int = 32 << 20
    vehicle_sysid: int = 1
    batch_s: float = 0.02
    nice: int = 0
    epoch_ns: int = FIXED_EPOCH_NS  # log_time = epoch_ns + simulated time (sil.log.clock)
    epoch_source: str = "fixed"
    foxglove: bool = True  # derive Foxglove's pose, transform and location channels
    live: Address | None = None  # serve the channels on Foxglove's WebSocket protocol here
    # A lockstep session's log is a function of its seed alone: publish_time
    # is the log time (not the arrival), and the wall-clock facts (start time,
    # wall duration, socket addresses, the file's path) stay beside the log in
    # session.meta.json and --stats, out of the MCAP.
    reproducible: bool = False
    #: reproducible: bytes of messages before the vehicle's first state held
    #: for their canonical order; past it they are written as they came (a
    #: ground station talking to a session that never starts must not fill memory)
    pre_state_max_bytes: int = 16 << 20

    def __post_init__(self) -> None:
        if self.compression not in COMPRESSIONS:
            raise ConfigError(f"--compression: expected one of {', '.join(COMPRESSIONS)}, "
                              f"got {self.compression!r}")
        if not 1024 <= self.chunk_size <= 64 << 20:
            raise ConfigError(f"--chunk-size: expected 1 KiB..64 MiB, got {self.chunk_size}")
        if not 0.01 <= self.flush_interval_s <= 60:
            raise ConfigError(f"--flush-interval: expected 0.01..60 s, got {self.flush_interval_s}")
        if not 0 <= self.batch_s <= 0.1:
            raise ConfigError(f"--batch: expected 0..0.1 s, got {self.batch_s}")
        if not 0 <= self.nice <= 19:
            raise ConfigError(f"--nice: expected 0..19, got {self.nice}")
        if not 0 <= self.pre_state_max_bytes <= 1 << 30:
            raise ConfigError(f"--pre-state-max: expected 0..1 GiB, got {self.pre_state_max_bytes}")
        if not 0 <= self.vehicle_sysid <= 255:
            raise ConfigError(f"--vehicle-sysid: expected 0..255, got {self.vehicle_sysid}")


def _socket_drops(sock: socket.socket) -> int | None:
    """Datagrams the kernel dropped on this socket (full buffer), from
    /proc/net/udp; None where that is not available."""
    try:
        inode = str(os.fstat(sock.fileno()).st_ino)
        with open("/proc/net/udp") as f:
            next(f)
            for line in f:
                cols = line.split()
                if len(cols) >= 13 and cols[9] == inode:
                    return int(cols[12])
    except (OSError, ValueError, StopIteration):
        pass
    return None


def _grow_rcvbuf(sock: socket.socket, size: int) -> int:
    """Ask for ``size`` bytes of receive buffer, past the sysctl cap when
    allowed (SO_RCVBUFFORCE needs CAP_NET_ADMIN); return what was granted."""
    force = getattr(socket, "SO_RCVBUFFORCE", None)
    try:
        if force is None:
            raise PermissionError
        sock.setsockopt(socket.SOL_SOCKET, force, size)
    except OSError:
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
        except OSError:
            pass
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def _flat_strings(data: Any, source: Path) -> dict[str, str]:
    """The metadata file's dict as strings (non-strings JSON-encoded)."""
    if not isinstance(data, dict):
        raise ValueError(f"{source}: metadata must be a JSON object, got {type(data).__name__}")
    return {str(k): v if isinstance(v, str) else json.dumps(v, sort_keys=True)
            for k, v in data.items()}


class Logger:
    """The recording loop of the logger process (see the module docstring)."""

    def __init__(self, cfg: LoggerConfig) -> None:
        self.cfg = cfg
        self.path = cfg.out
        self.meta_path = meta_path(cfg.out)
        self.links: list[Link] = []
        try:
            for name, bind in zip(LINK_NAMES, (cfg.bind_sil, cfg.bind_gcs, cfg.bind_json)):
                self.links.append(Link(name, bind, system_id=LOGGER_SYSTEM,
                                       component_id=LOGGER_COMPONENT, rcvbuf=1 << 20))
        except Exception:
            for link in self.links:
                link.close()
            raise
        self.rcvbuf = [_grow_rcvbuf(link.sock, cfg.rcvbuf) for link in self.links]
        for link in self.links:
            # kernel arrival times, to merge the two taps in the order things happened
            link.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        self._held: list[tuple[int, int, bytes]] = []
        # the json tap carries ArduPilot's JSON physics link, not MAVLink
        self.encoders: list[Any] = [JsonLinkEncoder(link.name) if link.name == "json" else RecordEncoder(link.name)
                                    for link in self.links]
        self.tracker = SequenceTracker()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # Reproducible: chunks close by log time (flush-interval of simulated
        # time) and size only, so their boundaries are the same in every run.
        self.writer = LogWriter(self.path, compression=cfg.compression, chunk_size=cfg.chunk_size,
                                chunk_span_ns=round(cfg.flush_interval_s * 1e9) if cfg.reproducible else 0)
        self.epoch_ns = cfg.epoch_ns
        self.writer.add_metadata(CLOCK_METADATA, clock_metadata(cfg.epoch_ns, cfg.epoch_source))
        self.derived = 0
        self._fox = None
        self._fox_arrival = 0
        self.live = None
        if cfg.live is not None:
            from sil.log.live import LiveView

            self.live = LiveView(*cfg.live)
        if cfg.foxglove:
            from sil.log import foxglove

            self._fox = foxglove.StateChannels(self._emit_derived, cfg.epoch_ns)
            self._fox_schemas = foxglove.schemas()
            for enc in self.encoders:
                enc.watch_ids = frozenset({foxglove.STATE_MSGID})
        self.versions = software_versions()
        self.file_metadata: dict[str, str] = {}
        self.metadata_error = ""
        self._meta_stamp: tuple[int, int] | None = None
        self._channels: dict[str, int] = {}
        self.sim_ns = 0
        self.records = 0
        # reproducible: what came before the vehicle's first time-carrying
        # message (None once it came), written in a canonical order then
        self._before: list[tuple[tuple[int, int, int], Any, int, bytes]] | None = [] if cfg.reproducible else None
        self._before_bytes = 0
        self.datagrams = [0] * len(self.links)
        self.rx_bytes = [0] * len(self.links)
        self.rx_errors = 0
        self.t_start = time.time()
        self._t0 = time.monotonic()
        self.stop_reason = ""
        self.finished = False
        self._drops: list[int | None] = [None] * len(self.links)
        self._write_meta_json()

    # -- addresses -----------------------------------------------------------
    def ports(self) -> dict[str, str]:
        out = {f"tap_{link.name}": format_endpoint(link.address) for link in self.links}
        if self.live is not None:
            out["live"] = self.live.url
        return out

    # -- the loop ------------------------------------------------------------
    def stop(self, reason: str) -> None:
        """Ask :meth:`run` to finish (safe from a signal handler)."""
        if not self.stop_reason:
            self.stop_reason = reason

    def run(self) -> str:
        """Record until :meth:`stop`; then drain, finish, return the reason."""
        socks = [link.sock for link in self.links]
        flush_every = self.cfg.flush_interval_s
        next_flush = time.monotonic() + flush_every
        next_poll = time.monotonic()
        while not self.stop_reason:
            now = time.monotonic()
            timeout = max(0.0, min(next_flush, next_poll) - now)
            if self._held:
                timeout = min(timeout, 0.005)
            try:
                ready, _, _ = select.select(socks, [], [], timeout)
            except InterruptedError:  # pragma: no cover - PEP 475 retries select
                continue
            if ready or self._held:
                self._drain_all()
                if self.cfg.batch_s > 0 and not self.stop_reason:
                    # Let datagrams pile up in the socket buffers for a few ms:
                    # one wake-up per batch instead of one per datagram leaves
                    # the CPUs to the lockstep pair (latency is no concern here).
                    time.sleep(self.cfg.batch_s)
            now = time.monotonic()
            if now >= next_flush:
                if self.writer.pending_messages:
                    self.writer.flush(close_chunk=not self.cfg.reproducible)
                next_flush = now + flush_every
            if now >= next_poll:
                self._poll_metadata()
                next_poll = now + _METADATA_POLL_S
        self._final_drain()
        self.finish()
        return self.stop_reason

    def _final_drain(self) -> None:
        deadline = time.monotonic() + _FINAL_DRAIN_S
        while time.monotonic() < deadline:
            if not self._drain_all(final=True):
                break
        self._drain_all(final=True)  # whatever was held back for ordering

    def _drain(self, k: int) -> int:  # kept for callers that drain one tap
        return self._drain_all()

    def _read(self, k: int, limit: int) -> tuple[list[tuple[int, int, bytes]], bool]:
        """Datagrams queued on tap ``k`` with their kernel arrival times (ns,
        CLOCK_REALTIME); True if ``limit`` stopped the read."""
        sock = self.links[k].sock
        recvmsg = sock.recvmsg
        out: list[tuple[int, int, bytes]] = []
        anc_size = _ANC_SIZE
        unpack = _TS.unpack_from
        while len(out) < limit:
            try:
                data, anc, _flags, _addr = recvmsg(65536, anc_size)
            except BlockingIOError:
                return out, False
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue
                self.rx_errors += 1
                self.links[k].stats.last_error = f"receive failed: {exc}"
                return out, False
            ts = 0
            for level, kind, cdata in anc:
                if level == socket.SOL_SOCKET and kind == _SCM_TIMESTAMPNS and len(cdata) >= 16:
                    sec, nsec = unpack(cdata)
                    ts = sec * 1_000_000_000 + nsec
            out.append((ts or time.time_ns(), k, data))
        return out, True

    def _drain_all(self, final: bool = False) -> int:
        """Read both taps and record their datagrams in arrival order.

        The two taps are two sockets, so reading one and then the other
        loses the order in which the autopilot sent and received things;
        a message without a time field (a mission item, a parameter write)
        takes its simulation time from the latest time-carrying message that
        ARRIVED before it, so order matters. Every datagram carries the
        kernel's arrival time (SO_TIMESTAMPNS): both taps are merged by it.
        A datagram that arrived after this drain began may still have
        earlier-arrived partners queued on the other tap, so it waits for the
        next drain (unless this is the final one).
        """
        t_cut = time.time_ns()
        batch = self._held
        self._held = []
        n_read = 0
        for k in range(len(self.links)):
            got, limited = self._read(k, _DRAIN_BATCH)
            n_read += len(got)
            self.datagrams[k] += len(got)
            if limited and got:
                t_cut = min(t_cut, got[-1][0])
            batch.extend(got)
        if not batch:
            return 0
        batch.sort(key=lambda item: item[0])
        if not final:
            cut = len(batch)
            while cut and batch[cut - 1][0] > t_cut:
                cut -= 1
            self._held = batch[cut:]
            batch = batch[:cut]
        self._record(batch)
        return n_read

    def _record(self, batch: list[tuple[int, int, bytes]]) -> None:
        encoders = self.encoders
        names = [link.name for link in self.links]
        add = self.writer.add_message
        track = self.tracker.add
        vehicle = self.cfg.vehicle_sysid
        records = self.records
        sim_ns = self.sim_ns
        epoch = self.epoch_ns
        live = self.live
        reproducible = self.cfg.reproducible
        try:
            for arrival, k, data in batch:
                self.rx_bytes[k] += len(data)
                name = names[k]
                enc = encoders[k]
                for codec, payload, t, sysid, compid, seq in enc.datagram(data):
                    if t >= 0 and sysid == vehicle:
                        sim_ns = t
                        if self._before is not None:
                            self.records = records
                            self._write_before()
                            records = self.records
                    else:
                        t = sim_ns
                    if self._before is not None:
                        self._before.append(((k, sysid, compid), codec, epoch + t, payload))
                        self._before_bytes += len(payload)
                        if self._before_bytes > self.cfg.pre_state_max_bytes:
                            self.records = records
                            self._write_before()
                            records = self.records
                        continue
                    c = codec.channel
                    if c < 0:
                        c = codec.channel = self._channel(codec)
                    add(c, epoch + t, epoch + t if reproducible else arrival, payload, records)
                    records += 1
                    if live is not None:
                        live.log(codec.topic, payload, epoch + t)
                    if seq >= 0:  # MAVLink: sequence accounting (the json link has none)
                        track(name, sysid, compid, seq)
                if enc.watched:
                    self._derive(enc.watched, arrival, vehicle)
        finally:
            self.records = records
            self.sim_ns = sim_ns

    def _write_before(self) -> None:
        """Write what came before the vehicle's first time-carrying message
        (reproducible logs): each sender's messages in its own order, the
        senders one after another by (tap, system, component). Before a
        lockstep session's release the simulation stands at 0 and the
        ground stations talk to the paused autopilot on the wall clock (a
        push before the flight, the mission upload), so how their messages
        interleave is the machine's timing, not the session's; each
        sender's own order is the session's."""
        before, self._before = self._before or [], None
        before.sort(key=lambda item: item[0])  # stable: a sender keeps its order
        for _key, codec, t, payload in before:
            c = codec.channel
            if c < 0:  # channels too are registered in this order
                c = codec.channel = self._channel(codec)
            self.writer.add_message(c, t, t, payload, self.records)
            self.records += 1

    def _derive(self, watched: list[tuple[int, tuple, int, int]], arrival: int, vehicle: int) -> None:
        """Foxglove's channels from the vehicle's states in one datagram."""
        fox = self._fox
        self._fox_arrival = arrival
        if fox is not None:
            for _msgid, t, sysid, t_ns in watched:
                if sysid == vehicle and t_ns >= 0:
                    fox.state(t, t_ns)
        watched.clear()

    def _emit_derived(self, topic: str, sim_ns: int, data: bytes) -> None:
        c = self._channels.get(topic)
        if c is None:
            name, encoding, schema = self._fox_schemas[topic]
            sid = self.writer.add_schema(name, schema, encoding)
            c = self._channels[topic] = self.writer.add_channel(topic, sid, message_encoding=encoding)
            if self.live is not None:
                self.live.channel(topic, name, encoding, schema, encoding)
        t = self.epoch_ns + sim_ns
        self.writer.add_message(c, t, t if self.cfg.reproducible else self._fox_arrival, data, self.derived)
        if self.live is not None:
            self.live.log(topic, data, self.epoch_ns + sim_ns)
        self.derived += 1

    def _channel(self, codec: Any) -> int:
        """The channel of a topic, registered with its schema on first use
        (both links share one channel per message type)."""
        c = self._channels.get(codec.topic)
        if c is None:
            schema = getattr(codec, "schema", None) or (
                UNKNOWN_SCHEMA if codec.topic == UNKNOWN_TOPIC else message_schema(codec.cls))
            c = self._channels[codec.topic] = self.writer.add_json_channel(codec.topic, schema)
            if self.live is not None:
                self.live.channel(codec.topic, schema["title"], "jsonschema",
                                  json.dumps(schema, separators=(",", ":")).encode(), "json")
        return c

    # -- metadata --------------------------------------------------------------
    def _poll_metadata(self) -> None:
        """Re-read the metadata file if it changed; mirror it beside the log."""
        src = self.cfg.metadata
        if src is None:
            return
        try:
            st = src.stat()
        except FileNotFoundError:
            return
        except OSError as exc:
            self.metadata_error = f"{src}: {exc.strerror or exc}"
            return
        stamp = (st.st_mtime_ns, st.st_size)
        if stamp == self._meta_stamp:
            return
        self._meta_stamp = stamp
        try:
            self.file_metadata = _flat_strings(json.loads(src.read_text()), src)
            self.metadata_error = ""
        except (OSError, ValueError) as exc:
            # Keep the last good content; say why the new one was refused.
            self.metadata_error = f"{src}: unreadable metadata ({exc})"
            print(f"logger: {self.metadata_error}", file=sys.stderr)
            return
        self._write_meta_json()

    def session_metadata(self) -> dict[str, str]:
        """The ``session`` record: the supervisor's metadata over the
        versions and facts the logger knows itself."""
        meta = {
            **self.versions,
            "log": str(self.path),
            "logger_started_unix_s": f"{self.t_start:.3f}",
        }
        meta.update(self.file_metadata)
        if self.metadata_error:
            meta["metadata_error"] = self.metadata_error
        return meta

    def _write_meta_json(self) -> None:
        try:
            write_json_atomic(self.meta_path, self.session_metadata())
        except OSError as exc:
            print(f"logger: cannot write {self.meta_path}: {exc}", file=sys.stderr)

    # -- the end -----------------------------------------------------------------
    def finish(self) -> None:
        """Write the metadata records and the summary; close the file."""
        if self.finished:
            return
        self._drops = [_socket_drops(link.sock) for link in self.links]
        if self._before is not None:
            self._write_before()  # a session that never got a state
        self.finished = True
        self._meta_stamp = None
        self._poll_metadata()
        self._write_meta_json()
        session = self.session_metadata()
        stats = self.stats()
        links = stats["links"]
        flat = {
            "exit_reason": stats["exit_reason"], "messages": str(stats["messages"]),
            "wall_time_s": f"{stats['wall_time_s']:.3f}", "sim_time_s": f"{stats['sim_time_s']:.6f}",
            "seq_lost": str(stats["seq_lost"]),
            "sequence": json.dumps(stats["sequence"], sort_keys=True),
        }
        if self.cfg.reproducible:
            for key in _WALL_SESSION_KEYS:
                session.pop(key, None)
            del flat["wall_time_s"]
            links = {name: {k: v for k, v in link.items() if k != "address"} for name, link in links.items()}
        flat["links"] = json.dumps(links, sort_keys=True)
        self.writer.add_metadata(SESSION_METADATA, session)
        self.writer.add_metadata(LOGGER_METADATA, flat)
        self.writer.finish()
        for link in self.links:
            link.close()
        if self.live is not None:
            self.live.close()

    def stats(self) -> dict[str, Any]:
        """The counters for ``--stats`` (and the ``logger`` metadata record)."""
        links = {}
        for k, (link, enc) in enumerate(zip(self.links, self.encoders)):
            drops = self._drops[k] if self.finished else _socket_drops(link.sock)
            links[link.name] = {
                "address": format_endpoint(link.address),
                "rx_datagrams": self.datagrams[k], "rx_bytes": self.rx_bytes[k],
                "rx_frames": enc.frames, "rx_msgs": enc.msgs, "rx_bad": enc.bad,
                "rx_unknown": enc.unknown,
                "last_error": enc.last_error or link.stats.last_error,
                "socket_drops": drops, "rcvbuf_bytes": self.rcvbuf[k],
            }
        by_topic: dict[str, int] = {}
        counts = self.writer.counts
        for topic, cid in self._channels.items():
            by_topic[topic] = counts.get(cid, 0)
        return {
            "exit_reason": self.stop_reason or "running",
            "wall_time_s": time.monotonic() - self._t0,
            "sim_time_s": self.sim_ns / 1e9,
            "messages": self.records,
            "derived_messages": self.derived,
            "rx_errors": self.rx_errors,
            "seq_lost": self.tracker.lost,
            "sequence": self.tracker.as_dict(),
            "links": links,
            "topics": dict(sorted(by_topic.items())),
            "chunks": self.writer.chunk_count,
            "file": str(self.path),
            "file_bytes": self.path.stat().st_size if self.path.exists() else 0,
            "metadata_error": self.metadata_error,
        }


# ---------------------------------------------------------------------------
# The process
# ---------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sil.logger", description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, type=Path,
                   help=f"MCAP file to write (a directory gets {SESSION_FILE})")
    p.add_argument("--bind-sil", default="udp:127.0.0.1:0", help="sil tap address (port 0: free)")
    p.add_argument("--bind-gcs", default="udp:127.0.0.1:0", help="gcs tap address (port 0: free)")
    p.add_argument("--bind-json", default="udp:127.0.0.1:0",
                   help="json tap address: ArduPilot's JSON physics link (port 0: free)")
    p.add_argument("--metadata", type=Path, help="JSON object of session metadata (strings); "
                   "may appear or change while the logger runs")
    p.add_argument("--compression", default="zstd", choices=COMPRESSIONS)
    p.add_argument("--chunk-size", type=int, default=CHUNK_SIZE, help="bytes per MCAP chunk")
    p.add_argument("--flush-interval", type=float, default=0.5,
                   help="close the open chunk at least this often (s): the most a crash loses")
    p.add_argument("--rcvbuf", type=int, default=32 << 20, help="tap socket receive buffer (bytes)")
    p.add_argument("--batch", type=float, default=0.02, metavar="S",
                   help="after a drain, let datagrams queue this long before the next (s); "
                        "fewer wake-ups, less CPU taken from the session")
    p.add_argument("--nice", type=int, default=0, help="lower the logger's CPU priority by this")
    p.add_argument("--vehicle-sysid", type=int, default=1,
                   help="MAVLink system whose time fields are simulation time")
    p.add_argument("--epoch", default="fixed", metavar="fixed|now|ISO|NS",
                   help="log_time = this + simulation time: fixed (2025-01-01T00:00:00Z, the "
                        "default), now (the wall clock at start), an ISO 8601 UTC time or ns")
    p.add_argument("--reproducible", action="store_true",
                   help="publish_time = log time and no wall-clock facts in the file (lockstep: one seed, "
                        "one file byte for byte); they stay in session.meta.json and --stats")
    p.add_argument("--pre-state-max", type=int, default=16 << 20, metavar="BYTES",
                   help="with --reproducible: at most this much held before the first state for its "
                        "canonical order (default 16 MiB; past it, written as it came)")
    p.add_argument("--no-foxglove", action="store_true",
                   help="no Foxglove pose, transform and location channels")
    p.add_argument("--live", default=None, metavar="HOST:PORT",
                   help="also serve every channel live on Foxglove's WebSocket protocol (port 0: any free)")
    p.add_argument("--port-file", type=Path, help="write the tap addresses here (JSON) once bound")
    p.add_argument("--stats", type=Path, help="write counters here (JSON) at exit")
    return p


def _write_stats(path: Path | None, stats: dict[str, Any]) -> None:
    if path is None:
        return
    try:
        write_json_atomic(path, stats)
    except OSError as exc:
        print(f"logger: cannot write stats {path}: {exc}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out = args.out / SESSION_FILE if args.out.is_dir() else args.out
    logger: Logger | None = None
    try:
        try:
            epoch_ns, epoch_source = parse_epoch(args.epoch, now_ns=time.time_ns())
        except ValueError as exc:
            raise ConfigError(f"--epoch: {exc}") from None
        cfg = LoggerConfig(
            out=out, epoch_ns=epoch_ns, epoch_source=epoch_source, foxglove=not args.no_foxglove,
            reproducible=args.reproducible, pre_state_max_bytes=args.pre_state_max,
            live=None if args.live is None else parse_endpoint(args.live, what="--live"),
            bind_sil=parse_endpoint(args.bind_sil, what="--bind-sil"),
            bind_gcs=parse_endpoint(args.bind_gcs, what="--bind-gcs"),
            bind_json=parse_endpoint(args.bind_json, what="--bind-json"),
            metadata=args.metadata, compression=args.compression, chunk_size=args.chunk_size,
            flush_interval_s=args.flush_interval, rcvbuf=args.rcvbuf,
            vehicle_sysid=args.vehicle_sysid, batch_s=args.batch, nice=args.nice)
        logger = Logger(cfg)
        if cfg.nice:
            os.nice(cfg.nice)
        for sig, name in ((signal.SIGTERM, "SIGTERM"), (signal.SIGINT, "SIGINT")):
            signal.signal(sig, lambda *_a, _n=name: logger.stop(_n))  # type: ignore[union-attr]
        if args.port_file is not None:
            write_json_atomic(args.port_file, logger.ports())
        print(f"logger: recording {', '.join(f'{k} {v}' for k, v in logger.ports().items())} "
              f"to {out}", file=sys.stderr)
        # The hot loop allocates only short-lived acyclic objects: stop the
        # cyclic collector from scanning the setup's objects over and over.
        gc.freeze()
        reason = logger.run()
    except (QpsilError, OSError) as exc:
        msg = str(exc) if isinstance(exc, QpsilError) else f"{exc.strerror or exc}"
        print(f"logger: error: {msg}", file=sys.stderr)
        if logger is not None:
            logger.stop(f"error: {msg}")
            try:
                logger.finish()
            except (QpsilError, OSError) as exc2:
                print(f"logger: could not finish {out}: {exc2}", file=sys.stderr)
            _write_stats(args.stats, logger.stats())
        else:
            _write_stats(args.stats, {"exit_reason": f"error: {msg}", "messages": 0})
        return 2
    stats = logger.stats()
    _write_stats(args.stats, stats)
    drops = sum(v["socket_drops"] or 0 for v in stats["links"].values())
    print(f"logger: {reason}: {stats['messages']} messages, {stats['sim_time_s']:.3f} s simulated, "
          f"{stats['seq_lost']} lost by sequence, {drops} datagrams dropped by the kernel, "
          f"{stats['file_bytes']} bytes in {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
