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

from pymavlink.dialects.v20 import ardupilotmega as mav

try:
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:                       # pymavlink's own (pure Python) X.25 CRC then
    _mcrf4xx = None

_HEADER = struct.Struct("<BBBBBBHB")      # len, incompat, compat, seq, sysid, compid, msgid low 16, msgid high 8


def _crc(data: bytes) -> int:
    if _mcrf4xx is not None:
        return _mcrf4xx(data, 0xFFFF)
    return mav.x25crc(data).crc


class MessagePacker:
    """One message type: declared-order field values -> the wire-order payload, then a MAVLink 2 frame."""

    __slots__ = ("cls", "msg_id", "crc_extra", "n_args", "defaults", "plan", "struct", "simple")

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
        self.struct = cls.unpacker

    def complete(self, args: Sequence) -> Sequence:
        """`args` with the encode function's defaults for the fields left out."""
        return args if len(args) >= self.n_args else [*args, *self.defaults[len(args):]]

    def message(self, args: Sequence) -> mav.MAVLink_message:
        """What m.<name>_encode(*args) returns."""
        return self.cls(*self.complete(args))

    def payload(self, args: Sequence) -> bytes:
        args = self.complete(args)
        if self.simple:
            return self.struct.pack(*[args[k] for k, _ in self.plan])
        flat: list = []
        for k, n in self.plan:
            if n:
                flat.extend(args[k][:n])
            else:
                flat.append(args[k])
        return self.struct.pack(*flat)

    def frame(self, m: mav.MAVLink, args: Sequence) -> bytes:
        """The frame pymavlink's m.send(cls(*args)) would write, advancing m's sequence and counters."""
        payload = self.payload(args)
        payload = payload.rstrip(b"\0") or payload[:1]           # MAVLink 2 trailing-zero truncation
        mid = self.msg_id
        body = _HEADER.pack(len(payload), 0, 0, m.seq, m.srcSystem, m.srcComponent, mid & 0xFFFF, mid >> 16) + payload
        crc = _crc(body + self.crc_extra)
        frame = b"\xfd" + body + crc.to_bytes(2, "little")
        m.seq = (m.seq + 1) % 256
        m.total_packets_sent += 1
        m.total_bytes_sent += len(frame)
        return frame


_PACKERS: dict[type, MessagePacker] = {}


def packer_for(cls: type[mav.MAVLink_message]) -> MessagePacker:
    p = _PACKERS.get(cls)
    if p is None:
        p = _PACKERS[cls] = MessagePacker(cls)
    return p


def send_fields(m: mav.MAVLink, cls: type[mav.MAVLink_message], args: Sequence) -> None:
    """m.send(cls(*args)), packed directly unless m signs its frames (then through pymavlink, which signs)."""
    p = packer_for(cls)
    if m.signing.sign_outgoing or m.send_callback is not None:
        m.send(p.message(args))
        return
    m.file.write(p.frame(m, args))


__all__ = ["MessagePacker", "packer_for", "send_fields"]
