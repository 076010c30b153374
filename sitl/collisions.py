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

    def _key_of(self, pair: tuple[int, int]) -> tuple | None:
        """The contact's key (vehicle first; a vehicle pair in index order), None if no vehicle is in it."""
        a, b = self._what.get(pair[0]), self._what.get(pair[1])
        if a is None or b is None:
            return None
        if a[0] != "vehicle":
            a, b = b, a
            if a[0] != "vehicle":
                return None
        i, j = a[1], b[1]
        assert i is not None                      # a vehicle always has an index (the ground has none)
        if b[0] == "vehicle":
            assert j is not None
            return ("vehicle", min(i, j), max(i, j))
        return (b[0], i, j)

    def _event(self, c, time_s: float, vel_before: np.ndarray, crash_speed: np.ndarray) -> CollisionEvent:
        a, b = self._what[c[1]], self._what[c[2]]
        flipped = a[0] != "vehicle"               # put a vehicle first
        if flipped:
            a, b = b, a
        i, j = a[1], b[1]
        assert i is not None
        normal = -np.asarray(c[7]) if flipped else np.asarray(c[7])
        rel = vel_before[i] - (vel_before[j] if b[0] == "vehicle" else 0.0)
        speed = float(abs(np.dot(rel, normal)))
        if b[0] == "vehicle":
            assert j is not None
            crashed = speed > min(crash_speed[i], crash_speed[j])
        else:
            crashed = speed > crash_speed[i]
        return CollisionEvent(time_s, b[0], i, j, speed, bool(crashed))
