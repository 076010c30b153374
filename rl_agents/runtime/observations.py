"""The one observation function: vehicle states + task context -> each agent's local observation.

NumPy on plain arrays (ENU positions/velocities in m, m/s; no simulator or autopilot objects; the obstacle
geometry compiled, `obstacle_kernel`), so training (in-process) and the ground-station planner (MAVLink
telemetry) build identical inputs.

Every array may carry leading batch axes ``...`` (e.g. E parallel episodes); agents are the axis before
the last. Per agent, in this order (fields of size 0 are left out of ``ObservationSpec.fields``):

=============  ==========================  =======================================================
field          size                        content (world ENU frame, D = 3 or 2 for fixed altitude)
=============  ==========================  =======================================================
goal           D (cartesian) or 3 (polar)  goal - pos, / pos_scale_m, norm clipped to goal_clip;
                                           polar: (dist / pos_scale_m clipped, sin, cos of bearing)
goal_vel       D                           goal velocity / vel_scale_m_s (moving goals)
vel            D                           own velocity / vel_scale_m_s
attitude       9                           body->world rotation matrix, row-major
body_rates     3                           FLU body rates / rate_scale_rad_s
neighbors      K * (2D + 1)                K nearest other live vehicles, nearest first: rel pos /
                                           pos_scale_m, rel vel / vel_scale_m_s, mask (1 real, 0 pad)
ranges         R                           range-finder readings / range_max_m (1 = nothing in range)
obstacles      J * (D + 1)                 J nearest obstacle surface points: rel pos / pos_scale_m,
                                           mask
extra          X                           task features, passed through unchanged
=============  ==========================  =======================================================

Neighbours beyond ``neighbor_range_m`` and obstacles beyond ``obstacle_range_m`` are masked out, and K,
J are fixed, so the size does not depend on how many vehicles fly: one policy flies 2 or 8. Every feature is
clipped to +-10 (``OBS_BOUND``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rl_agents.runtime.neighbor_kernel import neighbor_features
from rl_agents.runtime.obstacle_kernel import nearest_obstacle_features, nearest_points

OBS_FORMAT_VERSION = 1
OBS_BOUND = 10.0        # every feature is clipped to +-OBS_BOUND (the observation space's bounds)

# obstacle rows: kind, centre x, y, z, a, b, c (box: half extents a, b, c; cylinder (vertical): radius a,
# half height c; sphere: radius a)
OBSTACLE_BOX, OBSTACLE_CYLINDER, OBSTACLE_SPHERE = 0.0, 1.0, 2.0
OBSTACLE_COLS = 7
_KIND_CODES = {"box": OBSTACLE_BOX, "cylinder": OBSTACLE_CYLINDER, "sphere": OBSTACLE_SPHERE}


@dataclass(frozen=True)
class ObservationConfig:
    """What goes into an observation, and its scales. Frozen: it is part of a policy's contract."""

    dims: int = 3                       # 3, or 2 for fixed-altitude tasks (z components dropped)
    goal: str = "cartesian"             # cartesian | polar | none
    goal_vel: bool = False
    vel: bool = True
    attitude: bool = False
    body_rates: bool = False
    k_neighbors: int = 0
    neighbor_range_m: float = math.inf
    n_ranges: int = 0
    range_max_m: float = 4.0
    k_obstacles: int = 0
    obstacle_range_m: float = math.inf
    extra_dim: int = 0
    extra_names: tuple[str, ...] = ()
    pos_scale_m: float = 1.0
    vel_scale_m_s: float = 1.0
    rate_scale_rad_s: float = 10.0
    goal_clip: float = 3.0

    def __post_init__(self) -> None:
        if self.dims not in (2, 3):
            raise ValueError(f"dims must be 2 or 3, got {self.dims}")
        if self.goal not in ("cartesian", "polar", "none"):
            raise ValueError(f"goal must be one of cartesian, polar, none; got {self.goal!r}")
        for name in ("k_neighbors", "n_ranges", "k_obstacles", "extra_dim"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")
        if self.extra_names and len(self.extra_names) != self.extra_dim:
            raise ValueError("extra_names must name every extra feature")


@dataclass(frozen=True)
class ObservationSpec:
    """Layout of one agent's observation: (field, size) pairs, their total, and the config behind them.

    Checkpoints carry ``to_dict()``; ``check_compatible`` refuses a policy built for another layout.
    """

    config: ObservationConfig
    fields: tuple[tuple[str, int], ...]
    version: int = OBS_FORMAT_VERSION

    @classmethod
    def from_config(cls, config: ObservationConfig) -> ObservationSpec:
        c, d = config, config.dims
        sizes = [
            ("goal", 0 if c.goal == "none" else (3 if c.goal == "polar" else d)),
            ("goal_vel", d if c.goal_vel else 0),
            ("vel", d if c.vel else 0),
            ("attitude", 9 if c.attitude else 0),
            ("body_rates", 3 if c.body_rates else 0),
            ("neighbors", c.k_neighbors * (2 * d + 1)),
            ("ranges", c.n_ranges),
            ("obstacles", c.k_obstacles * (d + 1)),
            ("extra", c.extra_dim),
        ]
        return cls(config, tuple((n, s) for n, s in sizes if s > 0))

    @property
    def size(self) -> int:
        return sum(s for _, s in self.fields)

    @property
    def names(self) -> list[str]:
        return [n for n, _ in self.fields]

    def slices(self) -> dict[str, slice]:
        """Where each field sits in the observation vector."""
        out, start = {}, 0
        for name, size in self.fields:
            out[name] = slice(start, start + size)
            start += size
        return out

    def to_dict(self) -> dict[str, Any]:
        cfg = dataclasses.asdict(self.config)
        cfg["extra_names"] = list(cfg["extra_names"])
        return {"version": self.version, "size": self.size, "fields": [list(f) for f in self.fields], "config": cfg}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ObservationSpec:
        cfg = dict(data["config"])
        cfg["extra_names"] = tuple(cfg.get("extra_names", ()))
        spec = cls.from_config(ObservationConfig(**cfg))
        if int(data.get("version", -1)) != spec.version:
            raise ValueError(f"observation format version {data.get('version')} != {spec.version}")
        return spec

    def check_compatible(self, other: ObservationSpec | dict[str, Any], what: str = "checkpoint") -> None:
        """Raise ValueError naming both layouts when `other` (e.g. a checkpoint's spec) differs from this one."""
        theirs = other if isinstance(other, ObservationSpec) else ObservationSpec.from_dict(other)
        if theirs.to_dict() != self.to_dict():
            raise ValueError(f"observation spec mismatch: {what} has {theirs.describe()}, task has {self.describe()}")

    def describe(self) -> str:
        return f"v{self.version} [{', '.join(f'{n}:{s}' for n, s in self.fields)}] = {self.size}"


# ---- obstacles ----------------------------------------------------------------------------------
def obstacle_array(obstacles: Sequence[Any]) -> np.ndarray:
    """(M, 7) obstacle rows from objects with kind, pos_m, size_m, radius_m, height_m (`sitl.scenario.Obstacle`)
    or dicts with the same keys."""
    rows = np.zeros((len(obstacles), OBSTACLE_COLS))
    for j, o in enumerate(obstacles):
        get: Callable[[str], Any] = o.get if isinstance(o, dict) else functools.partial(getattr, o)
        kind = get("kind")
        rows[j, 0] = _KIND_CODES[kind]
        rows[j, 1:4] = get("pos_m")
        if kind == "box":
            rows[j, 4:7] = np.asarray(get("size_m"), dtype=float) / 2
        elif kind == "cylinder":
            rows[j, 4], rows[j, 6] = get("radius_m"), get("height_m") / 2
        else:
            rows[j, 4] = get("radius_m")
    return rows


def nearest_obstacle_points(pos: np.ndarray, obstacles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest surface point of every obstacle to every position (`rl_agents.runtime.obstacle_kernel`).

    pos (..., A, 3), obstacles (..., M, 7) -> points (..., A, M, 3), distances (..., A, M) (0 inside).
    """
    pos, obstacles = np.asarray(pos, dtype=float), np.asarray(obstacles, dtype=float)
    lead = np.broadcast_shapes(pos.shape[:-2], obstacles.shape[:-2])
    a_n, m_n = pos.shape[-2], obstacles.shape[-2]
    p = np.ascontiguousarray(np.broadcast_to(pos, lead + pos.shape[-2:])).reshape(-1, a_n, 3)
    rows = np.ascontiguousarray(np.broadcast_to(obstacles, lead + obstacles.shape[-2:])).reshape(-1, m_n, OBSTACLE_COLS)
    points = np.empty((p.shape[0], a_n, m_n, 3))
    dist = np.empty((p.shape[0], a_n, m_n))
    nearest_points(p, rows, points, dist)
    return points.reshape(lead + (a_n, m_n, 3)), dist.reshape(lead + (a_n, m_n))


# ---- neighbours -----------------------------------------------------------------------------------
def nearest_neighbors(pos: np.ndarray, k: int, alive: np.ndarray | None = None,
                      max_range_m: float = math.inf, dims: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Indices (..., A, k) of each agent's k nearest other live agents (nearest first) and a mask (..., A, k).

    Padding entries (fewer than k others, dead or out of range) have mask False and index 0.
    """
    a = pos.shape[-2]
    rel = pos[..., None, :, :dims] - pos[..., :, None, :dims]               # (..., A, A, D): j - i
    d2 = np.einsum("...d,...d->...", rel, rel)
    d2 = d2 + np.where(np.eye(a, dtype=bool), np.inf, 0.0)
    if alive is not None:
        d2 = np.where(alive[..., None, :], d2, np.inf)
    kk = min(k, max(a - 1, 0))
    if kk == 0:
        shape = pos.shape[:-1] + (k,)
        return np.zeros(shape, dtype=np.int64), np.zeros(shape, dtype=bool)
    idx = np.argsort(d2, axis=-1, kind="stable")[..., :kk]
    dsel = np.take_along_axis(d2, idx, axis=-1)
    mask = dsel <= max_range_m * max_range_m
    if kk < k:
        pad = pos.shape[:-1] + (k - kk,)
        idx = np.concatenate([idx, np.zeros(pad, dtype=np.int64)], axis=-1)
        mask = np.concatenate([mask, np.zeros(pad, dtype=bool)], axis=-1)
    return np.where(mask, idx, 0), mask


# ---- the observation function -------------------------------------------------------------------------
def _clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v * np.minimum(1.0, limit / np.maximum(n, 1e-12))


def build_observations(spec: ObservationSpec, pos: np.ndarray, vel: np.ndarray, *,
                       goal: np.ndarray | None = None, goal_vel: np.ndarray | None = None,
                       rot: np.ndarray | None = None, body_rates: np.ndarray | None = None,
                       alive: np.ndarray | None = None, ranges: np.ndarray | None = None,
                       obstacles: np.ndarray | None = None, extra: np.ndarray | None = None) -> np.ndarray:
    """Observations (..., A, spec.size) float32 of every agent.

    pos, vel (..., A, 3) ENU; goal, goal_vel (..., A, 3); rot (..., A, 3, 3) body->world; body_rates (..., A, 3)
    FLU; alive (..., A) bool (dead agents are nobody's neighbour); ranges (..., A, R) metres; obstacles
    (..., M, 7) rows of `obstacle_array`; extra (..., A, X). Only the inputs the spec uses are required.
    """
    c, d = spec.config, spec.config.dims
    pos, vel = np.asarray(pos, dtype=float), np.asarray(vel, dtype=float)
    parts: list[np.ndarray] = []
    for name, _size in spec.fields:
        if name == "goal":
            rel = _need(goal, "goal")[..., :3] - pos
            if c.goal == "polar":
                dist = np.linalg.norm(rel[..., :2], axis=-1)
                bearing = np.arctan2(rel[..., 1], rel[..., 0])
                parts.append(np.stack([np.minimum(dist / c.pos_scale_m, c.goal_clip), np.sin(bearing),
                                       np.cos(bearing)], axis=-1))
            else:
                parts.append(_clip_norm(rel[..., :d] / c.pos_scale_m, c.goal_clip))
        elif name == "goal_vel":
            parts.append(_need(goal_vel, "goal_vel")[..., :d] / c.vel_scale_m_s)
        elif name == "vel":
            parts.append(vel[..., :d] / c.vel_scale_m_s)
        elif name == "attitude":
            r = _need(rot, "rot")
            parts.append(r.reshape(r.shape[:-2] + (9,)))
        elif name == "body_rates":
            parts.append(np.clip(_need(body_rates, "body_rates") / c.rate_scale_rad_s, -5.0, 5.0))
        elif name == "neighbors":
            parts.append(_neighbor_features(c, pos, vel, alive))
        elif name == "ranges":
            r = _need(ranges, "ranges")[..., :c.n_ranges]
            parts.append(np.clip(r / c.range_max_m, 0.0, 1.0))
        elif name == "obstacles":
            parts.append(_obstacle_features(c, pos, _need(obstacles, "obstacles")))
        elif name == "extra":
            x = _need(extra, "extra")
            if x.shape[-1] != c.extra_dim:
                raise ValueError(f"extra has {x.shape[-1]} features, spec wants {c.extra_dim}")
            parts.append(x)
    lead = pos.shape[:-1]
    out = np.concatenate([np.broadcast_to(p, lead + p.shape[-1:]) for p in parts], axis=-1)
    return np.clip(out, -OBS_BOUND, OBS_BOUND).astype(np.float32)


def _need(x: np.ndarray | None, name: str) -> np.ndarray:
    if x is None:
        raise ValueError(f"the observation spec uses {name!r} but it was not given")
    return np.asarray(x, dtype=float)


def _neighbor_features(c: ObservationConfig, pos: np.ndarray, vel: np.ndarray,
                       alive: np.ndarray | None) -> np.ndarray:
    """Per agent, its k nearest live others (`nearest_neighbors`' choice): relative position and velocity, and a
    1.0 mask, zeros for none; compiled (`neighbor_kernel`), the NumPy form's numbers bit for bit."""
    d, k = c.dims, c.k_neighbors
    lead, a = pos.shape[:-2], pos.shape[-2]
    flat_pos = np.ascontiguousarray(pos, dtype=float).reshape(-1, a, pos.shape[-1])
    flat_vel = np.ascontiguousarray(np.broadcast_to(vel, pos.shape), dtype=float).reshape(-1, a, pos.shape[-1])
    live = np.ones(lead + (a,), dtype=bool) if alive is None else np.broadcast_to(alive, lead + (a,))
    out = np.empty((flat_pos.shape[0], a, k * (2 * d + 1)))
    neighbor_features(flat_pos, flat_vel, np.ascontiguousarray(live).reshape(-1, a), k, d,
                      c.neighbor_range_m * c.neighbor_range_m, c.pos_scale_m, c.vel_scale_m_s, out)
    return out.reshape(lead + (a, k * (2 * d + 1)))


def _obstacle_features(c: ObservationConfig, pos: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
    """Per agent, its k nearest obstacles' nearest surface points relative to it and a 1.0 mask (zeros beyond
    obstacle_range_m or past the obstacles there are); horizontal distances rank them when dims == 2. Compiled
    (`obstacle_kernel.nearest_obstacle_features`), the NumPy form's numbers bit for bit."""
    d, k = c.dims, c.k_obstacles
    lead, a = pos.shape[:-2], pos.shape[-2]
    m_count = obstacles.shape[-2]
    if m_count == 0:
        return np.zeros(lead + (a, k * (d + 1)))
    points, dist = nearest_obstacle_points(pos, obstacles)
    lead = points.shape[:-3]
    flat_pos = np.ascontiguousarray(np.broadcast_to(pos, lead + pos.shape[-2:]), dtype=float).reshape(-1, a, 3)
    feats = np.zeros((flat_pos.shape[0], a, k, d + 1))
    nearest_obstacle_features(flat_pos, points.reshape(-1, a, m_count, 3), dist.reshape(-1, a, m_count), k, d,
                              c.obstacle_range_m, c.pos_scale_m, feats)
    return feats.reshape(lead + (a, k * (d + 1)))


def warm_observation_kernels() -> None:
    """Compile the neighbour and obstacle feature kernels, or load them from numba's cache, now rather than at the
    first observation (see `rl_agents.runtime.safety.warm_guard`)."""
    c = ObservationConfig(k_neighbors=1, k_obstacles=1)
    pos = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    _neighbor_features(c, pos, np.zeros_like(pos), np.ones(2, dtype=bool))
    _obstacle_features(c, pos, np.zeros((1, OBSTACLE_COLS)))
