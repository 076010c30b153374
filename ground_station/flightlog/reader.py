"""Reading flight logs: finished or truncated MCAP files, and recovery of truncated ones.

A writer that dies before ``finish()`` leaves a file without summary or footer; it has no index. Its
complete chunks are still readable in file order, which is what :func:`recover` and the streaming
fallback of :class:`FlightLog` rely on.

Every read is bounded, whatever the file claims: a record larger than :data:`MAX_RECORD_BYTES`, a chunk
that declares more than :data:`MAX_CHUNK_BYTES` uncompressed (checked before decompressing, and the
decompressor's output is capped at what the chunk declares), a summary section larger than
:data:`MAX_SUMMARY_BYTES`, or more than :data:`MAX_DEFINITION_BYTES` of schemas, channels and metadata
give a one-line :class:`LogError` naming the file and the reason. Messages are streamed a chunk at a time
(finished files through their chunk indexes, unfinished ones in file order); at most
:data:`ORDER_WINDOW_BYTES` of them are held to put overlapping chunks in log-time order.
"""

from __future__ import annotations

import bisect
import io
import json
import struct
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import IO, Any

from mcap.data_stream import ReadDataStream
from mcap.records import (
    Attachment,
    Channel,
    ChunkIndex,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
)
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

MCAP_MAGIC = b"\x89MCAP0\r\n"

#: Largest uncompressed chunk read (the writer's chunks are about 1 MiB).
MAX_CHUNK_BYTES = 64 * 2**20
#: Largest record read whole (a compressed chunk, schema, channel, metadata, attachment).
MAX_RECORD_BYTES = MAX_CHUNK_BYTES + 2**20
#: Largest summary section (chunk indexes, statistics, ...) read at open.
MAX_SUMMARY_BYTES = 64 * 2**20
#: Most bytes of schemas, channels and metadata records kept for one file.
MAX_DEFINITION_BYTES = 64 * 2**20
#: Most message bytes held to merge overlapping chunks into log-time order; past it, the oldest go out.
ORDER_WINDOW_BYTES = 64 * 2**20
#: What one held message costs in Python besides its data, for that budget.
_MESSAGE_OVERHEAD = 300

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F

_REC = struct.Struct("<BQ")                 # opcode, record length
_MSG = struct.Struct("<BQHIQQ")             # opcode, length, channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<QQQII")       # start, end, uncompressed size, crc, compression length
_FOOTER_LEN = 8 + 8 + 4


class LogError(Exception):
    """A flight log that cannot be used; the message names the file and the reason."""

    user_error = True      # swarm_cli prints it as one line, exit 2

    def __init__(self, path: str | Path, reason: str):
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


class _Damage(Exception):
    """The file ends early or is corrupt from here on (a reader of unfinished logs stops quietly)."""


def _mib(n: int) -> str:
    return f"{n / 2**20:.1f} MiB"


