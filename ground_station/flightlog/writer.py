"""MCAP flight-log writer: raw MAVLink frames, decoded JSON messages, Foxglove well-known types.

Times are Unix-epoch nanoseconds. A chunk is closed and the file flushed at least once per
``flush_interval_s`` of wall time (checked on every ``add_*``), so a killed process loses at most
about that much; :func:`ground_station.flightlog.reader.recover` repairs such a file.

A write that fails once the log is open (disk full, ``EFBIG``, I/O error) stops the logging, not the caller:
one warning is logged, `FlightLogWriter.error` says why, later ``add_*`` calls are counted in ``dropped`` and
ignored, and ``close()`` closes the file without a summary. What reached the disk is a truncated MCAP whose
complete chunks ``recover`` (``swarm log recover``) keeps. A log that cannot be started raises `LogError`.
"""

from __future__ import annotations

import importlib
import json
import logging
import os
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

from mcap.writer import Writer as McapWriter

from . import schemas as S
from .mcap_fast import MessageAppender
from .reader import LogError, best_compression
from .records import Record, RecordSink, dumps_json, jsonable
from .records import log_time_ns as _log_time

log = logging.getLogger("swarm.flightlog")
Direction = Literal["in", "out"]

RAW_MESSAGE_ENCODING = "mavlink"


def _mavlink_version(frame: bytes) -> str:
    return {0xFD: "2", 0xFE: "1"}.get(frame[0], "unknown")


# --- the writer -------------------------------------------------------------------------------


