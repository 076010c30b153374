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
import re
import struct
from collections.abc import Callable, Sequence
from operator import itemgetter

from pymavlink.dialects.v20 import ardupilotmega as mav

_mcrf4xx: Callable[[bytes, int], int] | None
try:
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:                       # pymavlink's own (pure Python) X.25 CRC then
    _mcrf4xx = None

_HEADER = struct.Struct("<BBBBBBHB")      # len, incompat, compat, seq, sysid, compid, msgid low 16, msgid high 8


def _zero(value: object) -> bool:
    """Packs to zero bytes only: 0, 0.0, b"", or a sequence of zeros."""
    if isinstance(value, (int, float)):
        return value == 0
    if isinstance(value, (bytes, str)):
        return not value
    if isinstance(value, (list, tuple)):
        return all(v == 0 for v in value)
    return False


def _crc_py(data: bytes, crc: int = 0xFFFF) -> int:
    c = mav.x25crc()
    c.crc = crc
    c.accumulate(data)
    return c.crc


_crc: Callable[[bytes, int], int] = _mcrf4xx if _mcrf4xx is not None else _crc_py


class MessagePacker:
    """One message type: declared-order field values -> the wire-order payload, then a MAVLink 2 frame."""

    __slots__ = ("cls", "msg_id", "crc_extra", "n_args", "defaults", "plan", "tokens", "header_tail", "by_count")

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
        self.tokens = re.findall(r"\d*[a-zA-Z?]", cls.unpacker.format.lstrip("<"))   # one struct code per wire field
        if len(self.tokens) != len(self.plan):
            raise ValueError(f"{cls.msgname}: cannot split its struct format {cls.unpacker.format!r} by field")
        self.header_tail = (self.msg_id & 0xFFFF, self.msg_id >> 16)
        self.by_count: dict[int, Callable[[Sequence], bytes]] = {}

    def complete(self, args: Sequence) -> Sequence:
        """`args` with the encode function's defaults for the fields left out."""
        return args if len(args) >= self.n_args else [*args, *self.defaults[len(args):]]

    def message(self, args: Sequence) -> mav.MAVLink_message:
        """What m.<name>_encode(*args) returns."""
        return self.cls(*self.complete(args))

    def payload_fn(self, n_given: int) -> Callable[[Sequence], bytes]:
        """The function packing `n_given` declared-order values into the (untruncated) payload. When the fields
        left out are the last ones on the wire (MAVLink 2 extensions) and default to zero, only the given ones
        are packed: the zeros would be cut off by the trailing-zero truncation anyway."""
        fn = self.by_count.get(n_given)
        if fn is None:
            fn = self.by_count[n_given] = self._make_payload_fn(n_given)
        return fn

    def _make_payload_fn(self, n_given: int) -> Callable[[Sequence], bytes]:
        omitted = list(range(n_given, self.n_args))
        plan, tokens = self.plan, self.tokens
        tail = sorted(k for k, _ in plan[len(plan) - len(omitted):]) if omitted else []
        if omitted and len(omitted) < len(plan) and tail == omitted and all(_zero(self.defaults[k]) for k in omitted):
            plan, tokens, complete = plan[:len(plan) - len(omitted)], tokens[:len(plan) - len(omitted)], None
        else:
            complete = self.complete if omitted else None
        packer = struct.Struct("<" + "".join(tokens))
        order = [k for k, _ in plan]
        if any(n for _, n in plan):                            # numeric arrays: flattened
            def pack(args: Sequence) -> bytes:
                flat: list = []
                for k, n in plan:
                    if n:
                        flat.extend(args[k][:n])
                    else:
                        flat.append(args[k])
                return packer.pack(*flat)
        elif order == list(range(len(order))):
            def pack(args: Sequence) -> bytes:
                return packer.pack(*args)
        else:
            wire = itemgetter(*order)
            def pack(args: Sequence) -> bytes:
                return packer.pack(*wire(args)) if len(order) > 1 else packer.pack(args[order[0]])
        if complete is None:
            return pack
        return lambda args: pack(complete(args))

    def payload(self, args: Sequence) -> bytes:
        return self.payload_fn(len(args))(args)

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


def packs_directly(m: mav.MAVLink) -> bool:
    """Are m's frames packed here? Not when m signs them or has a send_callback: then pymavlink sends them."""
    return not (m.signing.sign_outgoing or m.send_callback is not None)


def send_all(m: mav.MAVLink, messages: Sequence[tuple[type[mav.MAVLink_message], Sequence]]) -> None:
    """send_fields for each (class, field values) in order, the frames written one after another."""
    if not packs_directly(m):
        for cls, args in messages:
            m.send(packer_for(cls).message(args))
        return
    seq, sysid, compid, get = m.seq, m.srcSystem, m.srcComponent, _PACKERS.get
    frames = []
    header, crc = _HEADER.pack, _crc
    for cls, args in messages:                 # MessagePacker.frame_at, inlined: this loop is the hot path
        p = get(cls) or packer_for(cls)
        payload = (p.by_count.get(len(args)) or p.payload_fn(len(args)))(args)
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
    if not packs_directly(m):
        m.send(p.message(args))
        return
    m.file.write(p.frame(m, args))


__all__ = ["MessagePacker", "packer_for", "packs_directly", "send_all", "send_fields"]
