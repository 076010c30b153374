"""A MAVSDK offboard script (PyPI `mavsdk` 4.x, the native binding): connect, wait until healthy, arm, take
off, fly a square with offboard velocity setpoints (ArduPilot flies them in GUIDED), land.

    python examples/mavsdk_offboard.py tcpout://127.0.0.1:5760

examples/test_mavsdk_offboard.py tests it against a simulated vehicle (the swarm_sim fixture).
"""

from __future__ import annotations

import sys
import time

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import Offboard, VelocityNedYaw
from mavsdk.plugins.telemetry import FlightMode, Telemetry

SQUARE_NED = [(0.5, 0.0), (0.0, 0.5), (-0.5, 0.0), (0.0, -0.5)]    # m/s north, east; 2 s per side


def wait_for(check, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not check():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} within {timeout_s} s")
        time.sleep(0.05)


def fly_square(url: str, alt_m: float = 1.5, side_s: float = 2.0) -> None:
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        m.add_any_connection(url)
        system = m.first_autopilot(15.0)
        if system is None:
            raise TimeoutError(f"{url}: no autopilot")
        tel, action, offboard = Telemetry(system), Action(system), Offboard(system)
        wait_for(tel.health_all_ok, 20.0, "healthy (home, global position, armable)")
        action.set_takeoff_altitude(alt_m)
        action.arm()
        action.takeoff()
        wait_for(lambda: tel.position().relative_altitude_m > alt_m - 0.1, 30.0, "take-off")
        offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))     # a setpoint first, as MAVSDK requires
        offboard.start()
        wait_for(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 5.0, "offboard")
        for north, east in SQUARE_NED:
            end = time.monotonic() + side_s
            while time.monotonic() < end:
                offboard.set_velocity_ned(VelocityNedYaw(north, east, 0.0, 0.0))
                time.sleep(0.05)                                         # 20 Hz, as MAVSDK users stream
        offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        time.sleep(0.5)
        offboard.stop()
        action.land()
        wait_for(lambda: not tel.armed(), 60.0, "landed and disarmed")
    finally:
        m.destroy()


if __name__ == "__main__":
    fly_square(sys.argv[1])
