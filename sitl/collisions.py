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

    def reset(self) -> None:
        self.active = set()

    def update(self, contacts, time_s: float, vel_before: np.ndarray, crash_speed: np.ndarray) -> list[CollisionEvent]:
        events: list[CollisionEvent] = []
        now: set[tuple] = set()
        what = self._what
        for c in contacts:
            a, b = what.get(c[1]), what.get(c[2])
            if a is None or b is None:
                continue
            flipped = a[0] != "vehicle"       # put a vehicle first
            if flipped:
                a, b = b, a
                if a[0] != "vehicle":
                    continue
            i, j = a[1], b[1]
            assert i is not None                  # a vehicle always has an index (the ground has none)
            key: tuple[str, int, int | None]
            if b[0] == "vehicle":
                assert j is not None
                key = ("vehicle", min(i, j), max(i, j))
            else:
                key = (b[0], i, j)
            if key in now:
                continue
            now.add(key)
            if key in self.active:
                continue                          # a contact that goes on: its start was the event
            normal = -np.asarray(c[7]) if flipped else np.asarray(c[7])
            rel = vel_before[i] - (vel_before[j] if b[0] == "vehicle" else 0.0)
            speed = float(abs(np.dot(rel, normal)))
            if b[0] == "vehicle":
                crashed = speed > min(crash_speed[i], crash_speed[j])
            else:
                crashed = speed > crash_speed[i]
            events.append(CollisionEvent(time_s, b[0], i, j, speed, bool(crashed)))
        self.active = now
        return events
