"""Writing MCAP: the logger's chunk writer."""

from __future__ import annotations

import json
import os
import struct
import zlib
from collections import defaultdict
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any, Callable, Iterable

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from .errors import LogError
from .format import (
    CHUNK_SIZE,
    COMPRESSIONS,
    MCAP_MAGIC,
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
)

# ---------------------------------------------------------------------------
# Writing MCAP
# ---------------------------------------------------------------------------

MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish
_MSG_HEAD_LEN = MESSAGE_HEAD.size - 9  # record body bytes before the data


def _compressor(compression: str) -> Callable[[bytes], bytes]:
    if compression == "zstd":
        # Level 1: as small as level 3 on this JSON, 1.6x faster (measured).
        return zstandard.ZstdCompressor(level=1).compress
    if compression == "lz4":
        import lz4.frame  # optional; mcap readers need it too

        return lz4.frame.compress
    if compression == "none":
        return lambda b: b
    raise LogError(f"unknown compression {compression!r}: expected one of {', '.join(COMPRESSIONS)}")


class LogWriter:
    """A chunked, indexed MCAP writer whose per-message cost is one
    ``struct.pack``.

    Schemas and channels are written into the chunk where they are first
    used (so every chunk can be read on its own by a recovering reader),
    every chunk gets message indexes, and :meth:`finish` writes the summary
    (schemas, channels, statistics, chunk and metadata indexes) as mcap's
    own writer does. :meth:`flush` closes the current chunk and pushes it
    to the OS: after that a SIGKILL loses nothing already added.

    ``chunk_span_ns`` > 0 also closes a chunk once it spans that much log
    time: chunk boundaries that depend on the messages alone, not on when
    the wall clock asked for a flush (a lockstep session's reproducible log).
    """

    def __init__(self, path: str | os.PathLike[str], *, compression: str = "zstd",
                 chunk_size: int = CHUNK_SIZE, library: str = "", chunk_span_ns: int = 0) -> None:
        self.path = Path(path)
        self._chunk_span = chunk_span_ns
        self._compress = _compressor(compression)
        self._compression = "" if compression == "none" else compression
        self._chunk_size = chunk_size
        try:
            self._f = open(self.path, "wb")
        except OSError as exc:
            raise LogError(f"{self.path}: cannot create log: {exc.strerror or exc}") from None
        self._rb = RecordBuilder()
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._pending: list[bytes] = []  # schema/channel records for the next chunk
        self._records: list[bytes] = []
        self._size = 0
        self._index: dict[int, list[int]] = defaultdict(list)  # channel -> [t, off, t, off..]
        self._chunk_start = -1
        self._chunk_end = 0
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = defaultdict(int)
        self.message_count = 0
        self.start_time = -1
        self.end_time = 0
        self.chunk_count = 0
        self._metadata_count = 0
        self._closed = False
        self._f.write(MCAP_MAGIC)
        Header(profile="", library=library or f"qpsil sil.log (mcap {mcap_version()})"
               ).write(self._rb)
        self._f.write(self._rb.end())

    # -- registration ------------------------------------------------------
    def add_schema(self, name: str, data: bytes, encoding: str = SCHEMA_ENCODING) -> int:
        sid = len(self._schemas) + 1
        schema = Schema(id=sid, name=name, encoding=encoding, data=data)
        self._schemas[sid] = schema
        schema.write(self._rb)
        self._pending.append(self._rb.end())
        return sid

    def add_channel(self, topic: str, schema_id: int, message_encoding: str = MESSAGE_ENCODING,
                    metadata: dict[str, str] | None = None) -> int:
        cid = len(self._channels) + 1
        channel = Channel(id=cid, topic=topic, message_encoding=message_encoding,
                          schema_id=schema_id, metadata=dict(metadata or {}))
        self._channels[cid] = channel
        channel.write(self._rb)
        self._pending.append(self._rb.end())
        return cid

    def add_json_channel(self, topic: str, schema: dict[str, Any]) -> int:
        """Register a JSON channel with its JSON schema (one schema each)."""
        name = schema.get("title", topic)
        sid = self.add_schema(name, json.dumps(schema, separators=(",", ":")).encode())
        return self.add_channel(topic, sid)

    # -- messages ----------------------------------------------------------
    def add_message(self, channel: int, log_time: int, publish_time: int, data: bytes,
                    sequence: int = 0) -> None:
        if self._pending:
            for rec in self._pending:
                self._records.append(rec)
                self._size += len(rec)
            self._pending.clear()
        if self._chunk_span and self._chunk_start >= 0 and log_time - self._chunk_start >= self._chunk_span:
            self._finish_chunk()
        idx = self._index[channel]
        idx.append(log_time)
        idx.append(self._size)
        rec = MESSAGE_HEAD.pack(5, _MSG_HEAD_LEN + len(data), channel, sequence & 0xFFFFFFFF,
                             log_time, publish_time) + data
        self._records.append(rec)
        self._size += len(rec)
        self._counts[channel] += 1
        if self._chunk_start < 0 or log_time < self._chunk_start:
            self._chunk_start = log_time
        if log_time > self._chunk_end:
            self._chunk_end = log_time
        if self._size >= self._chunk_size:
            self._finish_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._finish_chunk()
        offset = self._f.tell()
        Metadata(name=name, metadata={str(k): str(v) for k, v in data.items()}).write(self._rb)
        rec = self._rb.end()
        self._f.write(rec)
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=len(rec), name=name))
        self._metadata_count += 1

    def _finish_chunk(self) -> None:
        if not self._index:
            return
        body = b"".join(self._records)
        n_msgs = sum(len(v) for v in self._index.values()) // 2
        compressed = self._compress(body)
        chunk = Chunk(compression=self._compression, data=compressed,
                      message_start_time=self._chunk_start, message_end_time=self._chunk_end,
                      uncompressed_crc=zlib.crc32(body), uncompressed_size=len(body))
        f = self._f
        chunk_offset = f.tell()
        chunk.write(self._rb)
        chunk_rec = self._rb.end()
        f.write(chunk_rec)
        index_offsets: dict[int, int] = {}
        parts = []
        pos = chunk_offset + len(chunk_rec)
        for cid, flat in self._index.items():
            n = len(flat)
            rec = struct.pack(f"<BQHI{n}Q", Opcode.MESSAGE_INDEX, 6 + 8 * n, cid, 8 * n, *flat)
            index_offsets[cid] = pos
            pos += len(rec)
            parts.append(rec)
        index_rec = b"".join(parts)
        f.write(index_rec)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=self._chunk_start, message_end_time=self._chunk_end,
            chunk_start_offset=chunk_offset, chunk_length=len(chunk_rec),
            message_index_offsets=index_offsets, message_index_length=len(index_rec),
            compression=self._compression, compressed_size=len(compressed),
            uncompressed_size=len(body)))
        self.chunk_count += 1
        self.message_count += n_msgs
        if self.start_time < 0 or self._chunk_start < self.start_time:
            self.start_time = self._chunk_start
        self.end_time = max(self.end_time, self._chunk_end)
        self._records = []
        self._size = 0
        self._index = defaultdict(list)
        self._chunk_start = -1
        self._chunk_end = 0

    def flush(self, close_chunk: bool = True) -> None:
        """Close the current chunk (unless told not to) and hand everything
        written to the OS."""
        if close_chunk:
            self._finish_chunk()
        self._f.flush()

    @property
    def counts(self) -> dict[int, int]:
        """Messages added per channel id (written or pending)."""
        return dict(self._counts)

    @property
    def pending_messages(self) -> int:
        """Messages added but not yet in a written chunk."""
        return sum(len(v) for v in self._index.values()) // 2

    def finish(self) -> None:
        """Write the last chunk and the summary, and close the file."""
        if self._closed:
            return
        self._finish_chunk()
        f, rb = self._f, self._rb
        DataEnd(data_section_crc=0).write(rb)
        f.write(rb.end())
        summary_start = f.tell()
        groups: list[tuple[int, bytes]] = []

        def group(opcode: int, records: Iterable[Any]) -> None:
            for r in records:
                r.write(rb)
            data = rb.end()
            if data:
                groups.append((opcode, data))

        group(Opcode.SCHEMA, self._schemas.values())
        group(Opcode.CHANNEL, self._channels.values())
        group(Opcode.STATISTICS, [Statistics(
            message_count=self.message_count, schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0,
            metadata_count=self._metadata_count, chunk_count=self.chunk_count,
            message_start_time=max(self.start_time, 0), message_end_time=self.end_time,
            channel_message_counts=dict(self._counts))])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        pos = summary_start
        crc = 0
        offsets = []
        for opcode, data in groups:
            f.write(data)
            crc = zlib.crc32(data, crc)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=pos,
                                         group_length=len(data)))
            pos += len(data)
        summary_offset_start = pos
        for o in offsets:
            o.write(rb)
        data = rb.end()
        f.write(data)
        # The footer CRC covers the summary section and the footer's own fields.
        crc = zlib.crc32(data, crc)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start,
                                     summary_offset_start), crc)
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
               summary_crc=crc).write(rb)
        f.write(rb.end())
        f.write(MCAP_MAGIC)
        f.close()
        self._closed = True

    def close(self) -> None:
        """Close the file without a summary (what a crash leaves, minus the
        last chunk): for tests and emergencies."""
        if not self._closed:
            self._f.close()
            self._closed = True


def mcap_version() -> str:
    try:
        return importlib_metadata.version("mcap")
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


