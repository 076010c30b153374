"""GUIDED setpoints: SET_POSITION_TARGET_LOCAL_NED in its four frames and the type_mask combinations real
tools send, SET_POSITION_TARGET_GLOBAL_INT, refusals, GUID_TIMEOUT, and bad values stopping the vehicle."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import Loop
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.control import MOTORS_FLYING
from autopilot.modes import Mode
from frames import local_enu_to_global

VEL_ONLY, MAVSDK_VEL_YAW, POS_ONLY, POS_VEL, ACC_ONLY = 0x0DC7, 0x09C7, 0x0DF8, 0x0DC0, 0x0C3F
LOCAL, LOCAL_OFFSET, BODY, BODY_OFFSET = (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_OFFSET_NED,
                                          mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED)


def sp(loop: Loop, mask: int, frame: int = LOCAL, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0),
       yaw: float = 0.0, yaw_rate: float = 0.0, target: int = 1) -> None:
    loop.send(loop.gcs.set_position_target_local_ned_encode(int(loop.time_s * 1000), target, 1, frame, mask, *pos,
                                                            *vel, *acc, yaw, yaw_rate))


def ned(v: np.ndarray) -> np.ndarray:
    return np.array([v[1], v[0], -v[2]])


@pytest.fixture
def flying() -> Loop:
    lp = Loop(1)
    lp.takeoff(1.5)
    yield lp
    lp.close()


def test_velocity_only_0x0DC7(flying: Loop) -> None:
    lp = flying
    yaw0 = lp.last("ATTITUDE").yaw
    for _ in range(20):                                  # streamed at 10 Hz, as a script would
        sp(lp, VEL_ONLY, vel=(0.6, -0.3, -0.2), yaw=2.0)   # yaw is ignored by this mask
        lp.run(0.1)
    np.testing.assert_allclose(ned(lp.truth_vel()), [0.6, -0.3, -0.2], atol=0.05)
    assert lp.last("ATTITUDE").yaw == pytest.approx(yaw0, abs=0.05)
    ptl = lp.last("POSITION_TARGET_LOCAL_NED")
    assert (ptl.vx, ptl.vy, ptl.vz) == pytest.approx((0.6, -0.3, -0.2), abs=1e-3)


def test_mavsdk_velocity_with_yaw_0x09C7(flying: Loop) -> None:
    lp = flying
    for _ in range(60):                                  # MAVSDK streams every 50 ms (here 10 Hz of sim time)
        sp(lp, MAVSDK_VEL_YAW, vel=(0.0, 0.5, 0.0), yaw=math.radians(90))
        lp.run(0.1)
    np.testing.assert_allclose(ned(lp.truth_vel()), [0.0, 0.5, 0.0], atol=0.05)
    assert lp.last("ATTITUDE").yaw == pytest.approx(math.radians(90), abs=0.05)


def test_position_only_and_pos_plus_vel(flying: Loop) -> None:
    lp = flying
    sp(lp, POS_ONLY, pos=(1.0, -0.5, -2.0))                 # NED: north 1, west 0.5, 2 m up
    lp.run(7.0)
    np.testing.assert_allclose(ned(lp.truth_pos()), [1.0, -0.5, -2.0], atol=0.05)
    ptl = lp.last("POSITION_TARGET_LOCAL_NED")
    assert (ptl.x, ptl.y, ptl.z) == pytest.approx((1.0, -0.5, -2.0), abs=1e-3)
    # pos+vel: a moving target (a trajectory streamed at 10 Hz), flown with the velocity as feed-forward
    p0, v = np.array([1.0, -0.5, -2.0]), np.array([-0.4, 0.2, 0.1])
    for k in range(50):
        sp(lp, POS_VEL, pos=tuple(p0 + v * 0.1 * k), vel=tuple(v))
        lp.run(0.1)
    np.testing.assert_allclose(ned(lp.truth_vel()), v, atol=0.05)
    np.testing.assert_allclose(ned(lp.truth_pos()), p0 + v * 4.9, atol=0.1)


def test_acceleration_only(flying: Loop) -> None:
    lp = flying
    for _ in range(8):
        sp(lp, ACC_ONLY, acc=(0.5, 0.0, 0.0))
        lp.run(0.1)
    v = ned(lp.truth_vel())
    assert 0.2 < v[0] < 0.6 and abs(v[1]) < 0.05 and abs(v[2]) < 0.1


def test_offset_and_body_frames(flying: Loop) -> None:
    lp = flying
    start = ned(lp.truth_pos())
    sp(lp, POS_ONLY, LOCAL_OFFSET, pos=(0.5, 0.5, 0.0))
    lp.run(6.0)
    np.testing.assert_allclose(ned(lp.truth_pos()), start + [0.5, 0.5, 0.0], atol=0.05)
    # face east, then "forward" in the body frames is east
    assert lp.result(mav.MAV_CMD_CONDITION_YAW, 90, 30, 1, 0) == mav.MAV_RESULT_ACCEPTED
    lp.run(4.0)
    here = ned(lp.truth_pos())
    sp(lp, POS_ONLY, BODY_OFFSET, pos=(1.0, 0.0, 0.0))
    lp.run(6.0)
    np.testing.assert_allclose(ned(lp.truth_pos()), here + [0.0, 1.0, 0.0], atol=0.06)
    here = ned(lp.truth_pos())
    sp(lp, POS_ONLY, BODY, pos=(0.0, 0.5, 0.0))            # 0.5 m to the right = south when facing east
    lp.run(6.0)
    np.testing.assert_allclose(ned(lp.truth_pos()), here + [-0.5, 0.0, 0.0], atol=0.06)
    for _ in range(20):
        sp(lp, VEL_ONLY, BODY, vel=(0.5, 0.0, 0.0))
        lp.run(0.1)
    np.testing.assert_allclose(ned(lp.truth_vel()), [0.0, 0.5, 0.0], atol=0.05)
    sp(lp, MAVSDK_VEL_YAW, BODY_OFFSET, yaw=math.radians(90))    # BODY_OFFSET_NED yaw is relative: 90 deg right
    lp.run(2.0)
    assert lp.last("ATTITUDE").yaw == pytest.approx(math.pi, abs=0.08) or \
        lp.last("ATTITUDE").yaw == pytest.approx(-math.pi, abs=0.08)


def test_global_int_position_and_velocity(flying: Loop) -> None:
    lp = flying
    home = lp.server.swarm.world.scenario.home
    goal = lp.truth_pos() + np.array([-1.0, 1.0, 0.0])
    lat, lon, _ = local_enu_to_global(goal, home.lat_deg, home.lon_deg, home.alt_m)
    g = lp.gcs
    lp.send(g.set_position_target_global_int_encode(0, 1, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS_ONLY,
                                                    int(round(lat * 1e7)), int(round(lon * 1e7)), 2.0,
                                                    0, 0, 0, 0, 0, 0, 0, 0))
    lp.run(7.0)
    np.testing.assert_allclose(lp.truth_pos(), [goal[0], goal[1], 2.0], atol=0.06)
    lp.send(g.set_position_target_global_int_encode(0, 1, 1, mav.MAV_FRAME_GLOBAL_INT, POS_ONLY,
                                                    int(round(lat * 1e7)), int(round(lon * 1e7)), home.alt_m + 1.2,
                                                    0, 0, 0, 0, 0, 0, 0, 0))    # altitude AMSL
    lp.run(4.0)
    assert lp.truth_pos()[2] == pytest.approx(1.2, abs=0.05)
    for _ in range(20):
        lp.send(g.set_position_target_global_int_encode(0, 1, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, VEL_ONLY,
                                                        0, 0, 0, 0.0, -0.4, 0.0, 0, 0, 0, 0, 0))
        lp.run(0.1)
    np.testing.assert_allclose(ned(lp.truth_vel()), [0.0, -0.4, 0.0], atol=0.05)


def test_ignored_unless_flying_in_guided() -> None:
    lp = Loop(1)
    try:
        ap = lp.ap()
        for mask, vel in ((VEL_ONLY, (1.0, 0, 0)), (VEL_ONLY, (math.nan, 0, 0)), (POS_ONLY, (0, 0, 0))):
            sp(lp, mask, pos=(3.0, 3.0, -3.0), vel=vel)                 # disarmed, STABILIZE
            lp.send(lp.gcs.set_position_target_global_int_encode(0, 1, 1, 99, mask, 0, 0, 0, *vel, 0, 0, 0, 0, 0))
        assert lp.set_mode(Mode.GUIDED) == mav.MAV_RESULT_ACCEPTED
        sp(lp, VEL_ONLY, vel=(math.nan, 0.0, 0.0))                       # GUIDED but disarmed
        assert lp.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
        sp(lp, VEL_ONLY, vel=(0.0, 0.0, -1.0))                           # armed but on the ground: take off first
        sp(lp, POS_ONLY, frame=77, pos=(1.0, 1.0, -1.0))
        lp.run(1.0)
        assert ap.t.motor_state[0] != MOTORS_FLYING and lp.truth_pos()[2] < 0.05
        assert lp.ep().setpoints_rejected and sum(lp.ep().drops.values()) == 0   # ignored, not comm errors
        assert not any("Guided" in t for t in lp.texts())
        lp.takeoff(1.0)
        assert lp.set_mode(Mode.LOITER) == mav.MAV_RESULT_ACCEPTED
        here = lp.truth_pos()
        for _ in range(10):
            sp(lp, VEL_ONLY, vel=(1.0, 0.0, 0.0))                        # LOITER: ignored
            lp.run(0.1)
        np.testing.assert_allclose(lp.truth_pos(), here, atol=0.05)
    finally:
        lp.close()


def test_guid_timeout_brakes_velocity_but_not_position(flying: Loop) -> None:
    lp = flying
    lp.send(lp.gcs.param_set_encode(1, 1, b"GUID_TIMEOUT", 1.0, mav.MAV_PARAM_TYPE_REAL32))
    t0 = lp.mark()
    sp(lp, VEL_ONLY, vel=(0.5, 0.0, 0.0))
    lp.run(0.9)
    assert ned(lp.truth_vel())[0] > 0.3                                 # still flying the target
    lp.run(2.5)
    assert np.linalg.norm(lp.truth_vel()) < 0.05                          # braked to a hover after 1 s
    assert lp.ap().mode == Mode.GUIDED and lp.last("HEARTBEAT").custom_mode == Mode.GUIDED
    stopped = lp.truth_pos()
    lp.run(2.0)
    np.testing.assert_allclose(lp.truth_pos(), stopped, atol=0.05)
    assert lp.time_s - t0 > 5
    sp(lp, POS_ONLY, pos=(-1.0, 0.0, -1.5))
    lp.run(8.0)
    np.testing.assert_allclose(ned(lp.truth_pos()), [-1.0, 0.0, -1.5], atol=0.05)   # no timeout for positions


@pytest.mark.parametrize(("what", "kw"), [
    ("non-finite", {"mask": VEL_ONLY, "vel": (math.nan, 0.0, 0.0)}),
    ("non-finite", {"mask": POS_ONLY, "pos": (math.inf, 0.0, -1.0)}),
    ("non-finite", {"mask": MAVSDK_VEL_YAW, "vel": (0.5, 0, 0), "yaw": math.nan}),
    ("out-of-range", {"mask": VEL_ONLY, "vel": (5000.0, 0.0, 0.0)}),
    ("out-of-range", {"mask": ACC_ONLY, "acc": (0.0, -2000.0, 0.0)}),
    ("position", {"mask": POS_ONLY, "pos": (3e7, 0.0, -1.0)}),
    ("force", {"mask": VEL_ONLY | 0x200, "vel": (0.5, 0.0, 0.0)}),
    ("frame", {"mask": VEL_ONLY, "vel": (0.5, 0.0, 0.0), "frame": mav.MAV_FRAME_GLOBAL}),
])
def test_bad_values_stop_the_vehicle_and_are_reported(flying: Loop, what: str, kw: dict) -> None:
    lp = flying
    for _ in range(15):
        sp(lp, VEL_ONLY, vel=(0.6, 0.0, 0.0))
        lp.run(0.1)
    assert ned(lp.truth_vel())[0] > 0.5
    t = lp.mark()
    mask = kw.pop("mask")
    sp(lp, mask, **kw)
    lp.run(3.0)
    assert np.linalg.norm(lp.truth_vel()) < 0.05
    assert any(f"Guided: bad {what}" in text for text in lp.texts(since=t)), lp.texts(since=t)
    assert lp.ap().mode == Mode.GUIDED and np.isfinite(lp.truth_pos()).all()


def test_nan_in_ignored_fields_is_fine(flying: Loop) -> None:
    lp = flying
    nan3 = (math.nan,) * 3
    for _ in range(15):
        sp(lp, VEL_ONLY, pos=nan3, vel=(0.0, 0.5, 0.0), acc=nan3, yaw=math.nan, yaw_rate=math.nan)
        lp.run(0.1)
    np.testing.assert_allclose(ned(lp.truth_vel()), [0.0, 0.5, 0.0], atol=0.05)


def test_yaw_rate_setpoint(flying: Loop) -> None:
    lp = flying
    for _ in range(20):
        sp(lp, 0x05C7, vel=(0.0, 0.0, 0.0), yaw_rate=0.5)      # velocity + yaw rate (yaw ignored)
        lp.run(0.1)
    assert lp.last("ATTITUDE").yawspeed == pytest.approx(0.5, abs=0.05)


def test_setpoint_for_another_vehicle_ignored(flying: Loop) -> None:
    lp = flying
    here = lp.truth_pos()
    for _ in range(10):
        sp(lp, VEL_ONLY, vel=(1.0, 0.0, 0.0), target=2)
        lp.run(0.1)
    np.testing.assert_allclose(lp.truth_pos(), here, atol=0.05)
    assert lp.ep().drops["wrong_target"] == 10
