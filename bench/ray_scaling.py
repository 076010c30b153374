"""MAPPO training throughput: Ray rollout workers vs. the local backend, side by side.

    python bench/ray_scaling.py                          # toy PointNavVecEnv, 16 envs x 2 agents
    python bench/ray_scaling.py --cost-us 300            # toy env + 300 us per agent-step (a costly simulator)
    python bench/ray_scaling.py --task swap --envs 8     # a registered quadrotor task (rl_agents.registry)
    python bench/ray_scaling.py --address auto           # Ray workers on a running cluster

Every case trains the same MAPPO config on the same total number of envs (``--envs``, split evenly over the
workers) and reports agent-steps/s of whole iterations (collect + PPO update) and of the collect phase alone,
over ``--iterations`` after ``--warmup``. Needs the [ray] extra for the Ray cases.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from rl_agents.mappo import MAPPOConfig, MAPPOTrainer
from rl_agents.mappo.bench import SlowPointNavVecEnv
from rl_agents.mappo.ray_backend import batch_nbytes, state_dict_nbytes
from rl_agents.mappo.ray_support import require_ray


def env_factory(task: str | None, num_envs: int, agents: int, seed: int, cost_us: float) -> Callable[[], Any]:
    """A picklable factory: the toy env (task None) or ``rl_agents.registry.vec_env_factory(task, ...)``."""
    if task is None:
        return functools.partial(SlowPointNavVecEnv, num_envs, agents, seed, cost_us)
    from rl_agents.registry import vec_env_factory

    return vec_env_factory(task, num_envs, seed)


def measure(trainer: MAPPOTrainer, iterations: int, warmup: int) -> dict[str, float]:
    """Train warmup + iterations iterations; agent-steps/s of the timed ones."""
    try:
        trainer.train(1)  # first iteration: env resets, lazy imports, worker start
        per_iter = trainer.agent_steps
        trainer.train(per_iter * warmup)
        done = trainer.agent_steps
        ms = trainer.train(done + per_iter * iterations)
    finally:
        trainer.close()
    steps = float(ms[-1]["agent_steps"] - done)
    collect = float(np.sum([m["collect_time"] for m in ms]))
    update = float(np.sum([m["update_time"] for m in ms]))
    return {"fps": steps / (collect + update), "collect_fps": steps / collect, "update_s": update / len(ms),
            "collect_s": collect / len(ms), "iterations": len(ms)}


def run(args: argparse.Namespace) -> list[dict[str, Any]]:
    cfg = MAPPOConfig(seed=args.seed, rollout_steps=args.rollout_steps, total_steps=10**12)
    cases: list[tuple[str, str, int]] = [("local in-process", "local", 1), ("local SubprocVecMAEnv(2)", "local", 2)]
    if not args.local_only:
        require_ray()
        cases += [("ray 1 worker", "ray", 1), ("ray 2 workers", "ray", 2)]
        import ray

        if not ray.is_initialized():
            init: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if args.address is None:
                init["num_cpus"] = max(2, os.cpu_count() or 2)
            ray.init(address=args.address, **init)
    rows: list[dict[str, Any]] = []
    for name, backend, workers in cases:
        if args.envs % workers:
            raise SystemExit(f"--envs {args.envs} does not split over {workers} workers")
        factory = env_factory(args.task, args.envs // workers, args.agents, args.seed, args.cost_us)
        trainer = MAPPOTrainer(factory, cfg, backend=backend, num_workers=workers)
        dims = (trainer.num_agents, trainer.obs_dim, trainer.state_dim, trainer.act_dim)
        weights = state_dict_nbytes(trainer.actor.state_dict())
        row: dict[str, Any] = {"case": name, "backend": backend, "workers": workers, **measure(
            trainer, args.iterations, args.warmup)}
        row["weights_bytes"] = weights
        row["batch_bytes_per_worker"] = batch_nbytes(args.rollout_steps, args.envs // workers, *dims)
        rows.append(row)
        print(json.dumps(row), flush=True)
    base = rows[0]["fps"], rows[0]["collect_fps"]
    for row in rows:
        row["ratio"], row["collect_ratio"] = row["fps"] / base[0], row["collect_fps"] / base[1]
    return rows


def machine() -> str:
    cpu = platform.processor() or "cpu"
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return f"{cpu}, {os.cpu_count()} logical CPUs, {platform.system()} {platform.release()}, load {load:.2f} at start"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default=None, help="registered task name (default: the toy PointNavVecEnv)")
    ap.add_argument("--envs", type=int, default=16, help="total envs, split over the workers")
    ap.add_argument("--agents", type=int, default=2, help="agents per env (toy env only)")
    ap.add_argument("--cost-us", type=float, default=0.0, help="extra toy-env cost per agent-step (busy wait)")
    ap.add_argument("--rollout-steps", type=int, default=128)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--address", default=None, help="Ray cluster address (default: a local instance)")
    ap.add_argument("--local-only", action="store_true", help="skip the Ray cases")
    ap.add_argument("--json", action="store_true", help="print the rows as one JSON list at the end")
    args = ap.parse_args()
    t0 = time.perf_counter()
    what = args.task or f"toy PointNavVecEnv, {args.agents} agents, cost {args.cost_us:g} us/agent-step"
    print(f"# {what}; {args.envs} envs total, rollout {args.rollout_steps}; {machine()}")
    rows = run(args)
    print(f"\n{'case':26s} {'agent-steps/s':>14s} {'x local':>8s} {'collect/s':>11s} {'x local':>8s} "
          f"{'collect s/it':>12s} {'update s/it':>11s}")
    for r in rows:
        print(f"{r['case']:26s} {r['fps']:14,.0f} {r['ratio']:8.2f} {r['collect_fps']:11,.0f} "
              f"{r['collect_ratio']:8.2f} {r['collect_s']:12.3f} {r['update_s']:11.3f}")
    r = rows[-1]
    print(f"\nper iteration: weights {r['weights_bytes']:,} B pushed once; batch {r['batch_bytes_per_worker']:,} B "
          f"pulled per worker ({r['workers']} workers); {time.perf_counter() - t0:.0f} s in all")
    if args.json:
        print(json.dumps(rows))


if __name__ == "__main__":
    main()
