"""Telemetry streams: default rates, REQUEST_DATA_STREAM groups, SET/GET_MESSAGE_INTERVAL, REQUEST_MESSAGE,
TIMESYNC, and the content of the streamed messages (sim-clock timestamps, units, frames)."""

from __future__ import annotations

import math
import time
from collections import Counter

import numpy as np
import pytest
from conftest import Loop
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.mavlink.streams import DEFAULT_RATES_HZ
from frames import local_enu_to_global

STREAMED = ["SYS_STATUS", "GPS_RAW_INT", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE", "VFR_HUD",
            "HOME_POSITION", "EXTENDED_SYS_STATE", "SYSTEM_TIME", "BATTERY_STATUS", "EKF_STATUS_REPORT",
            "MISSION_CURRENT", "POSITION_TARGET_LOCAL_NED", "DISTANCE_SENSOR", "SIMSTATE", "SIM_STATE"]


def rates(loop: Loop, seconds: float) -> Counter[str]:
    t = loop.mark()
    loop.run(seconds)
    return Counter({k: v / seconds for k, v in Counter(m.get_type() for m in loop.msgs(since=t)).items()})


def test_default_streams_nonzero_without_any_request(loop: Loop) -> None:
    r = rates(loop, 10.0)
    for name in STREAMED:
        assert r[name] > 0, name
    assert r["ATTITUDE"] == pytest.approx(4.0, abs=0.2)
    assert r["GLOBAL_POSITION_INT"] == pytest.approx(4.0, abs=0.2)
    assert r["DISTANCE_SENSOR"] == pytest.approx(4.0 * 6, abs=1.0)      # six range finders
    assert r["SYSTEM_TIME"] == pytest.approx(1.0, abs=0.15)
    assert r["HOME_POSITION"] == pytest.approx(0.5, abs=0.15)
    assert r["SERVO_OUTPUT_RAW"] == 0 and r["RAW_IMU"] == 0


def test_request_data_stream_groups(loop: Loop) -> None:
    g = loop.gcs
    loop.send(g.request_data_stream_encode(1, 1, mav.MAV_DATA_STREAM_POSITION, 10, 1))
    loop.send(g.request_data_stream_encode(1, 1, mav.MAV_DATA_STREAM_EXTRA1, 0, 0))           # stop
    loop.send(g.request_data_stream_encode(1, 1, mav.MAV_DATA_STREAM_RAW_SENSORS, 2, 1))
    loop.send(g.request_data_stream_encode(1, 1, mav.MAV_DATA_STREAM_EXTENDED_STATUS, 0, 1))   # rate 0 = stop
    loop.run(0.1)
    r = rates(loop, 5.0)
    assert r["GLOBAL_POSITION_INT"] == pytest.approx(10, abs=0.5)
    assert r["LOCAL_POSITION_NED"] == pytest.approx(10, abs=0.5)
    assert r["ATTITUDE"] == 0 and r["SIMSTATE"] == 0
    assert r["RAW_IMU"] == pytest.approx(2, abs=0.3) and r["SCALED_PRESSURE"] == pytest.approx(2, abs=0.3)
    assert r["SYS_STATUS"] == 0 and r["GPS_RAW_INT"] == 0
    assert r["VFR_HUD"] == pytest.approx(4, abs=0.3)                     # untouched group keeps its default
    loop.send(g.request_data_stream_encode(1, 1, mav.MAV_DATA_STREAM_ALL, 2, 1))
    loop.run(0.1)
    r = rates(loop, 5.0)
    for name in ("ATTITUDE", "VFR_HUD", "SYS_STATUS", "SERVO_OUTPUT_RAW", "GLOBAL_POSITION_INT"):
        assert r[name] == pytest.approx(2, abs=0.3), name


