"""MAVLink frames cut from raw bytes and decoded only as far as the ground station needs.

`FrameSplitter` cuts a TCP byte stream or UDP datagrams into frames whose CRC (with the message's CRC_EXTRA,
fastcrc's MCRF4XX as pymavlink and `autopilot.mavlink.fastpack` use) checks out; junk bytes and bad frames are
counted and dropped. `FrameDecoder` turns a frame into a genuine pymavlink message object: the first frame of
each message type goes through pymavlink's own decoder, later ones of the telemetry types the ground station
receives hundreds of times a second (`FAST_TYPES`) are unpacked with the class's `struct.Struct` straight into
an instance of the same class, with the same attributes (about a third of pymavlink's cost). Other types, and
every frame of a signed link, go through pymavlink.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mav

_crc: Callable[[bytes, int], int]
try:
    from fastcrc.crc16 import mcrf4xx as _crc
except ImportError:                        # pymavlink's pure-Python X.25 CRC then
    def _crc(data: bytes, crc: int = 0xFFFF) -> int:
        c = mav.x25crc()
        c.crc = crc
        c.accumulate(data)
        return c.crc

MAGIC_V2, MAGIC_V1 = 0xFD, 0xFE
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
_CRC_EXTRA = {msg_id: bytes([cls.crc_extra]) for msg_id, cls in mav.mavlink_map.items()}

# decoded by struct into the pymavlink class (no strings: char fields keep pymavlink's own handling)
FAST_TYPES = ("HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT", "SYS_STATUS",
              "EXTENDED_SYS_STATE", "SYSTEM_TIME", "DISTANCE_SENSOR", "MISSION_CURRENT", "VFR_HUD",
              "BATTERY_STATUS", "POSITION_TARGET_LOCAL_NED", "GPS_RAW_INT", "EKF_STATUS_REPORT", "SIMSTATE",
              "HOME_POSITION", "SIM_STATE", "COMMAND_ACK", "RAW_IMU", "SCALED_PRESSURE", "SERVO_OUTPUT_RAW")
FAST_IDS = frozenset(getattr(mav, f"MAVLINK_MSG_ID_{name}") for name in FAST_TYPES)


class Frame(NamedTuple):
    """One checked frame: header fields and the whole frame's bytes (payload as sent, zero bytes truncated)."""

    msg_id: int
    sysid: int
    compid: int
    seq: int
    header_len: int
    payload_len: int
    raw: bytes


class FrameSplitter:
    """Frames out of the bytes of one link. A TCP stream keeps a partial frame for the next `feed`; a UDP
    datagram (`feed(data, stream=False)`) holds whole frames only."""

    MAX_BUFFER = 1 << 20

    def __init__(self) -> None:
        self._buf = b""
        self.junk_bytes = 0          # bytes that started no frame
        self.bad_crc = 0             # frames whose CRC failed (a corrupted frame or a bad length byte)
        self.unknown = 0             # frames of message ids the dialect does not know (their CRC cannot be checked)

    def feed(self, data: bytes, stream: bool = True) -> list[Frame]:
        buf = self._buf + data if self._buf else data
        frames: list[Frame] = []
        i, n = 0, len(buf)
        while i < n:
            magic = buf[i]
            if magic == MAGIC_V2:
                if n - i < 10:
                    break
                plen, incompat = buf[i + 1], buf[i + 2]
                total = 12 + plen + (SIGNATURE_LEN if incompat & IFLAG_SIGNED else 0)
                if n - i < total:
                    break
                msg_id = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
                header_len, seq, sysid, compid = 10, buf[i + 4], buf[i + 5], buf[i + 6]
            elif magic == MAGIC_V1:
                if n - i < 6:
                    break
                plen = buf[i + 1]
                total = 8 + plen
                if n - i < total:
                    break
                msg_id, header_len, seq, sysid, compid = buf[i + 5], 6, buf[i + 2], buf[i + 3], buf[i + 4]
            else:
                j = _next_magic(buf, i + 1)
                self.junk_bytes += j - i
                i = j
                continue
            extra = _CRC_EXTRA.get(msg_id)
            end_crc = i + header_len + plen
            if extra is None:
                self.unknown += 1
                i += total
                continue
            crc = _crc(extra, _crc(buf[i + 1:end_crc], 0xFFFF))
            if crc != (buf[end_crc] | (buf[end_crc + 1] << 8)):
                self.bad_crc += 1          # resynchronise on the next magic byte
                j = _next_magic(buf, i + 1)
                self.junk_bytes += j - i - 1
                i = j
                continue
            frames.append(Frame(msg_id, sysid, compid, seq, header_len, plen, bytes(buf[i:i + total])))
            i += total
        rest = buf[i:] if i < n else b""
        if stream and len(rest) < self.MAX_BUFFER:
            self._buf = rest
        else:
            self.junk_bytes += len(rest)
            self._buf = b""
        return frames


