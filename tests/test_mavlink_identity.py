"""Identity: the vehicle looks like ArduCopter (HEARTBEAT, base_mode, system_status, AUTOPILOT_VERSION)."""

from __future__ import annotations

import pytest
from conftest import Loop
from pymavlink import mavutil
from pymavlink.dialects.v10 import ardupilotmega as mav1
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.modes import Mode

BASE = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED | \
    mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED


def test_heartbeat_is_arducopter_quadrotor_from_compid_1(loop: Loop) -> None:
    loop.run(2.0)
    hbs = loop.msgs("HEARTBEAT")
    assert hbs
    for hb in hbs:
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == mav.MAV_COMP_ID_AUTOPILOT1
        assert hb.type == mav.MAV_TYPE_QUADROTOR and hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert hb.base_mode == BASE == 81
        assert hb.custom_mode == Mode.STABILIZE
        assert hb.system_status == mav.MAV_STATE_STANDBY
        assert hb.mavlink_version == 3
    # pymavlink names the mode from the ArduCopter table, as MAVProxy does
    assert mavutil.mode_string_v10(hbs[-1]) == "STABILIZE"
    assert mavutil.mode_mapping_bynumber(hbs[-1].type)[4] == "GUIDED"
    assert hbs[-1]._header.incompat_flags == 0 and hbs[-1].get_header().mlen > 0    # MAVLink 2 framing
    assert hbs[-1]._msgbuf[0] == mav.PROTOCOL_MARKER_V2


def test_heartbeat_1hz_on_sim_clock(loop: Loop) -> None:
    t0 = loop.mark()
    loop.run(10.0)
    stamps = [t for t, _ in loop.stamped("HEARTBEAT", since=t0)]
    assert 10 <= len(stamps) <= 11
    gaps = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
    assert all(abs(g - 1.0) < 0.03 for g in gaps), gaps


def test_heartbeat_at_once_on_mode_and_arm_change(loop: Loop) -> None:
    loop.run(1.5)
    last_hb = loop.stamped("HEARTBEAT")[-1][0]
    loop.run(0.3)                                  # mid-way between two periodic heartbeats
    t_cmd = loop.mark()
    assert loop.set_mode(Mode.GUIDED) == mav.MAV_RESULT_ACCEPTED
    hb_t, hb = loop.stamped("HEARTBEAT", since=t_cmd)[0]
    assert hb.custom_mode == Mode.GUIDED and hb_t - t_cmd < 0.05 and hb_t - last_hb < 0.9
    t_arm = loop.mark()
    assert loop.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    hb_t, hb = loop.stamped("HEARTBEAT", since=t_arm)[0]
    assert hb_t - t_arm < 0.05
    assert hb.base_mode == BASE | mav.MAV_MODE_FLAG_SAFETY_ARMED              # armed, landed: no position control
    t_dis = loop.mark()
    assert loop.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_ACCEPTED
    hb_t, hb = loop.stamped("HEARTBEAT", since=t_dis)[0]
    assert hb_t - t_dis < 0.05 and not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED


def test_base_mode_and_system_status_in_flight(loop: Loop) -> None:
    loop.takeoff(1.0)
    t = loop.mark()
    loop.run(1.1)
    hb = loop.msgs("HEARTBEAT", since=t)[-1]
    assert hb.base_mode == BASE | mav.MAV_MODE_FLAG_GUIDED_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED == 217
    assert hb.custom_mode == Mode.GUIDED and hb.system_status == mav.MAV_STATE_ACTIVE
    for mode in (Mode.LOITER, Mode.BRAKE, Mode.POSHOLD, Mode.ALT_HOLD, Mode.RTL):
        assert loop.set_mode(mode) == mav.MAV_RESULT_ACCEPTED
        loop.run(0.1)
        assert loop.last("HEARTBEAT").custom_mode == mode