def test_set_and_get_message_interval(loop: Loop) -> None:
    assert loop.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 50_000) == \
        mav.MAV_RESULT_ACCEPTED
    assert rates(loop, 4.0)["ATTITUDE"] == pytest.approx(20, abs=0.5)

    def interval(msg_id: int) -> int:
        t = loop.mark()
        assert loop.result(mav.MAV_CMD_GET_MESSAGE_INTERVAL, msg_id) == mav.MAV_RESULT_ACCEPTED
        replies = loop.msgs("MESSAGE_INTERVAL", since=t)
        assert len(replies) == 1 and replies[0].message_id == msg_id
        return replies[0].interval_us

    assert interval(mav.MAVLINK_MSG_ID_ATTITUDE) == 50_000
    assert loop.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, -1) == mav.MAV_RESULT_ACCEPTED
    assert rates(loop, 2.0)["ATTITUDE"] == 0
    assert interval(mav.MAVLINK_MSG_ID_ATTITUDE) == -1
    assert loop.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 0) == mav.MAV_RESULT_ACCEPTED
    assert interval(mav.MAVLINK_MSG_ID_ATTITUDE) == round(1e6 / DEFAULT_RATES_HZ[mav.MAVLINK_MSG_ID_ATTITUDE])
    # what QGC's ArduPilot plugin asks for
    for msg_id in (mav.MAVLINK_MSG_ID_HOME_POSITION, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE):
        assert loop.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1_000_000) == mav.MAV_RESULT_ACCEPTED
        assert interval(msg_id) == 1_000_000
    assert interval(mav.MAVLINK_MSG_ID_HEARTBEAT) == 1_000_000
    # unknown ids
    assert loop.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 100_000) == mav.MAV_RESULT_DENIED
    assert loop.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 100_000) == \
        mav.MAV_RESULT_DENIED
    assert interval(9999) == 0


def test_request_message(loop: Loop) -> None:
    for name, msg_id in (("HOME_POSITION", mav.MAVLINK_MSG_ID_HOME_POSITION),
                         ("BATTERY_STATUS", mav.MAVLINK_MSG_ID_BATTERY_STATUS),
                         ("EXTENDED_SYS_STATE", mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)):
        loop.send(loop.gcs.command_long_encode(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, -1, 0, 0, 0, 0, 0))
        loop.run(0.1)
        t = loop.mark()
        assert loop.result(mav.MAV_CMD_REQUEST_MESSAGE, msg_id) == mav.MAV_RESULT_ACCEPTED
        assert len(loop.msgs(name, since=t)) == 1, name          # exactly one copy, the stream being off
    t = loop.mark()
    assert loop.result(mav.MAV_CMD_REQUEST_MESSAGE, 9999) == mav.MAV_RESULT_FAILED
    assert loop.result(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_COMMAND_LONG) == mav.MAV_RESULT_FAILED
    assert loop.result(mav.MAV_CMD_GET_HOME_POSITION) == mav.MAV_RESULT_ACCEPTED
    assert len(loop.msgs("HOME_POSITION", since=t)) == 1


def test_timesync_reply(loop: Loop) -> None:
    loop.run(2.0)
    t = loop.mark()
    loop.send(loop.gcs.timesync_encode(0, 123456789))
    loop.send(loop.gcs.timesync_encode(55, 987))        # a reply from the GCS (tc1 != 0): not answered
    replies = loop.msgs("TIMESYNC", since=t)
    assert len(replies) == 1
    assert replies[0].ts1 == 123456789
    assert replies[0].tc1 == pytest.approx(loop.time_s * 1e9, abs=2e7)


