"""pymavlink scripts as users write them, against `swarm sim` in a subprocess: a full flight (connect, wait
ready, GUIDED, arm, takeoff to 2 m, velocity setpoints, land, disarm) with mode names from mode_mapping(), and
several vehicles at once, on their own ports and on one shared `--out` port (PX4 style, told apart by sysid).
The listening (udpin) scripts bind their port first (port 0, a free one) and the sim is started with
`--out udp:127.0.0.1:PORT`, so no port is guessed."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import pytest
from conftest import SimProcess
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from swarm_testing.net import udp_listener


def recv_until(conn, mtype: str, cond: Callable = lambda m: True, timeout: float = 10.0, sysid: int | None = None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = conn.recv_match(type=mtype, blocking=True, timeout=0.2)
        if m is not None and (sysid is None or m.get_srcSystem() == sysid) and cond(m):
            return m
    return None


def wait_ready_to_arm(conn, sysid: int, timeout: float = 15.0) -> None:
    """ArduPilot autotest's wait_ready_to_arm: EKF flags, GPS fix, HOME_POSITION, the PREARM health bit."""
    prearm = mav.MAV_SYS_STATUS_PREARM_CHECK
    assert recv_until(conn, "SYS_STATUS", lambda m: m.onboard_control_sensors_health & prearm, timeout, sysid)
    assert recv_until(conn, "GPS_RAW_INT", lambda m: m.fix_type >= 3, timeout, sysid)
    ekf_ok = mav.EKF_ATTITUDE | mav.EKF_VELOCITY_HORIZ | mav.EKF_POS_HORIZ_ABS | mav.EKF_POS_VERT_ABS
    assert recv_until(conn, "EKF_STATUS_REPORT", lambda m: m.flags & ekf_ok == ekf_ok, timeout, sysid)
    conn.mav.command_long_send(sysid, 1, mav.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0)
    assert recv_until(conn, "HOME_POSITION", timeout=timeout, sysid=sysid)


def change_mode(conn, name: str, sysid: int, timeout: float = 10.0) -> None:
    """autotest's change_mode: repeat set_mode until the HEARTBEAT shows it."""
    number = conn.mode_mapping()[name]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        conn.set_mode(number)
        if recv_until(conn, "HEARTBEAT", lambda m: m.custom_mode == number, 1.0, sysid):
            return
    raise AssertionError(f"vehicle {sysid} never entered {name}")


def armed(conn, sysid: int, timeout: float = 5.0) -> bool | None:
    """Armed bit of the next HEARTBEAT sent after now (what is queued on the socket is skipped)."""
    while conn.recv_match(blocking=False) is not None:
        pass
    hb = recv_until(conn, "HEARTBEAT", timeout=timeout, sysid=sysid)
    return None if hb is None else bool(hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)


def take_off(conn, sysid: int, alt: float = 2.0) -> None:
    change_mode(conn, "GUIDED", sysid)
    conn.arducopter_arm()                                   # does not wait...
    assert recv_until(conn, "HEARTBEAT", lambda m: m.base_mode & 128, 5.0, sysid)   # ...so wait on HEARTBEAT
    conn.mav.command_long_send(sysid, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, alt)
    ack = recv_until(conn, "COMMAND_ACK", lambda m: m.command == mav.MAV_CMD_NAV_TAKEOFF, 5.0, sysid)
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED


def fly_velocity(conn, sysid: int, vel_ned: tuple[float, float, float], seconds: float) -> np.ndarray:
    """Stream a velocity setpoint (type_mask 0x0DC7) at 10 Hz; returns the last LOCAL_POSITION_NED velocity."""
    end = time.monotonic() + seconds
    last = None
    while time.monotonic() < end:
        conn.mav.set_position_target_local_ned_send(0, sysid, 1, mav.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0,
                                                    *vel_ned, 0, 0, 0, 0, 0)
        m = recv_until(conn, "LOCAL_POSITION_NED", timeout=0.1, sysid=sysid)
        last = m if m is not None else last
    assert last is not None
    return np.array([last.vx, last.vy, last.vz])


def listener() -> tuple[mavutil.mavudp, int]:
    """A plain pymavlink script's `udpin` link, on a free port of its own: (connection, port)."""
    return udp_listener(source_system=255)


