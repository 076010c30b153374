"""Evaluate the shipped policies against the issue's goals: ``python bench/training_goals.py [--episodes 500]``.

Each policy under ``rl_agents/policies/`` runs ``--episodes`` fresh-seed episodes (seed 1000, never used in
training) with deterministic actions, next to the scripted baseline on the same episodes, at the options it was
trained with and at the default 240 Hz physics; ``swap_4.pt`` also flies 8 vehicles and ``swap_8.pt`` 4. The
reports go to ``rl_agents/policies/eval/<label>.eval.json`` (``--out-dir`` to change) and a table is printed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rl_agents.evaluation import _jsonable, evaluate_checkpoint, format_table  # noqa: E402

POLICIES = Path(__file__).resolve().parents[1] / "rl_agents" / "policies"
# (label, file, task, options)
RUNS = (
    ("goto", "goto.pt", "goto", {}),
    ("goto@240Hz", "goto.pt", "goto", {"physics_hz": 240.0}),
    ("goto_motor", "goto_motor.pt", "goto", {}),
    ("goto_motor@240Hz", "goto_motor.pt", "goto", {"physics_hz": 240.0}),
    ("swap_4", "swap_4.pt", "swap", {}),
    ("swap_4@240Hz", "swap_4.pt", "swap", {"physics_hz": 240.0}),
    ("swap_4 on 8", "swap_4.pt", "swap", {"n_agents": 8}),
    ("swap_8", "swap_8.pt", "swap", {}),
    ("swap_8 on 4", "swap_8.pt", "swap", {"n_agents": 4}),
    ("source_seek", "source_seek.pt", "source_seek", {}),
    ("source_seek@240Hz", "source_seek.pt", "source_seek", {"physics_hz": 240.0}),
    ("source_seek_ppo", "source_seek_ppo.pt", "source_seek", {}),
    ("source_seek_ppo@240Hz", "source_seek_ppo.pt", "source_seek", {"physics_hz": 240.0}),
    ("formation_4", "formation_4.pt", "formation", {}),
    ("formation_4@240Hz", "formation_4.pt", "formation", {"physics_hz": 240.0}),
    ("moving_target", "moving_target.pt", "moving_target", {}),
    ("follow_leader", "follow_leader.pt", "follow_leader", {}),
    ("obstacle_pair", "obstacle_pair.pt", "obstacle_pair", {}),
    ("waypoints", "waypoints.pt", "waypoints", {}),
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--only", nargs="*", default=None, help="labels to run (default: all)")
    ap.add_argument("--out-dir", default=str(POLICIES / "eval"))
    args = ap.parse_args()
    results = {}
    for label, name, task, opts in RUNS:
        if args.only and label not in args.only:
            continue
        path = POLICIES / name
        if not path.is_file():
            print(f"{label}: {path} missing, skipped")
            continue
        rep = evaluate_checkpoint(task, path, episodes=args.episodes, seed=args.seed, options=opts)
        print(f"== {label}\n{format_table(rep)}\n", flush=True)
        results[label] = rep
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for label, rep in results.items():
        fname = label.replace(" ", "_").replace("@", "_") + ".eval.json"
        (out / fname).write_text(json.dumps(_jsonable(rep), indent=2) + "\n")


if __name__ == "__main__":
    main()
