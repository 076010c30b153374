"""`swarm train TASK`: MAPPO on a task, with progress, metrics CSV, PNG curve and checkpoints (rl_agents.training).

Parsing the arguments imports neither torch nor the simulator; `run` does.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from rl_agents.mappo.backends import RolloutBackend, add_backend_arguments

if TYPE_CHECKING:
    from rl_agents.training import TrainConfig


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("task", help="task name or id (swap, swarm/Swap-v0, goto, ...)")
    p.add_argument("--agents", type=int, default=None, help="vehicles (multi-agent tasks; default: the task's)")
    p.add_argument("--steps", type=int, default=1_000_000, help="agent steps to train to (env steps x agents)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--envs", type=int, default=None,
                   help="env copies in total, split over the workers (default: a full 64-vehicle world each)")
    p.add_argument("--out", default=None, help="output directory (default: runs/TASK_N_sSEED)")
    p.add_argument("--resume", default=None, metavar="CKPT", help="continue this checkpoint to --steps")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="task option or MAPPO config field, repeatable (e.g. physics_hz=120, lr_actor=3e-4)")
    p.add_argument("--checkpoint-every", type=int, default=20, metavar="ITERS")
    p.add_argument("--target-success", type=float, default=None,
                   help="stop once the success rate of the latest 100 or more training episodes reaches this")
    p.add_argument("--max-wall-s", type=float, default=None, metavar="S",
                   help="stop once this run has taken S wall seconds (imitation included) and save final.pt")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    add_backend_arguments(p)  # --workers defaults to 1: in-process measured faster here (benchmarks.md)


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The run the arguments ask for (options checked when the run is planned)."""
    from rl_agents.training import TrainConfig, parse_options
    return TrainConfig(task=args.task, steps=args.steps, seed=args.seed, agents=args.agents, envs=args.envs,
                       out=Path(args.out) if args.out else None, resume=Path(args.resume) if args.resume else None,
                       options=parse_options(args.option), backend=RolloutBackend.from_args(args),
                       command=_command(args), checkpoint_every=args.checkpoint_every,
                       target_success=args.target_success, max_wall_s=args.max_wall_s)


def run(args: argparse.Namespace) -> int:
    from rl_agents.training import train

    res = train(config_from_args(args), log=None if args.quiet else sys.stderr)
    if res.imitation is not None:
        im, last = res.imitation, res.imitation["rounds"][-1]
        print(f"imitation: {im['agent_steps']:,} agent steps of DAgger in {im['wall_time_s']:.1f} s; "
              f"last round ({last['driver']} flew) success {last['success_rate']:.3f}, fit mse {last['mse']:.5f}")
    success = f"; training success {res.final_success_rate:.3f}" if res.metrics else ""
    print(f"trained {res.agent_steps} PPO agent steps in {res.wall_time_s:.1f} s wall in all "
          f"({res.agent_steps_per_s:,.0f} PPO agent-steps/s this run){success}")
    print(f"checkpoint {res.checkpoint}; metrics {res.out_dir / 'metrics.csv'}; "
          f"curve {res.out_dir / 'learning_curve.png'}")
    return 0


def _command(args: argparse.Namespace) -> str:
    """The canonical command line of these arguments (stored in the checkpoint)."""
    parts = ["swarm", "train", args.task]
    for flag, value in (("--agents", args.agents), ("--steps", args.steps), ("--seed", args.seed),
                        ("--workers", args.workers), ("--envs", args.envs), ("--out", args.out),
                        ("--resume", args.resume), ("--target-success", args.target_success),
                        ("--max-wall-s", args.max_wall_s)):
        if value is not None:
            parts += [flag, str(value)]
    for opt in args.option:
        parts += ["--option", opt]
    if args.backend != "local":
        parts += ["--backend", args.backend] + (["--address", args.address] if args.address else [])
    return " ".join(shlex.quote(p) for p in parts)
