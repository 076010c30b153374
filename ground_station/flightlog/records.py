"""What the flight log's topics carry: names, schemas and messages, built once for every sink.

The MCAP writer (:mod:`.writer`) and the live Foxglove view (:mod:`.foxglove_live`) are both a
:class:`RecordSink`. Its ``add_pose``, ``add_fix``, ``add_scene``, ``add_log``, ``add_statustext``,
``add_event`` and ``add_state`` build the same :class:`Record` s here (topic, JSON Schema, message) and
hand them to the sink's ``_emit``, so a log and a live view show the same topics with the same schemas.
Times are Unix-epoch nanoseconds; positions ENU metres, quaternions (x, y, z, w).
"""

from __future__ import annotations

import json
import math
import re
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import orjson

from . import schemas as S

Vec = Sequence[float]

WORLD_FRAME = "world"
SCENE_TOPIC = "/scene"
LOG_TOPIC = "/log"
_TOPIC_RE = re.compile(r"[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*")
_LOG_LEVELS = {
    "unknown": 0, "debug": 1, "info": 2, "warn": 3, "warning": 3,
    "error": 4, "err": 4, "fatal": 5, "critical": 5,
}
#: MAV_SEVERITY (0 emergency .. 7 debug) -> foxglove.Log level name.
SEVERITY_LEVEL = {0: "fatal", 1: "fatal", 2: "error", 3: "error", 4: "warning", 5: "info", 6: "info", 7: "debug"}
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


def dumps_json(obj: Any) -> bytes:
    """Compact JSON bytes of ``jsonable(obj)`` (what every JSON topic carries). Records of plain Python values
    (nearly all of them) go straight to orjson (about 6x the standard library's encoder, and the ground station
    encodes some 50 records a vehicle a second); anything it refuses (numpy values, bytes, non-string keys,
    integers beyond 64 bits) falls back to `jsonable` and the standard library. orjson writes NaN and infinity
    as null, as `jsonable` does."""
    try:
        return orjson.dumps(obj)
    except TypeError:          # orjson.JSONEncodeError is a TypeError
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
        prim: dict[str, Any] = {"pose": _pose(pos), "size": _vec3(obstacle["size"], "size"), "color": color}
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


# --- topics and their records -----------------------------------------------------------------


@dataclass(frozen=True)
class Record:
    """One message on one topic: ``schema`` is a JSON Schema whose ``title`` is the schema name."""

    topic: str
    schema: Mapping[str, Any]
    message: dict[str, Any]


def tf_topic(sysid: int) -> str:
    return f"/vehicle{int(sysid)}/tf"


def pose_topic(sysid: int) -> str:
    return f"/vehicle{int(sysid)}/pose"


def fix_topic(sysid: int) -> str:
    return f"/vehicle{int(sysid)}/fix"


def state_topic(sysid: int) -> str:
    return f"/vehicle{int(sysid)}/state"


def log_time_ns(t_ns: int | None) -> int:
    """``t_ns`` as an int, or now when None; refuses times before the Unix epoch."""
    t = time.time_ns() if t_ns is None else int(t_ns)
    if t < 0:
        raise ValueError(f"log time must be >= 0 ns since the Unix epoch, got {t}")
    return t


def pose_records(sysid: int, t_ns: int, pos_enu: Vec, quat_xyzw: Vec) -> list[Record]:
    """``foxglove.FrameTransform`` world -> vehicle{sysid} and the same as a ``foxglove.PoseInFrame``."""
    pos, rot = _vec3(pos_enu, "pos_enu"), _quat(quat_xyzw)
    tf = {
        "timestamp": stamp(t_ns), "parent_frame_id": WORLD_FRAME, "child_frame_id": f"vehicle{sysid}",
        "translation": pos, "rotation": rot,
    }
    pose = {"timestamp": stamp(t_ns), "frame_id": WORLD_FRAME, "pose": {"position": pos, "orientation": rot}}
    return [Record(tf_topic(sysid), S.FRAME_TRANSFORM, tf), Record(pose_topic(sysid), S.POSE_IN_FRAME, pose)]


def fix_record(sysid: int, t_ns: int, lat: float, lon: float, alt: float) -> Record:
    """``foxglove.LocationFix`` (degrees, metres AMSL)."""
    fix = {
        "timestamp": stamp(t_ns), "frame_id": f"vehicle{sysid}", "latitude": float(lat),
        "longitude": float(lon), "altitude": float(alt),
        "position_covariance": [0.0] * 9, "position_covariance_type": 0,
    }
    return Record(fix_topic(sysid), S.LOCATION_FIX, fix)


def scene_record(
    t_ns: int, obstacles: Sequence[Mapping[str, Any]], goals: Sequence[Sequence[float]],
    vehicles: Mapping[int, Vec] | None = None,
) -> Record:
    return Record(SCENE_TOPIC, S.SCENE_UPDATE, scene_update(t_ns, obstacles, goals, vehicles or {}))


def log_record(t_ns: int, level: str, message: str, name: str) -> Record:
    """``foxglove.Log``; level is debug/info/warning/error/fatal (case-insensitive), else UNKNOWN."""
    entry = {"timestamp": stamp(t_ns), "level": _LOG_LEVELS.get(str(level).lower(), 0), "message": str(message),
             "name": str(name), "file": "", "line": 0}
    return Record(LOG_TOPIC, S.LOG, entry)


def event_record(t_ns: int, topic: str, payload: Mapping[str, Any]) -> Record:
    if not isinstance(payload, Mapping):
        raise TypeError("event payload must be a dict")
    return Record(event_topic(topic), S.EVENT, dict(payload))


