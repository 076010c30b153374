"""Reading flight logs: finished or truncated MCAP files, and recovery of truncated ones.

A writer that dies before ``finish()`` leaves a file without summary or footer; the seeking
reader cannot open it. Its complete chunks are still readable in file order, which is what
:func:`recover` and the tolerant fallback of :class:`FlightLog` rely on.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

MCAP_MAGIC = b"\x89MCAP0\r\n"


class LogError(Exception):
    """A flight log that cannot be used; the message names the file and the reason."""

    user_error = True      # swarm_cli prints it as one line, exit 2

    def __init__(self, path: str | Path, reason: str):
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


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


class _Scan:
    """Reads records in file order, expanding chunks, and stops quietly at the first damage."""

    def __init__(self, stream: IO[bytes]):
        self._stream = stream
        self.header: Header | None = None
        self.chunks = 0
        self.complete = False  # footer reached
        self.error: str | None = None

    def records(self) -> Iterator[Any]:
        it = StreamReader(self._stream, emit_chunks=True).records
        while True:
            try:
                rec = next(it)
            except StopIteration:
                return
            except Exception as e:  # truncated or corrupt tail: EndOfFile, struct.error, ...
                self.error = f"{type(e).__name__}: {e}".rstrip(": ")
                return
            if isinstance(rec, Chunk):
                try:
                    inner = breakup_chunk(rec, validate_crc=True)
                except Exception as e:  # short or corrupt chunk: drop it and stop
                    self.error = f"incomplete chunk ({type(e).__name__})"
                    return
                self.chunks += 1
                yield from inner
            elif isinstance(rec, Header):
                self.header = rec
            elif isinstance(rec, Footer):
                self.complete = True
            else:
                yield rec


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
    """Rewrite every complete chunk (schemas, channels, messages) and metadata of ``src`` into a
    new, finished MCAP at ``dst``. Works on finished files too (then it is a plain copy)."""
    src_p = check_mcap(src)
    dst_p = Path(dst)
    if dst_p.exists() and dst_p.resolve() == src_p.resolve():
        raise LogError(dst_p, "recover destination must differ from the source")
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    counts = {"messages": 0, "metadata": 0, "attachments": 0}
    start: int | None = None
    end: int | None = None
    dst_p.parent.mkdir(parents=True, exist_ok=True)
    with open(src_p, "rb") as fin, open(dst_p, "wb") as fout:
        scan = _Scan(fin)
        out = McapWriter(fout, compression=best_compression())
        started = False
        for rec in scan.records():
            if not started:
                profile = scan.header.profile if scan.header else ""
                library = (scan.header.library if scan.header else "") + " (recovered)"
                out.start(profile=profile, library=library.strip())
                started = True
            if isinstance(rec, Schema):
                if rec.id not in schema_map:
                    schema_map[rec.id] = out.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                if rec.id not in channel_map:
                    sid = schema_map.get(rec.schema_id, 0) if rec.schema_id else 0
                    channel_map[rec.id] = out.register_channel(
                        rec.topic, rec.message_encoding, sid, dict(rec.metadata)
                    )
            elif isinstance(rec, Message):
                cid = channel_map.get(rec.channel_id)
                if cid is None:
                    continue
                out.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                counts["messages"] += 1
                start = rec.log_time if start is None else min(start, rec.log_time)
                end = rec.log_time if end is None else max(end, rec.log_time)
            elif isinstance(rec, Metadata):
                out.add_metadata(rec.name, dict(rec.metadata))
                counts["metadata"] += 1
            elif isinstance(rec, Attachment):
                out.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
                counts["attachments"] += 1
        if not started:
            profile = scan.header.profile if scan.header else ""
            out.start(profile=profile, library="(recovered)")
        out.finish()
    return RecoverReport(
        src=str(src_p), dst=str(dst_p), chunks=scan.chunks, schemas=len(schema_map),
        channels=len(channel_map), truncated=not scan.complete, error=scan.error,
        start_ns=start, end_ns=end, **counts,
    )


@dataclass(frozen=True)
class LogMessage:
    """One message with the channel facts a consumer needs."""

    topic: str
    schema_name: str
    message_encoding: str
    log_time_ns: int
    data: bytes
    channel_metadata: dict[str, str]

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
    """Read access to a flight log. A finished file is read through its index; an unfinished one
    (writer killed) is scanned once, keeping every complete chunk (``truncated`` is then True)."""

    def __init__(self, path: str | Path):
        self.path = check_mcap(path)
        self.truncated = not self._finished()
        self.metadata: dict[str, dict[str, str]] = {}
        self._cache: list[LogMessage] | None = None
        self.scan_error: str | None = None
        if self.truncated:
            self._load_tolerant()
        else:
            with open(self.path, "rb") as f:
                for m in make_reader(f).iter_metadata():
                    self.metadata[m.name] = dict(m.metadata)

    def _finished(self) -> bool:
        with open(self.path, "rb") as f:
            f.seek(0, 2)
            if f.tell() < 2 * len(MCAP_MAGIC):
                return False
            f.seek(-len(MCAP_MAGIC), 2)
            if f.read() != MCAP_MAGIC:
                return False
            f.seek(0)
            try:
                make_reader(f).get_summary()
            except Exception:
                return False
        return True

    def _load_tolerant(self) -> None:
        msgs: list[LogMessage] = []
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        with open(self.path, "rb") as f:
            scan = _Scan(f)
            for rec in scan.records():
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Metadata):
                    self.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Message) and rec.channel_id in channels:
                    msgs.append(self._wrap(schemas, channels[rec.channel_id], rec))
        self.scan_error = scan.error
        msgs.sort(key=lambda m: m.log_time_ns)
        self._cache = msgs

    @staticmethod
    def _wrap(schemas: dict[int, Schema], ch: Channel, rec: Message) -> LogMessage:
        schema = schemas.get(ch.schema_id)
        return LogMessage(
            topic=ch.topic,
            schema_name=schema.name if schema else "",
            message_encoding=ch.message_encoding,
            log_time_ns=rec.log_time,
            data=rec.data,
            channel_metadata=dict(ch.metadata),
        )

    def messages(self, topics: TopicFilter = None) -> Iterator[LogMessage]:
        """Messages in log-time order; ``topics`` is a set of topics or a predicate."""
        pred = _topic_pred(topics)
        if self._cache is not None:
            yield from (m for m in self._cache if pred(m.topic))
            return
        with open(self.path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            wanted = [c.topic for c in summary.channels.values() if pred(c.topic)] if summary else None
            if wanted is not None and not wanted:
                return
            schemas = summary.schemas if summary else {}
            for _schema, ch, rec in reader.iter_messages(topics=wanted, log_time_order=True):
                if pred(ch.topic):
                    yield self._wrap(schemas, ch, rec)
