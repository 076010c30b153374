"""Testing a pymavlink script (examples/pymavlink_fleet.py) against three simulated vehicles.

The script keeps its own wall-clock timeouts, as user code does; the test asserts on the vehicles' own
clock through `sim.wait`, so a slow CI machine makes it slower, never wrong."""

from __future__ import annotations

import numpy as np
import pymavlink_fleet as fleet


def test_fleet_takes_off_flies_a_leg_and_lands(swarm_sim) -> None:
    sim = swarm_sim(vehicles=3, speedup=2)
    conns = fleet.connect([v.pymavlink for v in sim.vehicles])       # tcp:127.0.0.1:<port bound by the sim>
    try:
        assert [c.target_system for c in conns] == sim.sysids
        start = {s: st.pos_enu_m.copy() for s, st in sim.wait(lambda s: s.has_position, timeout_sim_s=2).items()}

        fleet.take_off(conns, 1.5)
        sim.wait(lambda s: s.mode == "GUIDED" and s.armed and s.landed_state == "IN_AIR"
                 and abs(s.relative_alt_m - 1.5) < 0.15, timeout_sim_s=5)         # every vehicle

        fleet.fly_offset(conns, (1.0, 0.0, 0.0))                     # NED: 1 m north
        moved = sim.wait(lambda s: np.linalg.norm(s.vel_enu_m_s) < 0.1, timeout_sim_s=10)   # and holding there
        for sysid, state in moved.items():
            east, north, _up = state.pos_enu_m - start[sysid]
            assert abs(north - 1.0) < 0.2 and abs(east) < 0.2, f"vehicle {sysid} moved ({east:.2f}, {north:.2f})"

        fleet.land(conns)
        landed = sim.wait(lambda s: not s.armed and s.landed_state == "ON_GROUND", timeout_sim_s=5)
        assert all(s.mode == "LAND" and s.relative_alt_m < 0.1 for s in landed.values())
    finally:
        for c in conns:
            c.close()
