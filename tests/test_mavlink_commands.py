"""COMMAND_LONG / COMMAND_INT: exactly one COMMAND_ACK per command, addressed to the sender, with ArduCopter's
results; UNSUPPORTED for the rest; messages for other systems/components ignored."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import Loop
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.modes import LandedState, Mode
from frames import local_enu_to_global

A, D, F, U = mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED, mav.MAV_RESULT_FAILED, mav.MAV_RESULT_UNSUPPORTED
ARM, CUSTOM = mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
REL_ALT = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def test_ack_goes_to_the_sender() -> None:
    lp = Loop(1, gcs_sysid=42, gcs_compid=7)
    try:
        acks = lp.command(mav.MAV_CMD_DO_SET_MODE, CUSTOM, Mode.GUIDED)
        assert len(acks) == 1
        assert (acks[0].target_system, acks[0].target_component) == (42, 7)
        assert acks[0].get_srcSystem() == 1 and acks[0].get_srcComponent() == 1
    finally:
        lp.close()


def test_arm_disarm_with_prearm_checks_and_force_codes(loop: Loop) -> None:
    assert loop.set_mode(Mode.LAND) == A
    t = loop.mark()
    assert loop.result(ARM, 1) == F                                   # LAND is not armable
    assert "PreArm: Mode LAND not armable" in loop.texts(since=t)
    assert not loop.ap().armed
    assert loop.result(ARM, 1, 2989) == A                             # force arm skips the checks
    assert loop.ap().armed
    assert loop.result(ARM, 0) == A and not loop.ap().armed
    assert loop.result(ARM, 0.5) == D                                 # neither arm nor disarm
    assert loop.set_mode(Mode.GUIDED) == A
    assert loop.result(ARM, 1) == A
    assert loop.result(ARM, 1) == A                                   # already armed: still one ACCEPTED
    assert loop.result(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0) == A
    assert loop.run_until(lambda: loop.ap().landed_state == LandedState.IN_AIR, 10)
    assert loop.result(ARM, 0) == F and loop.ap().armed               # no disarm in flight...
    assert loop.result(ARM, 0, 21196) == A and not loop.ap().armed    # ...unless forced


def test_arm_refused_in_modes_arducopter_refuses(loop: Loop) -> None:
    for mode in (Mode.RTL, Mode.LAND, Mode.BRAKE):
        assert loop.set_mode(mode) == A
        assert loop.result(ARM, 1) == F, mode
    for mode in (Mode.STABILIZE, Mode.ALT_HOLD, Mode.LOITER, Mode.POSHOLD, Mode.GUIDED):
        assert loop.set_mode(mode) == A
        assert loop.result(ARM, 1) == A, mode
        assert loop.result(ARM, 0) == A


def test_do_set_mode_and_set_mode_message(loop: Loop) -> None:
    assert loop.result(mav.MAV_CMD_DO_SET_MODE, 0, Mode.GUIDED) == D              # no CUSTOM_MODE_ENABLED
    assert loop.ap().mode == Mode.STABILIZE
    assert loop.result(mav.MAV_CMD_DO_SET_MODE, CUSTOM, 99) == F                   # no such mode
    assert loop.result(mav.MAV_CMD_DO_SET_MODE, CUSTOM, Mode.AUTO) == F            # AUTO without a mission
    assert loop.result(mav.MAV_CMD_DO_SET_MODE, CUSTOM | 128, Mode.LOITER) == A   # extra base_mode bits are fine
    assert loop.ap().mode == Mode.LOITER
    t = loop.mark()
    loop.send(loop.gcs.set_mode_encode(1, CUSTOM, Mode.POSHOLD))
    loop.send(loop.gcs.set_mode_encode(2, CUSTOM, Mode.RTL))                        # for another system
    loop.run(0.2)
    assert loop.ap().mode == Mode.POSHOLD
    assert loop.msgs("COMMAND_ACK", since=t) == []                                  # SET_MODE has no ack
    assert loop.last("HEARTBEAT").custom_mode == Mode.POSHOLD


def test_takeoff_results(loop: Loop) -> None:
    takeoff = mav.MAV_CMD_NAV_TAKEOFF
    assert loop.result(takeoff, 0, 0, 0, 0, 0, 0, 2.0) == F                         # disarmed
    assert loop.result(ARM, 1) == A
    assert loop.result(takeoff, 0, 0, 0, 0, 0, 0, 2.0) == F                         # STABILIZE has no takeoff
    assert loop.set_mode(Mode.GUIDED) == A
    assert loop.result(takeoff, 0, 0, 0, 0, 0, 0, 0.0) == F                         # target not above home
    assert loop.result(takeoff, 0, 0, 0, 0, 0, 0, float("nan")) == F
    assert loop.result(takeoff, 0, 0, 0, 0, 0, 0, 1.2) == A
    t = loop.mark()
    assert loop.run_until(lambda: loop.ap().landed_state == LandedState.IN_AIR, 10)
    states = [m.landed_state for m in loop.msgs("EXTENDED_SYS_STATE", since=t - 0.5)]
    assert mav.MAV_LANDED_STATE_TAKEOFF in states
    loop.run(1.5)
    assert loop.last("GLOBAL_POSITION_INT").relative_alt == pytest.approx(1200, abs=60)
    assert loop.last("EXTENDED_SYS_STATE").landed_state == mav.MAV_LANDED_STATE_IN_AIR
    assert loop.result(takeoff, 0, 0, 0, 0, 0, 0, 2.0) == F                         # already flying


def test_takeoff_command_int_frames(loop: Loop) -> None:
    assert loop.set_mode(Mode.GUIDED) == A and loop.result(ARM, 1) == A
    acks = loop.command_int(mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_FRAME_GLOBAL_INT, z=490.0)
    assert [a.result for a in acks] == [D]                                           # AMSL frame: refused
    acks = loop.command_int(mav.MAV_CMD_NAV_TAKEOFF, REL_ALT, z=1.0)
    assert [a.result for a in acks] == [A]
    assert loop.run_until(lambda: loop.ap().landed_state == LandedState.IN_AIR, 10)


@pytest.mark.parametrize(("cmd", "mode"), [(mav.MAV_CMD_NAV_LAND, Mode.LAND),
                                           (mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, Mode.RTL),
                                           (mav.MAV_CMD_NAV_LOITER_UNLIM, Mode.LOITER)])
def test_mode_commands_long_and_int(loop: Loop, cmd: int, mode: Mode) -> None:
    loop.takeoff(1.0, settle_s=0.3)
    assert loop.result(cmd) == A
    assert loop.ap().mode == mode
    loop.run(0.1)
    assert loop.last("HEARTBEAT").custom_mode == mode
    assert loop.set_mode(Mode.GUIDED) == A
    assert [a.result for a in loop.command_int(cmd, REL_ALT)] == [A]
    assert loop.ap().mode == mode


def test_land_and_rtl_end_disarmed_on_the_ground(loop: Loop) -> None:
    loop.takeoff(1.0)
    assert loop.result(mav.MAV_CMD_NAV_LAND) == A
    assert loop.run_until(lambda: not loop.ap().armed, 15)
    assert loop.truth_pos()[2] < 0.05
    assert not loop.last("HEARTBEAT").base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED


def test_do_reposition_is_a_guided_goto(loop: Loop) -> None:
    loop.takeoff(1.0)
    home = loop.server.swarm.world.scenario.home
    start = loop.truth_pos()
    goal = start + np.array([1.5, -1.0, 0.0])
    lat, lon, _ = local_enu_to_global(goal, home.lat_deg, home.lon_deg, home.alt_m)
    x, y = int(round(lat * 1e7)), int(round(lon * 1e7))
    assert loop.result(mav.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, lat, lon, 1.5) == D   # COMMAND_LONG: use _INT
    assert loop.set_mode(Mode.LOITER) == A
    acks = loop.command_int(mav.MAV_CMD_DO_REPOSITION, REL_ALT, -1, 0, 0, math.nan, x, y, 1.5)
    assert [a.result for a in acks] == [D]                                           # not GUIDED, no flag
    acks = loop.command_int(mav.MAV_CMD_DO_REPOSITION, REL_ALT, -1, mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0,
                            math.nan, x, y, 1.5)
    assert [a.result for a in acks] == [A]
    assert loop.ap().mode == Mode.GUIDED
    loop.run(8.0)
    np.testing.assert_allclose(loop.truth_pos(), [goal[0], goal[1], 1.5], atol=0.1)


def test_change_speed_and_condition_yaw(loop: Loop) -> None:
    assert loop.result(mav.MAV_CMD_CONDITION_YAW, 90, 20, 1, 0) == F                 # not flying
    loop.takeoff(1.0)
    assert loop.result(mav.MAV_CMD_DO_CHANGE_SPEED, 1, 0.5, -1, 0) == A
    assert loop.ap().t.speed_xy[0] == pytest.approx(0.5)
    assert loop.result(mav.MAV_CMD_DO_CHANGE_SPEED, 1, -3, -1, 0) == F
    assert loop.result(mav.MAV_CMD_CONDITION_YAW, 90, 20, 1, 0) == A                 # heading east (NED)
    loop.run(5.0)
    assert loop.last("ATTITUDE").yaw == pytest.approx(math.pi / 2, abs=0.05)
    assert loop.result(mav.MAV_CMD_CONDITION_YAW, 45, 20, -1, 1) == A                # 45 deg counter-clockwise
    loop.run(5.0)
    assert loop.last("ATTITUDE").yaw == pytest.approx(math.pi / 4, abs=0.05)


def test_mission_start_without_mission_fails(loop: Loop) -> None:
    assert loop.result(mav.MAV_CMD_MISSION_START, 0, 0) == F


def test_do_pause_continue(loop: Loop) -> None:
    assert loop.result(mav.MAV_CMD_DO_PAUSE_CONTINUE, 0) == F                          # nothing to pause
    loop.takeoff(1.0)
    loop.send(loop.gcs.set_position_target_local_ned_encode(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0,
                                                            0.8, 0, 0, 0, 0, 0, 0, 0))
    loop.run(1.5)
    assert loop.result(mav.MAV_CMD_DO_PAUSE_CONTINUE, 0) == A
    loop.run(3.0)
    assert np.linalg.norm(loop.truth_vel()) < 0.05


@pytest.mark.parametrize("cmd", [mav.MAV_CMD_DO_SET_SERVO, mav.MAV_CMD_PREFLIGHT_CALIBRATION,
                                 mav.MAV_CMD_REQUEST_PROTOCOL_VERSION, mav.MAV_CMD_DO_DIGICAM_CONTROL, 31000, 65535])
def test_unknown_commands_unsupported_once(loop: Loop, cmd: int) -> None:
    assert loop.result(cmd, 1, 2, 3) == U
    acks = loop.command_int(cmd, mav.MAV_FRAME_GLOBAL, 1, 2)
    assert [a.result for a in acks] == [U]


def test_every_supported_command_acked_exactly_once(loop: Loop) -> None:
    """One ACK whatever the result, for COMMAND_LONG and COMMAND_INT, and a retry (confirmation 1) gets its own."""
    cmds = [ARM, mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_CMD_NAV_LAND,
            mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, mav.MAV_CMD_NAV_LOITER_UNLIM, mav.MAV_CMD_DO_REPOSITION,
            mav.MAV_CMD_DO_CHANGE_SPEED, mav.MAV_CMD_CONDITION_YAW, mav.MAV_CMD_MISSION_START,
            mav.MAV_CMD_GET_HOME_POSITION, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
            mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAV_CMD_GET_MESSAGE_INTERVAL, mav.MAV_CMD_REQUEST_MESSAGE,
            mav.MAV_CMD_DO_PAUSE_CONTINUE, mav.MAV_CMD_DO_SET_MISSION_CURRENT, mav.MAV_CMD_DO_SET_HOME]
    for cmd in cmds:
        assert len(loop.command(cmd, 0, 0)) == 1, cmd
        assert len(loop.command_int(cmd, REL_ALT)) == 1, cmd
    n = len(loop.msgs("COMMAND_ACK"))
    for confirmation in (0, 1):
        loop.send(loop.gcs.command_long_encode(1, 1, mav.MAV_CMD_GET_HOME_POSITION, confirmation, 0, 0, 0, 0, 0, 0, 0))
    loop.run(0.1)
    assert len(loop.msgs("COMMAND_ACK")) == n + 2


def test_commands_for_others_are_ignored(loop: Loop) -> None:
    t = loop.mark()
    for ts, tc in ((2, 1), (1, 100), (7, 0)):                 # other system, a camera component, other system
        loop.send(loop.gcs.command_long_encode(ts, tc, ARM, 0, 1, 2989, 0, 0, 0, 0, 0))
        loop.send(loop.gcs.command_int_encode(ts, tc, 0, ARM, 0, 0, 1, 2989, 0, 0, 0, 0, 0))
    loop.run(0.2)
    assert loop.msgs("COMMAND_ACK", since=t) == [] and not loop.ap().armed
    assert loop.ep().drops["wrong_target"] == 6
    assert loop.result(ARM, 1) == A                           # broadcast component (0) is fine too
    loop.send(loop.gcs.command_long_encode(0, 0, ARM, 0, 0, 0, 0, 0, 0, 0, 0))
    loop.run(0.1)
    assert not loop.ap().armed