@pytest.mark.parametrize("how", ["request_message", "capabilities"])
def test_autopilot_version_with_capabilities(loop: Loop, how: str) -> None:
    t = loop.mark()
    if how == "request_message":
        res = loop.result(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    else:
        res = loop.result(mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert res == mav.MAV_RESULT_ACCEPTED
    versions = loop.msgs("AUTOPILOT_VERSION", since=t)
    assert len(versions) == 1
    v = versions[0]
    for cap in (mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT, mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
                mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT,
                mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT, mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
                mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE):
        assert v.capabilities & cap, cap
    assert v.flight_sw_version >> 24 == 4 and v.flight_sw_version & 0xFF == mav.FIRMWARE_VERSION_TYPE_OFFICIAL
    assert v.uid != 0


def test_sysids_follow_instance_and_sysid_base() -> None:
    lp = Loop(3, sysid_base=7)
    try:
        lp.run(1.1)
        for i in range(3):
            hbs = lp.msgs("HEARTBEAT", vehicle=i)
            assert hbs and {h.get_srcSystem() for h in hbs} == {7 + i}
            assert lp.ap(i).params["MAV_SYSID"] == 7 + i
        # a command for vehicle 8 sent to vehicle 7's endpoint is not for it
        assert lp.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, vehicle=0, target=(8, 1)) == []
        assert lp.ep(0).drops["wrong_target"] == 1
    finally:
        lp.close()


def test_mavlink1_frames_accepted(loop: Loop) -> None:
    gcs1 = mav1.MAVLink(None, srcSystem=255, srcComponent=190)
    t = loop.mark()
    frame = gcs1.command_long_encode(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, Mode.GUIDED, 0, 0, 0, 0, 0).pack(gcs1)
    assert frame[0] == mav.PROTOCOL_MARKER_V1
    loop.send_bytes(frame)
    loop.run(0.1)
    acks = loop.msgs("COMMAND_ACK", since=t)
    assert [a.result for a in acks] == [mav.MAV_RESULT_ACCEPTED]
    assert loop.ap().mode == Mode.GUIDED


def test_other_frame_and_scenario() -> None:
    """--frame quad_x500 --scenario room: same identity, its own battery (4 cells) and home."""
    lp = Loop(1, model="quad_x500", scenario="room")
    try:
        lp.takeoff(1.0)
        assert lp.last("HEARTBEAT").type == mav.MAV_TYPE_QUADROTOR
        bs = lp.last("BATTERY_STATUS")
        assert [v for v in bs.voltages if v != 65535] == [bs.voltages[0]] * 4
        home = lp.server.swarm.world.scenario.home
        assert lp.last("HOME_POSITION").latitude == pytest.approx(home.lat_deg * 1e7, abs=2000)
        assert lp.last("GLOBAL_POSITION_INT").relative_alt == pytest.approx(1000, abs=60)
    finally:
        lp.close()


def _bind_block(n: int) -> tuple[int, list]:
    """n UDP sockets bound at base + 10 k for a random free base (bound first, then used)."""
    import random
    import socket
    rng = random.Random()
    for _ in range(100):
        base, socks = rng.randrange(20000, 60000 - 10 * n, 10), []
        try:
            for k in range(n):
                socks.append(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
                socks[-1].bind(("127.0.0.1", base + 10 * k))
            return base, socks
        except OSError:
            for sock in socks:
                sock.close()
    raise RuntimeError("no free block of UDP ports")


def test_128_vehicles_in_one_sim_have_their_sysids_and_ports() -> None:
    """The cap is 128 vehicles (sitl.world.MAX_VEHICLES): vehicle k is sysid 1 + k and pushes its telemetry to
    udp_base + 10 k (a GCS bound on those ports hears each vehicle on its own port)."""
    from sitl_runner.server import SimConfig, SwarmServer

    base, socks = _bind_block(128)
    server = SwarmServer(SimConfig(vehicles=128, speedup=0, udp_base=base, tcp_base=0, param_dir=None))
    try:
        rows = server.vehicle_table().splitlines()[1:]
        assert len(rows) == 128
        sysid, target = rows[-1].split()[:2]
        assert sysid == "128" and target == f"127.0.0.1:{base + 10 * 127}"
        server.run(1.1, install_signals=False)
        for k in (0, 64, 127):
            socks[k].settimeout(5)
            parser = mav.MAVLink(None)
            seen: dict[str, set[int]] = {}
            while "HEARTBEAT" not in seen or "LOCAL_POSITION_NED" not in seen:
                for m in parser.parse_buffer(socks[k].recv(65535)) or []:
                    seen.setdefault(m.get_type(), set()).add(m.get_srcSystem())
            assert seen["HEARTBEAT"] == {1 + k} and seen["LOCAL_POSITION_NED"] == {1 + k}
    finally:
        server.close()
        for sock in socks:
            sock.close()
