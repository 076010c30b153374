"""Flight modes flown end to end in the simulator: takeoff/GUIDED/LAND, RTL, GUID_TIMEOUT, AUTO missions,
arming checks, DISARM_DELAY, geofence, bad setpoints."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest

from autopilot import mission as m
from autopilot.events import MissionItemReached, Severity, StatusText
from autopilot.guided import GuidedKind
from autopilot.modes import LandedState, Mode, VehicleAutopilot
from sitl_runner.swarm import SimSwarm


@pytest.fixture
def swarm() -> Iterator[SimSwarm]:
    with SimSwarm(1, seed=0) as s:
        yield s


def texts(v: VehicleAutopilot) -> list[str]:
    return [e.text for e in v.events if isinstance(e, StatusText)]


def take_off(s: SimSwarm, alt: float = 1.0) -> VehicleAutopilot:
    v = s.vehicles[0]
    assert v.set_mode(Mode.GUIDED) == (True, "")
    assert v.arm() == (True, "")
    assert v.takeoff(alt) == (True, "")
    assert s.run_for(8.0, until=lambda: v.landed_state == LandedState.IN_AIR)
    s.run_for(1.0)
    return v


def pos(s: SimSwarm) -> np.ndarray:
    return s.world.state.pos_m[0].copy()


def speed(s: SimSwarm) -> float:
    return float(np.linalg.norm(s.world.state.vel_m_s[0]))


@pytest.mark.parametrize("model", ["crazyflie2x", "quad_x500"])
def test_takeoff_guided_land_disarm(model: str) -> None:
    with SimSwarm(1, model=model) as s:
        fly_takeoff_guided_land(s)


def fly_takeoff_guided_land(s: SimSwarm) -> None:
    v = take_off(s, 1.0)
    assert v.mode == Mode.GUIDED and v.armed
    assert pos(s)[2] == pytest.approx(1.0, abs=0.05)
    assert v.guided_position([1.0, 0.5, 1.2]) == (True, "")
    s.run_for(6.0)
    np.testing.assert_allclose(pos(s), [1.0, 0.5, 1.2], atol=0.05)
    assert v.land() == (True, "")
    assert v.mode == Mode.LAND
    assert s.run_for(15.0, until=lambda: not v.armed)
    # disarmed at most a few cm above the ground (ground effect makes a Crazyflie float ~2 cm up)
    assert pos(s)[2] < s.world.rest_height_m[0] + 0.03
    s.run_for(0.5)
    assert pos(s)[2] == pytest.approx(s.world.rest_height_m[0], abs=0.005)   # resting on the ground
    np.testing.assert_allclose(pos(s)[:2], [1.0, 0.5], atol=0.15)   # lands where it was
    assert v.landed_state == LandedState.ON_GROUND
    assert "Landed" in texts(v) and any(t.startswith("Disarming motors") for t in texts(v))
    touchdowns = [e for e in s.world.pop_events() if e.kind == "ground"]
    assert touchdowns and not any(e.crashed for e in touchdowns)


def test_takeoff_refusals(swarm: SimSwarm) -> None:
    v = swarm.vehicles[0]
    v.set_mode(Mode.GUIDED)
    assert v.takeoff(1.0) == (False, "Takeoff: vehicle not armed")
    v.arm()
    ok, why = v.takeoff(float("nan"))
    assert not ok and "bad altitude" in why
    ok, why = v.guided_velocity([1.0, 0.0, 0.0])
    assert not ok and "not flying" in why


def test_rtl_comes_home_and_lands(swarm: SimSwarm) -> None:
    s = swarm
    v = take_off(s, 1.0)
    home = v.home.copy()
    v.guided_position([3.0, 4.0, 1.0])                  # 5 m from home
    s.run_for(10.0)
    assert np.linalg.norm(pos(s)[:2] - home[:2]) == pytest.approx(5.0, abs=0.1)
    assert v.rtl() == (True, "")
    assert v.mode == Mode.RTL
    max_alt = 0.0
    for _ in range(40 * 5):
        s.run_for(0.2)
        max_alt = max(max_alt, pos(s)[2])
        if not v.armed:
            break
    assert not v.armed and v.landed
    assert np.linalg.norm(pos(s)[:2] - home[:2]) < 0.3
    assert pos(s)[2] < 0.05
    assert max_alt == pytest.approx(home[2] + v.params["RTL_ALT"] / 100.0, abs=0.1)   # climbed to RTL_ALT


def test_guid_timeout_brakes_and_stays_guided(swarm: SimSwarm) -> None:
    s = swarm
    v = take_off(s, 1.0)
    timeout = 1.5
    s.params[0].set("GUID_TIMEOUT", timeout)
    assert v.guided_velocity([1.0, 0.0, 0.0]) == (True, "")
    t0 = s.time_s
    s.run_for(timeout - 0.2)
    assert s.world.state.vel_m_s[0, 0] > 0.8            # still moving just before the timeout
    assert v.guided_kind == GuidedKind.VELOCITY
    s.run_for(0.4)
    assert v.guided_kind in (GuidedKind.BRAKE, GuidedKind.HOLD)           # timed out at t0 + GUID_TIMEOUT
    s.run_for(2.0)
    assert s.time_s - t0 > timeout + 2
    assert speed(s) < 0.05
    assert v.mode == Mode.GUIDED and v.armed and not v.landed
    x_stop = pos(s)[0]
    s.run_for(1.0)
    assert abs(pos(s)[0] - x_stop) < 0.03                # holds where it stopped
    assert pos(s)[2] == pytest.approx(1.0, abs=0.05)


def test_a_suspended_vehicle_flies_its_targets_with_its_mode_logic_stood_still(swarm: SimSwarm) -> None:
    """suspend_mode_logic (the training envs' parked vehicles): the GUID_TIMEOUT brake, a mode-logic decision,
    does not come while suspended, the cascade keeps flying the velocity; resumed, the next mode tick brakes."""
    s = swarm
    v = take_off(s, 1.0)
    s.params[0].set("GUID_TIMEOUT", 0.5)
    assert v.guided_velocity([0.5, 0.0, 0.0]) == (True, "")
    s.fc.suspend_mode_logic([0])
    x0 = pos(s)[0]
    s.run_for(1.5)
    assert v.guided_kind == GuidedKind.VELOCITY                      # past the timeout, not braked
    assert pos(s)[0] - x0 > 0.4 and s.world.state.vel_m_s[0, 0] > 0.4  # still flying the setpoint
    s.fc.suspend_mode_logic([0], False)
    s.run_for(0.1)
    assert v.guided_kind in (GuidedKind.BRAKE, GuidedKind.HOLD)


def test_renewed_velocity_setpoint_keeps_moving(swarm: SimSwarm) -> None:
    s = swarm
    v = take_off(s, 1.0)
    s.params[0].set("GUID_TIMEOUT", 1.0)
    for _ in range(6):
        v.guided_velocity([0.0, -0.5, 0.0])
        s.run_for(0.5)
    assert v.guided_kind == GuidedKind.VELOCITY
    assert s.world.state.vel_m_s[0, 1] == pytest.approx(-0.5, abs=0.03)


def test_auto_mission_flown(swarm: SimSwarm) -> None:
    s = swarm
    v = s.vehicles[0]
    waypoints = [(1.0, 0.0, 1.0), (1.0, 1.0, 1.5)]
    items = [m.MissionItem(m.NAV_WAYPOINT, pos_enu=(0.0, 0.0, 0.0)),            # 0 = home
             m.MissionItem(m.NAV_TAKEOFF, alt_m=1.0),
             *[m.MissionItem(m.NAV_WAYPOINT, param2=0.1, pos_enu=w) for w in waypoints],
             m.MissionItem(m.NAV_LAND)]
    assert v.set_mission(items) == (True, "")
    v.set_mode(Mode.GUIDED)
    assert v.arm() == (True, "")
    assert v.set_mode(Mode.AUTO) == (True, "")
    s.run_for(0.5)
    assert v.landed and pos(s)[2] < 0.05         # AUTO on the ground waits for MISSION_START
    assert v.mission_start() == (True, "")
    closest = [np.inf] * len(waypoints)
    for _ in range(30 * 10):
        s.run_for(0.1)
        for k, w in enumerate(waypoints):
            closest[k] = min(closest[k], float(np.linalg.norm(pos(s) - w)))
        if not v.armed:
            break
    reached = [e.seq for e in v.events if isinstance(e, MissionItemReached)]
    assert reached == [1, 2, 3, 4]
    assert max(closest) < 0.15
    assert not v.armed and v.mode == Mode.AUTO
    np.testing.assert_allclose(pos(s)[:2], waypoints[-1][:2], atol=0.2)
    assert pos(s)[2] < 0.05


def test_auto_refused_without_mission(swarm: SimSwarm) -> None:
    v = swarm.vehicles[0]
    assert v.set_mode(Mode.AUTO) == (False, "Mode change to AUTO failed: no mission")
    assert v.mode == Mode.STABILIZE


def test_arming_checks_with_reasons(swarm: SimSwarm) -> None:
    s = swarm
    v = s.vehicles[0]
    v.set_mode(Mode.LAND)
    assert v.arm() == (False, "PreArm: Mode LAND not armable")
    assert not v.armed
    assert StatusText(Severity.CRITICAL, "PreArm: Mode LAND not armable") in v.events
    assert v.arm(force=True) == (True, "")
    assert v.armed
    v.disarm()
    v.set_mode(Mode.GUIDED)
    v.battery.used_mah = v.battery.capacity_mah * 0.99           # nearly empty
    assert v.arm() == (False, "PreArm: Battery below minimum arming voltage")
    s.params[0].set("ARMING_CHECK", 0)
    assert v.arm() == (True, "")                                 # checks disabled


def test_disarm_refused_in_flight_unless_forced(swarm: SimSwarm) -> None:
    s = swarm
    v = take_off(s, 1.0)
    assert v.disarm() == (False, "Disarm refused: vehicle is flying")
    assert v.armed
    assert v.disarm(force=True) == (True, "")
    s.run_for(0.3)
    assert np.all(s.fc.motor_cmd == 0.0)
    assert s.world.state.vel_m_s[0, 2] < -2.0                   # motors off: falling


def test_disarm_delay(swarm: SimSwarm) -> None:
    s = swarm
    v = s.vehicles[0]
    s.params[0].set("DISARM_DELAY", 2)
    v.set_mode(Mode.GUIDED)
    assert v.arm() == (True, "")
    s.run_for(1.8)
    assert v.armed
    s.run_for(0.4)
    assert not v.armed
    assert "Disarming motors: disarm delay" in texts(v)
    # 0 = never
    s.params[0].set("DISARM_DELAY", 0)
    v.arm()
    s.run_for(12.0)
    assert v.armed


def test_geofence_breach_triggers_rtl(swarm: SimSwarm) -> None:
    s = swarm
    p = s.params[0]
    p.set("FENCE_ENABLE", 1)
    p.set("FENCE_TYPE", 2)            # circle
    p.set("FENCE_RADIUS", 2)
    p.set("FENCE_ACTION", 1)          # RTL
    v = take_off(s, 1.0)
    # a position target outside the fence is pulled inside by FENCE_MARGIN
    v.guided_position([10.0, 0.0, 1.0])
    assert v.t.pos[0, 0] == pytest.approx(2.0 - p["FENCE_MARGIN"])
    # a velocity setpoint is not clamped: fly out through the fence
    breach_r = None
    for _ in range(10 * 50):
        if v.mode == Mode.GUIDED:
            v.guided_velocity([1.0, 0.0, 0.0])
        s.run_for(0.02)
        if v.mode == Mode.RTL:
            breach_r = float(np.hypot(*(pos(s)[:2] - v.home[:2])))
            break
    assert breach_r is not None, "no fence breach"
    assert 2.0 <= breach_r < 2.1
    assert StatusText(Severity.CRITICAL, "Fence breach: circle") in v.events
    assert s.run_for(30.0, until=lambda: not v.armed)
    assert np.linalg.norm(pos(s)[:2] - v.home[:2]) < 0.3


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_bad_setpoints_rejected_vehicle_holds(swarm: SimSwarm, bad: float) -> None:
    s = swarm
    v = take_off(s, 1.0)
    v.guided_velocity([1.0, 0.0, 0.0])
    s.run_for(1.5)
    assert s.world.state.vel_m_s[0, 0] > 0.8
    ok, why = v.guided_velocity([bad, 0.0, 0.0])
    assert not ok and "bad velocity setpoint" in why
    assert v.mode == Mode.GUIDED
    s.run_for(2.0)
    assert speed(s) < 0.05                                # it stopped instead of flying on
    held = pos(s)
    ok, why = v.guided_position([bad, 0.0, 1.0])
    assert not ok and "bad position setpoint" in why
    ok, why = v.guided_position([0.0, 0.0, 1.0], vel_ff=[0.0, bad, 0.0])
    assert not ok
    ok, why = v.guided_accel([0.0, 0.0, bad])
    assert not ok and "bad acceleration setpoint" in why
    ok, _ = v.guided_velocity([0.0, 0.0, 0.0], yaw_rate=bad)
    assert not ok
    assert v.set_yaw(bad) == (False, "bad yaw")
    assert not v.change_speed(bad)[0]
    assert not v.guided_velocity([2000.0, 0.0, 0.0])[0]  # absurdly large
    s.run_for(2.0)
    np.testing.assert_allclose(pos(s), held, atol=0.05)
    assert np.isfinite(s.fc.motor_cmd).all() and np.isfinite(s.fc.targets.pos).all()
    assert v.armed and v.mode == Mode.GUIDED


def test_yaw_command(swarm: SimSwarm) -> None:
    s = swarm
    v = take_off(s, 1.0)
    assert v.set_yaw(math.radians(90)) == (True, "")
    s.run_for(3.0)
    rot = s.world.state.rot[0]
    assert math.atan2(rot[1, 0], rot[0, 0]) == pytest.approx(math.radians(90), abs=math.radians(2))
    assert pos(s)[2] == pytest.approx(1.0, abs=0.05)
