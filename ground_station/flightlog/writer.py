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
import math
import os
import re
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

from mcap.writer import Writer as McapWriter

from . import schemas as S
from .reader import LogError, best_compression

log = logging.getLogger("swarm.flightlog")
Vec = Sequence[float]
Direction = Literal["in", "out"]

WORLD_FRAME = "world"
RAW_MESSAGE_ENCODING = "mavlink"
_TOPIC_RE = re.compile(r"[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*")
_LOG_LEVELS = {
    "unknown": 0, "debug": 1, "info": 2, "warn": 3, "warning": 3,
    "error": 4, "err": 4, "fatal": 5, "critical": 5,
}
_PALETTE = [
    (0.12, 0.47, 0.71), (1.0, 0.50, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
    (0.58, 0.40, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.50, 0.50, 0.50),
]


# --- plain-JSON helpers -----------------------------------------------------------------------


def stamp(t_ns: int) -> dict[str, int]:
    """Foxglove ``time``: ``{"sec", "nsec"}``."""
    return {"sec": int(t_ns) // 1_000_000_000, "nsec": int(t_ns) % 1_000_000_000}


def jsonable(obj: Any) -> Any:
    """Convert to plain JSON values: NaN/inf -> None, numpy -> Python, bytes -> str, tuples -> lists."""
    if obj is None or isinstance(obj, (bool, str, int)):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (bytes, bytearray)):
        return bytes(obj).decode("utf-8", errors="backslashreplace")
    if hasattr(obj, "tolist"):  # numpy arrays and scalars
        return jsonable(obj.tolist())
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot log value of type {type(obj).__name__} as JSON")


def _dumps(obj: Any) -> bytes:
    return json.dumps(jsonable(obj), allow_nan=False, separators=(",", ":")).encode()


def _vec3(v: Vec | Mapping[str, float], name: str = "vector") -> dict[str, float]:
    if isinstance(v, Mapping):
        return {k: float(v[k]) for k in "xyz"}
    vals = [float(x) for x in v]
    if len(vals) != 3:
        raise ValueError(f"{name} needs 3 components, got {len(vals)}")
    return dict(zip("xyz", vals, strict=True))


def _quat(q: Vec) -> dict[str, float]:
    vals = [float(x) for x in q]
    if len(vals) != 4:
        raise ValueError(f"quaternion needs 4 components (x, y, z, w), got {len(vals)}")
    return dict(zip("xyzw", vals, strict=True))


def _pose(pos: Vec, quat: Vec = (0.0, 0.0, 0.0, 1.0)) -> dict[str, Any]:
    return {"position": _vec3(pos, "position"), "orientation": _quat(quat)}


def _rgba(c: Sequence[float]) -> dict[str, float]:
    vals = [float(x) for x in c] + [1.0] * (4 - len(c))
    return dict(zip("rgba", vals[:4], strict=True))


def vehicle_color(sysid: int) -> tuple[float, float, float]:
    return _PALETTE[(int(sysid) - 1) % len(_PALETTE)]


# --- Foxglove SceneUpdate helpers -------------------------------------------------------------


def scene_entity(
    t_ns: int, entity_id: str, frame_id: str = WORLD_FRAME, **primitives: list
) -> dict[str, Any]:
    """A SceneEntity with every list field present (``cubes=[...]``, ``texts=[...]``, ...)."""
    unknown = set(primitives) - set(S.SCENE_ENTITY_LIST_FIELDS)
    if unknown:
        raise ValueError(f"unknown SceneEntity fields: {sorted(unknown)}")
    entity: dict[str, Any] = {
        "timestamp": stamp(t_ns), "frame_id": frame_id, "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False,
    }
    for field in S.SCENE_ENTITY_LIST_FIELDS:
        entity[field] = list(primitives.get(field, []))
    return entity


def _label(pos: Vec, text: str, dz: float) -> dict[str, Any]:
    x, y, z = (float(v) for v in pos)
    return {
        "pose": _pose((x, y, z + dz)), "billboard": True, "font_size": 14.0,
        "scale_invariant": True, "color": _rgba((1, 1, 1, 1)), "text": text,
    }


def obstacle_entity(t_ns: int, index: int, obstacle: Mapping[str, Any]) -> dict[str, Any]:
    """Box ``{"type": "box", "pos", "size"}``, cylinder ``{"pos", "radius", "height"}`` or sphere
    ``{"pos", "radius"}``; ``pos`` is the centre (ENU, m). Optional ``"id"``, ``"color"`` (rgba)."""
    kind = str(obstacle.get("type", "")).lower()
    pos = obstacle["pos"]
    color = _rgba(obstacle.get("color", (0.55, 0.55, 0.6, 0.8)))
    eid = str(obstacle.get("id", f"obstacle_{index}"))
    meta = [{"key": "type", "value": kind}]
    if kind in ("box", "cube"):
        prim = {"pose": _pose(pos), "size": _vec3(obstacle["size"], "size"), "color": color}
        return scene_entity(t_ns, eid, cubes=[prim], metadata=meta)
    if kind == "cylinder":
        d = 2.0 * float(obstacle["radius"])
        prim = {
            "pose": _pose(pos), "size": {"x": d, "y": d, "z": float(obstacle["height"])},
            "bottom_scale": 1.0, "top_scale": 1.0, "color": color,
        }
        return scene_entity(t_ns, eid, cylinders=[prim], metadata=meta)
    if kind == "sphere":
        d = 2.0 * float(obstacle["radius"])
        prim = {"pose": _pose(pos), "size": {"x": d, "y": d, "z": d}, "color": color}
        return scene_entity(t_ns, eid, spheres=[prim], metadata=meta)
    raise ValueError(f"obstacle {index}: unknown type {kind!r} (expected box, cylinder or sphere)")


def goal_entity(t_ns: int, index: int, goal: Sequence[float]) -> dict[str, Any]:
    """Goal ``[x, y, z]`` or ``[x, y, z, radius]`` as a translucent green sphere."""
    pos = [float(v) for v in goal[:3]]
    d = 2.0 * (float(goal[3]) if len(goal) > 3 else 0.3)
    prim = {"pose": _pose(pos), "size": {"x": d, "y": d, "z": d}, "color": _rgba((0.1, 0.8, 0.2, 0.5))}
    return scene_entity(t_ns, f"goal_{index}", spheres=[prim], texts=[_label(pos, f"goal {index}", d)])


def vehicle_entity(t_ns: int, sysid: int, pos: Vec) -> dict[str, Any]:
    """A small cube with a label at the vehicle position."""
    prim = {"pose": _pose(pos), "size": {"x": 0.3, "y": 0.3, "z": 0.1}, "color": _rgba(vehicle_color(sysid))}
    return scene_entity(t_ns, f"vehicle_{sysid}", cubes=[prim], texts=[_label(pos, f"vehicle{sysid}", 0.3)])


def scene_update(
    t_ns: int, obstacles: Sequence[Mapping[str, Any]], goals: Sequence[Sequence[float]],
    vehicles: Mapping[int, Vec],
) -> dict[str, Any]:
    entities = [obstacle_entity(t_ns, i, o) for i, o in enumerate(obstacles)]
    entities += [goal_entity(t_ns, i, g) for i, g in enumerate(goals)]
    entities += [vehicle_entity(t_ns, s, p) for s, p in sorted(vehicles.items())]
    return {"deletions": [], "entities": entities}


def event_topic(topic: str) -> str:
    """``"planner/setpoint"`` or ``"/mission/result"`` -> ``/planner/setpoint``; a bare name goes
    under ``/events/``."""
    t = topic.strip("/")
    if not _TOPIC_RE.fullmatch(t):
        raise ValueError(f"bad event topic {topic!r}")
    return f"/{t}" if "/" in t else f"/events/{t}"


def _mavlink_version(frame: bytes) -> str:
    return {0xFD: "2", 0xFE: "1"}.get(frame[0], "unknown")


# --- the writer -------------------------------------------------------------------------------


class FlightLogWriter:
    """Thread-safe MCAP flight-log writer (context manager)."""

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

    def _write(self, cid: int, t_ns: int, data: bytes) -> None:
        if self.error is not None:
            return
        try:
            self._writer.add_message(cid, t_ns, data, t_ns)  # writes to the file when a chunk fills
        except OSError as e:
            self._fail(e, "writing")
            return
        self.message_count += 1

    def _write_json(self, topic: str, schema: Mapping[str, Any], t_ns: int, obj: Any) -> None:
        self._write(self._json_channel(topic, schema), t_ns, _dumps(obj))

    @staticmethod
    def _t(t_ns: int | None) -> int:
        t = time.time_ns() if t_ns is None else int(t_ns)
        if t < 0:
            raise ValueError(f"log time must be >= 0 ns since the Unix epoch, got {t}")
        return t

    def _decode(self, frame: bytes) -> Any:
        try:
            return self._parser.decode(bytearray(frame))
        except Exception:
            self.decode_failures += 1
            return None

    def _write_decoded(self, sysid: int, direction: str, msg: Any, t_ns: int) -> None:
        cls = type(msg)
        name = msg.get_type()
        if name == "BAD_DATA" or name.startswith("UNKNOWN") or not hasattr(cls, "ordered_fieldnames"):
            return
        try:
            obj = S.mavlink_to_json(msg)
        except Exception:
            self.decode_failures += 1
            return
        data = self._mav_schema_data.get(name)
        if data is None:
            data = json.dumps(S.mavlink_json_schema(cls)).encode()
            self._mav_schema_data[name] = data
        sub = "" if direction == "in" else "out/"
        topic = f"/vehicle{sysid}/{sub}{name.lower()}"
        cid = self._channel(topic, f"mavlink.{name}", "jsonschema", data, "json")
        self._write(cid, t_ns, _dumps(obj))

    # public API

    def add_mavlink(
        self, vehicle_sysid: int, direction: Direction, frame: bytes, msg: Any = None,
        log_time_ns: int | None = None,
    ) -> None:
        """Log a raw frame on ``/vehicle{sysid}/mavlink/{direction}`` and, when ``msg`` is given or
        the frame decodes, the message as JSON on ``/vehicle{sysid}/{msgname}`` (``in``) or
        ``/vehicle{sysid}/out/{msgname}`` (``out``). Pass ``msg`` to skip a second decode."""
        if direction not in ("in", "out"):
            raise ValueError(f"direction must be 'in' or 'out', got {direction!r}")
        frame = bytes(frame)
        if not frame:
            raise ValueError("empty MAVLink frame")
        sysid = int(vehicle_sysid)
        t = self._t(log_time_ns)
        with self._lock:
            if not self._writable():
                return
            meta = {
                "dialect": self.dialect, "direction": direction, "sysid": str(sysid),
                "mavlink_version": _mavlink_version(frame),
            }
            schema_name = f"mavlink.{self.dialect}.frame"
            cid = self._channel(f"/vehicle{sysid}/mavlink/{direction}", schema_name, "", b"",
                                RAW_MESSAGE_ENCODING, meta)
            self._write(cid, t, frame)
            if msg is None:
                msg = self._decode(frame)
            if msg is not None:
                self._write_decoded(sysid, direction, msg, t)
            self._after_write()

    def add_pose(self, sysid: int, t_ns: int | None, pos_enu: Vec, quat_xyzw: Vec) -> None:
        """Vehicle pose in the world (ENU) frame: ``/vehicle{sysid}/tf`` and ``/vehicle{sysid}/pose``."""
        t = self._t(t_ns)
        pos, rot = _vec3(pos_enu, "pos_enu"), _quat(quat_xyzw)
        tf = {
            "timestamp": stamp(t), "parent_frame_id": WORLD_FRAME, "child_frame_id": f"vehicle{sysid}",
            "translation": pos, "rotation": rot,
        }
        pose = {"timestamp": stamp(t), "frame_id": WORLD_FRAME, "pose": {"position": pos, "orientation": rot}}
        with self._lock:
            if not self._writable():
                return
            self._write_json(f"/vehicle{sysid}/tf", S.FRAME_TRANSFORM, t, tf)
            self._write_json(f"/vehicle{sysid}/pose", S.POSE_IN_FRAME, t, pose)
            self._after_write()

    def add_fix(self, sysid: int, t_ns: int | None, lat: float, lon: float, alt: float) -> None:
        """GNSS fix (degrees, metres AMSL) on ``/vehicle{sysid}/fix``."""
        t = self._t(t_ns)
        fix = {
            "timestamp": stamp(t), "frame_id": f"vehicle{sysid}", "latitude": float(lat),
            "longitude": float(lon), "altitude": float(alt),
            "position_covariance": [0.0] * 9, "position_covariance_type": 0,
        }
        with self._lock:
            if not self._writable():
                return
            self._write_json(f"/vehicle{sysid}/fix", S.LOCATION_FIX, t, fix)
            self._after_write()

    def add_scene(
        self, t_ns: int | None, obstacles: Sequence[Mapping[str, Any]], goals: Sequence[Sequence[float]],
        vehicles: Mapping[int, Vec] | None = None,
    ) -> None:
        """Obstacles, goals and vehicles as one ``foxglove.SceneUpdate`` on ``/scene``."""
        t = self._t(t_ns)
        update = scene_update(t, obstacles, goals, vehicles or {})
        with self._lock:
            if not self._writable():
                return
            self._write_json("/scene", S.SCENE_UPDATE, t, update)
            self._after_write()

    def add_log(self, t_ns: int | None, level: str, message: str, name: str) -> None:
        """``foxglove.Log`` on ``/log``; level is debug/info/warning/error/fatal (case-insensitive)."""
        t = self._t(t_ns)
        lvl = _LOG_LEVELS.get(str(level).lower(), 0)
        entry = {"timestamp": stamp(t), "level": lvl, "message": str(message), "name": str(name),
                 "file": "", "line": 0}
        with self._lock:
            if not self._writable():
                return
            self._write_json("/log", S.LOG, t, entry)
            self._after_write()

    def add_event(self, t_ns: int | None, topic: str, payload: Mapping[str, Any]) -> None:
        """Planner/mission/simulator event as JSON, e.g. topic ``"planner/setpoint"`` ->
        ``/planner/setpoint``, ``"mission/result"``, ``"sim/collision"``."""
        t = self._t(t_ns)
        full = event_topic(topic)
        if not isinstance(payload, Mapping):
            raise TypeError("event payload must be a dict")
        data = _dumps(payload)
        with self._lock:
            if not self._writable():
                return
            self._write(self._json_channel(full, S.EVENT), t, data)
            self._after_write()

    def add_state(self, sysid: int, t_ns: int | None, state: Mapping[str, Any]) -> None:
        """Vehicle state on ``/vehicle{sysid}/state``; ``pos``/``vel`` may be 3-sequences or
        ``{"x", "y", "z"}`` dicts (ENU); other keys are kept as given."""
        t = self._t(t_ns)
        obj = {k: v for k, v in state.items() if k not in ("pos", "vel", "att")}
        for key in ("pos", "vel"):
            if state.get(key) is not None:
                obj[key] = _vec3(state[key], key)
        if state.get("att") is not None:
            att = state["att"]
            obj["att"] = dict(att) if isinstance(att, Mapping) else _quat(att)
        obj["timestamp"] = stamp(t)
        obj["sysid"] = int(sysid)
        with self._lock:
            if not self._writable():
                return
            self._write_json(f"/vehicle{sysid}/state", S.VEHICLE_STATE, t, obj)
            self._after_write()


def _close_quietly(f: Any) -> OSError | None:
    """Close a file whose last flush may fail again (disk still full); the descriptor is closed either way."""
    try:
        f.close()
    except OSError as e:
        return e
    return None
