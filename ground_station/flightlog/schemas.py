"""JSON Schemas for the flight log: Foxglove well-known types, MAVLink messages, swarm records.

The Foxglove schemas reproduce the published ``foxglove/schemas`` JSON Schemas (titles, fields,
enums and ``required`` lists; long descriptions shortened, the optional ``message_id`` /
``lineage`` fields left out). Foxglove recognises them by the exact schema name, which is the
``title`` of each dict here.
"""

from __future__ import annotations

import functools
import math
from typing import Any

# --- Foxglove building blocks ------------------------------------------------------------------


def _num(desc: str) -> dict[str, Any]:
    return {"type": "number", "description": desc}


def _time(desc: str) -> dict[str, Any]:
    return {
        "type": "object",
        "title": "time",
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
        },
        "description": desc,
    }


def _duration(desc: str) -> dict[str, Any]:
    return {
        "type": "object",
        "title": "duration",
        "properties": {
            "sec": {"type": "integer"},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
        },
        "description": desc,
    }


def _xyz(title: str, desc: str, what: str) -> dict[str, Any]:
    return {
        "title": title,
        "description": desc,
        "type": "object",
        "properties": {k: _num(f"{k} coordinate {what}") for k in "xyz"},
        "required": ["x", "y", "z"],
    }


def _vector3(desc: str) -> dict[str, Any]:
    return _xyz("foxglove.Vector3", desc, "length")


def _point3() -> dict[str, Any]:
    return _xyz("foxglove.Point3", "A point representing a position in 3D space", "position")


def _quaternion(desc: str) -> dict[str, Any]:
    return {
        "title": "foxglove.Quaternion",
        "description": desc,
        "type": "object",
        "properties": {k: _num(f"{k} value") for k in "xyzw"},
        "required": ["x", "y", "z", "w"],
    }


def _pose(desc: str) -> dict[str, Any]:
    return {
        "title": "foxglove.Pose",
        "description": desc,
        "type": "object",
        "properties": {
            "position": _vector3("Point denoting position in 3D space"),
            "orientation": _quaternion("Quaternion denoting orientation in 3D space"),
        },
        "required": ["position", "orientation"],
    }


def _color(desc: str) -> dict[str, Any]:
    names = {"r": "Red", "g": "Green", "b": "Blue", "a": "Alpha"}
    return {
        "title": "foxglove.Color",
        "description": desc,
        "type": "object",
        "properties": {k: _num(f"{v} value between 0 and 1") for k, v in names.items()},
        "required": ["r", "g", "b", "a"],
    }


def _key_value_pairs(desc: str) -> dict[str, Any]:
    return {
        "type": "array",
        "items": {
            "title": "foxglove.KeyValuePair",
            "description": "A key with its associated value",
            "type": "object",
            "properties": {
                "key": {"type": "string", "description": "Key"},
                "value": {"type": "string", "description": "Value"},
            },
            "required": ["key", "value"],
        },
        "description": desc,
    }


def _enum(title: str, desc: str, values: list[str]) -> dict[str, Any]:
    cases = [{"title": v, "const": i} for i, v in enumerate(values)]
    return {"title": title, "description": desc, "oneOf": cases}


def _array(items: dict[str, Any], desc: str) -> dict[str, Any]:
    return {"type": "array", "items": items, "description": desc}


def _primitive(title: str, desc: str, props: dict[str, Any]) -> dict[str, Any]:
    return {
        "title": title, "description": desc, "type": "object", "properties": props, "required": list(props),
    }


def _colors() -> dict[str, Any]:
    return _array(_color("A color in RGBA format"), "Per-point colors")


def _indices() -> dict[str, Any]:
    return _array({"type": "integer", "minimum": 0}, "Indices into the `points` and `colors` arrays")


