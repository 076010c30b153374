"""MAVLink 2 frames packed straight from field values, without building pymavlink message objects.

pymavlink's `m.send(m.attitude_encode(...))` builds a message object, a header object and a bytearray per
frame (about 15 us on the 2-core machine); telemetry streams send thousands of frames per second, so the
streamed messages are packed here with the message class's own `struct.Struct`, the same trailing-zero
truncation, sequence numbers, CRC (fastcrc's MCRF4XX, as pymavlink) and counters. Byte for byte the same
frames as pymavlink's (tests/test_mavlink_streams.py checks every streamed message). Signed links fall back to
pymavlink, which signs.
"""

from __future__ import annotations

import inspect
import struct
from collections.abc import Sequence
from operator import itemgetter

from pymavlink.dialects.v20 import ardupilotmega as mav

try:
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:                       # pymavlink's own (pure Python) X.25 CRC then
    _mcrf4xx = None

_HEADER = struct.Struct("<BBBBBBHB")      # len, incompat, compat, seq, sysid, compid, msgid low 16, msgid high 8


def _crc_py(data: bytes, crc: int = 0xFFFF) -> int:
    c = mav.x25crc()
    c.crc = crc
    c.accumulate(data)
    return c.crc


_crc = _mcrf4xx or _crc_py


class MessagePacker:
    """One message type: declared-order field values -> the wire-order payload, then a MAVLink 2 frame."""

    __slots__ = ("cls", "msg_id", "crc_extra", "n_args", "defaults", "plan", "struct", "simple", "in_order", "wire",
                 "header_tail")

    def __init__(self, cls: type[mav.MAVLink_message]) -> None:
        self.cls, self.msg_id = cls, cls.id
        self.crc_extra = bytes([cls.crc_extra])
        encode = getattr(mav.MAVLink, f"{cls.msgname.lower()}_encode")     # its defaults, e.g. mavlink_version
        params = list(inspect.signature(encode).parameters.values())[1:]
        self.n_args = len(params)
        self.defaults = [p.default for p in params]
        fieldtypes = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
        # per wire field: (index into the declared-order args, array length to expand or 0)
        self.plan = [(cls.fieldnames.index(name), lengths[name] if fieldtypes[name] != "char" else 0)
                     for name in cls.ordered_fieldnames]
        self.simple = all(n == 0 for _, n in self.plan)
        self.in_order = self.simple and [k for k, _ in self.plan] == list(range(self.n_args))   # pack(*args) as is
        self.wire = itemgetter(*[k for k, _ in self.plan]) if self.simple and self.n_args > 1 else None
        self.struct = cls.unpacker
        self.header_tail = (self.msg_id & 0xFFFF, self.msg_id >> 16)

    def complete(self, args: Sequence) -> Sequence:
        """`args` with the encode function's defaults for the fields left out."""
        return args if len(args) >= self.n_args else [*args, *self.defaults[len(args):]]

    def message(self, args: Sequence) -> mav.MAVLink_message:
        """What m.<name>_encode(*args) returns."""
        return self.cls(*self.complete(args))

    def payload(self, args: Sequence) -> bytes:
        if len(args) < self.n_args:
            args = self.complete(args)
        if self.in_order:
            return self.struct.pack(*args)
        if self.wire is not None:
            return self.struct.pack(*self.wire(args))
        flat: list = []
        for k, n in self.plan:
            if n:
                flat.extend(args[k][:n])
            else:
                flat.append(args[k])
        return self.struct.pack(*flat)

    def frame(self, m: mav.MAVLink, args: Sequence) -> bytes:
        """The frame pymavlink's m.send(cls(*args)) would write, advancing m's sequence and counters."""
        frame = self.frame_at(m.seq, m.srcSystem, m.srcComponent, args)
        m.seq = (m.seq + 1) % 256
        m.total_packets_sent += 1
        m.total_bytes_sent += len(frame)
        return frame

    def frame_at(self, seq: int, sysid: int, compid: int, args: Sequence) -> bytes:
        payload = self.payload(args)
        payload = payload.rstrip(b"\0") or payload[:1]           # MAVLink 2 trailing-zero truncation
        body = _HEADER.pack(len(payload), 0, 0, seq, sysid, compid, *self.header_tail) + payload
        return b"\xfd" + body + _crc(self.crc_extra, _crc(body, 0xFFFF)).to_bytes(2, "little")


_PACKERS: dict[type, MessagePacker] = {}


def packer_for(cls: type[mav.MAVLink_message]) -> MessagePacker:
    p = _PACKERS.get(cls)
    if p is None:
        p = _PACKERS[cls] = MessagePacker(cls)
    return p


def send_all(m: mav.MAVLink, messages: Sequence[tuple[type[mav.MAVLink_message], Sequence]]) -> None:
    """send_fields for each (class, field values) in order, the frames written one after another."""
    if m.signing.sign_outgoing or m.send_callback is not None:
        for cls, args in messages:
            m.send(packer_for(cls).message(args))
        return
    seq, sysid, compid, get = m.seq, m.srcSystem, m.srcComponent, _PACKERS.get
    frames = []
    header, crc = _HEADER.pack, _crc
    for cls, args in messages:                 # MessagePacker.frame_at, inlined: this loop is the hot path
        p = get(cls) or packer_for(cls)
        if len(args) < p.n_args:
            args = p.complete(args)
        if p.in_order:
            payload = p.struct.pack(*args)
        elif p.wire is not None:
            payload = p.struct.pack(*p.wire(args))
        else:
            payload = p.payload(args)
        payload = payload.rstrip(b"\0") or payload[:1]
        body = header(len(payload), 0, 0, seq, sysid, compid, *p.header_tail) + payload
        frames.append(b"\xfd" + body + crc(p.crc_extra, crc(body, 0xFFFF)).to_bytes(2, "little"))
        seq = (seq + 1) & 0xFF
    m.seq = seq
    m.total_packets_sent += len(frames)
    m.total_bytes_sent += sum(map(len, frames))
    write_frames = getattr(m.file, "write_frames", None)
    if write_frames is not None:
        write_frames(frames)
    else:
        for f in frames:
            m.file.write(f)


def send_fields(m: mav.MAVLink, cls: type[mav.MAVLink_message], args: Sequence) -> None:
    """m.send(cls(*args)), packed directly unless m signs its frames (then through pymavlink, which signs)."""
    p = packer_for(cls)
    if m.signing.sign_outgoing or m.send_callback is not None:
        m.send(p.message(args))
        return
    m.file.write(p.frame(m, args))


__all__ = ["MessagePacker", "packer_for", "send_all", "send_fields"]
