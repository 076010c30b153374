"""The general policy against issue 11's goals: ``python bench/swarm_goto_goals.py [--episodes 300]``.

Runs ``swarm eval swarm_goto`` (`rl_agents.evaluation.evaluate_checkpoint`, deterministic actions, the scripted
potential field on the same episodes) for N = 2, 4, 8, 16 and 32 in the open arena, N = 8 in the obstacle course
and N = 4 with goals drifting at 0.5 m/s, each from a seed training never used (training resets from seed 0).
Prints each report, then one table of the goals with the ratios (time to goal and setpoint jerk against the
baseline), and writes ``rl_agents/policies/eval/swarm_goto_<label>.eval.json``. The task's ``safety_guard`` is on
(its default); ``--option safety_guard=false --out-dir DIR`` scores the bare policy.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rl_agents.evaluation import _jsonable, evaluate_checkpoint, format_table  # noqa: E402

POLICIES = Path(__file__).resolve().parents[1] / "rl_agents" / "policies"
# (label, agents, options, min success, max collision episodes (share), zero obstacle/vehicle contacts)
RUNS = (
    ("n2", 2, {}, 0.99, 0.0),
    ("n4", 4, {}, 0.99, 0.0),
    ("n8", 8, {}, 0.99, 0.0),
    ("n16", 16, {}, 0.99, 0.0),
    ("n32", 32, {}, 0.97, 0.005),
    ("obstacle_course_n8", 8, {"scenario": "obstacle_course"}, 0.97, 0.0),
    ("moving_n4", 4, {"goal_speed_m_s": 0.5}, 0.97, 0.0),
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--checkpoint", default=str(POLICIES / "swarm_goto.pt"))
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--seed", type=int, default=7000)
    ap.add_argument("--only", nargs="*", default=None, help="labels to run (default: all)")
    ap.add_argument("--out-dir", default=str(POLICIES / "eval"))
    ap.add_argument("--option", action="append", default=[], metavar="K=V",
                    help="a task option for every run, e.g. safety_guard=false (the policy without the guard)")
    args = ap.parse_args()
    extra = dict(kv.split("=", 1) for kv in args.option)
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for k, (label, n, opts, min_succ, max_coll) in enumerate(RUNS):
        if args.only and label not in args.only:
            continue
        rep = evaluate_checkpoint("swarm_goto", args.checkpoint, episodes=args.episodes, seed=args.seed + k,
                                  agents=n, options={**opts, **extra})
        print(f"== {label}\n{format_table(rep)}\n", flush=True)
        (out / f"swarm_goto_{label}.eval.json").write_text(json.dumps(_jsonable(rep), indent=2) + "\n")
        p, b = rep["policy"], rep["baseline"]
        coll_share = p["collision_episodes"] / max(p["episodes"], 1)
        ok = p["success_rate"] >= min_succ and coll_share <= max_coll
        ttg = p["time_to_goal_s"] / b["time_to_goal_s"] if b["time_to_goal_s"] else math.nan
        jerk = p.get("setpoint_jerk", math.nan) / b.get("setpoint_jerk", math.nan)
        rows.append((label, n, p["success_rate"], b["success_rate"], p["collision_episodes"], b["collision_episodes"],
                     p["time_to_goal_s"], b["time_to_goal_s"], ttg, jerk, min_succ, ok))
    print(f"{'run':<20}{'N':>4}{'success':>9}{'base':>7}{'coll.ep':>8}{'base':>6}{'ttg s':>7}{'base':>7}"
          f"{'ttg x':>7}{'jerk x':>8}{'goal':>7}  met")
    for r in rows:
        print(f"{r[0]:<20}{r[1]:>4}{r[2]:>9.3f}{r[3]:>7.3f}{r[4]:>8}{r[5]:>6}{r[6]:>7.2f}{r[7]:>7.2f}{r[8]:>7.2f}"
              f"{r[9]:>8.2f}{r[10]:>7.2f}  {'yes' if r[11] else 'NO'}")


if __name__ == "__main__":
    main()
