"""The autopilot's public, batched GUIDED command interface (`FlightController.command_*`): the one path that
MAVLink setpoints and the RL envs share."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from autopilot.guided import GuidedKind
from autopilot.modes import LandedState, Mode
from rl_agents.envs.sim import PackedSim, SimConfig
from sitl_runner.swarm import SimSwarm


@pytest.fixture
def three() -> Iterator[SimSwarm]:
    with SimSwarm(3, seed=1) as s:
        for v in s.vehicles:
            assert v.set_mode(Mode.GUIDED)[0] and v.arm()[0] and v.takeoff(1.0)[0]
        assert s.run_for(10.0, until=lambda: all(v.landed_state == LandedState.IN_AIR for v in s.vehicles))
        s.run_for(1.0)
        yield s


def test_batched_velocity_flies_good_rows_and_stops_the_bad_one(three: SimSwarm) -> None:
    s, fc = three, three.fc
    vel = np.array([[-0.8, 0.0, 0.0], [np.nan, 0.0, 0.0], [0.0, 0.8, 0.0]])      # apart, not into each other
    for _ in range(40):
        reasons = fc.command_velocity(np.arange(3), vel)
        s.run_for(0.1)
    assert reasons[0] == reasons[2] == "" and "bad velocity setpoint" in reasons[1]
    v_now = s.world.state.vel_m_s
    assert v_now[0, 0] < -0.7 and v_now[2, 1] > 0.7
    assert np.linalg.norm(v_now[1]) < 0.05                     # refused: stopped and holding, not flying NaN
    assert s.vehicles[1].guided_kind == GuidedKind.HOLD and s.vehicles[0].guided_kind == GuidedKind.VELOCITY
    assert np.isfinite(fc.targets.vel).all()


def test_refused_outside_guided_and_speed_limits_come_from_params(three: SimSwarm) -> None:
    s, fc = three, three.fc
    assert s.vehicles[2].set_mode(Mode.LOITER)[0]
    s.params[0].set("WPNAV_SPEED", 50)                        # 0.5 m/s for vehicle 0
    reasons = fc.command_velocity([0, 2], np.array([[-3.0, 0.0, 0.0], [0.0, 3.0, 0.0]]))
    assert reasons == ["", "not in GUIDED"]
    s.run_for(3.0)
    assert s.world.state.vel_m_s[0, 0] == pytest.approx(-0.5, abs=0.05)
    assert np.linalg.norm(s.world.state.vel_m_s[2]) < 0.05


def test_guid_timeout_is_the_same_for_batched_commands(three: SimSwarm) -> None:
    s, fc = three, three.fc
    for p in s.params:
        p.set("GUID_TIMEOUT", 1.0)
    fc.command_velocity([0, 1, 2], np.array([[-0.6, 0, 0], [0.6, 0, 0], [0, 0.6, 0]]))
    s.run_for(0.8)
    assert all(v.guided_kind == GuidedKind.VELOCITY for v in s.vehicles)
    s.run_for(0.5)
    assert all(v.guided_kind in (GuidedKind.BRAKE, GuidedKind.HOLD) for v in s.vehicles)
    s.run_for(2.0)
    assert np.linalg.norm(s.world.state.vel_m_s, axis=1).max() < 0.05


def test_rl_env_commands_go_through_guided() -> None:
    sim = PackedSim(SimConfig(n_slots=2, n_agents=2, policy_hz=10.0))
    try:
        for e in range(2):
            sim.place(e, np.array([[0.0, 0.0, 1.0], [2.0, 0.0, 1.0]]))
        vel = np.zeros((2, 2, 3))
        vel[..., 0] = 0.5
        for _ in range(20):
            sim.command_velocity(vel)
            sim.run()
        assert all(v.guided_kind == GuidedKind.VELOCITY for v in sim.swarm.vehicles)
        assert sim.true_vel()[..., 0].min() > 0.45 and not sim.refused.any()
        vel[1, 0, 0] = np.inf                                  # a broken action is refused, never flown
        sim.command_velocity(vel)
        assert sim.refused[sim.rows(1)[0]] == 1 and sim.swarm.vehicles[sim.rows(1)[0]].guided_kind == GuidedKind.HOLD
    finally:
        sim.close()