def test_sys_status_bits_and_battery(loop: Loop) -> None:
    loop.run(1.0)
    s = loop.last("SYS_STATUS")
    for bit in (mav.MAV_SYS_STATUS_SENSOR_GPS, mav.MAV_SYS_STATUS_SENSOR_3D_GYRO, mav.MAV_SYS_STATUS_AHRS,
                mav.MAV_SYS_STATUS_PREARM_CHECK, mav.MAV_SYS_STATUS_SENSOR_BATTERY):
        assert s.onboard_control_sensors_present & bit and s.onboard_control_sensors_enabled & bit
        assert s.onboard_control_sensors_health & bit
    fence = mav.MAV_SYS_STATUS_GEOFENCE              # present, disabled, healthy (MAVProxy: no "fence breach")
    assert s.onboard_control_sensors_present & fence and not s.onboard_control_sensors_enabled & fence
    assert s.onboard_control_sensors_health & fence
    b = loop.ap().battery
    assert s.voltage_battery == pytest.approx(b.voltage_v * 1000, abs=20) and 90 <= s.battery_remaining <= 100
    assert s.errors_comm == 0
    bs = loop.last("BATTERY_STATUS")
    assert bs.voltages[0] == pytest.approx(b.voltage_v * 1000, abs=20) and bs.voltages[1] == 65535
    # the PREARM bit is the pre-arm checks alone, as in ArduPilot: not the mode (that is checked when arming)...
    assert loop.set_mode(9) == mav.MAV_RESULT_ACCEPTED                            # LAND
    loop.run(0.6)
    assert loop.last("SYS_STATUS").onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK
    # ...but a failing check (battery below the arming minimum) clears it, and the battery turns unhealthy
    loop.send(loop.gcs.param_set_encode(1, 1, b"BATT_LOW_VOLT", b.voltage_v + 0.1, mav.MAV_PARAM_TYPE_REAL32))
    loop.run(0.6)
    health = loop.last("SYS_STATUS").onboard_control_sensors_health
    assert not health & mav.MAV_SYS_STATUS_PREARM_CHECK and not health & mav.MAV_SYS_STATUS_SENSOR_BATTERY


def test_positions_times_and_frames_consistent(loop: Loop) -> None:
    loop.takeoff(1.5)
    loop.send(loop.gcs.set_position_target_local_ned_encode(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0,
                                                            0.5, 0.2, 0, 0, 0, 0, 0, 0))     # N 0.5, E 0.2 m/s
    wall0 = time.time()
    loop.run(2.0)
    truth_now, vel = loop.truth_pos(), loop.truth_vel()
    t = loop.time_s

    def truth_at(t_msg: float) -> np.ndarray:             # constant velocity: where it was when a message left
        return truth_now - vel * (t - t_msg)

    home = loop.server.swarm.world.scenario.home
    gpi_t, gpi = loop.stamped("GLOBAL_POSITION_INT")[-1]
    lat, lon, alt = local_enu_to_global(truth_at(gpi_t), home.lat_deg, home.lon_deg, home.alt_m)
    assert gpi.lat == pytest.approx(lat * 1e7, abs=5) and gpi.lon == pytest.approx(lon * 1e7, abs=5)
    assert gpi.alt == pytest.approx(alt * 1000, abs=50)
    assert gpi.relative_alt == pytest.approx((truth_now[2] - loop.ap().home[2]) * 1000, abs=50)
    assert gpi.vx == pytest.approx(vel[1] * 100, abs=8) and gpi.vy == pytest.approx(vel[0] * 100, abs=8)
    assert gpi.time_boot_ms == pytest.approx(gpi_t * 1000, abs=1)          # sim time, not wall time
    lpn_t, lpn = loop.stamped("LOCAL_POSITION_NED")[-1]
    p = truth_at(lpn_t)
    np.testing.assert_allclose([lpn.x, lpn.y, lpn.z], [p[1], p[0], -p[2]], atol=0.02)
    assert lpn.vx == pytest.approx(0.5, abs=0.05) and lpn.vy == pytest.approx(0.2, abs=0.05)
    hud = loop.last("VFR_HUD")
    assert hud.groundspeed == pytest.approx(math.hypot(0.5, 0.2), abs=0.05) and hud.alt == pytest.approx(alt, abs=0.1)
    ptl = loop.last("POSITION_TARGET_LOCAL_NED")
    assert ptl.coordinate_frame == mav.MAV_FRAME_LOCAL_NED and ptl.vx == pytest.approx(0.5, abs=0.01)
    st = loop.last("SYSTEM_TIME")
    assert st.time_boot_ms == pytest.approx(t * 1000, abs=1100)
    assert st.time_unix_usec / 1e6 == pytest.approx(wall0, abs=60)
    ess = loop.last("EXTENDED_SYS_STATE")
    assert ess.landed_state == mav.MAV_LANDED_STATE_IN_AIR
    hp = loop.last("HOME_POSITION")
    assert hp.latitude == pytest.approx(home.lat_deg * 1e7, abs=2000) and hp.altitude == pytest.approx(
        home.alt_m * 1000, abs=100)
    ds = [m for m in loop.msgs("DISTANCE_SENSOR") if m.orientation == mav.MAV_SENSOR_ROTATION_PITCH_270][-1]
    assert ds.current_distance == pytest.approx(truth_now[2] * 100, abs=10)  # downward range finder: the ground
    ss_t, ss = loop.stamped("SIMSTATE")[-1]
    assert ss.lat == pytest.approx(local_enu_to_global(truth_at(ss_t), home.lat_deg, home.lon_deg,
                                                       home.alt_m)[0] * 1e7, abs=10)
    ekf = loop.last("EKF_STATUS_REPORT")
    assert ekf.flags & mav.EKF_POS_HORIZ_ABS and ekf.flags & mav.EKF_PRED_POS_HORIZ_ABS
    gps = loop.last("GPS_RAW_INT")
    assert gps.fix_type >= 3 and gps.satellites_visible >= 6


