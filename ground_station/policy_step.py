"""The `run_policy` mission step: its goal forms, checked when the mission file is loaded, and turned into the
planner's goals when the step runs.

    - run_policy: {task: swarm_goto, checkpoint: ../rl_agents/policies/swarm_goto.pt,
                   goals: {1: [2, 0, 1.5], 2: [-2, 0, 1.5]}}                 # a goal per vehicle
    - run_policy: {task: swarm_goto, checkpoint: ..., goals: {formation: circle, spacing: 1.2, center: [0, 0, 2]}}
    - run_policy: {task: swarm_goto, checkpoint: ...,
                   follow: {leader: 1, offset: [-1.5, 0, 0], spacing: 1.2, path: [[4, 0, 2], [4, 4, 2]], speed: 0.5}}
    - run_policy: {..., follow: {leader: 1, offsets: {2: [-1, 1, 0], 3: [-1, -1, 0]}, mission: leader.waypoints}}
    - run_policy: {..., scenario: obstacle_course}     # the static obstacles the policy sees

Formation slots go to the vehicles with the least total distance (`ground_station.assignment`, the Hungarian
method). With `follow`, the policy flies every step vehicle but the leader; each follower's goal is the leader's
position plus its own offset (`offsets`, or slots of `formation` (default line) with `spacing` around `offset`),
and the goal velocity is the leader's velocity; offsets are ENU (`offset_frame: world`, the default) or turn
with the leader's direction of travel (`offset_frame: travel`: x ahead, y to its left). The leader flies `path`
(the ground station streams a position setpoint moving along it at `speed`, with the velocity as feed-forward)
or its own WPL `mission` in AUTO. The obstacles come from `scenario` (a shipped name or a YAML file), else the
mission's `scenario`, else the policy's own task option `scenario`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from frames.safe_input import did_you_mean, short_repr
from ground_station.assignment import assign_slots
from ground_station.missions import MissionFileError, load_wpl

POLICY_FORMATIONS = ("line", "column", "circle", "grid")
GOAL_FORMATION_KEYS = {"formation", "spacing", "center"}
FOLLOW_KEYS = {"leader", "offset", "offsets", "formation", "spacing", "path", "speed", "mission", "offset_frame"}
OFFSET_FRAMES = ("world", "travel")
DEFAULT_SPACING_M = 1.5
DEFAULT_CENTER_M = [0.0, 0.0, 2.0]
DEFAULT_LEADER_SPEED_M_S = 0.5
# a scenario name or YAML path -> its obstacles as scene dicts ({"type", "pos", "size" | "radius", "height"});
# raises ValueError naming what is wrong. `swarm fly` passes one built on sitl.scenario (the ground station
# loads no simulator code itself).
ScenarioLoader = Callable[[str], list[dict[str, Any]]]


class StepError(ValueError):
    """What is wrong with one option of a run_policy step (the caller adds the file and the step)."""


def _is_sysid(k: Any) -> bool:
    return isinstance(k, int) and not isinstance(k, bool) and 1 <= k <= 255


def _vec3(name: str, value: Any) -> list[float]:
    if not isinstance(value, list) or len(value) != 3 or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value):
        raise StepError(f"{name}: must be a list of 3 finite numbers, got {short_repr(value)}")
    return [float(v) for v in value]


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise StepError(f"{name}: must be a finite number, got {short_repr(value)}")
    return float(value)


def _formation(name: str, value: Any) -> str:
    if value not in POLICY_FORMATIONS:
        raise StepError(f"{name}: must be one of {', '.join(POLICY_FORMATIONS)}, got {short_repr(value)}"
                        f"{did_you_mean(value, POLICY_FORMATIONS)}")
    return value


def _spacing(name: str, value: Any, min_separation_m: float) -> float:
    s = _number(name, value)
    if s <= 0:
        raise StepError(f"{name}: must be > 0, got {s:g}")
    if s < min_separation_m:
        raise StepError(f"{name}: {s:g} m is closer than the policy's minimum separation {min_separation_m:g} m")
    return s


def _sysid_map(name: str, value: Any, allowed: list[int], whose: str) -> dict[int, list[float]]:
    if not isinstance(value, dict) or not value:
        raise StepError(f"{name}: must be a mapping of sysid: [x, y, z], got {short_repr(value)}")
    out = {}
    for k, v in value.items():
        if not _is_sysid(k):
            raise StepError(f"{name}: key {short_repr(k)} is not a sysid (1..255)")
        if k not in allowed:
            raise StepError(f"{name}: sysid {k} is not one of {whose} {sorted(allowed)}")
        out[k] = _vec3(f"{name}.{k}", v)
    missing = sorted(set(allowed) - set(out))
    if missing:
        raise StepError(f"{name}: no goal for vehicles {missing}")
    return out


def check_goals(goals: Any, step_vehicles: list[int], mission_vehicles: list[int],
                min_separation_m: float) -> Any:
    """`goals` of a run_policy step, checked: "swap", {sysid: [x, y, z]} for every step vehicle, or
    {formation, spacing, center}."""
    if goals == "swap":
        return goals
    if not isinstance(goals, dict) or not goals:
        raise StepError(f"goals: must be 'swap', a mapping sysid: [x, y, z] or {{formation: ..., spacing: ..., "
                        f"center: [x, y, z]}}, got {short_repr(goals)}")
    if "formation" in goals or any(isinstance(k, str) for k in goals):
        unknown = sorted(str(k) for k in goals if k not in GOAL_FORMATION_KEYS)
        if unknown:
            hint = did_you_mean(unknown[0], GOAL_FORMATION_KEYS)
            raise StepError(f"goals: unknown key {short_repr(unknown[0])}{hint} (a formation takes "
                            f"{', '.join(sorted(GOAL_FORMATION_KEYS))}; goals per vehicle are keyed by sysid)")
        if "formation" not in goals:
            raise StepError("goals: needs `formation` (one of " + ", ".join(POLICY_FORMATIONS) + ")")
        return {"formation": _formation("goals.formation", goals["formation"]),
                "spacing": _spacing("goals.spacing", goals.get("spacing", DEFAULT_SPACING_M), min_separation_m),
                "center": _vec3("goals.center", goals.get("center", DEFAULT_CENTER_M))}
    for k in goals:
        if _is_sysid(k) and k not in mission_vehicles:
            raise StepError(f"goals: sysid {k} is not one of the mission's {sorted(mission_vehicles)}")
    return _sysid_map("goals", goals, step_vehicles, "the step's vehicles")


def check_follow(follow: Any, step_vehicles: list[int], mission_vehicles: list[int], min_separation_m: float,
                 max_speed_m_s: float, base_dir: Path) -> tuple[dict[str, Any], list | None]:
    """`follow` of a run_policy step, checked; returns it and the leader's WPL mission items (or None)."""
    if not isinstance(follow, dict):
        raise StepError("follow: must be a mapping {leader: SYSID, offset: [x, y, z], path: [...]}, "
                        f"got {short_repr(follow)}")
    unknown = sorted(str(k) for k in follow if k not in FOLLOW_KEYS)
    if unknown:
        raise StepError(f"follow: unknown key {short_repr(unknown[0])}{did_you_mean(unknown[0], FOLLOW_KEYS)} "
                        f"(valid: {', '.join(sorted(FOLLOW_KEYS))})")
    if "leader" not in follow:
        raise StepError("follow: leader: required (the sysid of the vehicle to follow)")
    leader = follow["leader"]
    if not _is_sysid(leader):
        raise StepError(f"follow.leader: must be a sysid (1..255), got {short_repr(leader)}")
    if leader not in mission_vehicles:
        raise StepError(f"follow.leader: sysid {leader} is not one of the mission's {sorted(mission_vehicles)}")
    if leader not in step_vehicles:
        raise StepError(f"follow.leader: sysid {leader} is not one of the step's vehicles {sorted(step_vehicles)}")
    followers = [s for s in step_vehicles if s != leader]
    if not followers:
        raise StepError(f"follow: no vehicle to follow leader {leader} (the step flies only the leader)")
    out: dict[str, Any] = {"leader": leader, "followers": followers}
    frame = follow.get("offset_frame", "world")
    if frame not in OFFSET_FRAMES:
        raise StepError(f"follow.offset_frame: must be one of {', '.join(OFFSET_FRAMES)}, got {short_repr(frame)}")
    out["offset_frame"] = frame
    if "offsets" in follow:
        if "offset" in follow or "formation" in follow or "spacing" in follow:
            raise StepError("follow: give `offsets` (one per follower) or `offset` with `formation`/`spacing`, "
                            "not both")
        offsets = follow["offsets"]
        if isinstance(offsets, dict) and leader in offsets:
            raise StepError(f"follow.offsets: sysid {leader} is the leader, it has no offset")
        if isinstance(offsets, dict):
            for k in offsets:
                if _is_sysid(k) and k not in mission_vehicles:
                    raise StepError(f"follow.offsets: sysid {k} is not one of the mission's {sorted(mission_vehicles)}")
        out["offsets"] = _sysid_map("follow.offsets", offsets, followers, "the followers")
    else:
        out["offset"] = _vec3("follow.offset", follow.get("offset", [-DEFAULT_SPACING_M, 0.0, 0.0]))
        out["formation"] = _formation("follow.formation", follow.get("formation", "line"))
        out["spacing"] = _spacing("follow.spacing", follow.get("spacing", DEFAULT_SPACING_M), min_separation_m)
    wpl = None
    if ("path" in follow) == ("mission" in follow):
        raise StepError("follow: give the leader's `path` (flown by the ground station) or its `mission` "
                        "(a WPL file it flies in AUTO), one of the two")
    if "path" in follow:
        path = follow["path"]
        if not isinstance(path, list) or not path:
            raise StepError(f"follow.path: must be a non-empty list of [x, y, z], got {short_repr(path)}")
        out["path"] = [_vec3(f"follow.path[{i}]", p) for i, p in enumerate(path)]
        speed = _number("follow.speed", follow.get("speed", DEFAULT_LEADER_SPEED_M_S))
        if not 0 < speed <= max_speed_m_s:
            raise StepError(f"follow.speed: must be in (0, {max_speed_m_s:g}] m/s (the policy's top speed, or "
                            f"the followers fall behind), got {speed:g}")
        out["speed"] = speed
    else:
        if "speed" in follow:
            raise StepError("follow.speed: only with `path` (a WPL mission flies at its own WPNAV_SPEED)")
        file = follow["mission"]
        if not isinstance(file, str) or not file:
            raise StepError(f"follow.mission: must be a WPL file name, got {short_repr(file)}")
        wpl_path = Path(file) if Path(file).is_absolute() else base_dir / file
        try:
            wpl = load_wpl(wpl_path)
        except MissionFileError as exc:
            raise StepError(f"follow.mission: {exc}") from None
        out["mission"] = str(wpl_path)
    return out, wpl


