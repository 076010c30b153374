"""A failsafe scenario: the ground-station link is lost in the middle of an AUTO mission, with
FS_GCS_ENABLE=1: the vehicle must switch to RTL within FS_GCS_TIMEOUT of sim time, fly home, land there
and disarm.

The sim runs with pace "client": sim time moves only when the test says (`run_for`, `wait`), so the GCS
below sends its heartbeat every 0.5 s of *sim* time however slow the machine is, and the link is cut at a
sim time chosen by the test: the failsafe cannot fire early because the test was descheduled, nor late."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink import mavutil

m = mavutil.mavlink
FS_GCS_TIMEOUT_S = 3.0
HOME_LAT, HOME_LON = 47.397742, 8.545594          # the scenario's home (scenario "empty")


class Gcs:
    """A pymavlink ground station as sysid 255 (MAV_GCS_SYSID): only its heartbeats reset the failsafe timer."""

    def __init__(self, url: str, clock) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        self.clock = clock                              # () -> sim time, to note when the last heartbeat went
        self.alive = True
        self.last_heartbeat_sim_s = -1.0

    def heartbeat(self) -> None:
        if self.alive:
            self.conn.mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)
            self.last_heartbeat_sim_s = self.clock()

    def expect(self, mtype: str, cond=lambda msg: True):
        """The next `mtype` message for which cond holds (the vehicle answers at once, even while paused)."""
        while True:
            msg = self.conn.recv_match(type=mtype, blocking=True, timeout=10)
            assert msg is not None, f"no {mtype} from the vehicle"
            if cond(msg):
                return msg

    def command(self, cmd: int, *params: float) -> int:
        self.conn.mav.command_long_send(1, 1, cmd, 0, *(list(params) + [0.0] * (7 - len(params))))
        return self.expect("COMMAND_ACK", lambda a: a.command == cmd).result

    def upload(self, waypoints_enu: list[tuple[float, float, float]]) -> None:
        """MISSION_COUNT / MISSION_REQUEST_INT / MISSION_ITEM_INT / MISSION_ACK: home, takeoff, waypoints."""
        def latlon(east: float, north: float) -> tuple[int, int]:
            return (int((HOME_LAT + north / 111_320) * 1e7),
                    int((HOME_LON + east / (111_320 * np.cos(np.radians(HOME_LAT)))) * 1e7))
        rel = m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        items = [(m.MAV_FRAME_GLOBAL_INT, m.MAV_CMD_NAV_WAYPOINT, *latlon(0, 0), 0.0),
                 (rel, m.MAV_CMD_NAV_TAKEOFF, 0, 0, waypoints_enu[0][2])]
        items += [(rel, m.MAV_CMD_NAV_WAYPOINT, *latlon(e, n), u) for e, n, u in waypoints_enu]
        self.conn.mav.mission_count_send(1, 1, len(items), m.MAV_MISSION_TYPE_MISSION)
        for _ in items:
            req = self.expect("MISSION_REQUEST_INT")
            frame, cmd, lat, lon, alt = items[req.seq]
            self.conn.mav.mission_item_int_send(1, 1, req.seq, frame, cmd, 0, 1, 0, 0, 0, 0, lat, lon, alt,
                                                m.MAV_MISSION_TYPE_MISSION)
        assert self.expect("MISSION_ACK").type == m.MAV_MISSION_ACCEPTED


def test_gcs_lost_mid_mission_returns_home_and_lands(swarm_sim) -> None:
    sim = swarm_sim(vehicles=1, pace="client", speedup=0,        # as fast as it goes, but only when told
                    params={"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": FS_GCS_TIMEOUT_S, "RTL_ALT": 300})
    gcs = Gcs(sim.vehicle(1).pymavlink, lambda: sim.sim_time_s)

    def fly(seconds: float, until=None) -> None:
        """Sim time passes with the GCS heartbeating every 0.5 s of it; stop early once `until(state)`."""
        for _ in range(int(round(seconds / 0.5))):
            gcs.heartbeat()
            sim.run_for(0.5)
            if until is not None and until(sim.state(1)):
                return
        assert until is None, f"not reached in {seconds} s of sim time: {sim.summary()}"

    try:
        fly(1.0)
        home = sim.state(1).pos_enu_m.copy()
        gcs.upload([(0.0, 0.0, 2.0), (6.0, 0.0, 2.0), (6.0, 6.0, 2.0), (0.0, 6.0, 2.0)])   # answered while paused
        assert gcs.command(m.MAV_CMD_DO_SET_MODE, 1, 4) == m.MAV_RESULT_ACCEPTED          # GUIDED, to arm
        assert gcs.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_ACCEPTED
        assert gcs.command(m.MAV_CMD_MISSION_START, 0, 0) == m.MAV_RESULT_ACCEPTED
        fly(60.0, until=lambda s: s.mode == "AUTO" and s.pos_enu_m[0] - home[0] > 3.0)  # half way to waypoint 2

        gcs.alive = False                                      # the radio dies, mid-leg
        rtl = sim.wait(lambda s: s.mode == "RTL", timeout_sim_s=FS_GCS_TIMEOUT_S + 1.0, sysid=1)
        assert rtl.armed and rtl.landed_state == "IN_AIR"
        (text,) = [t for t in sim.statustexts(1) if t.text == "GCS Failsafe"]
        assert text.sim_time_s - gcs.last_heartbeat_sim_s == pytest.approx(FS_GCS_TIMEOUT_S, abs=0.05)

        down = sim.wait(lambda s: not s.armed and s.landed_state == "ON_GROUND", timeout_sim_s=90, sysid=1)
        assert down.mode in ("RTL", "LAND")
        assert np.linalg.norm(down.pos_enu_m[:2] - home[:2]) < 0.5, f"landed at {down.pos_enu_m}, home {home}"
        assert down.relative_alt_m < 0.1
    finally:
        gcs.conn.close()
