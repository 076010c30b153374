"""Testing a MAVSDK offboard script (examples/mavsdk_offboard.py) against a simulated vehicle.

While the script runs, the test records what the vehicle reported, on the vehicle's clock: the offboard
setpoints were flown in GUIDED, the square closed, and the vehicle landed where it started."""

from __future__ import annotations

import threading

import numpy as np
import pytest

pytest.importorskip("mavsdk", reason="the mavsdk package (>= 4, native binding) is not installed")
import mavsdk_offboard  # noqa: E402


def test_offboard_square_then_land(swarm_sim) -> None:
    sim = swarm_sim(vehicles=1, speedup=1)            # offboard setpoints are timed on the wall clock
    start = sim.wait(lambda s: s.has_position, timeout_sim_s=2, sysid=1).pos_enu_m.copy()
    track: list[np.ndarray] = []
    done = threading.Event()

    def record() -> None:                        # the vehicle's positions while GUIDED (MAVSDK's "offboard")
        while not done.is_set():
            s = sim.state(1)
            if s.mode == "GUIDED" and s.has_position:
                track.append(s.pos_enu_m.copy())
            done.wait(0.05)
    recorder = threading.Thread(target=record, daemon=True)
    recorder.start()
    try:
        mavsdk_offboard.fly_square(sim.vehicle(1).mavsdk)               # tcpout://127.0.0.1:<bound port>
    finally:
        done.set()
        recorder.join(5)

    path = np.array(track)
    assert len(path) > 20
    east, north = path[:, 0] - start[0], path[:, 1] - start[1]
    assert north.max() > 0.3 and east.max() > 0.3           # both legs of the square were flown
    assert abs(north[-1]) < 0.4 and abs(east[-1]) < 0.4     # and it came back round
    landed = sim.wait(lambda s: not s.armed and s.landed_state == "ON_GROUND", timeout_sim_s=10, sysid=1)
    assert landed.mode == "LAND"
    assert np.linalg.norm(landed.pos_enu_m[:2] - start[:2]) < 0.5