_PRIMITIVES: dict[str, dict[str, Any]] = {
    "arrows": _primitive("foxglove.ArrowPrimitive", "A primitive representing an arrow", {
        "pose": _pose("Position of the arrow's tail and orientation of the arrow"),
        "shaft_length": _num("Length of the arrow shaft"),
        "shaft_diameter": _num("Diameter of the arrow shaft"),
        "head_length": _num("Length of the arrow head"),
        "head_diameter": _num("Diameter of the arrow head"),
        "color": _color("Color of the arrow"),
    }),
    "cubes": _primitive("foxglove.CubePrimitive", "A primitive representing a cube or rectangular prism", {
        "pose": _pose("Position of the center of the cube and orientation of the cube"),
        "size": _vector3("Size of the cube along each axis"),
        "color": _color("Color of the cube"),
    }),
    "spheres": _primitive("foxglove.SpherePrimitive", "A primitive representing a sphere or ellipsoid", {
        "pose": _pose("Position of the center of the sphere and orientation of the sphere"),
        "size": _vector3("Size (diameter) of the sphere along each axis"),
        "color": _color("Color of the sphere"),
    }),
    "cylinders": _primitive("foxglove.CylinderPrimitive", "A primitive representing a cylinder", {
        "pose": _pose("Position of the center of the cylinder; flat faces perpendicular to z"),
        "size": _vector3("Size of the cylinder's bounding box"),
        "bottom_scale": _num("0-1, ratio of the bottom face diameter to the bounding box"),
        "top_scale": _num("0-1, ratio of the top face diameter to the bounding box"),
        "color": _color("Color of the cylinder"),
    }),
    "lines": _primitive("foxglove.LinePrimitive", "A primitive representing a series of points", {
        "type": _enum("foxglove.LineType", "Drawing primitive to use for lines",
                      ["LINE_STRIP", "LINE_LOOP", "LINE_LIST"]),
        "pose": _pose("Origin of lines relative to reference frame"),
        "thickness": _num("Line thickness"),
        "scale_invariant": {"type": "boolean", "description": "Thickness in screen pixels (true)"},
        "points": _array(_point3(), "Points along the line"),
        "color": _color("Solid color to use for the whole line. Ignored if `colors` is non-empty."),
        "colors": _colors(),
        "indices": _indices(),
    }),
    "triangles": _primitive("foxglove.TriangleListPrimitive", "A primitive representing a set of triangles", {
        "pose": _pose("Origin of triangles relative to reference frame"),
        "points": _array(_point3(), "Vertices to use for triangles"),
        "color": _color("Solid color to use for the whole shape. Ignored if `colors` is non-empty."),
        "colors": _colors(),
        "indices": _indices(),
    }),
    "texts": _primitive("foxglove.TextPrimitive", "A primitive representing a text label", {
        "pose": _pose("Position of the center of the text box and orientation of the text"),
        "billboard": {"type": "boolean", "description": "Always face the camera (true)"},
        "font_size": _num("Font size (height of one line of text)"),
        "scale_invariant": {"type": "boolean", "description": "font_size in screen pixels (true)"},
        "color": _color("Color of the text"),
        "text": {"type": "string", "description": "Text"},
    }),
    "models": _primitive("foxglove.ModelPrimitive", "A primitive representing a 3D model file", {
        "pose": _pose("Origin of model relative to reference frame"),
        "scale": _vector3("Scale factor to apply to the model along each axis"),
        "color": _color("Solid color to use for the whole model if `override_color` is true."),
        "override_color": {"type": "boolean", "description": "Use `color` instead of embedded materials"},
        "url": {"type": "string", "description": "URL pointing to model file"},
        "media_type": {"type": "string", "description": "Media type of embedded model"},
        "data": {"type": "string", "contentEncoding": "base64", "description": "Embedded model"},
    }),
}

#: Every list field of a SceneEntity (Foxglove needs them all, empty lists are fine).
SCENE_ENTITY_LIST_FIELDS: tuple[str, ...] = ("metadata", *_PRIMITIVES)

FRAME_TRANSFORM: dict[str, Any] = {
    "title": "foxglove.FrameTransform",
    "description": "A transform between two reference frames in 3D space",
    "type": "object",
    "properties": {
        "timestamp": _time("Timestamp of transform"),
        "parent_frame_id": {"type": "string", "description": "Name of the parent frame"},
        "child_frame_id": {"type": "string", "description": "Name of the child frame"},
        "translation": _vector3("Translation component of the transform"),
        "rotation": _quaternion("Rotation component of the transform"),
    },
    "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
}

POSE_IN_FRAME: dict[str, Any] = {
    "title": "foxglove.PoseInFrame",
    "description": "A timestamped pose for an object or reference frame in 3D space",
    "type": "object",
    "properties": {
        "timestamp": _time("Timestamp of pose"),
        "frame_id": {"type": "string", "description": "Frame of reference for pose position and orientation"},
        "pose": _pose("Pose in 3D space"),
    },
    "required": ["timestamp", "frame_id", "pose"],
}

LOCATION_FIX: dict[str, Any] = {
    "title": "foxglove.LocationFix",
    "description": "A navigation satellite fix for any Global Navigation Satellite System",
    "type": "object",
    "properties": {
        "timestamp": _time("Timestamp of the message"),
        "frame_id": {"type": "string", "description": "Frame for the sensor"},
        "latitude": _num("Latitude in degrees"),
        "longitude": _num("Longitude in degrees"),
        "altitude": _num("Altitude in meters"),
        "position_covariance": {
            "type": "array",
            "items": {"type": "number"},
            "minItems": 9,
            "maxItems": 9,
            "description": "Position covariance (m^2), ENU, row-major",
        },
        "position_covariance_type": _enum(
            "foxglove.PositionCovarianceType",
            "Type of position_covariance",
            ["UNKNOWN", "APPROXIMATED", "DIAGONAL_KNOWN", "KNOWN"],
        ),
        "heading": _num("Heading (yaw angle), in radians, measured clockwise from north"),
        "velocity": _vector3("Velocity in local East-North-Up (ENU) frame in m/s"),
        "color": _color("Color used to visualize the location"),
        "metadata": _key_value_pairs("Additional user-provided metadata"),
    },
    "required": [
        "timestamp", "frame_id", "latitude", "longitude", "altitude",
        "position_covariance", "position_covariance_type",
    ],
}