def check_mcap(path: str | Path) -> Path:
    """Return ``path`` as a Path if it is an existing file starting with the MCAP magic."""
    p = Path(path)
    if not p.exists():
        raise LogError(p, "file does not exist")
    if not p.is_file():
        raise LogError(p, "not a regular file")
    with open(p, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        what = "empty file" if not head else "bad magic bytes"
        raise LogError(p, f"not an MCAP file ({what})")
    return p


def best_compression() -> CompressionType:
    """zstd if the zstandard module is importable by mcap, else lz4, else none."""
    from mcap import writer as mw

    if getattr(mw, "zstandard", None) is not None:
        return CompressionType.ZSTD
    if getattr(mw, "lz4", None) is not None:
        return CompressionType.LZ4
    return CompressionType.NONE


def _parse(cls: Any, body: bytes, what: str) -> Any:
    """An mcap record class read from its (bounded) body; _Damage if it does not parse."""
    try:
        return cls.read(ReadDataStream(io.BytesIO(body)))
    except Exception as e:   # EndOfFile, struct.error, UnicodeDecodeError on a corrupt body
        raise _Damage(f"corrupt {what} record ({type(e).__name__})") from None


def _decompress(path: Path, offset: int, compression: str, data: bytes | memoryview, size: int) -> bytes:
    """A chunk's records, never more than its declared ``size`` (already checked against the limit)."""
    if compression == "":
        out = bytes(data)
    elif compression == "zstd":
        import zstandard

        try:
            # stream_reader caps the output; zstandard.decompress() would trust a frame's content size
            dctx = zstandard.ZstdDecompressor(max_window_size=2**27)
            with dctx.stream_reader(io.BytesIO(data), read_across_frames=True) as r:
                parts, got = [], 0
                while got <= size:
                    part = r.read(size + 1 - got)
                    if not part:
                        break
                    parts.append(part)
                    got += len(part)
            out = b"".join(parts)
        except zstandard.ZstdError as e:
            raise _Damage(f"chunk at byte {offset} does not decompress (zstd: {e})") from None
    elif compression == "lz4":
        import lz4.frame

        try:
            out = lz4.frame.LZ4FrameDecompressor().decompress(bytes(data), max_length=size + 1)
        except RuntimeError as e:
            raise _Damage(f"chunk at byte {offset} does not decompress (lz4: {e})") from None
    else:
        raise LogError(path, f"chunk at byte {offset} uses unsupported compression {compression[:40]!r}")
    if len(out) > size:
        raise LogError(path, f"chunk at byte {offset} decompresses to more than the {size} bytes it declares")
    if len(out) < size:
        raise _Damage(f"chunk at byte {offset} decompresses to {len(out)} of the {size} bytes it declares")
    return out


def _chunk_body(path: Path, offset: int, body: bytes, validate_crc: bool = True) -> bytes:
    """The uncompressed records of the chunk record at ``offset`` whose body is ``body``."""
    if len(body) < _CHUNK_HEAD.size:
        raise _Damage(f"short chunk at byte {offset}")
    _start, _end, size, crc, clen = _CHUNK_HEAD.unpack_from(body, 0)
    pos = _CHUNK_HEAD.size
    if pos + clen + 8 > len(body):
        raise _Damage(f"corrupt chunk at byte {offset}")
    compression = bytes(body[pos:pos + clen]).decode("utf-8", errors="replace")
    pos += clen
    (dlen,) = struct.unpack_from("<Q", body, pos)
    pos += 8
    if pos + dlen > len(body):
        raise _Damage(f"chunk at byte {offset} is cut short")
    if size > MAX_CHUNK_BYTES:
        raise LogError(path, f"chunk at byte {offset} declares {_mib(size)} uncompressed, over the limit of "
                             f"{_mib(MAX_CHUNK_BYTES)}")
    data = _decompress(path, offset, compression, memoryview(body)[pos:pos + dlen], size)
    if validate_crc and crc != 0 and zlib.crc32(data) != crc:
        raise _Damage(f"chunk at byte {offset} fails its CRC")
    return data


@dataclass(frozen=True)
class ChannelInfo:
    """A channel and its schema's name; ``metadata`` is shared by every message (read-only)."""

    id: int
    topic: str
    message_encoding: str
    schema_id: int
    schema_name: str
    metadata: Mapping[str, str]


@dataclass(frozen=True)
class LogStats:
    """Message counts per topic and the log-time span of all messages."""

    message_count: int
    topics: dict[str, int]
    start_ns: int | None
    end_ns: int | None


class _Defs:
    """Schemas, channels and metadata of one file, with a budget on their total size, and which channels
    the current pass wants."""

    def __init__(self, path: Path):
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, ChannelInfo] = {}
        self.raw_channels: dict[int, Channel] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.metadata_records: list[Metadata] = []
        self.bytes = 0
        self.pred: Callable[[str], bool] = lambda _t: False
        self.wanted: set[int] = set()

    def _charge(self, n: int, what: str) -> None:
        self.bytes += n
        if self.bytes > MAX_DEFINITION_BYTES:
            raise LogError(self.path, f"more than {_mib(MAX_DEFINITION_BYTES)} of schemas, channels and metadata "
                                      f"(at a {what} record)")

    def add_schema(self, s: Schema, size: int) -> None:
        if s.id not in self.schemas:
            self._charge(size, "schema")
            self.schemas[s.id] = s

    def add_channel(self, c: Channel, size: int) -> None:
        if c.id in self.channels:
            return
        self._charge(size, "channel")
        schema = self.schemas.get(c.schema_id)
        info = ChannelInfo(c.id, c.topic, c.message_encoding, c.schema_id, schema.name if schema else "",
                           MappingProxyType(dict(c.metadata)))
        self.channels[c.id] = info
        self.raw_channels[c.id] = c
        if self.pred(c.topic):
            self.wanted.add(c.id)

    def add_metadata(self, m: Metadata, size: int) -> None:
        self._charge(size, "metadata")
        self.metadata[m.name] = dict(m.metadata)
        self.metadata_records.append(m)

    def want(self, pred: Callable[[str], bool]) -> None:
        self.pred = pred
        self.wanted = {cid for cid, c in self.channels.items() if pred(c.topic)}