def _next_magic(buf: bytes, start: int) -> int:
    a, b = buf.find(b"\xfd", start), buf.find(b"\xfe", start)
    if a < 0 and b < 0:
        return len(buf)
    return b if a < 0 else a if b < 0 else min(a, b)


class _FastType:
    """How one message type's payload becomes attribute values: its struct, the wire-order names, and where
    each array's values sit in the unpacked tuple."""

    __slots__ = ("cls", "unpacker", "size", "names", "arrays", "template")

    def __init__(self, cls: type[Any], template: dict[str, Any]) -> None:
        self.cls, self.unpacker = cls, cls.unpacker
        self.size = cls.unpacker.size
        self.names = tuple(cls.ordered_fieldnames)
        lengths = cls.lengths
        self.arrays: tuple[tuple[str, int, int], ...] | None = None
        if sum(lengths) != len(lengths):
            arrays, tip = [], 0
            for name, length in zip(self.names, lengths, strict=True):
                arrays.append((name, tip, length))
                tip += length
            self.arrays = tuple(arrays)
        self.template = {k: v for k, v in template.items() if k not in cls.fieldnames}


class FrameDecoder:
    """Frames -> pymavlink message objects for one link (see the module docstring)."""

    def __init__(self, mavlink: Any) -> None:
        self.mav = mavlink                   # the link's pymavlink MAVLink object (its signing state, if any)
        self._fast: dict[int, _FastType] = {}
        self.failures = 0

    def decode(self, frame: Frame) -> Any | None:
        """The message, or None (counted in `failures`) if pymavlink refuses the frame."""
        fast = self._fast.get(frame.msg_id)
        if fast is not None and self.mav.signing.secret_key is None:
            return self._fast_decode(fast, frame)
        try:
            msg = self.mav.decode(bytearray(frame.raw))
        except Exception:
            self.failures += 1
            return None
        if frame.msg_id in FAST_IDS and frame.msg_id not in self._fast and self.mav.signing.secret_key is None:
            self._fast[frame.msg_id] = _FastType(type(msg), msg.__dict__)
        return msg

    def _fast_decode(self, fast: _FastType, frame: Frame) -> Any:
        raw = frame.raw
        start = frame.header_len
        payload = raw[start:start + frame.payload_len]
        if len(payload) < fast.size:
            payload += bytes(fast.size - len(payload))
        values = fast.unpacker.unpack_from(payload)
        d = dict(fast.template)
        if fast.arrays is None:
            d.update(zip(fast.names, values, strict=True))
        else:
            for name, tip, length in fast.arrays:
                d[name] = values[tip] if length == 1 else list(values[tip:tip + length])
        header = object.__new__(mav.MAVLink_header)
        header.__dict__.update(mlen=frame.payload_len, seq=frame.seq, srcSystem=frame.sysid,
                               srcComponent=frame.compid, msgId=frame.msg_id,
                               incompat_flags=raw[2] if raw[0] == MAGIC_V2 else 0,
                               compat_flags=raw[3] if raw[0] == MAGIC_V2 else 0)
        d["_header"] = header
        d["_msgbuf"] = bytearray(raw)
        d["_payload"] = d["_msgbuf"][6:start + frame.payload_len]     # (what pymavlink keeps there)
        d["_crc"] = raw[start + frame.payload_len] | (raw[start + frame.payload_len + 1] << 8)
        msg: Any = object.__new__(fast.cls)
        msg.__dict__ = d
        return msg

