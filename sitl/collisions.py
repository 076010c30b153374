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
        self.vehicle_of_body, self.obstacle_of_body, self.ground_body = vehicle_of_body, obstacle_of_body, ground_body
        self.active: set[tuple] = set()

    def reset(self) -> None:
        self.active = set()

    def _classify(self, body: int) -> tuple[str, int | None] | None:
        if body in self.vehicle_of_body:
            return "vehicle", self.vehicle_of_body[body]
        if body in self.obstacle_of_body:
            return "obstacle", self.obstacle_of_body[body]
        if body == self.ground_body:
            return "ground", None
        return None

    def update(self, contacts, time_s: float, vel_before: np.ndarray, crash_speed: np.ndarray) -> list[CollisionEvent]:
        events: list[CollisionEvent] = []
        now: set[tuple] = set()
        for c in contacts:
            a, b = self._classify(c[1]), self._classify(c[2])
            if a is None or b is None:
                continue
            if a[0] != "vehicle":       # put a vehicle first
                a, b = b, a
                normal = -np.asarray(c[7])
            else:
                normal = np.asarray(c[7])
            if a[0] != "vehicle":
                continue
            i, j = a[1], b[1]
            assert i is not None                  # a vehicle always has an index (the ground has none)
            key: tuple[str, int, int | None]
            if b[0] == "vehicle":
                assert j is not None
                key = ("vehicle", min(i, j), max(i, j))
            else:
                key = (b[0], i, b[1])
            if key in now:
                continue
            now.add(key)
            if key in self.active:
                continue
            rel = vel_before[i] - (vel_before[b[1]] if b[0] == "vehicle" else 0.0)
            speed = float(abs(np.dot(rel, normal)))
            if b[0] == "vehicle":
                crashed = speed > min(crash_speed[i], crash_speed[b[1]])
            else:
                crashed = speed > crash_speed[i]
            events.append(CollisionEvent(time_s, b[0], i, b[1], speed, bool(crashed)))
        self.active = now
        return events
