"""World against known geometry: collision events (obstacle, vehicle, ground crash) and range-finder readings."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as p
import pytest
import yaml

from autopilot.modes import Mode
from sitl.physics import Effects
from sitl.sensors import RANGE_NAMES
from sitl.vehicle_model import GRAVITY_M_S2, load_vehicle_model
from sitl.world import World
from sitl_runner.server import phase_groups
from sitl_runner.swarm import SimSwarm

NO_EFFECTS = Effects(motor_lag=False, rotor_drag=False, ground_effect=False, downwash=False, wind=False)
CF = load_vehicle_model("crazyflie2x")
HOVER = CF.hover_rpm / CF.max_rpm
CF_HALF_WIDTH = 0.045      # the Crazyflie URDF collision box is 0.09 x 0.09 x 0.025 m


def write_scenario(tmp_path: Path, obstacles: list[dict], preset: str = "ideal", name: str = "test") -> Path:
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump({"name": name, "arena": {"min": [-10, -10, 0], "max": [10, 10, 5]},
                                    "obstacles": obstacles, "sensor_preset": preset}))
    return path


def glide(world: World, velocities: list[list[float]], seconds: float) -> None:
    """Give every vehicle a velocity and let it glide at hover thrust (no effects: straight line)."""
    for body, v in zip(world.bodies, velocities, strict=True):
        p.resetBaseVelocity(body, v, [0, 0, 0], physicsClientId=world.cid)
    world._read_state()
    cmd = np.full((world.n, 4), HOVER)
    for _ in range(int(round(seconds * world.physics_hz))):
        world.step(cmd)


# ---- collisions ---------------------------------------------------------------------------------
def test_flying_into_a_box_gives_obstacle_event(tmp_path: Path) -> None:
    face_x = 1.8
    scen = write_scenario(tmp_path, [{"type": "box", "pos": [face_x + 0.2, 0.0, 1.0], "size": [0.4, 2.0, 2.0]}])
    with SimSwarm(1, scenario=scen) as s:
        v = s.vehicles[0]
        v.set_mode(Mode.GUIDED)
        v.arm()
        v.takeoff(1.0)
        s.run_for(3.0)
        s.world.pop_events()                       # drop the take-off ground contact
        crossing_time = None
        for k in range(int(4 * 240)):
            if k % 120 == 0:
                v.guided_velocity([1.0, 0.0, 0.0])
            s.step()
            if crossing_time is None and s.world.state.pos_m[0, 0] + CF_HALF_WIDTH >= face_x:
                crossing_time = s.time_s
        events = [e for e in s.world.pop_events() if e.kind == "obstacle"]
    assert crossing_time is not None
    assert events, "no obstacle contact recorded"
    e = events[0]
    assert (e.vehicle, e.other) == (0, 0)
    assert e.time_s == pytest.approx(crossing_time, abs=0.03)
    assert e.impact_speed_m_s == pytest.approx(1.0, abs=0.15)
    assert not e.crashed                            # 1 m/s is below the 3 m/s crash speed


def test_pushed_into_box_event_time_and_speed(tmp_path: Path) -> None:
    scen = write_scenario(tmp_path, [{"type": "box", "pos": [1.0, 0.0, 1.0], "size": [0.2, 1.0, 2.0]}])
    with World(1, scenario=scen, effects=NO_EFFECTS) as w:
        w.reset(poses=np.array([[0.0, 0.0, 1.0, 0.0]]))
        glide(w, [[2.0, 0.0, 0.0]], 0.6)
        events = w.pop_events()
    gap = 0.9 - CF_HALF_WIDTH                        # box face at x = 0.9
    assert [e.kind for e in events] == ["obstacle"]
    assert events[0].time_s == pytest.approx(gap / 2.0, abs=2.5 / 240)
    assert events[0].impact_speed_m_s == pytest.approx(2.0, abs=0.02)
    assert not events[0].crashed


@pytest.mark.parametrize(("speed", "crash"), [(1.0, False), (2.0, True)])
def test_two_vehicles_colliding(speed: float, crash: bool) -> None:
    with World(2, effects=NO_EFFECTS) as w:
        w.reset(poses=np.array([[-0.5, 0.0, 2.0, 0.0], [0.5, 0.0, 2.0, 0.0]]))
        glide(w, [[speed, 0.0, 0.0], [-speed, 0.0, 0.0]], 0.6)
        events = w.pop_events()
        crashed = w.crashed.copy()
    assert len(events) == 1
    e = events[0]
    assert e.kind == "vehicle" and {e.vehicle, e.other} == {0, 1}
    assert e.time_s == pytest.approx((1.0 - 2 * CF_HALF_WIDTH) / (2 * speed), abs=2.5 / 240)
    assert e.impact_speed_m_s == pytest.approx(2 * speed, abs=0.02)    # closing speed
    assert e.crashed is crash                                            # crash speed 3 m/s
    assert list(crashed) == [crash, crash]


def test_hard_drop_crashes_and_cuts_motors() -> None:
    with World(1, effects=NO_EFFECTS) as w:
        h0 = 5.0
        w.reset(poses=np.array([[0.0, 0.0, h0, 0.0]]))
        for _ in range(int(1.5 * 240)):
            w.step(np.zeros((1, 4)))
        events = w.pop_events()
        assert events and {e.kind for e in events} == {"ground"}   # first impact, maybe a bounce
        drop = h0 - 0.0125                              # half the collision box height
        assert events[0].time_s == pytest.approx(np.sqrt(2 * drop / GRAVITY_M_S2), abs=0.02)
        assert events[0].impact_speed_m_s == pytest.approx(np.sqrt(2 * GRAVITY_M_S2 * drop), rel=0.03)
        assert events[0].crashed and w.crashed[0]
        for _ in range(10):
            w.step(np.ones((1, 4)))                     # a crashed vehicle's motors stay off
        assert np.all(w.rpm == 0.0)


def test_gentle_touchdown_is_not_a_crash() -> None:
    with World(1, effects=NO_EFFECTS) as w:
        w.reset(poses=np.array([[0.0, 0.0, 0.1, 0.0]]))
        glide(w, [[0.0, 0.0, -0.3]], 1.0)
        events = w.pop_events()
    assert [e.kind for e in events] == ["ground"]
    assert events[0].impact_speed_m_s == pytest.approx(0.3, abs=0.02)
    assert not events[0].crashed


# ---- range finders ------------------------------------------------------------------------------
BOXES = [
    {"type": "box", "pos": [1.2, 0.0, 1.5], "size": [0.4, 4.0, 3.0]},    # front face x = 1.0
    {"type": "box", "pos": [-1.7, 0.0, 1.5], "size": [0.4, 4.0, 3.0]},   # back face x = -1.5
    {"type": "box", "pos": [0.0, 1.0, 1.5], "size": [1.0, 0.4, 3.0]},    # left face y = 0.8
    {"type": "box", "pos": [0.0, -1.4, 1.5], "size": [1.0, 0.4, 3.0]},   # right face y = -1.2
    {"type": "box", "pos": [0.0, 0.0, 2.6], "size": [1.0, 1.0, 0.2]},    # ceiling face z = 2.5
]


@pytest.mark.parametrize(("yaw_deg", "expected"), [
    (0.0, [1.0, 1.5, 0.8, 1.2, 1.0, 1.5]),
    (90.0, [0.8, 1.2, 1.5, 1.0, 1.0, 1.5]),   # facing north: front sees the left box, left sees the back one
])
def test_ranges_against_known_boxes(tmp_path: Path, yaw_deg: float, expected: list[float]) -> None:
    scen = write_scenario(tmp_path, BOXES)
    with World(1, scenario=scen, effects=NO_EFFECTS) as w:
        assert w.sensor_spec.range_noise_m == 0.0      # the 'ideal' preset
        w.reset(poses=np.array([[0.0, 0.0, 1.5, np.radians(yaw_deg)]]))
        hold_command(w, 0.1)
        ranges = w.sensor_sample.ranges_m[0]
    assert len(ranges) == len(RANGE_NAMES)
    np.testing.assert_allclose(ranges, expected, atol=0.01)


def test_ranges_max_when_nothing_is_there() -> None:
    with World(1, scenario="empty", effects=NO_EFFECTS) as w:
        w.reset(poses=np.array([[0.0, 0.0, 1.5, 0.3]]))
        hold_command(w, 0.1)
        ranges = w.sensor_sample.ranges_m[0]
    np.testing.assert_allclose(ranges[:5], CF.rangefinder_max_m, atol=1e-9)
    assert ranges[5] == pytest.approx(1.5, abs=0.01)    # down: the ground


def test_realistic_ranges_noisy_but_close(tmp_path: Path) -> None:
    scen = write_scenario(tmp_path, BOXES, preset="realistic")
    with World(1, scenario=scen, effects=NO_EFFECTS, seed=3) as w:
        w.reset(poses=np.array([[0.0, 0.0, 1.5, 0.0]]))
        readings = []
        for _ in range(48):
            w.step(np.full((1, 4), HOVER))
            readings.append(w.sensor_sample.ranges_m[0].copy())
    readings = np.array(readings)
    np.testing.assert_allclose(readings.mean(axis=0), [1.0, 1.5, 0.8, 1.2, 1.0, 1.5], atol=0.02)
    assert readings[:, 0].std() > 0                       # noise is on
    assert len(np.unique(readings[:, 0])) <= 5            # held between 20 Hz updates (48 ticks = 0.2 s)


def test_grouped_ranges_refresh_each_group_at_its_own_phase_of_the_same_rate() -> None:
    """`swarm sim`'s spread ray casts (phase_groups, set_range_turns): with at most 2 vehicles a tick, 5 vehicles make 3
    groups (vehicle i in group i % 3) that refresh at ticks 0, every / 3 and 2 every / 3 of each period, each
    vehicle every range_every ticks, reading what an all-at-once cast of the same state reads."""
    n = 5
    with World(n, scenario="empty", effects=NO_EFFECTS) as w:
        w.reset(poses=np.array([[2.0 * i, 0.0, 0.5, 0.0] for i in range(n)]))
        w.sensors.set_range_turns(phase_groups(n, w.sensors.range_every, 2))
        every = w.sensors.range_every
        assert every >= 3
        changed: list[list[int]] = [[] for _ in range(n)]
        climb = np.full((n, 4), HOVER * 1.15)           # climbing: the down range grows between readings
        prev = w.sensor_sample.ranges_m.copy()
        for _ in range(4 * every):
            w.step(climb)
            now = w.sensor_sample.ranges_m
            for i in np.flatnonzero(np.any(now != prev, axis=1)):
                changed[i].append(w.tick)
                np.testing.assert_allclose(now[i], w.cast_ranges()[i], atol=1e-12)
            prev = now.copy()
    for i in range(n):
        phase = (i % 3) * every // 3
        assert len(changed[i]) >= 3
        assert all(t % every == phase for t in changed[i]) and np.all(np.diff(changed[i]) == every), (i, changed[i])


def test_grouped_mode_logic_runs_each_group_at_its_own_phase_of_the_same_rate() -> None:
    """`swarm sim`'s spread mode logic (phase_groups, set_mode_turns): 7 vehicles at most 3 a tick make 3 groups
    that run at evenly spaced ticks, each vehicle every mode_every ticks; at most 7 a tick, all together as before."""
    for most, groups in ((3, 3), (7, 1)):
        with SimSwarm(7) as swarm:
            fc = swarm.fc
            fc.set_mode_turns(phase_groups(swarm.n, fc.mode_every, most))
            ran: list[list[int]] = [[] for _ in range(swarm.n)]
            for i, v in enumerate(swarm.vehicles):
                def record(*args, i=i, inner=v.update, ran=ran, fc=fc):
                    ran[i].append(fc.ticks)
                    inner(*args)
                v.update = record
            for _ in range(6 * fc.mode_every):
                swarm.step()
        every = fc.mode_every
        for i, ticks in enumerate(ran):
            phase = (i % groups) * every // groups
            assert len(ticks) == 6
            assert all(t % every == phase for t in ticks) and np.all(np.diff(ticks) == every), (most, i, ticks)


def hold_command(world: World, seconds: float) -> None:
    for _ in range(int(round(seconds * world.physics_hz))):
        world.step(np.full((world.n, 4), HOVER))


def test_warming_the_kernels_changes_nothing_in_the_flight() -> None:
    """SimSwarm.warm (run by swarm sim before its clock starts) runs the kernels on copies of the state."""
    flights = []
    for warm in (False, True):
        s = SimSwarm(2, seed=3)
        if warm:
            s.warm()
            s.warm()
        v = s.vehicles[0]
        v.set_mode(Mode.GUIDED)
        ok, why = v.arm()
        assert ok, why
        v.takeoff(1.0)
        for _ in range(480):
            s.step()
        flights.append((s.world.state.pos_m.copy(), s.world.state.quat.copy(), s.fc.motor_cmd.copy(),
                        s.world.rpm.copy()))
        s.close()
    assert flights[0][0][0, 2] > 0.3
    for a, b in zip(*flights, strict=True):
        assert np.array_equal(a, b)
