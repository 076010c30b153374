"""Where the planner's vehicles go, tick by tick: fixed goals, or goals that move with a leader.

A goal source gives the planner every flown vehicle's goal position and goal velocity (ENU m, m/s) at each tick
(`update`), and says when the goals will move no more (`finished`): the planner's success rule is "every vehicle
within the goal radius for the hold time, once the goals are finished".

`FollowLeader` keeps each follower at its own offset from a leader (leader position + offset; the goal velocity
is the leader's velocity, which a policy that observes goal velocities is fed), while the leader flies a
`LeaderPath` that the ground station streams to it (a position setpoint moving along the path at constant speed,
with the path's velocity as feed-forward), or its own AUTO mission.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

from ground_station.vehicle import Vehicle


class GoalSource(Protocol):
    moving: bool

    def start(self, now_s: float) -> None:
        """The planner starts flying at sim time `now_s`."""

    def update(self, now_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Goal positions and goal velocities (A, 3) of the flown vehicles at sim time `now_s`."""

    def finished(self, now_s: float) -> bool:
        """The goals move no more (the leader's path or mission is done)."""

    def stop(self) -> None:
        """The planner stopped: leave what the source commands (the leader) holding where it is."""

    def log_fields(self) -> dict:
        """What the planner's /planner/goals events add about the source (e.g. the leader's position)."""


class StaticGoals:
    """Goals that do not move."""

    moving = False

    def __init__(self, goals: np.ndarray) -> None:
        self.goals = np.asarray(goals, dtype=float)
        self.zero = np.zeros_like(self.goals)

    def start(self, now_s: float) -> None:
        pass

    def update(self, now_s: float) -> tuple[np.ndarray, np.ndarray]:
        return self.goals, self.zero

    def finished(self, now_s: float) -> bool:
        return True

    def stop(self) -> None:
        pass

    def log_fields(self) -> dict:
        return {}


