"""`swarm eval TASK --checkpoint P`: a trained policy vs the scripted baseline on fresh seeds (rl_agents.evaluation)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("task")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=1000, help="evaluation seed (use one training never saw)")
    p.add_argument("--agents", type=int, default=None, help="vehicles (default: as trained)")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE", help="task option, repeatable")
    p.add_argument("--envs", type=int, default=None, help="parallel episode slots (default: a full world)")
    p.add_argument("--no-baseline", action="store_true", help="skip the scripted baseline")
    p.add_argument("--out", default=None, metavar="FILE.json")


def run(args: argparse.Namespace) -> int:
    from rl_agents.evaluation import evaluate_checkpoint, format_table
    from rl_agents.training import parse_options

    report = evaluate_checkpoint(args.task, args.checkpoint, episodes=args.episodes, seed=args.seed,
                                 agents=args.agents, options=parse_options(args.option), num_envs=args.envs,
                                 baseline=not args.no_baseline, out=args.out)
    print(format_table(report))
    if args.out:
        print(f"wrote {args.out}")
    return 0
