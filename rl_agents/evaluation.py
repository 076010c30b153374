"""`swarm eval` logic: a checkpoint's deterministic policy vs the scripted baseline, same episodes, same metrics.

The task is built with the checkpoint's training options (``task_options_given``) unless overridden; its
observation and action spec must match the checkpoint's (`rl_agents.policy.load_policy` refuses otherwise,
naming both). Both policies run ``episodes`` episodes from the same ``seed`` via `rl_agents.baselines.evaluate`.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from rl_agents.runtime.meta import PolicyError, PolicyMeta
from rl_agents.runtime.policy import load_policy

METRICS = (("success_rate", "success rate", "{:.3f}"), ("collision_episodes", "episodes with collisions", "{}"),
           ("collisions", "collisions", "{}"), ("out_of_bounds", "out of bounds", "{}"),
           ("min_separation_m", "min separation (m)", "{:.3f}"), ("mean_min_separation_m", "mean min sep. (m)",
                                                                  "{:.3f}"),
           ("time_to_goal_s", "time to goal (s)", "{:.2f}"), ("setpoint_jerk", "setpoint jerk (m/s/tick)", "{:.3f}"),
           ("guard_steps_per_episode", "guard changes / episode", "{:.1f}"),
           ("mean_return", "mean return", "{:.2f}"),
           ("tracking_error_m", "tracking error (m)", "{:.3f}"), ("wall_time_s", "eval wall time (s)", "{:.1f}"))


def checkpoint_options(path: str | Path) -> dict[str, Any]:
    """The task options a checkpoint was trained with (empty for checkpoints without them)."""
    from rl_agents.runtime.checkpoint import CheckpointError, load_checkpoint
    try:
        extra = load_checkpoint(path).get("extra", {})
    except CheckpointError as exc:
        raise PolicyError(str(exc)) from None
    return dict(extra.get("task_options_given", {}))


def evaluate_checkpoint(task: str, checkpoint: str | Path, *, episodes: int = 100, seed: int = 1000,
                        agents: int | None = None, options: dict[str, Any] | None = None,
                        num_envs: int | None = None, baseline: bool = True,
                        out: str | Path | None = None) -> dict[str, Any]:
    """Evaluate ``checkpoint`` on ``task`` (and the scripted baseline); returns the report, written to ``out``."""
    from rl_agents.baselines import evaluate
    from rl_agents.registry import make_options, make_vec_env, option_names, option_values, resolve_task

    cls = resolve_task(task)
    names = set(option_names(cls)) - set(cls.training_only_options)   # the training mix is not the eval's
    opts = {k: v for k, v in checkpoint_options(checkpoint).items() if k in names}
    opts.update(options or {})
    if agents is not None:
        opts["n_agents"] = int(agents)
    opts = option_values(cls, opts)  # unknown options or bad values: OptionError naming them
    o = make_options(cls, **opts)
    probe = make_vec_env(cls.name, num_envs=1, seed=seed, **opts)
    try:
        spec, act_dim = probe.obs_spec, probe.act_dim
        policy = load_policy(checkpoint, task=cls.name, obs_spec=spec, act_dim=act_dim)
        theirs = policy.meta.action_spec
        if theirs is not None:
            try:
                probe.core.check_action_spec(theirs, what=str(checkpoint))
            except ValueError as exc:
                raise PolicyError(str(exc)) from None
    finally:
        probe.close()
    envs = num_envs or max(1, 64 // (o.n_agents + cls.n_npcs))

    def policy_fn(obs: np.ndarray) -> np.ndarray:
        return policy.act(obs)

    results: dict[str, Any] = {}
    runs = [("policy", policy_fn)] + ([("baseline", "baseline")] if baseline else [])
    for name, fn in runs:
        t0 = time.perf_counter()
        r = evaluate(cls.name, fn, episodes=episodes, seed=seed, num_envs=envs, **opts)
        r.pop("episode_list", None)
        r["wall_time_s"] = time.perf_counter() - t0
        results[name] = r
    report = {"task": cls.name, "checkpoint": str(checkpoint), "episodes": episodes, "seed": seed,
              "n_agents": o.n_agents, "options": opts, "trained": _trained(policy.meta), **results}
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(_jsonable(report), indent=2) + "\n")
    return report


def format_table(report: dict[str, Any]) -> str:
    """A plain-text table: metric | policy | baseline."""
    cols = [c for c in ("policy", "baseline") if c in report]
    head = (f"{report['task']} with {report['n_agents']} agent(s): {report['episodes']} episodes from seed "
            f"{report['seed']}, checkpoint {report['checkpoint']}")
    lines = [head, f"{'metric':<26}" + "".join(f"{c:>12}" for c in cols)]
    for key, label, fmt in METRICS:
        if not any(key in report[c] for c in cols):
            continue
        cells = []
        for c in cols:
            v = report[c].get(key)
            cells.append("-" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v))
        lines.append(f"{label:<26}" + "".join(f"{x:>12}" for x in cells))
    return "\n".join(lines)


def _trained(meta: PolicyMeta) -> dict[str, Any]:
    return {"train_command": meta.train_command, "seed": meta.seed, "wall_time_s": meta.wall_time_s,
            "agent_steps": meta.agent_steps}


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None if math.isnan(x) else ("inf" if x > 0 else "-inf")
    return x