# one wanted message: (log time, channel id, data, sequence, publish time)
_Msg = tuple[int, int, bytes, int, int]
# what one chunk (or one top-level message) gives: its earliest and latest log time, its wanted messages
_Unit = tuple[int | None, int | None, list[_Msg]]


def _parse_chunk(data: bytes, defs: _Defs, counts: dict[int, int] | None, offset: int) -> _Unit:
    """Walk a chunk's records: register its schemas and channels, count its messages per channel (into
    ``counts``), and return the chunk's earliest and latest log times and its wanted messages."""
    out: list[_Msg] = []
    n = len(data)
    pos = 0
    t_min: int | None = None
    t_max: int | None = None
    wanted = defs.wanted
    unpack_msg, unpack_rec = _MSG.unpack_from, _REC.unpack_from
    while pos < n:
        if pos + 9 > n:
            raise _Damage(f"chunk at byte {offset} has a cut record")
        op, length = unpack_rec(data, pos)
        end = pos + 9 + length
        if end > n:
            raise _Damage(f"chunk at byte {offset} has a record running past its end")
        if op == OP_MESSAGE:
            if length < 22:
                raise _Damage(f"chunk at byte {offset} has a short message record")
            _op, _len, cid, seq, log_t, pub_t = unpack_msg(data, pos)
            if t_min is None or log_t < t_min:
                t_min = log_t
            if t_max is None or log_t > t_max:
                t_max = log_t
            if counts is not None:
                counts[cid] = counts.get(cid, 0) + 1
            if cid in wanted:
                out.append((log_t, cid, data[pos + 31:end], seq, pub_t))
        elif op == OP_SCHEMA:
            defs.add_schema(_parse(Schema, data[pos + 9:end], "schema"), length)
        elif op == OP_CHANNEL:
            defs.add_channel(_parse(Channel, data[pos + 9:end], "channel"), length)
            wanted = defs.wanted
        pos = end
    return t_min, t_max, out


def _ordered(units: Iterable[_Unit], sorted_starts: bool) -> Iterator[_Msg]:
    """Merge units (a chunk's wanted messages) into log-time order, holding at most ORDER_WINDOW_BYTES (past
    that, the earliest held go out first). ``sorted_starts``: the units come in order of their earliest log
    time (chunks read through the index), so what is held up to a unit's start can go out when it arrives;
    else (file order) messages stay until the end or the budget, which sorts any file up to that size."""
    pending: list[_Msg] = []      # sorted by log time; ties keep file order (the sort is stable)
    held = 0
    for t_min, _t_max, msgs in units:
        if sorted_starts and t_min is not None and pending:
            k = bisect.bisect_right(pending, t_min, key=_log_time)
            if k:
                held -= sum(len(m[2]) for m in pending[:k]) + k * _MESSAGE_OVERHEAD
                yield from pending[:k]
                del pending[:k]
        if not msgs:
            continue
        pending.extend(msgs)
        pending.sort(key=_log_time)
        held += sum(len(m[2]) for m in msgs) + len(msgs) * _MESSAGE_OVERHEAD
        if held > ORDER_WINDOW_BYTES:
            k = 0
            while held > ORDER_WINDOW_BYTES * 3 // 4 and k < len(pending):
                held -= len(pending[k][2]) + _MESSAGE_OVERHEAD
                k += 1
            yield from pending[:k]
            del pending[:k]
    yield from pending