class FlightLogWriter(RecordSink):
    """Thread-safe MCAP flight-log writer (context manager): raw MAVLink frames (``add_mavlink``) and the
    :class:`~.records.RecordSink` topics (poses, fixes, scene, log, events, states)."""

    def __init__(
        self,
        path: str | Path,
        metadata: Mapping[str, Any],
        dialect: str = "ardupilotmega",
        *,
        flush_interval_s: float = 1.0,
        chunk_size: int = 1024 * 1024,
        fsync: bool = False,
    ):
        try:
            self._dialect_mod = importlib.import_module(f"pymavlink.dialects.v20.{dialect}")
        except ImportError as e:
            raise LogError(path, f"unknown MAVLink dialect {dialect!r}") from e
        self.path = Path(path)
        self.dialect = dialect
        self.flush_interval_s = float(flush_interval_s)
        self._fsync = fsync
        self._parser = self._dialect_mod.MAVLink(None)
        self._lock = threading.RLock()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._raw_channels: dict[tuple[int, str], int] = {}   # (sysid, direction) -> raw frames' channel
        self._decoded_channels: dict[tuple[int, str, type], int] = {}   # (sysid, direction, class) -> its JSON
        self._mav_schema_data: dict[str, bytes] = {}
        self.message_count = 0
        self.decode_failures = 0
        self.error: str | None = None  # why writing stopped before close(); None while the log is complete
        self.dropped = 0  # add_* calls ignored after that
        meta = {str(k): v if isinstance(v, str) else json.dumps(jsonable(v)) for k, v in metadata.items()}
        meta.setdefault("dialect", dialect)
        self._file = None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")
            self._writer = McapWriter(self._file, chunk_size=chunk_size, compression=best_compression())
            self._writer.start(profile="", library="swarm-sitl flightlog")
            self._writer.add_metadata("swarm", meta)
            self._writer.flush()
            self._append = MessageAppender(self._writer).append
        except OSError as e:
            if self._file is not None:
                _close_quietly(self._file)
            raise LogError(self.path, f"cannot write the flight log: {e.strerror or e}") from None
        self._closed = False
        self._last_flush = time.monotonic()

    # context manager / lifecycle

    def __enter__(self) -> FlightLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def incomplete(self) -> bool:
        """Writing failed before close(): the file ends early and has no summary (`error` says why)."""
        return self.error is not None

    def flush(self) -> None:
        """Close the current chunk and flush the file now."""
        with self._lock:
            self._check_open()
            if self.error is None:
                self._flush_locked()

    def close(self) -> None:
        """Write the summary and footer (``finish()``) and close the file. Idempotent; never raises for a
        failed write (it sets `error`)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self.error is None:
                try:
                    self._writer.finish()
                    if self._fsync:
                        assert self._file is not None       # (opened in __init__, which raises otherwise)
                        self._file.flush()
                        os.fsync(self._file.fileno())
                except OSError as e:
                    self._fail(e, "writing the summary")
            closed_error = _close_quietly(self._file)
            if closed_error is not None and self.error is None:
                self._fail(closed_error, "closing the file")

    # internals (call with the lock held)

    def _check_open(self) -> None:
        if self._closed:
            raise LogError(self.path, "flight log is closed")

    def _writable(self) -> bool:
        """Raise if closed; False (and count the call as dropped) once writing has failed."""
        self._check_open()
        if self.error is not None:
            self.dropped += 1
            return False
        return True

    def _fail(self, e: OSError, doing: str) -> None:
        self.error = f"{doing} failed after {self.message_count} messages: {e.strerror or e}"
        log.warning("flight log %s: %s; logging stopped, the flight goes on (the complete chunks can be "
                    "recovered: swarm log recover %s)", self.path, self.error, self.path)

    def _flush_locked(self) -> None:
        try:
            self._writer.flush()
            if self._fsync:
                assert self._file is not None
                os.fsync(self._file.fileno())
        except OSError as e:
            self._fail(e, "flushing")
        self._last_flush = time.monotonic()

    def _after_write(self) -> None:
        if self.error is None and time.monotonic() - self._last_flush >= self.flush_interval_s:
            self._flush_locked()

    def _channel(
        self, topic: str, schema_name: str, schema_encoding: str, schema_data: bytes,
        message_encoding: str, metadata: Mapping[str, str] | None = None,
    ) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(schema_name)
            if sid is None:
                sid = self._writer.register_schema(schema_name, schema_encoding, schema_data)
                self._schemas[schema_name] = sid
            cid = self._writer.register_channel(topic, message_encoding, sid, dict(metadata or {}))
            self._channels[topic] = cid
        return cid

    def _json_channel(self, topic: str, schema: Mapping[str, Any]) -> int:
        cid = self._channels.get(topic)
        if cid is not None:
            return cid
        return self._channel(topic, schema["title"], "jsonschema", json.dumps(schema).encode(), "json")

    def _write(self, cid: int, t_ns: int, data: bytes, publish_ns: int | None = None) -> None:
        if self.error is not None:
            return
        try:   # writes to the file when a chunk fills
            self._append(cid, t_ns, data, t_ns if publish_ns is None else publish_ns)
        except OSError as e:
            self._fail(e, "writing")
            return
        self.message_count += 1

    def _write_json(self, topic: str, schema: Mapping[str, Any], t_ns: int, obj: Any,
                    publish_ns: int | None = None) -> None:
        self._write(self._json_channel(topic, schema), t_ns, dumps_json(obj), publish_ns)

    def _decode(self, frame: bytes) -> Any:
        try:
            return self._parser.decode(bytearray(frame))
        except Exception:
            self.decode_failures += 1
            return None

    def _write_decoded(self, sysid: int, direction: str, msg: Any, t_ns: int, publish_ns: int | None = None) -> None:
        key = (sysid, direction, type(msg))
        cid = self._decoded_channels.get(key)
        if cid is None:
            cid = self._decoded_channel(sysid, direction, msg)
            if cid is None:
                return
            self._decoded_channels[key] = cid
        try:
            obj = S.mavlink_to_json(msg)
        except Exception:
            self.decode_failures += 1
            return
        self._write(cid, t_ns, dumps_json(obj), publish_ns)

    def _decoded_channel(self, sysid: int, direction: str, msg: Any) -> int | None:
        """The channel of a message type's decoded JSON (registered on first use); None for one not logged."""
        cls = type(msg)
        name = msg.get_type()
        if name == "BAD_DATA" or name.startswith("UNKNOWN") or not hasattr(cls, "ordered_fieldnames"):
            return None
        data = self._mav_schema_data.get(name)
        if data is None:
            data = json.dumps(S.mavlink_json_schema(cls)).encode()
            self._mav_schema_data[name] = data
        sub = "" if direction == "in" else "out/"
        return self._channel(f"/vehicle{sysid}/{sub}{name.lower()}", f"mavlink.{name}", "jsonschema", data, "json")

    # public API

    def add_mavlink(
        self, vehicle_sysid: int, direction: Direction, frame: bytes, msg: Any = None,
        log_time_ns: int | None = None, publish_time_ns: int | None = None, decoded: bool = True,
    ) -> None:
        """Log a raw frame on ``/vehicle{sysid}/mavlink/{direction}`` and, when ``decoded`` and ``msg`` is given
        or the frame decodes, the message as JSON on ``/vehicle{sysid}/{msgname}`` (``in``) or
        ``/vehicle{sysid}/out/{msgname}`` (``out``). Pass ``msg`` to skip a second decode. ``log_time_ns`` is the
        log's clock (a ground station's: the vehicle's sim time at arrival), ``publish_time_ns`` the wall time
        the frame arrived or was sent (default: the log time)."""
        if direction not in ("in", "out"):
            raise ValueError(f"direction must be 'in' or 'out', got {direction!r}")
        frame = bytes(frame)
        if not frame:
            raise ValueError("empty MAVLink frame")
        sysid = int(vehicle_sysid)
        t = _log_time(log_time_ns)
        with self._lock:
            if not self._writable():
                return
            cid = self._raw_channels.get((sysid, direction))
            if cid is None:
                meta = {
                    "dialect": self.dialect, "direction": direction, "sysid": str(sysid),
                    "mavlink_version": _mavlink_version(frame),
                }
                schema_name = f"mavlink.{self.dialect}.frame"
                cid = self._channel(f"/vehicle{sysid}/mavlink/{direction}", schema_name, "", b"",
                                    RAW_MESSAGE_ENCODING, meta)
                self._raw_channels[(sysid, direction)] = cid
            self._write(cid, t, frame, publish_time_ns)
            if not decoded:
                self._after_write()
                return
            if msg is None:
                msg = self._decode(frame)
            if msg is not None:
                self._write_decoded(sysid, direction, msg, t, publish_time_ns)
            self._after_write()

    def _emit(self, t_ns: int, records: Sequence[Record]) -> None:
        self._emit_at(t_ns, records, None)

    def _emit_at(self, t_ns: int, records: Sequence[Record], wall_ns: int | None) -> None:
        with self._lock:
            if not self._writable():
                return
            for r in records:
                self._write_json(r.topic, r.schema, t_ns, r.message, wall_ns)
            self._after_write()


def _close_quietly(f: Any) -> OSError | None:
    """Close a file whose last flush may fail again (disk still full); the descriptor is closed either way."""
    try:
        f.close()
    except OSError as e:
        return e
    return None
