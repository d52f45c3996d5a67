"""The MAVLink 2 wire format, written once: how a datagram splits into
frames (:func:`split_frames`), where each field of a message sits in its
payload (:func:`field_layout`), and the struct-level codec of one message
type (:class:`FrameCodec`).

The link (:mod:`sil.wire.link`, decoding for the processes) and the log's
record encoder (:mod:`sil.log.records`) both split with
:func:`split_frames` and check and unpack payloads with
:meth:`FrameCodec.unpack`, so they agree on what is a frame, what is
garbage, what is cut short and what a payload holds.
"""

from __future__ import annotations

import struct
from operator import itemgetter
from typing import Any, Callable, Iterator, NamedTuple

from fastcrc.crc16 import mcrf4xx as _crc16

from kernel.dialect import Message, mavlink

V2_MAGIC = 0xFD
V1_MAGIC = 0xFE
V2_SIGNED = 0x01  # incompat flag: a 13-byte signature follows the CRC
V2_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, id (low 16, high 8)
_V2_BYTE = bytes([V2_MAGIC])
_V1_BYTE = bytes([V1_MAGIC])


def split_frames(data: bytes, bad: Callable[[str], None]) -> Iterator[tuple[int, int, int]]:
    """``(start, length, msgid)`` of each frame in one datagram, in order.

    A frame is a MAVLink 2 (0xFD) or 1 (0xFE) header and the length it
    announces (signature included); its CRC and payload are the decoder's
    to check. Bytes before a start byte are reported to ``bad`` as garbage
    and skipped; a header or frame cut short by the end of the datagram is
    reported and ends it. ``bad`` is called at the point of the datagram
    where the problem is, so it interleaves with the caller's own reports.
    """
    n = len(data)
    i = 0
    while i < n:
        magic = data[i]
        if magic == V2_MAGIC:
            if n - i < 12:
                bad(f"MAVLink 2 header cut short ({n - i} bytes)")
                return
            flen = 12 + data[i + 1] + (13 if data[i + 2] & V2_SIGNED else 0)
            msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        elif magic == V1_MAGIC:
            if n - i < 8:
                bad(f"MAVLink 1 header cut short ({n - i} bytes)")
                return
            flen = 8 + data[i + 1]
            msgid = data[i + 5]
        else:
            j = data.find(_V2_BYTE, i + 1)
            k = data.find(_V1_BYTE, i + 1, j if j >= 0 else n)
            j = k if k >= 0 else (j if j >= 0 else n)
            bad(f"{j - i} bytes of garbage before a frame")
            i = j
            continue
        if i + flen > n:
            bad(f"frame cut short: {n - i} of {flen} bytes")
            return
        yield i, flen, msgid
        i += flen


class Field(NamedTuple):
    """Where one field of a message sits in its payload's ``struct`` tuple."""

    name: str
    kind: str  # "i" integer, "f" float32, "d" double, "s" string
    ctype: str  # the MAVLink type ("uint16_t", "float", "char", ...)
    first: int  # index of its first item in the payload's struct tuple
    count: int  # struct items (1 for scalars and strings)
    is_array: bool
    length: int  # array length, or the string's maximum length


_LAYOUTS: dict[type, tuple[Field, ...]] = {}


def field_layout(cls: type[Message]) -> tuple[Field, ...]:
    """The fields of a message class in constructor (``to_dict()``) order,
    located in the struct tuple of its payload (which is in wire order,
    largest type first). Cached per class."""
    got = _LAYOUTS.get(cls)
    if got is not None:
        return got
    starts = [0]
    for n in cls.lengths:
        starts.append(starts[-1] + n)
    fields = []
    for i, name in enumerate(cls.fieldnames):
        w = cls.orders[i]
        ctype = cls.fieldtypes[i]
        count = cls.lengths[w]
        kind = {"char": "s", "float": "f", "double": "d"}.get(ctype, "i")
        # pymavlink treats an array of length 1 as a scalar; so do we.
        is_array = count > 1 and kind != "s"
        length = max(cls.array_lengths[w], 1)
        fields.append(Field(name, kind, ctype, starts[w], count if is_array else 1, is_array, length))
    _LAYOUTS[cls] = got = tuple(fields)
    return got