def _log_time(m: _Msg) -> int:
    return m[0]


class _Summary:
    """What a finished file's summary section holds."""

    def __init__(self) -> None:
        self.schemas: list[tuple[Schema, int]] = []
        self.channels: list[tuple[Channel, int]] = []
        self.chunk_indexes: list[ChunkIndex] = []
        self.metadata_indexes: list[MetadataIndex] = []
        self.statistics: Statistics | None = None


class _File:
    """Bounded record reads from one MCAP file."""

    def __init__(self, path: Path, f: IO[bytes]):
        self.path = path
        self.f = f
        f.seek(0, 2)
        self.size = f.tell()
        self.chunks = 0   # chunks read by stream()

    def record_at(self, offset: int, expect: int | None = None, what: str = "record") -> tuple[int, bytes]:
        """(opcode, body) of the record at ``offset``; _Damage if it runs past the end of the file."""
        if offset < len(MCAP_MAGIC) or offset + 9 > self.size:
            raise _Damage(f"{what} offset {offset} is outside the file")
        self.f.seek(offset)
        op, length = _REC.unpack(self.f.read(9))
        if expect is not None and op != expect:
            raise _Damage(f"expected a {what} record at byte {offset}, found opcode 0x{op:02x}")
        if offset + 9 + length > self.size:
            raise _Damage(f"{what} record at byte {offset} runs past the end of the file")
        if length > MAX_RECORD_BYTES:
            raise LogError(self.path, f"{what} record at byte {offset} is {_mib(length)}, over the limit of "
                                      f"{_mib(MAX_RECORD_BYTES)}")
        return op, self.f.read(length)

    def summary(self) -> tuple[bool, _Summary | None]:
        """(finished, summary): finished = a footer and closing magic are in place; summary None when the
        footer gives none or it does not parse."""
        tail = len(MCAP_MAGIC) + 9 + _FOOTER_LEN
        if self.size < len(MCAP_MAGIC) + tail:
            return False, None
        self.f.seek(self.size - tail)
        raw = self.f.read(tail)
        op, length = _REC.unpack_from(raw, 0)
        if raw[-len(MCAP_MAGIC):] != MCAP_MAGIC or op != OP_FOOTER or length != _FOOTER_LEN:
            return False, None
        footer = _parse(Footer, raw[9:9 + _FOOTER_LEN], "footer")
        footer_at = self.size - tail
        start = footer.summary_start
        if start == 0:
            return True, None
        if start < len(MCAP_MAGIC) or start > footer_at:
            return False, None
        if footer_at - start > MAX_SUMMARY_BYTES:
            raise LogError(self.path, f"summary section is {_mib(footer_at - start)}, over the limit of "
                                      f"{_mib(MAX_SUMMARY_BYTES)}")
        self.f.seek(start)
        data = self.f.read(footer_at - start)
        s = _Summary()
        pos = 0
        try:
            while pos < len(data):
                if pos + 9 > len(data):
                    raise _Damage("cut summary record")
                op, length = _REC.unpack_from(data, pos)
                body = data[pos + 9:pos + 9 + length]
                if len(body) != length:
                    raise _Damage("summary record runs past the footer")
                if op == OP_SCHEMA:
                    s.schemas.append((_parse(Schema, body, "schema"), length))
                elif op == OP_CHANNEL:
                    s.channels.append((_parse(Channel, body, "channel"), length))
                elif op == OP_CHUNK_INDEX:
                    s.chunk_indexes.append(_parse(ChunkIndex, body, "chunk index"))
                elif op == OP_METADATA_INDEX:
                    s.metadata_indexes.append(_parse(MetadataIndex, body, "metadata index"))
                elif op == OP_STATISTICS:
                    s.statistics = _parse(Statistics, body, "statistics")
                pos += 9 + length
        except _Damage:
            return False, None
        return True, s

    def stream(self, defs: _Defs, counts: dict[int, int] | None, attachments: list[Attachment] | None = None,
               ) -> Iterator[_Unit]:
        """Every record in file order from the start: definitions go into ``defs``, messages are counted and
        the wanted ones yielded a chunk at a time. Raises _Damage at the first damage (the tail of an
        unfinished file), LogError when a limit is passed; stops at the data end or footer."""
        f = self.f
        f.seek(len(MCAP_MAGIC))
        pos = len(MCAP_MAGIC)
        while True:
            head = f.read(9)
            if len(head) == 0:
                raise _Damage("the file ends without a footer")
            if len(head) < 9:
                raise _Damage(f"cut record header at byte {pos}")
            op, length = _REC.unpack(head)
            if pos + 9 + length > self.size:
                raise _Damage(f"record at byte {pos} runs past the end of the file")
            if op in (OP_FOOTER, OP_DATA_END):
                return
            if op == 0:
                raise _Damage(f"invalid record (opcode 0x00) at byte {pos}")
            if op in (OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT_INDEX, OP_STATISTICS, OP_METADATA_INDEX,
                      OP_SUMMARY_OFFSET, OP_HEADER) or (op == OP_ATTACHMENT and attachments is None) or op > 0x0F:
                f.seek(length, 1)
                pos += 9 + length
                continue
            if length > MAX_RECORD_BYTES:
                raise LogError(self.path, f"record at byte {pos} is {_mib(length)}, over the limit of "
                                          f"{_mib(MAX_RECORD_BYTES)}")
            body = f.read(length)
            if len(body) < length:
                raise _Damage(f"record at byte {pos} is cut short")
            if op == OP_CHUNK:
                data = _chunk_body(self.path, pos, body)
                del body
                self.chunks += 1
                yield _parse_chunk(data, defs, counts, pos)
            elif op == OP_MESSAGE:
                if length < 22:
                    raise _Damage(f"short message record at byte {pos}")
                cid, seq, log_t, pub_t = struct.unpack_from("<HIQQ", body, 0)
                if counts is not None:
                    counts[cid] = counts.get(cid, 0) + 1
                yield log_t, log_t, ([(log_t, cid, body[22:], seq, pub_t)] if cid in defs.wanted else [])
            elif op == OP_SCHEMA:
                defs.add_schema(_parse(Schema, body, "schema"), length)
            elif op == OP_CHANNEL:
                defs.add_channel(_parse(Channel, body, "channel"), length)
            elif op == OP_METADATA:
                defs.add_metadata(_parse(Metadata, body, "metadata"), length)
            elif op == OP_ATTACHMENT and attachments is not None:
                attachments.append(_parse(Attachment, body, "attachment"))
            pos += 9 + length