LOG_LEVELS: tuple[str, ...] = ("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL")

LOG: dict[str, Any] = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": _time("Timestamp of log message"),
        "level": _enum("foxglove.LogLevel", "Log level", list(LOG_LEVELS)),
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}

_SCENE_ENTITY: dict[str, Any] = {
    "title": "foxglove.SceneEntity",
    "description": "A visual element in a 3D scene",
    "type": "object",
    "properties": {
        "timestamp": _time("Timestamp of the entity"),
        "frame_id": {"type": "string", "description": "Frame of reference"},
        "id": {"type": "string", "description": "Identifier for the entity"},
        "lifetime": _duration("Time after which the entity is removed; zero means forever"),
        "frame_locked": {"type": "boolean", "description": "Follow frame_id as it moves (true)"},
        "metadata": _key_value_pairs("Additional user-provided metadata associated with the entity"),
        **{k: _array(v, f"{v['title'].split('.')[1]}s") for k, v in _PRIMITIVES.items()},
    },
    "required": ["timestamp", "frame_id", "id", "lifetime", "frame_locked", *SCENE_ENTITY_LIST_FIELDS],
}

SCENE_UPDATE: dict[str, Any] = {
    "title": "foxglove.SceneUpdate",
    "description": "An update to the entities displayed in a 3D scene",
    "type": "object",
    "properties": {
        "deletions": _array({
            "title": "foxglove.SceneEntityDeletion",
            "description": "Command to remove previously published entities",
            "type": "object",
            "properties": {
                "timestamp": _time("Only matching entities earlier than this timestamp are deleted"),
                "type": _enum("foxglove.SceneEntityDeletionType", "Type of deletion action",
                              ["MATCHING_ID", "ALL"]),
                "id": {"type": "string", "description": "Identifier which must match if type is MATCHING_ID"},
            },
            "required": ["timestamp", "type", "id"],
        }, "Scene entities to delete"),
        "entities": _array(_SCENE_ENTITY, "Scene entities to add or replace"),
    },
    "required": ["deletions", "entities"],
}

FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = {
    s["title"]: s for s in (FRAME_TRANSFORM, POSE_IN_FRAME, LOCATION_FIX, LOG, SCENE_UPDATE)
}

# --- swarm records ------------------------------------------------------------------------------


def _nullable_xyz(desc: str) -> dict[str, Any]:
    return {
        "type": "object",
        "description": desc,
        "properties": {k: {"type": ["number", "null"]} for k in "xyz"},
        "required": ["x", "y", "z"],
    }


VEHICLE_STATE: dict[str, Any] = {
    "title": "swarm.VehicleState",
    "description": "Vehicle state as seen by the ground station (ENU, metres, m/s)",
    "type": "object",
    "properties": {
        "timestamp": _time("Timestamp of the state"),
        "sysid": {"type": "integer", "minimum": 0, "maximum": 255},
        "pos": _nullable_xyz("Position, ENU, m"),
        "vel": _nullable_xyz("Velocity, ENU, m/s"),
        "att": {
            "type": "object",
            "description": "Attitude quaternion (x, y, z, w)",
            "properties": {k: {"type": ["number", "null"]} for k in "xyzw"},
        },
        "mode": {"type": "string", "description": "Flight mode name"},
        "armed": {"type": "boolean"},
    },
    "required": ["timestamp", "sysid"],
    "additionalProperties": True,
}

EVENT: dict[str, Any] = {
    "title": "swarm.Event",
    "description": "Planner/mission decision or simulator event (free-form JSON object)",
    "type": "object",
}

# --- MAVLink -----------------------------------------------------------------------------------

_INT_RANGES: dict[str, tuple[int, int]] = {
    "int8_t": (-(2**7), 2**7 - 1),
    "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
    "uint8_t_mavlink_version": (0, 2**8 - 1),
}
_FLOAT_TYPES = {"float", "double"}

MAVLINK_HEADER: dict[str, Any] = {
    "type": "object",
    "description": "MAVLink frame header",
    "properties": {
        "msgid": {"type": "integer", "minimum": 0},
        "sysid": {"type": "integer", "minimum": 0, "maximum": 255},
        "compid": {"type": "integer", "minimum": 0, "maximum": 255},
        "seq": {"type": "integer", "minimum": 0, "maximum": 255},
    },
    "required": ["msgid", "sysid", "compid", "seq"],
}


