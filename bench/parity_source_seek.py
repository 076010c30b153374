"""Parity for a range-finder policy: `source_seek` flown in-process (`swarm eval`'s path) and over MAVLink
through the planner in a real `swarm sim --scenario room`, side by side. Goal as for swap: success rates within
2 points and mean time-to-goal within 10 %.

    .venv/bin/python bench/parity_source_seek.py --episodes 30 [--checkpoint rl_agents/policies/source_seek.pt]

In-process, every episode starts at a random free point. Over MAVLink the vehicle stays in the air and each
episode starts where the last one ended (within 1 m of the previous source); the sources are drawn the same way
(free space, at least `min_start_source_m` from the start). An episode fails on timeout (60 s) or on any
contact (the simulator's "Collision" STATUSTEXT). Both sides run the SITL's physics rate (240 Hz).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.parity import print_report  # noqa: E402
from ground_station.planner import Planner  # noqa: E402
from ground_station.station import GroundStation, sitl_urls  # noqa: E402
from rl_agents.baselines import evaluate  # noqa: E402
from rl_agents.evaluation import checkpoint_options  # noqa: E402
from rl_agents.policy import load_policy  # noqa: E402
from rl_agents.registry import make_options  # noqa: E402
from rl_agents.tasks.source_seek import SourceSeek  # noqa: E402
from swarm_cli.processes import start_sim  # noqa: E402


def in_process(policy, options: dict, episodes: int, seed: int) -> dict:
    def act(obs: np.ndarray) -> np.ndarray:
        return np.stack([policy.act(o) for o in obs])
    return evaluate("source_seek", act, episodes=episodes, seed=seed, num_envs=min(8, episodes),
                    **{**options, "physics_hz": 240.0})


def over_mavlink(policy, options: dict, episodes: int, seed: int, speedup: float, udp_base: int) -> dict:
    task = SourceSeek(make_options(SourceSeek, **options), 1)
    alt, min_gap = float(task.o.altitude_m), float(task.o.min_start_source_m)
    rng = np.random.default_rng(seed)
    cmd = ["--vehicles", "1", "--scenario", "room", "--speedup",
           str(speedup), "--udp-base", str(udp_base), "--tcp-base", str(udp_base - 8000), "--param-dir", "",
           "--seed", str(seed)]
    sim, _out, _report = start_sim(cmd, cwd=REPO, progress=print)     # once every socket is bound: no fixed sleep
    results = []
    try:
        with GroundStation(sitl_urls(1, udp_base)) as gs:
            v = gs.vehicles[0]
            gs.wait_ready(timeout_sim_s=60)
            v.set_param("SIM_BATT_DRAIN", 0)        # many flights back to back
            v.set_mode("GUIDED")
            v.arm()
            v.takeoff(alt)
            for k in range(episodes):
                while True:
                    source = task.free_point(rng)
                    if np.linalg.norm(source - v.state.pos_enu_m[:2]) >= min_gap:
                        break
                since = time.monotonic()
                result = Planner(gs, [v], policy, np.array([[source[0], source[1], alt]])).run(duration_sim_s=60)
                contact = any("Collision" in t for (w, _sev, t) in v.state.statustexts if w >= since)
                results.append({"success": result.success and not contact, "contact": contact,
                                "time_to_goal_s": result.time_to_goal_s, "reason": result.reason})
                print(f"  mavlink episode {k}: {results[-1]}", flush=True)
                if result.failed:                   # crashed or disarmed: the chain ends here
                    break
    finally:
        sim.send_signal(signal.SIGTERM)
        sim.wait(20)
    ttg = [r["time_to_goal_s"] for r in results if r["success"] and r["time_to_goal_s"] is not None]
    return {"episodes": len(results), "success_rate": float(np.mean([r["success"] for r in results])),
            "collision_episodes": int(sum(r["contact"] for r in results)),
            "time_to_goal_s": float(np.mean(ttg)) if ttg else float("nan"), "episode_list": results}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=str(REPO / "rl_agents" / "policies" / "source_seek.pt"))
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--udp-base", type=int, default=25550)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    policy = load_policy(args.checkpoint, "source_seek")
    options = {k: v for k, v in checkpoint_options(args.checkpoint).items() if k != "physics_hz"}
    t0 = time.monotonic()
    local = in_process(policy, options, args.episodes, args.seed)
    t1 = time.monotonic()
    remote = over_mavlink(policy, options, args.episodes, args.seed, args.speedup, args.udp_base)
    t2 = time.monotonic()
    print_report("source_seek", args.episodes, policy.path, local, remote, t1 - t0, t2 - t1,
                 rows=[("episodes with contact", "collision_episodes", "d")], json_path=args.json)

if __name__ == "__main__":
    main()
