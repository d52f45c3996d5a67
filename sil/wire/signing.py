"""MAVLink 2 message signing on a :class:`sil.wire.link.Link`: who may talk
to a link is whoever holds its 32-byte secret key.

The format is the MAVLink 2 one (the same bytes pymavlink, MAVProxy,
QGroundControl and ArduPilot produce and check): a signed frame has the
``MAVLINK_IFLAG_SIGNED`` incompat flag set (covered by the CRC) and 13 bytes
after the CRC::

    link_id (1) | timestamp (6, little endian, 10 us units since 2015-01-01 UTC)
                | signature (6) = first 6 bytes of SHA-256(key + frame up to the timestamp)

:class:`Signing` signs the frames a link sends (:meth:`Signing.sign`) and
judges the frames it receives (:meth:`Signing.check`), as the spec's
"Accepting signed packets" section suggests:

* a frame with a good signature whose timestamp is newer than the last one
  of its stream (link id, system id, component id) is accepted; a new
  stream is accepted if its timestamp is at most :data:`NEW_STREAM_WINDOW`
  (one minute) behind our own clock, so a frame recorded earlier and played
  back later is refused;
* a frame whose signature does not match (another key, a changed byte) is
  refused (``BAD``), and so is a replay (``REPLAYED``); a refused frame
  never moves a stream's timestamp (pymavlink moves it before checking the
  signature, which lets one forged frame with a far-future timestamp lock
  a real sender out);
* an unsigned frame is refused (``UNSIGNED``) unless its message id is in
  :attr:`Signing.unsigned_ok`: by default only RADIO_STATUS, which radios
  inject without a key (the spec's example). HEARTBEAT is *not* accepted
  unsigned: on qpsil's ground link a heartbeat keeps the ground-link
  failsafe quiet and makes the sender a telemetry peer, so an unsigned one
  is a stranger's.

Our clock (:attr:`Signing.timestamp`) starts at the wall clock, increases
by at least one per frame sent, and follows the newest good timestamp
received, as the spec asks.

Key files (:func:`load_key`): 64 hex digits (the raw key, as ArduPilot
stores it), 32 raw bytes, or else a passphrase on the first line, hashed
with SHA-256 as MAVProxy's ``signing setup``, QGroundControl and Mission
Planner do. A key file others may read is refused (as ssh does), since
whoever reads it can fly the vehicle.
"""

from __future__ import annotations

import hashlib
import os
import stat
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

from fastcrc.crc16 import mcrf4xx as _crc16

from kernel.dialect import mavlink
from kernel.errors import ConfigError

from .codec import V1_MAGIC, V2_MAGIC, V2_SIGNED

KEY_LEN = 32
SIGNATURE_LEN = 13
EPOCH_2015 = 1420070400  # 2015-01-01T00:00:00Z, the signing timestamp's origin (Unix s)
TICKS_PER_S = 100_000  # the timestamp counts 10 us
NEW_STREAM_WINDOW = 60 * TICKS_PER_S  # a new stream may be this far behind our clock (1 min)

# check() verdicts
OK = 0
UNSIGNED = 1  # no signature, and not a message allowed without one
BAD = 2  # the signature does not match: another key, or a changed byte
REPLAYED = 3  # a good signature on an old timestamp: a replay (or a clock gone back)
UNSIGNED_OK = 4  # no signature, but a message the spec lets through unsigned

_TS = struct.Struct("<Q")
_CRC_EXTRA = {mid: cls.crc_extra for mid, cls in mavlink.mavlink_map.items()}


def wall_timestamp(now: float | None = None) -> int:
    """The signing timestamp of Unix time ``now`` (default: the wall clock)."""
    t = time.time() if now is None else now
    return max(0, int((t - EPOCH_2015) * TICKS_PER_S))


@dataclass
class SigningStats:
    """What :meth:`Signing.check` decided, frame by frame, since the start."""

    signed_ok: int = 0
    unsigned_dropped: int = 0
    unsigned_allowed: int = 0
    bad_signature: int = 0
    replayed: int = 0