@functools.lru_cache(maxsize=1024)
def mavlink_fields(msg_cls: type) -> list[tuple[str, str, int]]:
    """(name, C type, array length or 0) per field, in pymavlink's ``fieldnames`` order (cached per class).

    ``fieldtypes`` follows ``fieldnames`` but ``array_lengths`` follows ``ordered_fieldnames``
    (wire order), so the lengths are matched by name.
    """
    cls: Any = msg_cls                  # (a pymavlink message class: its field tables are class attributes)
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    return [(n, t, lengths.get(n, 0)) for n, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)]


def _scalar_schema(ctype: str) -> dict[str, Any]:
    if ctype in _FLOAT_TYPES:
        return {"type": ["number", "null"]}
    lo, hi = _INT_RANGES.get(ctype, (None, None))
    if lo is None:
        return {"type": ["number", "null"]}
    return {"type": "integer", "minimum": lo, "maximum": hi}


def mavlink_json_schema(msg_cls: type) -> dict[str, Any]:
    """JSON Schema for one pymavlink message class (char arrays as strings, NaN floats as null)."""
    units = getattr(msg_cls, "fieldunits_by_name", {}) or {}
    enums = getattr(msg_cls, "fieldenums_by_name", {}) or {}
    props: dict[str, Any] = {}
    cls: Any = msg_cls
    for name, ctype, n in mavlink_fields(msg_cls):
        if ctype == "char":
            spec: dict[str, Any] = {"type": "string"}
        elif n:
            spec = {"type": "array", "items": _scalar_schema(ctype), "minItems": n, "maxItems": n}
        else:
            spec = _scalar_schema(ctype)
        notes = [f"{ctype}[{n}]" if n else ctype]
        if name in units:
            notes.append(f"units: {units[name]}")
        if name in enums:
            notes.append(f"enum: {enums[name]}")
        spec["description"] = "; ".join(notes)
        props[name] = spec
    props["_header"] = MAVLINK_HEADER
    return {
        "title": f"mavlink.{cls.msgname}",
        "description": f"MAVLink message {cls.msgname} (id {cls.id}), decoded by pymavlink",
        "type": "object",
        "properties": props,
        "required": [*cls.fieldnames, "_header"],
        "additionalProperties": False,
    }


def _clean_float(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _char_text(v: Any) -> str:
    if isinstance(v, (bytes, bytearray)):
        return bytes(v).split(b"\x00", 1)[0].decode("utf-8", errors="backslashreplace")
    return str(v).split("\x00", 1)[0]


@functools.lru_cache(maxsize=1024)
def _scalar_plan(msg_cls: type) -> tuple[tuple[str, ...], tuple[str, ...]] | None:
    """(field names, float field names) of a class whose fields are all scalars (most telemetry), else None."""
    fields = mavlink_fields(msg_cls)
    if any(n or ctype == "char" for _, ctype, n in fields):
        return None
    return tuple(f for f, _, _ in fields), tuple(f for f, ctype, _ in fields if ctype in _FLOAT_TYPES)


def _scalar_fields(msg: Any) -> dict[str, Any] | None:
    """The flight log's hot path: a message of only scalar fields as a dict of its attributes, non-finite floats
    as None; None for other classes (or an attribute that is not a number), which take the general path."""
    msg_cls: type = type(msg)       # (typed: to mypy a type[Any] is not the Hashable that lru_cache takes)
    plan = _scalar_plan(msg_cls)
    if plan is None:
        return None
    names, floats = plan
    try:
        d = msg.__dict__
        out = {name: d[name] for name in names}
        for name in floats:
            v = out[name]
            if v - v != 0:              # NaN or +-inf (a finite number gives exactly 0)
                out[name] = None
    except (KeyError, TypeError):
        return None
    return out


def mavlink_to_json(msg: Any) -> dict[str, Any]:
    """Plain-JSON dict of a pymavlink message that validates against ``mavlink_json_schema``."""
    out = _scalar_fields(msg)
    if out is None:
        out = {}
        msg_cls: type = type(msg)
        for name, ctype, n in mavlink_fields(msg_cls):
            v = getattr(msg, name)
            if ctype == "char":
                out[name] = _char_text(v)
            elif n:
                seq = list(v) if isinstance(v, (bytes, bytearray, list, tuple)) else [v]
                seq = (seq + [0] * n)[:n]  # pymavlink pads decoded arrays; pad locally built ones too
                out[name] = [_clean_float(x) for x in seq]
            else:
                out[name] = _clean_float(v)
    header = msg._header
    out["_header"] = {
        "msgid": int(header.msgId),
        "sysid": int(header.srcSystem or 0),
        "compid": int(header.srcComponent or 0),
        "seq": int(header.seq or 0),
    }
    return out
