"""Contact events from PyBullet's contact points: who hit what, when, and how hard."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CollisionEvent:
    time_s: float
    kind: str                 # "vehicle", "obstacle" or "ground"
    vehicle: int              # index of the vehicle
    other: int | None         # other vehicle index or obstacle index; None for the ground
    impact_speed_m_s: float   # closing speed along the contact normal, just before contact
    crashed: bool             # the impact exceeded the vehicle's crash speed

    def as_dict(self) -> dict:
        return {"time_s": self.time_s, "kind": self.kind, "vehicle": self.vehicle, "other": self.other,
                "impact_speed_m_s": self.impact_speed_m_s, "crashed": self.crashed}


class CollisionTracker:
    """Turns the per-tick contact list into events at the start of each contact."""

    def __init__(self, vehicle_of_body: dict[int, int], obstacle_of_body: dict[int, int], ground_body: int) -> None:
        # body -> (kind, index), one lookup per body of a contact point (a landed swarm of 128 has ~380 a tick)
        self._what: dict[int, tuple[str, int | None]] = {
            **{b: ("obstacle", k) for b, k in obstacle_of_body.items()}, ground_body: ("ground", None),
            **{b: ("vehicle", i) for b, i in vehicle_of_body.items()}}
        self.active: set[tuple] = set()
        self._keys: dict[tuple[int, int], tuple | None] = {}     # (bodyA, bodyB) -> key, as first worked out

    def reset(self) -> None:
        self.active = set()

    def update(self, contacts, time_s: float, vel_before: np.ndarray, crash_speed: np.ndarray) -> list[CollisionEvent]:
        events: list[CollisionEvent] = []
        now: set[tuple] = set()
        keys, active = self._keys, self.active
        for c in contacts:          # a contact that goes on (most of them: a landed swarm's) costs two lookups
            pair = (c[1], c[2])
            key = keys.get(pair)
            if key is None and pair not in keys:
                key = keys[pair] = self._key_of(pair)
            if key is None or key in now:
                continue
            now.add(key)
            if key not in active:   # the start of a contact: the event
                events.append(self._event(c, time_s, vel_before, crash_speed))
        self.active = now
        return events

    def _vehicle_first(self, body_a: int, body_b: int) -> tuple[tuple, tuple, bool] | None:
        """The two bodies' (kind, index), a vehicle's first, and whether they were swapped for that; None if
        neither is a vehicle or one is not ours."""
        a, b = self._what.get(body_a), self._what.get(body_b)
        if a is None or b is None:
            return None
        if a[0] == "vehicle":
            return a, b, False
        if b[0] == "vehicle":
            return b, a, True
        return None

    def _key_of(self, pair: tuple[int, int]) -> tuple | None:
        """The contact's key (vehicle first; a vehicle pair in index order), None if no vehicle is in it."""
        ordered = self._vehicle_first(*pair)
        if ordered is None:
            return None
        (_, i), (kind, j), _ = ordered
        if kind == "vehicle":
            return ("vehicle", min(i, j), max(i, j))
        return (kind, i, j)

    def _event(self, c, time_s: float, vel_before: np.ndarray, crash_speed: np.ndarray) -> CollisionEvent:
        ordered = self._vehicle_first(c[1], c[2])
        assert ordered is not None                # its key was not None
        (_, i), (kind, j), flipped = ordered
        normal = -np.asarray(c[7]) if flipped else np.asarray(c[7])
        rel = vel_before[i] - (vel_before[j] if kind == "vehicle" else 0.0)
        speed = float(abs(np.dot(rel, normal)))
        if kind == "vehicle":
            crashed = speed > min(crash_speed[i], crash_speed[j])
        else:
            crashed = speed > crash_speed[i]
        return CollisionEvent(time_s, kind, i, j, speed, bool(crashed))