@dataclass
class RecoverReport:
    """What :func:`recover` kept."""

    src: str
    dst: str
    chunks: int
    schemas: int
    channels: int
    messages: int
    metadata: int
    attachments: int
    truncated: bool
    error: str | None
    start_ns: int | None
    end_ns: int | None

    def __str__(self) -> str:
        span = ""
        if self.start_ns is not None and self.end_ns is not None:
            span = f", {(self.end_ns - self.start_ns) / 1e9:.2f} s"
        state = f"truncated ({self.error})" if self.truncated else "complete"
        return (
            f"recovered {self.messages} messages{span} on {self.channels} channels "
            f"from {self.chunks} chunks; source {state}; wrote {self.dst}"
        )


def recover(src: str | Path, dst: str | Path) -> RecoverReport:
    """Rewrite every complete chunk (schemas, channels, messages), metadata and attachment of ``src`` into a
    new, finished MCAP at ``dst``, a chunk at a time. Works on finished files too (then it is a plain copy)."""
    src_p = check_mcap(src)
    dst_p = Path(dst)
    if dst_p.exists() and dst_p.resolve() == src_p.resolve():
        raise LogError(dst_p, "recover destination must differ from the source")
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    counts = {"messages": 0, "metadata": 0, "attachments": 0}
    start: int | None = None
    end: int | None = None
    error: str | None = None
    complete = False
    dst_p.parent.mkdir(parents=True, exist_ok=True)
    with open(src_p, "rb") as fin, open(dst_p, "wb") as fout:
        header = _header(src_p, fin)
        out = McapWriter(fout, compression=best_compression())
        out.start(profile=header.profile if header else "",
                  library=((header.library if header else "") + " (recovered)").strip())
        defs = _Defs(src_p)
        defs.want(lambda _t: True)
        attachments: list[Attachment] = []

        def sync() -> None:   # write the definitions, metadata and attachments seen so far
            for sid, s in defs.schemas.items():
                if sid not in schema_map:
                    schema_map[sid] = out.register_schema(s.name, s.encoding, s.data)
            for cid, c in defs.raw_channels.items():
                if cid not in channel_map:
                    sid = schema_map.get(c.schema_id, 0) if c.schema_id else 0
                    channel_map[cid] = out.register_channel(c.topic, c.message_encoding, sid, dict(c.metadata))
            for m in defs.metadata_records:
                out.add_metadata(m.name, dict(m.metadata))
                counts["metadata"] += 1
            defs.metadata_records.clear()
            for a in attachments:
                out.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
                counts["attachments"] += 1
            attachments.clear()

        scan = _File(src_p, fin)
        try:
            for _t0, _t1, msgs in scan.stream(defs, None, attachments):
                sync()
                for log_t, cid, data, seq, pub_t in msgs:
                    out.add_message(channel_map[cid], log_t, data, pub_t, seq)
                    counts["messages"] += 1
                    start = log_t if start is None else min(start, log_t)
                    end = log_t if end is None else max(end, log_t)
            complete = True
        except _Damage as e:
            error = str(e)
        sync()
        out.finish()
        chunks = scan.chunks
    finished = _finished(src_p)
    return RecoverReport(
        src=str(src_p), dst=str(dst_p), chunks=chunks, schemas=len(schema_map),
        channels=len(channel_map), truncated=not (complete and finished), error=error,
        start_ns=start, end_ns=end, **counts,
    )