def test_fast_packed_frames_equal_pymavlink_frames(loop: Loop) -> None:
    """Every streamed message is packed without pymavlink objects (autopilot.mavlink.fastpack): byte for byte
    pymavlink's frame, with the same sequence numbers, trailing-zero truncation and counters."""
    from autopilot.mavlink.fastpack import packer_for
    from autopilot.mavlink.telemetry import BUILDERS
    from autopilot.modes import Mode

    ap = loop.ap()
    ap.set_mode(Mode.GUIDED)
    assert ap.arm()[0]
    ap.takeoff(1.0)
    loop.run(2.0)
    ep = loop.ep()
    assert ep.view is not None and ep.view.pos_enu[2] > 0.3
    cases = [f for mid in BUILDERS for f in ep.telemetry.fields(mid, ep.view)]
    cases.append((mav.MAVLink_mission_current_message, (0, 0, 0, 0)))       # an all-zero payload keeps one byte
    fast, ref = (mav.MAVLink(None, srcSystem=ep.sysid, srcComponent=1) for _ in range(2))
    fast.seq = ref.seq = 250                                                # wraps at 256
    parser = mav.MAVLink(None)
    for cls, args in cases:
        frame = packer_for(cls).frame(fast, args)
        want = getattr(ref, f"{cls.msgname.lower()}_encode")(*args).pack(ref)
        ref.seq = (ref.seq + 1) % 256
        assert frame == want, cls.msgname
        assert fast.seq == ref.seq
        decoded = parser.parse_char(frame)
        assert decoded is not None and decoded.get_type() == cls.msgname
    assert fast.total_packets_sent == len(cases) > 20


def test_a_swarm_flat_out_streams_in_one_batch_and_paced_each_vehicle_at_its_own_phase() -> None:
    """At speedup 0 every vehicle's default streams fall due on the same ticks (one batch for the stream kernel),
    at the default 4 Hz on sim time; paced, each vehicle keeps its own phase, so no tick carries the whole swarm."""
    from sitl_runner.server import SimConfig, SwarmServer

    flat = Loop(vehicles=4)
    try:
        t0 = flat.mark()
        flat.run(2.0)
        stamps = [[t for t, _ in flat.stamped("ATTITUDE", vehicle=i, since=t0)] for i in range(4)]
        assert all(len(s) in (8, 9) for s in stamps), stamps
        assert stamps[1] == stamps[0] and stamps[2] == stamps[0] and stamps[3] == stamps[0]
    finally:
        flat.close()
    paced = SwarmServer(SimConfig(vehicles=4, speedup=1.0, udp_base=0, tcp_base=0, param_dir=None))
    try:
        assert not paced.batch_telemetry
        assert len({round(ep.streams.earliest_s, 6) for ep in paced.endpoints}) == 4
    finally:
        paced.close()
