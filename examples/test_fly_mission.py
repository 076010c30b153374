"""Testing a `swarm fly` mission file (examples/missions/line_patrol.yaml) and asserting on its MCAP log.

The sim writes its ports file; `swarm fly --ports-file` reaches the vehicles there, as a CI job would run
both commands. Everything asserted comes out of the log, read back with the `mcap` reader."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from ground_station.flightlog import info

MISSION = Path(__file__).parent / "missions" / "line_patrol.yaml"


def messages(log: Path, topic: str) -> list[dict]:
    with open(log, "rb") as f:
        return [json.loads(m.data) for _s, _c, m in make_reader(f).iter_messages(topics=[topic])]


def test_line_patrol_mission_from_its_log(swarm_sim, tmp_path: Path) -> None:
    sim = swarm_sim(vehicles=3, speedup=4)
    ports = sim.write_ports_file(tmp_path / "ports.json")
    log = tmp_path / "flight.mcap"
    fly = subprocess.run([sys.executable, "-m", "swarm_cli.main", "fly", str(MISSION), "--ports-file", str(ports),
                          "--log", str(log)], capture_output=True, text=True, timeout=600)
    assert fly.returncode == 0, fly.stdout + fly.stderr

    result = messages(log, "/mission/result")[-1]
    assert result["success"] and result["steps_done"] == 7
    targets = {e["sysid"]: np.array(e["target"]) for e in messages(log, "/planner/goto")}
    assert sorted(targets) == [1, 2, 3]
    assert sorted(round(float(t[1]), 2) for t in targets.values()) == [-1.5, 0.0, 1.5]   # a line along y
    for sysid, target in targets.items():
        poses = np.array([[p["pose"]["position"][k] for k in "xyz"] for p in messages(log, f"/vehicle{sysid}/pose")])
        assert np.min(np.linalg.norm(poses - target, axis=1)) < 0.2, f"vehicle {sysid} never reached {target}"
        assert poses[:, 0].max() > target[0] + 0.8, f"vehicle {sysid} did not fly the leg east"
        assert poses[-1, 2] < 0.1, f"vehicle {sysid} did not land"
    summary = info(log)
    assert summary["vehicles"] == [1, 2, 3] and summary["collisions"] == 0
    assert summary["separation"]["min_3d_m"] > 0.5       # no near miss (they start 1 m apart)
    # and the sim agrees: everyone down and disarmed
    sim.wait(lambda s: not s.armed and s.landed_state == "ON_GROUND", timeout_sim_s=10)