def _header(path: Path, f: IO[bytes]) -> Header | None:
    """The Header record right after the magic, or None."""
    try:
        op, body = _File(path, f).record_at(len(MCAP_MAGIC), OP_HEADER, "header")
        return _parse(Header, body, "header")
    except _Damage:
        return None


def _finished(path: Path) -> bool:
    with open(path, "rb") as f:
        try:
            return _File(path, f).summary()[0]
        except _Damage:
            return False


@dataclass(frozen=True)
class LogMessage:
    """One message with the channel facts a consumer needs (``channel_metadata`` is read-only and shared)."""

    topic: str
    schema_name: str
    message_encoding: str
    log_time_ns: int
    data: bytes
    channel_metadata: Mapping[str, str]
    publish_time_ns: int = 0          # the writer's publish time (a ground station's: wall ns at arrival or send)

    def json(self) -> Any:
        return json.loads(self.data)


TopicFilter = Callable[[str], bool] | Iterable[str] | None


def _topic_pred(topics: TopicFilter) -> Callable[[str], bool]:
    if topics is None:
        return lambda _t: True
    if callable(topics):
        return topics
    wanted = set(topics)
    return wanted.__contains__


class FlightLog:
    """Read access to a flight log, in bounded memory. A finished file is read through its summary and chunk
    indexes; an unfinished one (writer killed; ``truncated`` is then True) is streamed in file order up to
    its first damage (``scan_error`` says what stopped it, after a pass)."""

    def __init__(self, path: str | Path):
        self.path = check_mcap(path)
        self._defs = _Defs(self.path)
        self.scan_error: str | None = None
        self._stats: LogStats | None = None
        self._scanned = False      # a full streaming pass has filled _defs
        with open(self.path, "rb") as f:
            fl = _File(self.path, f)
            finished, summary = fl.summary()
            self.truncated = not finished
            self._summary = summary if summary is not None and summary.chunk_indexes else None
            if summary is not None:
                for s, n in summary.schemas:
                    self._defs.add_schema(s, n)
                for c, n in summary.channels:
                    self._defs.add_channel(c, n)
            if self._summary is not None:
                for mi in self._summary.metadata_indexes:
                    try:
                        op, body = fl.record_at(mi.offset, OP_METADATA, "metadata")
                        self._defs.add_metadata(_parse(Metadata, body, "metadata"), len(body))
                    except _Damage as e:
                        raise LogError(self.path, str(e)) from None
                st = self._summary.statistics
                if st is not None and st.channel_message_counts is not None:
                    self._stats = self._make_stats(dict(st.channel_message_counts),
                                                   st.message_start_time, st.message_end_time)

    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (``"swarm"``: what the writer was told about the flight)."""
        if self._summary is None and not self._scanned:
            self.stats()
        return self._defs.metadata

    @property
    def clock(self) -> str:
        """What the messages' log times count: ``"sim"`` (the vehicles' sim time, ns; wall time rides in each
        JSON record as ``wall_time_ns``) or ``"wall"`` (Unix-epoch ns, logs written before the change)."""
        return "sim" if self.metadata.get("swarm", {}).get("clock") == "sim" else "wall"

    def channels(self) -> list[ChannelInfo]:
        if self._summary is None and not self._scanned:
            self.stats()
        return list(self._defs.channels.values())

    def _make_stats(self, counts: dict[int, int], start: int | None, end: int | None) -> LogStats:
        topics: dict[str, int] = {}
        for cid, n in counts.items():
            ch = self._defs.channels.get(cid)
            if ch is not None and n:
                topics[ch.topic] = topics.get(ch.topic, 0) + n
        total = sum(topics.values())
        return LogStats(total, topics, start if total else None, end if total else None)

    def stats(self) -> LogStats:
        """Messages per topic and the time span: from the summary's statistics when the file has them, else
        from one pass (cached, as is the pass that any :meth:`messages` makes over an unfinished file)."""
        if self._stats is None:
            for _m in self._pass(lambda _t: False):
                pass
        assert self._stats is not None
        return self._stats

    def messages(self, topics: TopicFilter = None) -> Iterator[LogMessage]:
        """Messages in log-time order; ``topics`` is a set of topics or a predicate. A finished file reads only
        the chunks that hold those topics."""
        defs = self._defs
        for log_t, cid, data, _seq, pub in self._pass(_topic_pred(topics)):
            ch = defs.channels[cid]
            yield LogMessage(ch.topic, ch.schema_name, ch.message_encoding, log_t, data, ch.metadata, pub)

    def _pass(self, pred: Callable[[str], bool]) -> Iterator[_Msg]:
        with open(self.path, "rb") as f:
            fl = _File(self.path, f)
            if self._summary is not None:
                yield from _ordered(self._indexed_units(fl, pred), sorted_starts=True)
                return
            self._defs.want(pred)
            counts: dict[int, int] = {}
            span: list[int | None] = [None, None]

            def units() -> Iterator[_Unit]:
                try:
                    yield from _spanned(fl.stream(self._defs, counts), span)
                    self.scan_error = None
                except _Damage as e:
                    self.scan_error = str(e)
                self._scanned = True
                if self._stats is None:
                    self._stats = self._make_stats(counts, span[0], span[1])

            yield from _ordered(units(), sorted_starts=False)

    def _indexed_units(self, fl: _File, pred: Callable[[str], bool]) -> Iterator[_Unit]:
        assert self._summary is not None
        defs = self._defs
        defs.want(pred)
        counting = self._stats is None
        counts: dict[int, int] = {}
        span: list[int | None] = [None, None]

        def units() -> Iterator[_Unit]:
            assert self._summary is not None
            for ci in sorted(self._summary.chunk_indexes, key=lambda c: (c.message_start_time, c.chunk_start_offset)):
                # a chunk's message indexes name its channels; one without them may hold anything
                if not counting and ci.message_index_offsets and not any(
                        cid in defs.wanted or cid not in defs.channels for cid in ci.message_index_offsets):
                    continue
                try:
                    _op, body = fl.record_at(ci.chunk_start_offset, OP_CHUNK, "chunk")
                    data = _chunk_body(self.path, ci.chunk_start_offset, body)
                    del body
                    offsets = None if counting else _indexed_offsets(fl, ci, defs)
                    if offsets is None:
                        yield _parse_chunk(data, defs, counts if counting else None, ci.chunk_start_offset)
                    else:
                        yield _messages_at(data, offsets, ci)
                except _Damage as e:
                    raise LogError(self.path, str(e)) from None

        yield from _spanned(units(), span)
        if counting:
            self._stats = self._make_stats(counts, span[0], span[1])


def _indexed_offsets(fl: _File, ci: ChunkIndex, defs: _Defs) -> list[int] | None:
    """Where in the chunk's uncompressed records the wanted channels' messages start, from the message
    index records that follow the chunk; None when the chunk has a channel the summary does not know or
    its indexes do not read (then the chunk is walked record by record)."""
    if not ci.message_index_offsets or any(cid not in defs.channels for cid in ci.message_index_offsets):
        return None
    block_at = ci.chunk_start_offset + ci.chunk_length
    if ci.message_index_length > MAX_RECORD_BYTES or block_at + ci.message_index_length > fl.size:
        return None
    fl.f.seek(block_at)
    block = fl.f.read(ci.message_index_length)
    out: list[int] = []
    for cid, at in ci.message_index_offsets.items():
        if cid not in defs.wanted:
            continue
        pos = at - block_at
        if pos < 0 or pos + 15 > len(block):
            return None
        op, length, _cid, n = struct.unpack_from("<BQHI", block, pos)
        if op != OP_MESSAGE_INDEX or _cid != cid or n > length - 6 or pos + 15 + n > len(block) or n % 16:
            return None
        out.extend(struct.unpack_from(f"<{n // 8}Q", block, pos + 15)[1::2])
    out.sort()
    return out


def _messages_at(data: bytes, offsets: list[int], ci: ChunkIndex) -> _Unit:
    """The message records at ``offsets`` in a chunk's records (known wanted channels)."""
    out: list[_Msg] = []
    n = len(data)
    for pos in offsets:
        if pos + 31 > n:
            raise _Damage(f"chunk at byte {ci.chunk_start_offset}: a message index points past its end")
        op, length, cid, seq, log_t, pub_t = _MSG.unpack_from(data, pos)
        if op != OP_MESSAGE or length < 22 or pos + 9 + length > n:
            raise _Damage(f"chunk at byte {ci.chunk_start_offset}: a message index points at no message")
        out.append((log_t, cid, data[pos + 31:pos + 9 + length], seq, pub_t))
    return ci.message_start_time, ci.message_end_time, out


def _spanned(units: Iterable[_Unit], span: list[int | None]) -> Iterator[_Unit]:
    """Pass units through, widening ``span`` ([earliest, latest] log time) to cover them."""
    for unit in units:
        t0, t1 = unit[0], unit[1]
        if t0 is not None and (span[0] is None or t0 < span[0]):
            span[0] = t0
        if t1 is not None and (span[1] is None or t1 > span[1]):
            span[1] = t1
        yield unit
