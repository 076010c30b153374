"""CollisionTracker on contact lists shaped as PyBullet's getContactPoints returns them: one event at the start
of each contact, whatever order the bodies come in, none while it goes on, a new one after it ends."""

from __future__ import annotations

import numpy as np

from sitl.collisions import CollisionTracker

GROUND, V0, V1, OBSTACLE, UNKNOWN = 0, 10, 11, 50, 99


def contact(a: int, b: int, normal=(0.0, 0.0, 1.0)) -> tuple:
    # (flag, bodyA, bodyB, linkA, linkB, posA, posB, normal on B, distance, force)
    return (0, a, b, -1, -1, (0, 0, 0), (0, 0, 0), normal, 0.0, 1.0)


def test_one_event_per_contact_start_in_either_body_order() -> None:
    tracker = CollisionTracker({V0: 0, V1: 1}, {OBSTACLE: 0}, GROUND)
    vel = np.array([[0.0, 0.0, -2.0], [1.0, 0.0, 0.0]])
    crash = np.array([1.0, 1.0])
    landing = [contact(GROUND, V0), contact(V0, GROUND), contact(V0, GROUND), contact(UNKNOWN, V0)]
    events = tracker.update(landing, 1.0, vel, crash)
    assert [(e.kind, e.vehicle, e.other, e.crashed) for e in events] == [("ground", 0, None, True)]
    assert events[0].impact_speed_m_s == 2.0           # the normal flipped so the vehicle comes first
    assert tracker.update(landing, 1.1, vel, crash) == []                 # goes on: no new event
    bump = [contact(V1, V0, (1.0, 0.0, 0.0)), contact(V0, V1, (-1.0, 0.0, 0.0)), contact(V1, OBSTACLE)]
    events = tracker.update(landing + bump, 1.2, vel, crash)
    assert [(e.kind, e.vehicle, e.other) for e in events] == [("vehicle", 1, 0), ("obstacle", 1, 0)]
    assert events[0].impact_speed_m_s == 1.0 and not events[0].crashed
    assert tracker.update([], 1.3, vel, crash) == []                      # all contacts end
    events = tracker.update(landing, 1.4, vel, crash)                     # and the landing starts again
    assert [(e.kind, e.vehicle, e.time_s) for e in events] == [("ground", 0, 1.4)]
    assert tracker.update([contact(UNKNOWN, GROUND), contact(OBSTACLE, GROUND)], 1.5, vel, crash) == []