def resolve_scenario(name: str, base_dir: Path) -> str:
    """A scenario name as the loader takes it: a shipped name, or a YAML path made absolute from `base_dir`."""
    p = Path(name)
    if p.suffix in (".yaml", ".yml") and not p.is_absolute():
        return str(base_dir / p)
    return name


def obstacle_rows_input(scene: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Scene obstacle dicts ({"type", "pos", ...}) as `rl_agents.runtime.observations.obstacle_array` reads them."""
    out = []
    for o in scene:
        kind = o["type"]
        row: dict[str, Any] = {"kind": kind, "pos_m": list(o["pos"])}
        if kind == "box":
            row["size_m"] = list(o["size"])
        elif kind == "cylinder":
            row["radius_m"], row["height_m"] = float(o["radius"]), float(o["height"])
        else:
            row["radius_m"] = float(o["radius"])
        out.append(row)
    return out


# ---- when the step runs ---------------------------------------------------------------------------------------
def formation_goals(spec: dict[str, Any], starts: np.ndarray) -> np.ndarray:
    """Goals (A, 3) of a goals-formation for vehicles at `starts` (A, 3): the slots, assigned by least total
    distance."""
    from ground_station.mission_file import formation_positions
    slots = np.array(formation_positions(spec["formation"], len(starts), spec["spacing"], spec["center"]))
    order = assign_slots(starts.tolist(), slots.tolist())
    return slots[order]


def follow_offsets(spec: dict[str, Any], follower_sysids: list[int], starts: np.ndarray,
                   leader_pos: np.ndarray, heading_rad: float = 0.0) -> np.ndarray:
    """Offsets (F, 3) from the leader of each follower (in `follower_sysids` order), in the step's offset frame:
    the given `offsets`, or slots of `formation` around `offset`, assigned by least total distance from where the
    followers are now (seen in that frame: `heading_rad` is the travel frame's heading at the start)."""
    if "offsets" in spec:
        return np.array([spec["offsets"][s] for s in follower_sysids], dtype=float)
    from ground_station.goals import rotate_z
    from ground_station.mission_file import formation_positions
    slots = np.array(formation_positions(spec["formation"], len(follower_sysids), spec["spacing"], spec["offset"]))
    rel = starts - leader_pos
    if spec.get("offset_frame", "world") == "travel":
        rel = rotate_z(rel, -heading_rad)
    order = assign_slots(rel.tolist(), slots.tolist())
    return slots[order]


def initial_heading(spec: dict[str, Any], leader_pos: np.ndarray, leader_yaw_rad: float) -> float:
    """The travel frame's heading at the start: toward the path's first point that is not where the leader is,
    else the leader's yaw (from ATTITUDE; 0 if unknown)."""
    for p in spec.get("path") or []:
        d = np.asarray(p, dtype=float) - leader_pos
        if float(np.hypot(d[0], d[1])) > 0.05:
            return float(np.arctan2(d[1], d[0]))
    return float(leader_yaw_rad) if np.isfinite(leader_yaw_rad) else 0.0