def test_pymavlink_full_flight(sim_process) -> None:
    conn, port = listener()              # the script listens first; the vehicle pushes to it (ArduPilot's 14550)
    try:
        sim_process(1, speedup=5, extra=["--out", f"udp:127.0.0.1:{port}"])
        hb = conn.wait_heartbeat(timeout=10)
        assert hb is not None and conn.target_system == 1 and hb.get_srcComponent() == 1
        assert conn.flightmode == "STABILIZE"
        mapping = conn.mode_mapping()
        assert (mapping["GUIDED"], mapping["LOITER"], mapping["RTL"], mapping["LAND"], mapping["AUTO"]) == \
            (4, 5, 6, 9, 3)
        wait_ready_to_arm(conn, 1)
        take_off(conn, 1, 2.0)
        assert recv_until(conn, "EXTENDED_SYS_STATE", lambda m: m.landed_state == mav.MAV_LANDED_STATE_IN_AIR,
                          20.0, 1)
        gpi = recv_until(conn, "GLOBAL_POSITION_INT", lambda m: m.relative_alt > 1900, 10.0, 1)
        assert gpi is not None and gpi.relative_alt < 2100
        v = fly_velocity(conn, 1, (0.5, 0.3, 0.0), 1.5)
        np.testing.assert_allclose(v, [0.5, 0.3, 0.0], atol=0.06)
        v = fly_velocity(conn, 1, (0.0, 0.0, 0.0), 1.0)
        np.testing.assert_allclose(v, [0.0, 0.0, 0.0], atol=0.06)
        change_mode(conn, "LAND", 1)
        assert recv_until(conn, "HEARTBEAT", lambda m: not m.base_mode & 128, 30.0, 1), "did not land and disarm"
        assert conn.flightmode == "LAND"
        assert recv_until(conn, "GLOBAL_POSITION_INT", timeout=3, sysid=1).relative_alt < 100
        assert recv_until(conn, "EXTENDED_SYS_STATE", timeout=3, sysid=1).landed_state == \
            mav.MAV_LANDED_STATE_ON_GROUND
    finally:
        conn.close()


def test_several_vehicles_own_ports_and_shared_out_port(sim_process) -> None:
    hub, shared = listener()
    sim: SimProcess = sim_process(3, speedup=5, extra=["--out", f"udp:127.0.0.1:{shared}"])
    conns = [mavutil.mavlink_connection(sim.tcp(i), source_system=255) for i in range(3)]   # own TCP ports
    try:
        for i, c in enumerate(conns):
            assert c.wait_heartbeat(timeout=10) is not None and c.target_system == i + 1
        seen = set()
        deadline = time.monotonic() + 10
        while len(seen) < 3 and time.monotonic() < deadline:
            m = hub.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if m is not None:
                seen.add((m.get_srcSystem(), m.get_srcComponent()))
        assert seen == {(1, 1), (2, 1), (3, 1)}
        # on the shared port every vehicle hears the command; only the targeted one acts
        hub.mav.command_long_send(2, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)
        assert recv_until(hub, "COMMAND_ACK", lambda m: m.command == mav.MAV_CMD_DO_SET_MODE, 5, sysid=2)
        hub.mav.command_long_send(2, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = recv_until(hub, "COMMAND_ACK", lambda m: m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM, 5, sysid=2)
        assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
        assert [armed(c, i + 1) for i, c in enumerate(conns)] == [False, True, False]
        hub.mav.command_long_send(2, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
        assert recv_until(conns[1], "HEARTBEAT", lambda m: not m.base_mode & 128, 5, 2)

        # all three fly at once, each its own way
        for i, c in enumerate(conns):
            wait_ready_to_arm(c, i + 1)
            take_off(c, i + 1, 1.5 + 0.5 * i)
        for i, c in enumerate(conns):
            assert recv_until(c, "GLOBAL_POSITION_INT", lambda m, a=1.5 + 0.5 * i: m.relative_alt > a * 1000 - 80,
                              20.0, i + 1), i
        velocities = [(0.4, 0.0, 0.0), (0.0, 0.4, 0.0), (-0.3, -0.3, 0.0)]
        end = time.monotonic() + 1.5
        last: dict[int, np.ndarray] = {}
        while time.monotonic() < end:
            for i, c in enumerate(conns):
                c.mav.set_position_target_local_ned_send(0, i + 1, 1, mav.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0,
                                                         *velocities[i], 0, 0, 0, 0, 0)
                m = recv_until(c, "LOCAL_POSITION_NED", timeout=0.05, sysid=i + 1)
                if m is not None:
                    last[i] = np.array([m.vx, m.vy, m.vz])
        for i in range(3):
            np.testing.assert_allclose(last[i], velocities[i], atol=0.06)
        for i, c in enumerate(conns):
            change_mode(c, "LAND", i + 1)
        for i, c in enumerate(conns):
            assert recv_until(c, "HEARTBEAT", lambda m: not m.base_mode & 128, 40.0, i + 1), i
    finally:
        for c in (*conns, hub):
            c.close()


@pytest.mark.parametrize("transport", ["tcp"])
def test_tcp_server_link(sim_process, transport: str) -> None:
    """ArduPilot SITL's TCP habit: a GCS connects to the vehicle's TCP port (5760 + 10 i by default) and gets
    the same vehicle."""
    sim: SimProcess = sim_process(2, speedup=5)
    conn = mavutil.mavlink_connection(sim.tcp(1), source_system=255)
    try:
        assert conn.wait_heartbeat(timeout=10) is not None and conn.target_system == 2
        change_mode(conn, "LOITER", 2)
        conn.mav.param_request_read_send(2, 1, b"MAV_SYSID", -1)
        assert recv_until(conn, "PARAM_VALUE", lambda m: m.param_id == "MAV_SYSID", 5, 2).param_value == 2
    finally:
        conn.close()
