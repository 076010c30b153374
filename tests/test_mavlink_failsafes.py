"""Failsafes seen over MAVLink: GCS heartbeat loss (FS_GCS_ENABLE, FS_GCS_TIMEOUT, only MAV_GCS_SYSID counts),
low/critical battery (SIM_BATT_DRAIN drains fast), fence breach; each with its STATUSTEXT and action."""

from __future__ import annotations

import pytest
from conftest import Loop
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.modes import Mode

REAL32 = mav.MAV_PARAM_TYPE_REAL32


def set_param(loop: Loop, name: str, value: float) -> None:
    c = loop.cursor()
    loop.send(loop.gcs.param_set_encode(1, 1, name.encode(), value, REAL32))
    echo = loop.after(c, "PARAM_VALUE")
    assert echo and echo[0].param_value == pytest.approx(value), name


def heartbeat_from(loop: Loop, sysid: int) -> None:
    g = mav.MAVLink(None, srcSystem=sysid, srcComponent=190)
    loop.send(g.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0), gcs=g)


def mode_changes(loop: Loop, since: float) -> list[tuple[float, int]]:
    out: list[tuple[float, int]] = []
    for t, hb in loop.stamped("HEARTBEAT", since=since):
        if not out or out[-1][1] != hb.custom_mode:
            out.append((t, hb.custom_mode))
    return out


@pytest.mark.parametrize(("enable", "action"), [(1, Mode.RTL), (5, Mode.LAND)])
def test_gcs_heartbeat_loss(loop: Loop, enable: int, action: Mode) -> None:
    set_param(loop, "FS_GCS_ENABLE", enable)
    loop.takeoff(1.0, heartbeat_hz=1.0)
    loop.run(3.0, heartbeat_hz=2.0)
    assert loop.ap().mode == Mode.GUIDED and not any("GCS Failsafe" in s for s in loop.texts())
    heartbeat_from(loop, 255)                           # the last one
    last_hb = loop.mark()
    loop.run(4.8)
    assert loop.ap().mode == Mode.GUIDED                # FS_GCS_TIMEOUT is 5 s...
    loop.run(0.7)                                       # ...so it has triggered by 5.5 s
    assert "GCS Failsafe" in loop.texts(since=last_hb)
    changes = mode_changes(loop, last_hb)
    assert changes[-1][1] == action
    fired = next(ts for ts, m in changes if m == action)
    assert fired - last_hb == pytest.approx(5.0, abs=0.1)
    hb = loop.last("HEARTBEAT")
    assert hb.system_status == mav.MAV_STATE_CRITICAL
    t = loop.mark()
    loop.run(1.0, heartbeat_hz=1.0)                     # the GCS comes back
    assert "GCS Failsafe Cleared" in loop.texts(since=t)
    assert loop.ap().mode == action                     # ArduCopter stays in the failsafe mode


def test_only_heartbeats_from_mav_gcs_sysid_count(loop: Loop) -> None:
    set_param(loop, "FS_GCS_ENABLE", 1)
    loop.takeoff(1.0)
    for _ in range(8):                                  # MAVSDK-like GCS (245) only: the timer never starts
        heartbeat_from(loop, 245)
        loop.run(1.0)
    assert not loop.ap().gcs_failsafe and loop.ap().mode == Mode.GUIDED
    heartbeat_from(loop, 255)                           # one heartbeat from the GCS sysid...
    t = loop.mark()
    for _ in range(7):                                  # ...then only 245 and a vehicle's (sysid 2)
        heartbeat_from(loop, 245)
        heartbeat_from(loop, 2)
        loop.run(1.0)
    assert "GCS Failsafe" in loop.texts(since=t) and loop.ap().mode == Mode.RTL
    # MAV_GCS_SYSID can name another GCS
    set_param(loop, "MAV_GCS_SYSID", 245)
    heartbeat_from(loop, 245)
    loop.run(0.2)
    assert not loop.ap().gcs_failsafe


def test_gcs_failsafe_disarmed_announces_only(loop: Loop) -> None:
    set_param(loop, "FS_GCS_ENABLE", 1)
    heartbeat_from(loop, 255)
    t = loop.mark()
    loop.run(6.0)
    assert "GCS Failsafe" in loop.texts(since=t)
    assert loop.ap().mode == Mode.STABILIZE and not loop.ap().armed


def test_gcs_failsafe_off_by_default(loop: Loop) -> None:
    heartbeat_from(loop, 255)
    loop.takeoff(1.0)
    loop.run(7.0)
    assert loop.ap().mode == Mode.GUIDED and not any("GCS Failsafe" in s for s in loop.texts())


def test_low_then_critical_battery(loop: Loop) -> None:
    loop.takeoff(1.0)
    set_param(loop, "SIM_BATT_DRAIN", 60.0)
    t = loop.mark()
    assert loop.run_until(lambda: loop.ap().mode == Mode.RTL, 30.0)
    assert any(s.startswith("Battery low") for s in loop.texts(since=t))
    s = loop.last("SYS_STATUS")
    assert s.battery_remaining < 40
    assert loop.run_until(lambda: loop.ap().mode == Mode.LAND or not loop.ap().armed, 30.0)
    texts = loop.texts(since=t)
    assert any(x.startswith("Battery critical") for x in texts)
    assert loop.run_until(lambda: not loop.ap().armed, 30.0)
    assert loop.truth_pos()[2] < 0.05
    assert loop.last("HEARTBEAT").system_status == mav.MAV_STATE_CRITICAL
    assert loop.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_FAILED     # and it will not arm
    bs = loop.last("BATTERY_STATUS")
    assert bs.battery_remaining < 25 and bs.current_consumed > 0


def test_fence_breach(loop: Loop) -> None:
    set_param(loop, "FENCE_ENABLE", 1)
    set_param(loop, "FENCE_TYPE", 1)                 # altitude ceiling
    set_param(loop, "FENCE_ALT_MAX", 2.0)
    set_param(loop, "FENCE_ACTION", 1)               # RTL
    loop.takeoff(1.0)
    s = loop.last("SYS_STATUS")
    fence = mav.MAV_SYS_STATUS_GEOFENCE
    assert s.onboard_control_sensors_enabled & fence and s.onboard_control_sensors_health & fence
    t = loop.mark()
    for _ in range(40):                              # climb through the ceiling
        loop.send(loop.gcs.set_position_target_local_ned_encode(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0x0DC7,
                                                                0, 0, 0, 0, 0, -0.8, 0, 0, 0, 0, 0))
        loop.run(0.1)
        if loop.ap().mode == Mode.RTL:
            break
    assert loop.ap().mode == Mode.RTL
    assert "Fence breach: altitude" in loop.texts(since=t)
    loop.run(0.3)
    assert not loop.last("SYS_STATUS").onboard_control_sensors_health & fence
    assert loop.last("HEARTBEAT").system_status == mav.MAV_STATE_CRITICAL
    assert loop.run_until(lambda: not loop.ap().armed, 40.0)
    assert loop.truth_pos()[2] < 0.05
