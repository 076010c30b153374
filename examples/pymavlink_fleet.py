"""A plain pymavlink script, the kind a user writes and wants tested: take a fleet off to an altitude in
GUIDED, fly each vehicle a short leg, land them all. Run it against any ArduCopter-compatible vehicles:

    python examples/pymavlink_fleet.py tcp:127.0.0.1:5760 tcp:127.0.0.1:5770 tcp:127.0.0.1:5780

examples/test_pymavlink_fleet.py tests it against three simulated vehicles (the swarm_sim fixture).
"""

from __future__ import annotations

import sys
import time

from pymavlink import mavutil

GUIDED, LAND = 4, 9
POS_ONLY = 0x0DF8            # SET_POSITION_TARGET_LOCAL_NED type_mask: position only, yaw ignored


def recv(conn, mtype: str, cond=lambda m: True, timeout_s: float = 10.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=mtype, blocking=True, timeout=0.2)
        if m is not None and m.get_srcSystem() == conn.target_system and cond(m):
            return m
    raise TimeoutError(f"vehicle {conn.target_system}: no {mtype} within {timeout_s} s")


def command(conn, cmd: int, *params: float) -> None:
    """COMMAND_LONG, retried until its COMMAND_ACK says ACCEPTED."""
    p = list(params) + [0.0] * (7 - len(params))
    for attempt in range(3):
        conn.mav.command_long_send(conn.target_system, 1, cmd, attempt, *p)
        try:
            ack = recv(conn, "COMMAND_ACK", lambda m: m.command == cmd, 2.0)
        except TimeoutError:
            continue
        if ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED:
            return
        raise RuntimeError(f"vehicle {conn.target_system}: command {cmd} refused ({ack.result})")
    raise TimeoutError(f"vehicle {conn.target_system}: command {cmd} not acknowledged")


def connect(urls: list[str]) -> list:
    conns = []
    for url in urls:
        conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        if conn.wait_heartbeat(timeout=10) is None:
            raise TimeoutError(f"{url}: no heartbeat")
        conns.append(conn)
    return conns


def take_off(conns: list, alt_m: float) -> None:
    for c in conns:
        command(c, mavutil.mavlink.MAV_CMD_DO_SET_MODE, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)
        command(c, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        command(c, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m)
    for c in conns:
        recv(c, "GLOBAL_POSITION_INT", lambda m: m.relative_alt > alt_m * 1000 - 100, 30.0)


def fly_offset(conns: list, offset_ned: tuple[float, float, float], tolerance_m: float = 0.15) -> None:
    """Each vehicle flies to where it is plus `offset_ned` (a GUIDED position target); wait until all are there."""
    targets = []
    for c in conns:
        here = recv(c, "LOCAL_POSITION_NED")
        target = (here.x + offset_ned[0], here.y + offset_ned[1], here.z + offset_ned[2])
        c.mav.set_position_target_local_ned_send(0, c.target_system, 1, mavutil.mavlink.MAV_FRAME_LOCAL_NED,
                                                 POS_ONLY, *target, 0, 0, 0, 0, 0, 0, 0, 0)
        targets.append(target)
    for c, (x, y, z) in zip(conns, targets, strict=True):
        recv(c, "LOCAL_POSITION_NED", lambda m, x=x, y=y, z=z: ((m.x - x) ** 2 + (m.y - y) ** 2 + (m.z - z) ** 2)
             ** 0.5 < tolerance_m, 30.0)


def land(conns: list) -> None:
    for c in conns:
        command(c, mavutil.mavlink.MAV_CMD_DO_SET_MODE, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LAND)
    for c in conns:
        recv(c, "HEARTBEAT", lambda m: not m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 60.0)


def main(urls: list[str]) -> int:
    conns = connect(urls)
    try:
        take_off(conns, 1.5)
        fly_offset(conns, (1.0, 0.0, 0.0))                          # 1 m north each
        land(conns)
    finally:
        for c in conns:
            c.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