class Signing:
    """Sign what a link sends and judge what it receives with one key.

    ``key`` is the 32-byte secret; ``link_id`` the id stamped on our frames
    (one per link of a system); ``unsigned_ok`` the message ids accepted
    without a signature (default RADIO_STATUS only).
    """

    def __init__(self, key: bytes, *, link_id: int = 0,
                 unsigned_ok: Iterable[int] = (mavlink.MAVLINK_MSG_ID_RADIO_STATUS,),
                 timestamp: int | None = None) -> None:
        if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_LEN:
            raise ConfigError(f"a MAVLink signing key is {KEY_LEN} bytes, got "
                              f"{len(key) if isinstance(key, (bytes, bytearray)) else type(key).__name__}")
        if not 0 <= link_id <= 255:
            raise ConfigError(f"signing link id {link_id} outside 0..255")
        self.key = bytes(key)
        self.link_id = link_id
        self.unsigned_ok = frozenset(unsigned_ok)
        self.timestamp = wall_timestamp() if timestamp is None else int(timestamp)
        self.streams: dict[tuple[int, int, int], int] = {}  # (link id, system, component) -> last timestamp
        self.stats = SigningStats()
        self._tail = bytes([link_id])

    # -- sending ---------------------------------------------------------
    def sign(self, frame: bytes) -> bytes:
        """The signed form of one unsigned MAVLink 2 frame (header, payload,
        CRC): the signed flag set, the CRC recomputed over it, the link id,
        timestamp and signature appended. A frame already signed, or a
        MAVLink 1 frame (which cannot be signed), is returned unchanged."""
        if frame[0] != V2_MAGIC or frame[2] & V2_SIGNED:
            return frame
        plen = frame[1]
        end = 10 + plen
        msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        body = bytearray(frame[:end])
        body[2] |= V2_SIGNED
        crc = _crc16(bytes(body[1:]) + bytes([_CRC_EXTRA.get(msgid, 0)]))
        ts = max(self.timestamp + 1, wall_timestamp())
        self.timestamp = ts
        body += crc.to_bytes(2, "little")
        body += self._tail
        body += _TS.pack(ts)[:6]
        body += hashlib.sha256(self.key + body).digest()[:6]
        return bytes(body)

    # -- receiving -------------------------------------------------------
    def check(self, data: bytes, i: int, flen: int, msgid: int) -> int:
        """The verdict on the frame at ``data[i:i + flen]`` (as
        :func:`sil.wire.codec.split_frames` delimits it, signature included):
        :data:`OK`, :data:`UNSIGNED_OK`, :data:`UNSIGNED`, :data:`BAD` or
        :data:`REPLAYED`. Only OK and UNSIGNED_OK frames may be decoded."""
        st = self.stats
        magic = data[i]
        if magic == V1_MAGIC or not data[i + 2] & V2_SIGNED:
            if msgid in self.unsigned_ok:
                st.unsigned_allowed += 1
                return UNSIGNED_OK
            st.unsigned_dropped += 1
            return UNSIGNED
        end = i + flen
        if flen < 12 + SIGNATURE_LEN:
            st.bad_signature += 1
            return BAD
        signed_part = data[i:end - 6]
        if hashlib.sha256(self.key + signed_part).digest()[:6] != data[end - 6:end]:
            st.bad_signature += 1
            return BAD
        ts = int.from_bytes(data[end - 12:end - 6], "little")
        stream = (data[end - 13], data[i + 5], data[i + 6])
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                st.replayed += 1
                return REPLAYED
        elif ts + NEW_STREAM_WINDOW < max(self.timestamp, wall_timestamp()):
            st.replayed += 1
            return REPLAYED
        self.streams[stream] = ts
        if ts > self.timestamp:
            self.timestamp = ts
        st.signed_ok += 1
        return OK


# -- keys ------------------------------------------------------------------------


def key_from_text(text: str) -> bytes:
    """The 32-byte key a key file's text stands for: 64 hex digits are the
    key itself; anything else is a passphrase, SHA-256 hashed (MAVProxy's
    ``signing setup PASSPHRASE``, QGroundControl and Mission Planner)."""
    line = text.strip().splitlines()[0].strip() if text.strip() else ""
    if not line:
        raise ConfigError("the signing key file is empty")
    if len(line) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(line)
        except ValueError:
            pass
    return hashlib.sha256(line.encode("utf-8")).digest()


def load_key(path: str | os.PathLike[str], *, what: str = "--signing-key") -> bytes:
    """Read a signing key file (see the module doc); ConfigError naming the
    option and the file if it cannot be used."""
    p = Path(path)
    try:
        info = p.stat()
        if not stat.S_ISREG(info.st_mode):
            raise ConfigError(f"{what} {p}: not a regular file")
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{what} {p}: cannot read: {exc.strerror or exc}") from None
    if info.st_mode & 0o077:
        raise ConfigError(f"{what} {p}: readable by others (mode {stat.S_IMODE(info.st_mode):04o}); "
                          f"whoever reads it can fly the vehicle: chmod 600 {p}")
    if len(raw) == KEY_LEN and not _is_text(raw):
        return raw
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{what} {p}: neither {KEY_LEN} raw bytes, 64 hex digits nor a UTF-8 "
                          f"passphrase") from None
    try:
        return key_from_text(text)
    except ConfigError as exc:
        raise ConfigError(f"{what} {p}: {exc}") from None


def write_key(path: str | os.PathLike[str], key: bytes) -> Path:
    """Write ``key`` as 64 hex digits to a new file only its owner may read."""
    p = Path(path)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, (key.hex() + "\n").encode())
    finally:
        os.close(fd)
    return p


def _is_text(raw: bytes) -> bool:
    try:
        raw.decode("ascii")
    except UnicodeDecodeError:
        return False
    return all(32 <= b < 127 or b in (9, 10, 13) for b in raw)


__all__ = ["KEY_LEN", "SIGNATURE_LEN", "NEW_STREAM_WINDOW", "OK", "UNSIGNED", "BAD", "REPLAYED",
           "UNSIGNED_OK", "Signing", "SigningStats", "wall_timestamp", "key_from_text", "load_key",
           "write_key"]