class FrameCodec:
    """Struct-level MAVLink 2 codec of one message type: the hot path.

    pymavlink builds a header object, a bytearray and a CRC object per frame
    it packs and a list, a header and a message per frame it decodes; at a
    few thousand lockstep steps per second that is most of the budget. This
    codec packs and unpacks with the message class's own ``struct`` and
    checks the CRC with ``fastcrc`` (the C CRC pymavlink itself uses), so
    its frames are byte-identical to ``msg.pack(mav)`` and its decoded
    messages equal ``mav.decode(frame)``; it is about 4x faster each way.

    Unsigned MAVLink 2 frames only: :class:`Link` falls back to pymavlink for
    signed or MAVLink 1 frames.
    """

    __slots__ = ("msg_cls", "msg_id", "crc_extra", "size", "_struct", "_runs", "_slices",
                 "_crc_byte", "_identity", "_scalar_identity", "_getter")

    def __init__(self, msg_cls: type[Message]) -> None:
        self.msg_cls = msg_cls
        self.msg_id: int = msg_cls.id
        self.crc_extra: int = msg_cls.crc_extra
        self._struct: struct.Struct = msg_cls.unpacker
        self.size: int = self._struct.size
        self._crc_byte = bytes([self.crc_extra])
        names = list(msg_cls.fieldnames)
        orders = list(msg_cls.orders)  # constructor index -> wire index
        lengths = list(msg_cls.lengths)  # wire index -> struct items (char[N] is one)
        # Packing plan: the constructor arguments in wire order (largest type
        # first) as runs (start, stop, is_array): consecutive scalars are one
        # slice, an array is spliced in whole. Strings are scalars to struct.
        wire_order = [names.index(n) for n in msg_cls.ordered_fieldnames]
        runs: list[list[Any]] = []
        for i in wire_order:
            is_array = lengths[orders[i]] > 1
            if runs and not is_array and not runs[-1][2] and runs[-1][1] == i:
                runs[-1][1] = i + 1
            else:
                runs.append([i, i + 1, is_array])
        self._runs = tuple((a, b, arr) for a, b, arr in runs)
        self._identity = self._runs == ((0, len(names), False),) and "char" not in msg_cls.fieldtypes
        # Per constructor argument: (first struct item, items, is a string).
        self._slices = tuple((f.first, f.count, f.kind == "s") for f in field_layout(msg_cls))
        # Decoding plan: a message of scalars only takes its constructor
        # arguments straight from the struct tuple (reordered if need be).
        scalars = all(n_items == 1 and not is_char for _, n_items, is_char in self._slices)
        positions = [pos for pos, _, _ in self._slices]
        self._scalar_identity = scalars and positions == list(range(len(positions)))
        self._getter = (itemgetter(*positions) if scalars and not self._scalar_identity
                        and len(positions) > 1 else None)

    def payload(self, *args: Any) -> bytes:
        """Pack constructor-order arguments (arrays as sequences) into a
        MAVLink 2 payload, trailing zero bytes stripped as the spec says."""
        if self._identity:
            data = self._struct.pack(*args)
        else:
            flat: list[Any] = []
            for start, stop, is_array in self._runs:
                if is_array:
                    flat.extend(args[start])
                else:
                    flat.extend(args[start:stop])
            try:
                data = self._struct.pack(*flat)
            except struct.error:  # a str for a char field: what pymavlink accepts too
                data = self._struct.pack(*[v.encode() if isinstance(v, str) else v for v in flat])
        stripped = data.rstrip(b"\x00")
        return stripped if stripped else data[:1]

    def frame(self, payload: bytes, seq: int, system_id: int, component_id: int) -> bytes:
        """A whole MAVLink 2 frame (header, payload, CRC) around ``payload``."""
        msg_id = self.msg_id
        head = V2_HEADER.pack(V2_MAGIC, len(payload), 0, 0, seq, system_id, component_id,
                               msg_id & 0xFFFF, msg_id >> 16)
        body = head + payload
        return body + _crc16(body[1:] + self._crc_byte).to_bytes(2, "little")

    def decode(self, frame: bytes) -> Message:
        """Decode one unsigned MAVLink 2 frame of this type.

        Raises ``ValueError`` naming the problem for a wrong id, a length
        that disagrees with the header, or a bad CRC.
        """
        n = len(frame)
        if n < 12 or frame[0] != V2_MAGIC:
            raise ValueError(f"not a MAVLink 2 frame ({n} bytes)")
        plen = frame[1]
        if frame[2] & V2_SIGNED:
            raise ValueError("signed frame: use the pymavlink decoder")
        if n != 12 + plen:
            raise ValueError(f"frame length {n} disagrees with payload length {plen}")
        msg_id = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        if msg_id != self.msg_id:
            raise ValueError(f"message id {msg_id} is not {self.msg_cls.msgname}")
        return self.decode_split(frame)

    def unpack(self, data: bytes, i: int = 0) -> tuple:
        """The payload of the frame of this type at ``data[i:]`` (MAVLink 2
        or 1, as :func:`split_frames` delimited it) as its ``struct`` tuple
        in wire order, after checking the CRC (``ValueError`` if bad).
        MAVLink 2's stripped trailing zeros are restored; extension bytes
        this dialect lacks are dropped. The frame's id is the caller's to
        have checked (it picked this codec)."""
        head = 10 if data[i] == V2_MAGIC else 6
        plen = data[i + 1]
        end = i + head + plen
        crc = data[end] | (data[end + 1] << 8)
        want = _crc16(data[i + 1 : end] + self._crc_byte)
        if crc != want:
            raise ValueError(
                f"invalid MAVLink CRC in msgID {self.msg_id} 0x{crc:04x} should be 0x{want:04x}"
            )
        size = self.size
        payload = data[i + head : end]
        if plen < size:
            payload = payload + bytes(size - plen)
        elif plen > size:
            payload = payload[:size]  # extension fields this dialect lacks
        return self._struct.unpack(payload)

    def decode_split(self, frame: bytes) -> Message:
        """:meth:`decode` for a frame :func:`split_frames` has already
        delimited and whose id and flags were checked: only the CRC is left
        to check (``ValueError`` if bad)."""
        t = self.unpack(frame)
        plen = frame[1]
        msg = self._message(t)
        msg._header = mavlink.MAVLink_header(
            self.msg_id, frame[2], frame[3], plen, frame[4], frame[5], frame[6]
        )
        msg._msgbuf = bytearray(frame)
        msg._payload = frame[10 : 10 + plen]
        msg._crc = frame[10 + plen] | (frame[11 + plen] << 8)
        return msg

    def through(self, *args: Any) -> Message:
        """The message a receiver decodes from ``msg_cls(*args)`` sent on the
        wire: the payload's rounding (float32 fields, integer types), with no
        frame around it (its header and CRC change no value). An exchange
        inside one process that must carry the wire's quantisation uses it
        (:mod:`qpsil.batchsil`)."""
        data = self.payload(*args)
        size = self.size
        if len(data) < size:
            data = data + bytes(size - len(data))
        return self._message(self._struct.unpack(data))

    def _message(self, t: tuple) -> Message:
        """The message of a payload's ``struct`` tuple (wire order)."""
        getter = self._getter
        if getter is not None:  # scalars only: one C call
            return self.msg_cls(*getter(t))
        if self._scalar_identity:
            return self.msg_cls(*t)
        args: list[Any] = []
        for pos, n_items, is_char in self._slices:
            if n_items > 1:
                args.append(list(t[pos : pos + n_items]))
            elif is_char:
                args.append(t[pos].rstrip(b"\x00"))
            else:
                args.append(t[pos])
        return self.msg_cls(*args)


__all__ = ["V1_MAGIC", "V2_MAGIC", "V2_SIGNED", "V2_HEADER", "split_frames", "Field", "field_layout",
           "FrameCodec"]
