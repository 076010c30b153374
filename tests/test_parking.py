"""Vehicles parked at rest (sitl.parking): they sleep in PyBullet, and wake for a command, a teleport or a touch."""

from __future__ import annotations

import numpy as np

from autopilot.modes import LandedState, Mode
from sitl.parking import REST_S
from sitl.vehicle_model import load_vehicle_model
from sitl.world import World
from sitl_runner.server import SimConfig, SwarmServer

CF = load_vehicle_model("crazyflie2x")
CLIMB = 1.2 * CF.hover_rpm / CF.max_rpm


def rest(world: World, seconds: float, cmd: np.ndarray | None = None) -> None:
    cmd = np.zeros((world.n, 4)) if cmd is None else cmd
    for _ in range(int(round(seconds * world.physics_hz))):
        world.step(cmd)


def grounded(n: int, sleep: bool) -> World:
    world = World(n)
    world.sleep_at_rest = sleep
    world.reset(poses=np.array([[2.0 * i, 0.0, 0.0, 0.0] for i in range(n)]))
    return world


def test_a_swarm_at_rest_parks_only_when_asked_and_stays_where_it_rested() -> None:
    off, on = grounded(4, sleep=False), grounded(4, sleep=True)
    rest(off, REST_S + 0.5)
    rest(on, REST_S + 0.5)
    assert off.parking.n_parked == 0
    assert on.parking.n_parked == 4
    z = on.state.pos_m.copy()
    rest(on, 1.0)
    assert np.array_equal(on.state.pos_m, z)                       # asleep: not even PyBullet's jitter
    assert np.abs(on.state.pos_m - off.state.pos_m).max() < 1e-3    # where an awake vehicle rests too
    assert np.abs(on.sensor_sample.accel_m_s2[:, 2] - off.sensor_sample.accel_m_s2[:, 2]).max() < 0.5


def test_a_parked_vehicle_takes_off_on_the_tick_it_is_commanded_as_an_awake_one_does() -> None:
    worlds = [grounded(2, sleep=False), grounded(2, sleep=True)]
    for w in worlds:
        rest(w, REST_S + 0.5)
    assert worlds[1].parking.n_parked == 2
    cmd = np.zeros((2, 4))
    cmd[0] = CLIMB
    heights = []
    for w in worlds:
        w.step(cmd)
        heights.append([])
        for _ in range(120):
            w.step(cmd)
            heights[-1].append(w.state.pos_m[0, 2])
    assert not worlds[1].parking.parked[0] and worlds[1].parking.parked[1]
    awake, parked = np.array(heights[0]), np.array(heights[1])
    assert awake[-1] > 0.2                                          # it climbed
    assert np.abs(parked - awake).max() < 0.01                      # like the vehicle that never slept
    assert worlds[1].state.pos_m[1, 2] < 0.05                       # its neighbour stays parked on the ground


def test_a_body_landing_on_a_parked_vehicle_wakes_and_moves_it_as_an_awake_one() -> None:
    moved = []
    for sleep in (False, True):
        world = grounded(2, sleep=sleep)
        rest(world, REST_S + 0.5)
        assert world.parking.n_parked == (2 if sleep else 0)
        before = world.state.pos_m[0].copy()
        world.teleport(1, before + [0.03, 0.0, 0.3], np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, 0.0, -2.0]))
        world.refresh_state()
        assert not world.parking.parked[1]                          # a teleport wakes it
        rest(world, 0.5)
        moved.append(np.abs(world.state.pos_m[0] - before).max())   # asleep and not woken: exactly 0
        assert any(e.kind == "vehicle" for e in world.pop_events())
    awake, parked = moved
    assert awake > 1e-4 and parked > 0.2 * awake


def test_a_teleported_parked_vehicle_falls() -> None:
    world = grounded(1, sleep=True)
    rest(world, REST_S + 0.5)
    assert world.parking.n_parked == 1
    world.teleport(0, np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.0, 1.0]))
    world.rpm[0] = 0.0
    world.refresh_state()
    rest(world, 0.2)
    assert world.state.pos_m[0, 2] < 0.9


def test_swarm_sim_parks_its_vehicles_on_the_ground_and_they_take_off() -> None:
    server = SwarmServer(SimConfig(vehicles=3, speedup=0, udp_base=0, tcp_base=0, param_dir=None))
    try:
        server.run(REST_S + 1.0, install_signals=False)
        assert server.swarm.world.parking.n_parked == 3
        v = server.swarm.vehicles[1]
        v.set_mode(Mode.GUIDED)
        ok, why = v.arm()
        assert ok, why
        v.takeoff(1.0)
        server.run(6.0, install_signals=False)
        assert v.landed_state == LandedState.IN_AIR
        assert abs(server.swarm.world.state.pos_m[1, 2] - 1.0) < 0.15
        assert server.swarm.world.parking.parked.tolist() == [True, False, True]
    finally:
        server.close()


def test_parking_off_wakes_everyone_so_forces_act_again() -> None:
    world = grounded(2, sleep=True)
    rest(world, REST_S + 0.5)
    world.sleep_at_rest = False
    assert world.parking.n_parked == 0
    cmd = np.zeros((2, 4))
    cmd[0] = CLIMB                                  # with parking off nothing would wake a sleeping body for this
    rest(world, 0.5, cmd)
    assert world.state.pos_m[0, 2] > 0.1


def test_new_vehicle_models_wake_the_parked_vehicles() -> None:
    world = grounded(2, sleep=True)
    rest(world, REST_S + 0.5)
    assert world.parking.n_parked == 2
    world.set_vehicle_models([CF, CF])
    assert world.parking.n_parked == 0
    rest(world, REST_S + 0.5)
    assert world.parking.n_parked == 2                              # and they park again once at rest