def statustext_records(sysid: int, t_ns: int, severity: int, text: str) -> list[Record]:
    """A vehicle's STATUSTEXT as a ``/log`` line, and a ``/sim/collision`` event for a collision report."""
    records = [log_record(t_ns, SEVERITY_LEVEL.get(int(severity), "info"), text, f"vehicle{sysid}")]
    if text.startswith("Collision:"):
        records.append(event_record(t_ns, "sim/collision", {"sysid": int(sysid), "text": text}))
    return records


def state_record(sysid: int, t_ns: int, state: Mapping[str, Any]) -> Record:
    """``swarm.VehicleState``; ``pos``/``vel`` may be 3-sequences or ``{"x", "y", "z"}`` dicts (ENU)."""
    obj = {k: v for k, v in state.items() if k not in ("pos", "vel", "att")}
    for key in ("pos", "vel"):
        v = state.get(key)
        if isinstance(v, Mapping):            # components may be None (not yet heard)
            obj[key] = {k: None if v[k] is None else float(v[k]) for k in "xyz"}
        elif v is not None:
            obj[key] = _vec3(v, key)
    if state.get("att") is not None:
        att = state["att"]
        obj["att"] = dict(att) if isinstance(att, Mapping) else _quat(att)
    obj["timestamp"] = stamp(t_ns)
    obj["sysid"] = int(sysid)
    return Record(state_topic(sysid), S.VEHICLE_STATE, obj)


# --- sinks ------------------------------------------------------------------------------------


class RecordSink:
    """What the ground station and the simulator hand their poses, fixes, scene, texts and events to.

    Subclasses implement ``_emit`` (write or publish the records) and may override ``_due`` to skip a
    periodic topic (pose, fix, state) before its records are built, e.g. to bound a live view's rate.
    """

    def _emit(self, t_ns: int, records: Sequence[Record]) -> None:
        raise NotImplementedError

    def _emit_at(self, t_ns: int, records: Sequence[Record], wall_ns: int | None) -> None:
        """`_emit`, told the wall time the records were made at (`wall_ns`, None: the same as `t_ns`); a sink
        that keeps both (the MCAP writer: log time and publish time) overrides this."""
        self._emit(t_ns, records)

    def _due(self, topics: Sequence[str], t_ns: int) -> bool:
        return True

    # Every add_* takes the record's time (`t_ns`: the log's clock, the sim clock in a ground station's log) and
    # optionally the wall time it was made at (`wall_ns`).
    def add_pose(self, sysid: int, t_ns: int | None, pos_enu: Vec, quat_xyzw: Vec, wall_ns: int | None = None) -> None:
        """Vehicle pose in the world (ENU) frame: ``/vehicle{sysid}/tf`` and ``/vehicle{sysid}/pose``."""
        t = log_time_ns(t_ns)
        if self._due((tf_topic(sysid), pose_topic(sysid)), t):
            self._emit_at(t, pose_records(sysid, t, pos_enu, quat_xyzw), wall_ns)

    def add_fix(self, sysid: int, t_ns: int | None, lat: float, lon: float, alt: float,
                wall_ns: int | None = None) -> None:
        """GNSS fix (degrees, metres AMSL) on ``/vehicle{sysid}/fix``."""
        t = log_time_ns(t_ns)
        if self._due((fix_topic(sysid),), t):
            self._emit_at(t, [fix_record(sysid, t, lat, lon, alt)], wall_ns)

    def add_scene(
        self, t_ns: int | None, obstacles: Sequence[Mapping[str, Any]], goals: Sequence[Sequence[float]],
        vehicles: Mapping[int, Vec] | None = None, wall_ns: int | None = None,
    ) -> None:
        """Obstacles, goals and vehicles as one ``foxglove.SceneUpdate`` on ``/scene``."""
        t = log_time_ns(t_ns)
        self._emit_at(t, [scene_record(t, obstacles, goals, vehicles)], wall_ns)

    def add_log(self, t_ns: int | None, level: str, message: str, name: str, wall_ns: int | None = None) -> None:
        """``foxglove.Log`` on ``/log``; level is debug/info/warning/error/fatal (case-insensitive)."""
        t = log_time_ns(t_ns)
        self._emit_at(t, [log_record(t, level, message, name)], wall_ns)

    def add_statustext(self, sysid: int, t_ns: int | None, severity: int, text: str,
                       wall_ns: int | None = None) -> None:
        """A vehicle's STATUSTEXT (MAV_SEVERITY) on ``/log``; a collision report also on ``/sim/collision``."""
        t = log_time_ns(t_ns)
        self._emit_at(t, statustext_records(sysid, t, severity, text), wall_ns)

    def add_event(self, t_ns: int | None, topic: str, payload: Mapping[str, Any], wall_ns: int | None = None) -> None:
        """Planner/mission/simulator event as JSON, e.g. topic ``"planner/setpoint"`` ->
        ``/planner/setpoint``, ``"mission/result"``, ``"sim/collision"``. With `wall_ns`, the record also
        carries it as ``wall_time_ns``."""
        t = log_time_ns(t_ns)
        if wall_ns is not None:
            payload = {**payload, "wall_time_ns": int(wall_ns)}
        self._emit_at(t, [event_record(t, topic, payload)], wall_ns)

    def add_state(self, sysid: int, t_ns: int | None, state: Mapping[str, Any], wall_ns: int | None = None) -> None:
        """Vehicle state on ``/vehicle{sysid}/state``; ``pos``/``vel`` may be 3-sequences or
        ``{"x", "y", "z"}`` dicts (ENU); other keys are kept as given. With `wall_ns`, the record also carries it
        as ``wall_time_ns``."""
        t = log_time_ns(t_ns)
        if self._due((state_topic(sysid),), t):
            if wall_ns is not None:
                state = {**state, "wall_time_ns": int(wall_ns)}
            self._emit_at(t, [state_record(sysid, t, state)], wall_ns)
