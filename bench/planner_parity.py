"""Planner parity for swarm_goto: the same episodes (same starts, same goals) flown in-process (the training env,
`swarm eval`'s path) and over MAVLink (a real `swarm sim` and the ground station's planner), side by side at
N = 8 and 16. Goal: success rates within 2 points, mean time to goal within 10 %.

    .venv/bin/python bench/planner_parity.py --episodes 40 [--speedup 1] [--checkpoint rl_agents/policies/swarm_goto.pt]
        [--vehicles 8 16] [--seed 5000] [--json out.json]

Episode k at N vehicles is the task's own layout for seed + k (`rl_agents.runtime.tasks.start_layout`: the task's
mixed layouts with the checkpoint's evaluation options). In-process, each episode's slot is reset to exactly those
starts and goals (vehicles at rest in the air); over MAVLink, the vehicles take off, fly to those starts with
position setpoints, and the planner flies them to the goals (`ground_station.cooperative.fly_swap`, as `swarm demo`
does), then they land. Both sides run the SITL's physics rate (240 Hz); success over MAVLink is the planner's rule
(every vehicle within the goal radius for the hold time, closest approach above the policy's minimum separation)
with no collision reported by any vehicle (its "Collision:" STATUSTEXT) and every vehicle landed; time to goal is
counted from the planner's start.

The sim runs at 1x by default, as a user flies: faster (`--speedup 4`) a stall of this process of some tens of
milliseconds is four times as long in sim time, and the planner's ticks that come late (counted per episode) are
where its guard's stopping distances fall short (on the 2-core VM, 4x gave one closest approach under 0.25 m in
40 episodes at each size; 1x none in 40, docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from ground_station.cooperative import fly_swap  # noqa: E402
from ground_station.station import GroundStation  # noqa: E402
from rl_agents.policy import load_policy, scripted_baseline  # noqa: E402
from rl_agents.runtime.tasks import start_layout  # noqa: E402
from swarm_cli.processes import start_sim, stop_process  # noqa: E402

TASK = "swarm_goto"


def eval_options(policy, n: int, physics_hz: float) -> dict[str, Any]:
    """The options `swarm eval` builds the task with (the checkpoint's, less its training mix), for n vehicles."""
    from rl_agents.evaluation import checkpoint_options
    from rl_agents.registry import option_names, option_values, resolve_task
    cls = resolve_task(TASK)
    names = set(option_names(cls)) - set(cls.training_only_options)
    given = {} if str(policy.path).startswith("<") else checkpoint_options(policy.path)   # "<scripted ...>"
    opts = {k: v for k, v in given.items() if k in names}
    opts.update(n_agents=n, physics_hz=physics_hz)
    return option_values(cls, opts)


def layouts(policy, n: int, seed: int, episodes: int) -> list[tuple[np.ndarray, np.ndarray]]:
    meta = policy.meta.replace(task_options={**policy.meta.task_options,
                                             **{k: v for k, v in eval_options(policy, n, 240.0).items()
                                                if k in policy.meta.task_options}})
    return [(lay.starts, lay.goals) for lay in (start_layout(meta, n, seed + k) for k in range(episodes))]


def in_process(policy, n: int, eps: list[tuple[np.ndarray, np.ndarray]], physics_hz: float) -> list[dict]:
    """Fly every episode of `eps` in the training env, each slot reset to that episode's starts and goals."""
    from rl_agents.registry import make_vec_env
    opts = eval_options(policy, n, physics_hz)
    slots = max(1, min(len(eps), 64 // n))
    env = make_vec_env(TASK, num_envs=slots, seed=0, **opts)
    task = env.core.task
    original = task.reset_slot
    queue = list(range(len(eps)))
    current: dict[int, int | None] = {}
    previous: dict[int, int | None] = {}

    def fixed_reset(e: int, rng: np.random.Generator):
        init = original(e, rng)                    # the task's own bookkeeping for a new episode ...
        previous[e], current[e] = current.get(e), (queue.pop(0) if queue else None)
        k = current[e]
        starts, goals = eps[k if k is not None else 0]
        init.pos[:n] = starts                      # ... then this episode's starts and goals
        task.goal[e, :n] = goals
        task.goal_vel[e] = 0.0
        task.start_distances(e, init.pos)
        return init

    task.reset_slot = fixed_reset
    results: dict[int, dict] = {}
    try:
        obs, _, _ = env.reset(0)
        while len(results) < len(eps):
            obs, _, _, dones, _, _, infos = env.step(np.stack([policy.act(o) for o in obs]))
            for e in np.flatnonzero(dones):
                k = previous.get(int(e))
                if k is not None and k not in results:
                    ep = infos[e]["episode"]
                    results[k] = {"success": bool(ep["success"]), "time_to_goal_s": ep["time_to_goal_s"],
                                  "collisions": ep["collisions"], "min_separation_m": ep["min_separation_m"]}
    finally:
        env.close()
    return [results[k] for k in range(len(eps))]


def over_mavlink(policy, n: int, seed: int, episodes: int, speedup: float) -> list[dict]:
    """Fly episodes seed .. seed + episodes - 1 against one `swarm sim` over UDP, back to back."""
    cmd = ["--vehicles", str(n), "--speedup", str(speedup), "--udp-base", "0", "--tcp-base", "0", "--param-dir", ""]
    sim, _out, report = start_sim(cmd, cwd=REPO, progress=print)    # its ready line: no wall deadline
    results = []
    try:
        urls = {v["sysid"]: f"udpout:127.0.0.1:{v['udp']}" for v in report["vehicles"]}
        with GroundStation(urls) as gs:               # no MCAP log: the ground station's CPU goes to the flight
            gs.wait_connected()
            for v in gs.vehicles:        # many flights back to back: keep the simulated battery from running flat
                v.set_param("SIM_BATT_DRAIN", 0)
            for k in range(episodes):
                t_start = time.monotonic()
                result, landed = fly_swap(gs, policy, seed=seed + k, timeout_sim_s=60)
                hits = collision_texts(gs, t_start)
                ok = result.success and landed and hits == 0
                results.append({"success": ok, "time_to_goal_s": result.time_to_goal_s, "collisions": hits,
                                "min_separation_m": result.min_separation_m, "reason": result.reason,
                                "overrides": result.overrides, "late_ticks": result.late_ticks,
                                "max_tick_gap_s": result.max_tick_gap_s})
                print(f"  N={n} mavlink episode {k}: success {ok}, ttg {result.time_to_goal_s}, "
                      f"min sep {result.min_separation_m:.2f}, late ticks {result.late_ticks} (longest gap "
                      f"{result.max_tick_gap_s:.2f} s), {result.reason}", flush=True)
    finally:
        stop_process(sim, grace_s=20)
    return results


def collision_texts(gs: GroundStation, since_wall_s: float) -> int:
    """"Collision:" STATUSTEXTs the vehicles sent since `since_wall_s` (time.monotonic(), as the link stamps them)."""
    return sum(t.startswith("Collision:") for v in gs.vehicles for w, _, t in v.state.statustexts if w >= since_wall_s)


def summary(rows: list[dict]) -> dict[str, float]:
    ttg = [r["time_to_goal_s"] for r in rows if r["success"] and r["time_to_goal_s"] is not None]
    return {"episodes": len(rows), "success_rate": float(np.mean([r["success"] for r in rows])),
            "time_to_goal_s": float(np.mean(ttg)) if ttg else float("nan"),
            "collisions": int(sum(r["collisions"] for r in rows)),
            "min_separation_m": float(min(r["min_separation_m"] for r in rows))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=str(REPO / "rl_agents" / "policies" / "swarm_goto.pt"))
    ap.add_argument("--baseline", action="store_true", help="fly the scripted baseline (a check of the bench)")
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--vehicles", type=int, nargs="+", default=[8, 16])
    ap.add_argument("--seed", type=int, default=5000)
    ap.add_argument("--physics-hz", type=float, default=240.0, help="in-process physics rate (the SITL's: 240)")
    ap.add_argument("--speedup", type=float, default=1.0, help="sim speed (default 1: real time)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    label = "the scripted baseline" if args.baseline else args.checkpoint
    print(f"planner parity: {TASK}, policy {label}, {args.episodes} episodes per side per N from seed {args.seed}; "
          f"{platform.node()}, {os.cpu_count()} cores, python {platform.python_version()}, load average "
          f"{os.getloadavg()[0]:.1f}")
    out: dict[str, Any] = {"policy": label, "episodes": args.episodes, "seed": args.seed, "runs": {}}
    for n in args.vehicles:
        policy = scripted_baseline(TASK, n) if args.baseline else load_policy(args.checkpoint, task=TASK)
        speedup = args.speedup
        eps = layouts(policy, n, args.seed, args.episodes)
        t0 = time.monotonic()
        local = in_process(policy, n, eps, args.physics_hz)
        t1 = time.monotonic()
        remote = over_mavlink(policy, n, args.seed, args.episodes, speedup)
        t2 = time.monotonic()
        a, b = summary(local), summary(remote)
        out["runs"][str(n)] = {"in_process": {**a, "wall_s": t1 - t0}, "mavlink": {**b, "wall_s": t2 - t1},
                               "speedup": speedup, "in_process_episodes": local, "mavlink_episodes": remote}
        ratio = b["time_to_goal_s"] / a["time_to_goal_s"] if a["time_to_goal_s"] else float("nan")
        print(f"\nN = {n} ({args.episodes} episodes, sim at {speedup:g}x)")
        print(f"{'':22}{'in-process':>14}{'over MAVLink':>14}")
        print(f"{'success rate':22}{a['success_rate']:>14.3f}{b['success_rate']:>14.3f}   "
              f"diff {100 * (b['success_rate'] - a['success_rate']):+.1f} points (goal within 2)")
        print(f"{'mean time to goal s':22}{a['time_to_goal_s']:>14.2f}{b['time_to_goal_s']:>14.2f}   "
              f"ratio {ratio:.3f} (goal within 1.10)")
        print(f"{'collisions':22}{a['collisions']:>14d}{b['collisions']:>14d}")
        print(f"{'min separation m':22}{a['min_separation_m']:>14.2f}{b['min_separation_m']:>14.2f}")
        late = sum(r["late_ticks"] for r in remote)
        print(f"{'late planner ticks':22}{'-':>14}{late:>14d}   (more than the guard's latency after the previous; "
              f"longest gap {max(r['max_tick_gap_s'] for r in remote):.2f} s)")
        print(f"{'wall s':22}{t1 - t0:>14.1f}{t2 - t1:>14.1f}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()
