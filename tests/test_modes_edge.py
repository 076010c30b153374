"""Edge cases of the mode logic found by the MAVLink tests: refused setpoints never spin a vehicle on
the ground, NaN yaws are refused, NaN mission params mean "default"."""

from __future__ import annotations

import math

import numpy as np

from autopilot.control import MOTORS_FLYING, MOTORS_OFF
from autopilot.mission import NAV_LAND, NAV_TAKEOFF, NAV_WAYPOINT, MissionItem
from autopilot.modes import Mode
from sitl_runner.swarm import SimSwarm


def test_bad_setpoint_on_the_ground_keeps_motors_off() -> None:
    with SimSwarm(1) as s:
        v = s.vehicles[0]
        v.set_mode(Mode.GUIDED)
        ok, reason = v.reject_setpoint("position")
        assert not ok and "stopping" in reason
        assert s.fc.targets.motor_state[0] == MOTORS_OFF
        s.run_for(0.5)
        assert np.all(s.fc.motor_cmd == 0.0)


def test_nan_yaw_is_refused_and_the_vehicle_holds() -> None:
    with SimSwarm(1) as s:
        v = s.vehicles[0]
        v.set_mode(Mode.GUIDED)
        v.arm()
        v.takeoff(1.0)
        s.run_for(3.0)
        for call in (lambda: v.guided_position([0, 0, 1.0], yaw=math.nan),
                     lambda: v.guided_accel([0, 0, 0], yaw_rate=math.inf)):
            ok, _ = call()
            assert not ok
            assert np.isfinite(s.fc.targets.yaw[0]) and np.isfinite(s.fc.targets.yaw_rate[0])
        assert s.fc.targets.motor_state[0] == MOTORS_FLYING
        s.run_for(1.0)
        assert abs(s.positions()[0, 2] - 1.0) < 0.1


def test_nan_mission_params_mean_default() -> None:
    with SimSwarm(1) as s:
        v = s.vehicles[0]
        v.params.set("WPNAV_RADIUS", 10)          # cm: fly to the waypoint, not merely near it
        items = [MissionItem(NAV_WAYPOINT), MissionItem(NAV_TAKEOFF, param4=math.nan, alt_m=1.0),
                 MissionItem(NAV_WAYPOINT, math.nan, math.nan, math.nan, math.nan, (0.5, 0.0, 1.0)),
                 MissionItem(NAV_LAND, param4=math.nan)]
        assert v.set_mission(items) == (True, "")
        assert all(np.isfinite([it.param1, it.param2, it.param3, it.param4]).all() for it in v.mission)
        v.set_mode(Mode.GUIDED)
        v.arm()
        v.set_mode(Mode.AUTO)
        assert v.mission_start()[0]
        assert s.run_for(30.0, until=lambda: not v.armed)
        assert abs(s.positions()[0, 0] - 0.5) < 0.2