class LeaderPath:
    """A polyline from `start` through `points`, flown at `speed_m_s`: where the leader should be at time t."""

    def __init__(self, start: Sequence[float] | np.ndarray, points: Sequence[Sequence[float]],
                 speed_m_s: float) -> None:
        if speed_m_s <= 0:
            raise ValueError(f"speed must be > 0, got {speed_m_s}")
        self.points = np.vstack([np.asarray(start, dtype=float)[None], np.asarray(points, dtype=float)])
        seg = np.diff(self.points, axis=0)
        self.lengths = np.linalg.norm(seg, axis=1)
        self.cum = np.concatenate([[0.0], np.cumsum(self.lengths)])
        self.speed_m_s = float(speed_m_s)

    @property
    def length_m(self) -> float:
        return float(self.cum[-1])

    @property
    def duration_s(self) -> float:
        return self.length_m / self.speed_m_s

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(position, velocity) on the path `t_s` seconds after its start; at rest at its end."""
        s = self.speed_m_s * max(t_s, 0.0)
        if s >= self.length_m:
            return self.points[-1].copy(), np.zeros(3)
        k = int(np.searchsorted(self.cum, s, side="right")) - 1
        k = min(max(k, 0), len(self.lengths) - 1)
        while self.lengths[k] < 1e-9 and k + 1 < len(self.lengths):
            k += 1
        u = (self.points[k + 1] - self.points[k]) / max(self.lengths[k], 1e-9)
        return self.points[k] + u * (s - self.cum[k]), u * self.speed_m_s


TRAVEL_MIN_SPEED_M_S = 0.15      # slower than this, the direction of travel holds its last value
TURN_RATE_RAD_S = 0.8             # how fast offsets in the travel frame swing round when the leader turns


def rotate_z(v: np.ndarray, heading_rad: float) -> np.ndarray:
    """Vectors (..., 3) rotated by `heading_rad` about z (ENU, counter-clockwise from east)."""
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    out = np.array(v, dtype=float, copy=True)
    out[..., 0], out[..., 1] = c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]
    return out


class FollowLeader:
    """Followers' goals = the leader's position (from its telemetry) + each follower's offset; goal velocity = the
    leader's velocity. Offsets are ENU (`frame` "world", ArduPilot's FOLL_OFS_TYPE 0) or in the leader's
    direction of travel ("travel": x ahead, y to its left; the direction swings round at TURN_RATE_RAD_S). The
    leader flies `path` (streamed by `update`) or, with no path, its own AUTO mission, whose end is its item
    `last_item` reached (see `mission_runner`)."""

    moving = True

    def __init__(self, leader: Vehicle, offsets: np.ndarray, path_points: Sequence[Sequence[float]] | None = None,
                 speed_m_s: float = 0.5, last_item: int | None = None, end_radius_m: float = 0.3,
                 frame: str = "world", heading_rad: float = 0.0) -> None:
        if frame not in ("world", "travel"):
            raise ValueError(f"frame must be world or travel, got {frame!r}")
        self.leader = leader
        self.end_radius_m = end_radius_m
        self.frame, self.heading_rad = frame, float(heading_rad)
        self._t_heading: float | None = None
        self.offsets = np.asarray(offsets, dtype=float)
        self.path_points, self.speed_m_s = path_points, speed_m_s
        self.path: LeaderPath | None = None
        self.last_item = last_item
        self.items_before = len(leader.state.items_reached)
        self.t0: float | None = None
        self._last = self._leader_pos()

    def _leader_pos(self) -> np.ndarray:
        p = self.leader.state.pos_enu_m
        return np.asarray(p, dtype=float).copy() if np.all(np.isfinite(p)) else np.zeros(3)

    def start(self, now_s: float) -> None:
        self.t0 = now_s
        if self.path_points is not None:
            self.path = LeaderPath(self._leader_pos(), self.path_points, self.speed_m_s)

    def leader_setpoint(self, now_s: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Where the path puts the leader now (None: it flies its own mission)."""
        if self.path is None or self.t0 is None:
            return None
        return self.path.at(now_s - self.t0)

    def update(self, now_s: float) -> tuple[np.ndarray, np.ndarray]:
        sp = self.leader_setpoint(now_s)
        if sp is not None:
            self.leader.send_position_velocity(sp[0], sp[1])
        s = self.leader.state
        if np.all(np.isfinite(s.pos_enu_m)) and np.all(np.isfinite(s.vel_enu_m_s)):
            self._last = np.asarray(s.pos_enu_m, dtype=float).copy()
            vel = np.asarray(s.vel_enu_m_s, dtype=float)
        else:                                  # no fresh leader telemetry: the goals stay where they were
            vel = np.zeros(3)
        offsets = self.offsets
        if self.frame == "travel":
            self._turn(now_s, sp[1] if sp is not None else vel)
            offsets = rotate_z(offsets, self.heading_rad)
        goals = self._last[None] + offsets
        return goals, np.broadcast_to(vel, goals.shape).copy()

    def _turn(self, now_s: float, vel: np.ndarray) -> None:
        """Swing the heading toward the direction of `vel` (the path's, or the leader's measured velocity)."""
        dt = 0.0 if self._t_heading is None else max(now_s - self._t_heading, 0.0)
        self._t_heading = now_s
        if float(np.hypot(vel[0], vel[1])) < TRAVEL_MIN_SPEED_M_S:
            return
        want = float(np.arctan2(vel[1], vel[0]))
        err = (want - self.heading_rad + np.pi) % (2 * np.pi) - np.pi
        self.heading_rad += float(np.clip(err, -TURN_RATE_RAD_S * dt, TURN_RATE_RAD_S * dt))

    def finished(self, now_s: float) -> bool:
        """The leader's path has run out and the leader is within `end_radius_m` of its end, or the leader
        reached the last item of its own mission."""
        if self.t0 is None:
            return False
        if self.path is not None:
            return (now_s - self.t0 >= self.path.duration_s
                    and bool(np.linalg.norm(self._leader_pos() - self.path.points[-1]) <= self.end_radius_m))
        if self.last_item is None:
            return True
        return self.last_item in self.leader.state.items_reached[self.items_before:]

    def log_fields(self) -> dict:
        return {"leader": self.leader.sysid, "leader_pos": self._last.round(3).tolist(),
                **({"heading_rad": round(self.heading_rad, 4)} if self.frame == "travel" else {})}

    def stop(self) -> None:
        if self.path is not None and self.leader.state.has_position:
            self.leader.send_position(self.leader.state.pos_enu_m)
