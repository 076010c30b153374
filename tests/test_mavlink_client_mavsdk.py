"""MAVSDK (PyPI `mavsdk` 4.x: the native binding, the C++ core embedded as libcmavsdk.so, no mavsdk_server)
against `swarm sim`: connect, ArduPilot detection, health ok (home, global position, armable), arm, takeoff,
offboard velocity on the ArduPilot path (GUIDED), mission upload, land.

Missions: MAVSDK's Mission plugin uploads fine, but it does not support ArduPilot for downloads (it refuses
ArduPilot's home item 0 in MAV_FRAME_GLOBAL, "Waypoint frame 0 not supported", exactly as against a real
ArduPilot SITL: mavlink/MAVSDK#2735; its maintainers point ArduPilot users to MissionRaw). So the round trip
and the flight use MissionRaw, importing the QGC WPL 110 file the way MAVSDK's ArduPilot users do."""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
from conftest import SimProcess, wait_until

mavsdk = pytest.importorskip("mavsdk", reason="the mavsdk package (>= 4, native binding) is not installed")
from mavsdk import Autopilot, ComponentType, Configuration, Mavsdk, Vehicle  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan  # noqa: E402
from mavsdk.plugins.mission_raw import MissionRaw  # noqa: E402
from mavsdk.plugins.offboard import Offboard, VelocityNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, Telemetry  # noqa: E402

HOME_LAT, HOME_LON = 47.397742, 8.545594
NAN = float("nan")
WPL = Path(__file__).parent / "data" / "square.waypoints"


def item(lat: float, lon: float, alt: float, speed: float = 1.0) -> MissionItem:
    """A Mission-plugin waypoint (MAVSDK fills yaw and gimbal with NaN: "unchanged")."""
    return MissionItem(lat, lon, alt, speed, True, NAN, NAN, MissionItem.CameraAction.NONE, NAN, 1.0, 1.0, NAN,
                       NAN, MissionItem.VehicleAction.NONE)


def test_mavsdk_connect_health_arm_takeoff_offboard_mission_land(sim_process) -> None:
    sim: SimProcess = sim_process(1, speedup=4)
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        url = f"udpout://127.0.0.1:{sim.ports[0]['udp']}"       # the vehicle's own socket; MAVSDK heartbeats first
        assert m.add_any_connection(url) == mavsdk.ConnectionResult.SUCCESS
        system = m.first_autopilot(15.0)
        assert system is not None and system.get_system_id() == 1
        assert system.autopilot_type() == Autopilot.ARDUPILOT          # takes MAVSDK's ArduPilot path
        assert system.vehicle_type() == Vehicle.MULTICOPTER
        tel, action, offboard, mission = Telemetry(system), Action(system), Offboard(system), Mission(system)
        assert wait_until(tel.health_all_ok, 15.0), vars(tel.health())
        health = tel.health()
        assert health.is_home_position_ok and health.is_global_position_ok and health.is_armable
        assert tel.home().latitude_deg == pytest.approx(HOME_LAT, abs=1e-6)

        action.set_takeoff_altitude(2.0)
        action.arm()
        assert wait_until(tel.armed, 5.0)
        action.takeoff()
        assert wait_until(lambda: tel.position().relative_altitude_m > 1.9, 20.0)
        assert tel.in_air()

        offboard.set_velocity_ned(VelocityNedYaw(0.5, -0.2, 0.0, 0.0))   # a setpoint first, as MAVSDK requires
        offboard.start()                                                  # ArduPilot: switches to GUIDED
        assert wait_until(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 5.0)
        for _ in range(40):
            offboard.set_velocity_ned(VelocityNedYaw(0.5, -0.2, 0.0, 0.0))
            time.sleep(0.05)
        v = tel.position_velocity_ned().velocity
        assert v.north_m_s == pytest.approx(0.5, abs=0.05) and v.east_m_s == pytest.approx(-0.2, abs=0.05)
        offboard.stop()

        plan = [item(HOME_LAT + 2e-5, HOME_LON, 2.0), item(HOME_LAT + 2e-5, HOME_LON + 2e-5, 2.0)]
        mission.upload_mission(MissionPlan(plan))                           # the Mission plugin: accepted

        raw = MissionRaw(system)
        imported = raw.import_mission_planner_mission(str(WPL)).mission_items
        # MAVSDK 4.1's importer prepends its own home item and keeps the file's home line (WPL line 0) as a
        # waypoint at ground level; drop that duplicate, or the vehicle would fly to home at 0 m
        assert len(imported) == 6 and imported[1].frame == 0 and imported[2].command == 22
        items = [imported[0], *imported[2:]]
        for seq, it in enumerate(items):
            it.seq = seq
        raw.upload_mission(items)
        got = raw.download_mission()
        assert [g.command for g in got] == [i.command for i in items]
        for a, b in zip(got[1:], items[1:], strict=True):                    # item 0 is home, as in ArduPilot
            assert (a.frame, a.x, a.y) == (b.frame, b.x, b.y) and a.z == pytest.approx(b.z)
        raw.start_mission()
        assert wait_until(lambda: tel.flight_mode() == FlightMode.MISSION, 5.0)
        target = items[3]                                                    # the second waypoint, 2.5 m up

        def near_target() -> bool:
            p = tel.position()
            d_north = (p.latitude_deg - target.x / 1e7) * 111_320
            d_east = (p.longitude_deg - target.y / 1e7) * 111_320 * math.cos(math.radians(HOME_LAT))
            return math.hypot(d_north, d_east) < 2.2 and abs(p.relative_altitude_m - 2.5) < 0.3
        assert wait_until(near_target, 40.0)
        assert raw.mission_progress().current >= 3

        action.land()
        assert wait_until(lambda: not tel.armed(), 30.0)
        assert tel.position().relative_altitude_m < 0.1
    finally:
        m.destroy()
