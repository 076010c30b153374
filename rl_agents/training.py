"""`swarm train` logic: envs, MAPPO config, progress, metrics CSV / TensorBoard / PNG, checkpoints, resume.

``train_task("swap", agents=4, steps=2_000_000, seed=0, workers=1)`` builds ``workers`` env processes (a
`SubprocVecMAEnv` over `rl_agents.registry.vec_env_factory`; in-process when ``workers`` is 1, the default:
on the shared 2-core machine in-process was faster, 6.6k vs 5.4k agent-steps/s for swap-4), a
`MAPPOConfig` from the task preset (`TASK_PRESETS`) plus ``--option`` overrides, and trains. Every iteration
prints one progress line to stderr and appends a row to ``<out>/metrics.csv``; TensorBoard event files go to
``<out>/tb`` when ``torch.utils.tensorboard`` works (else ``<out>/tensorboard_unavailable.txt`` says why);
``<out>/learning_curve.png`` is redrawn at every checkpoint. Checkpoints (``<out>/checkpoint.pt``, then
``<out>/final.pt``) carry the MAPPO config, the observation and action spec (`rl_agents.policy.policy_metadata`)
and the metrics, plus ``train_command``, ``seed``, ``wall_time_s`` and ``agent_steps``. ``resume`` continues a
checkpoint towards the same ``steps`` target with its own config and task options.

With ``imitation_steps`` > 0 a fresh run first warm-starts the actor by DAgger from the task's scripted baseline
(`rl_agents.imitation`; its figures go into the checkpoint's ``imitation`` entry, its wall time into
``wall_time_s``, its steps not into ``agent_steps``); ``critic_warmup_iterations`` then lets the critic catch up
before PPO moves the actor. ``--steps 0`` keeps the imitated actor as it is.

Options (``key=value``) are task options (`rl_agents.registry.option_names`) or `MAPPOConfig` fields; an
unknown key raises ValueError listing both.
"""

from __future__ import annotations

import ast
import collections
import csv
import dataclasses
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

from rl_agents.errors import OptionError
from rl_agents.mappo.config import MAPPOConfig
from rl_agents.policy import policy_metadata

# Per-task defaults (task options, MAPPO config) that `swarm train` starts from; `--option` overrides either.
# physics_hz 120 halves the simulation cost (stable for the Crazyflie, see TaskOptions); the velocity-level
# policies are evaluated at the default 240 Hz too (rl_agents/policies/README.md).
TASK_PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "goto": {"task": {"physics_hz": 120.0},
             "config": {"rollout_steps": 32, "num_minibatches": 4, "epochs": 5, "lr_actor": 1e-3,
                        "lr_critic": 1e-3, "ent_coef_start": 0.0, "gamma": 0.98, "log_std_init": -0.7}},
    # swap: a stronger safety-distance penalty (reward only; success still needs 0.25 m) and a narrower initial
    # policy; without them the agents learn to pass within 0.1 m and success stays near 0 (runs/swap_4_try1)
    "swap": {"task": {"physics_hz": 120.0, "proximity_penalty": 1.0, "safe_distance_m": 0.5},
             "config": {"rollout_steps": 64, "num_minibatches": 4, "epochs": 5, "lr_actor": 5e-4,
                        "lr_critic": 5e-4, "ent_coef_start": 0.001, "gamma": 0.99, "hidden_sizes": (128, 128),
                        "log_std_init": -1.0}},
    "source_seek": {"task": {"physics_hz": 120.0},
                    "config": {"rollout_steps": 64, "num_minibatches": 4, "epochs": 5, "lr_actor": 5e-4,
                               "lr_critic": 5e-4, "ent_coef_start": 0.003, "gamma": 0.99,
                               "hidden_sizes": (128, 128)}},
    "formation": {"task": {"physics_hz": 120.0},
                  "config": {"rollout_steps": 64, "num_minibatches": 4, "epochs": 5, "lr_actor": 5e-4,
                             "lr_critic": 5e-4, "ent_coef_start": 0.003, "hidden_sizes": (128, 128)}},
    "waypoints": {"task": {"physics_hz": 120.0},
                  "config": {"rollout_steps": 64, "num_minibatches": 4, "epochs": 5, "lr_actor": 5e-4,
                             "lr_critic": 5e-4, "ent_coef_start": 0.003, "hidden_sizes": (128, 128)}},
}
VEHICLES_PER_WORLD = 64  # sitl.world.MAX_VEHICLES
TARGET_WINDOW_EPISODES = 100  # --target-success judges at least this many recent training episodes
CSV_FIELDS = ("iteration", "agent_steps", "wall_time_s", "episodes", "success_rate", "mean_return", "mean_length",
              "policy_loss", "value_loss", "entropy", "approx_kl", "clip_frac", "explained_variance", "std", "lr",
              "ent_coef", "collect_time", "update_time", "fps")


# ---- options ------------------------------------------------------------------------------------------------
def parse_value(text: str) -> Any:
    """'3' -> 3, '1e-3' -> 0.001, 'true' -> True, 'none' -> None, '(64,64)' -> (64, 64), else the string."""
    low = text.strip().lower()
    if low in ("true", "yes", "on"):
        return True
    if low in ("false", "no", "off"):
        return False
    if low in ("none", "null"):
        return None
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def parse_options(pairs: Sequence[str] | None) -> dict[str, Any]:
    """``["k=v", ...]`` -> ``{k: parsed v}``; a pair without '=' is a ValueError."""
    out: dict[str, Any] = {}
    for pair in pairs or ():
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise OptionError(f"option {pair!r} is not key=value")
        out[key.strip().replace("-", "_")] = parse_value(value)
    return out


def config_names() -> list[str]:
    return [f.name for f in dataclasses.fields(MAPPOConfig) if f.name not in ("seed", "extra")]


def split_options(task: str, options: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(task options, MAPPO config overrides); an unknown key raises ValueError listing the valid ones."""
    from rl_agents.registry import option_names, resolve_task
    cls = resolve_task(task)
    task_keys, cfg_keys = set(option_names(cls)), set(config_names())
    unknown = sorted(k for k in options if k not in task_keys and k not in cfg_keys)
    if unknown:
        raise OptionError(f"unknown option{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} for task "
                         f"{cls.name!r}; valid task options: {', '.join(option_names(cls))}; "
                         f"valid MAPPO options: {', '.join(config_names())}")
    return ({k: v for k, v in options.items() if k in task_keys},
            {k: v for k, v in options.items() if k not in task_keys})


def default_envs_per_worker(task: str, n_agents: int) -> int:
    """As many slots as one world holds (64 vehicles), at most 64."""
    from rl_agents.registry import resolve_task
    cls = resolve_task(task)
    return max(1, min(64, VEHICLES_PER_WORLD // (n_agents + cls.n_npcs)))


# ---- outputs ------------------------------------------------------------------------------------------------
class _TensorBoard:
    """SummaryWriter when tensorboard imports, else a no-op that leaves a note in the output dir."""

    def __init__(self, out: Path) -> None:
        self.writer: Any = None
        try:
            from torch.utils.tensorboard import SummaryWriter
            self.writer = SummaryWriter(str(out / "tb"))
        except Exception as exc:  # tensorboard is optional
            (out / "tensorboard_unavailable.txt").write_text(
                f"TensorBoard event files were not written: {exc.__class__.__name__}: {exc}\n"
                "pip install tensorboard to get them; metrics.csv has the same figures.\n")

    def log(self, m: dict[str, Any]) -> None:
        if self.writer is None:
            return
        step = int(m["agent_steps"])
        for k, v in m.items():
            if isinstance(v, (int, float)) and k not in ("iteration", "agent_steps") and math.isfinite(v):
                self.writer.add_scalar(f"train/{k}", v, step)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def plot_learning_curve(rows: list[dict[str, Any]], path: Path, title: str) -> None:
    """PNG: success rate and mean return against agent steps (matplotlib, Agg)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = [float(r["agent_steps"]) for r in rows]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, key, label in ((a1, "success_rate", "success rate (training episodes)"),
                           (a2, "mean_return", "mean episode return")):
        y = [float(r.get(key, math.nan)) for r in rows]
        ax.plot(x, y, lw=1.2)
        ax.set_xlabel("agent steps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    a1.set_ylim(-0.02, 1.02)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.6g}"
    return str(v)


# ---- training -----------------------------------------------------------------------------------------------
@dataclasses.dataclass
class TrainResult:
    out_dir: Path
    checkpoint: Path
    agent_steps: int
    wall_time_s: float
    agent_steps_per_s: float
    final_success_rate: float
    metrics: list[dict[str, Any]]
    imitation: dict[str, Any] | None = None  # the DAgger warm start's figures, when one ran


def train_task(task: str, *, agents: int | None = None, steps: int = 1_000_000, seed: int = 0, workers: int = 1,
               envs: int | None = None, out: str | Path | None = None, resume: str | Path | None = None,
               options: dict[str, Any] | None = None, command: str = "", checkpoint_every: int = 20,
               target_success: float | None = None, log: TextIO | None = sys.stderr,
               backend_args: Any = None) -> TrainResult:
    """Train MAPPO on ``task`` to ``steps`` agent steps; see the module docstring for files written.

    ``envs`` is the total number of env slots (split over ``workers`` processes); ``target_success`` stops once
    the success rate of the latest ``TARGET_WINDOW_EPISODES`` training episodes (stochastic actions) reaches it.
    """
    from rl_agents.mappo.trainer import MAPPOTrainer, load_checkpoint
    from rl_agents.registry import resolve_task, vec_env_factory

    cls = resolve_task(task)
    task = cls.name
    user_task, user_cfg = split_options(task, dict(options or {}))
    preset = TASK_PRESETS.get(task, {"task": {}, "config": {}})
    prior: dict[str, Any] = {}
    if resume is not None:
        ckpt = load_checkpoint(resume)
        prior = dict(ckpt.get("extra", {}))
        if prior.get("task") != task:
            raise OptionError(f"{resume}: checkpoint was trained for task {prior.get('task')!r}, not {task!r}")
        cfg_dict = dict(ckpt["config"])
        cfg_dict.update(user_cfg)
        task_opts = dict(prior.get("task_options_given", {}))
        task_opts.update(user_task)
    else:
        cfg_dict = {**preset["config"], **user_cfg}
        task_opts = {**preset["task"], **user_task}
    if agents is not None:
        task_opts["n_agents"] = int(agents)
    cfg_dict["seed"] = int(seed)
    config = MAPPOConfig.from_dict({**MAPPOConfig().to_dict(), **cfg_dict})
    n_agents = int(task_opts.get("n_agents", cls.Options().n_agents))
    workers = max(1, int(workers))
    per_worker = default_envs_per_worker(task, n_agents) if envs is None else max(1, math.ceil(envs / workers))
    factory = vec_env_factory(task, per_worker, seed, **task_opts)
    out_dir = Path(out) if out is not None else Path("runs") / f"{task}_{n_agents}_s{seed}"
    out_dir.mkdir(parents=True, exist_ok=True)

    probe = factory()  # the spec the checkpoint carries (and a check that the options build)
    try:
        meta = policy_metadata(probe.core)
        meta["action_spec"] = dict(probe.action_spec)
    finally:
        probe.close()
    meta["task_options_given"] = task_opts

    if backend_args is not None and getattr(backend_args, "backend", "local") != "local":
        from rl_agents.mappo.backends import make_collector
        source: Any = make_collector(backend_args, factory, config)
    else:
        from rl_agents.mappo.parallel import SubprocVecMAEnv
        source = SubprocVecMAEnv(factory, workers) if workers > 1 else factory()
    trainer = MAPPOTrainer(source, config)
    wall_before = 0.0
    if resume is not None:
        trainer.load(resume)
        wall_before = float(prior.get("wall_time_s", 0.0))
    csv_path = out_dir / "metrics.csv"
    new_csv = resume is None or not csv_path.exists()
    csv_file = csv_path.open("w" if new_csv else "a", newline="")
    writer = csv.DictWriter(csv_file, fieldnames=list(CSV_FIELDS), extrasaction="ignore")
    if new_csv:
        writer.writeheader()
    tb = _TensorBoard(out_dir)
    rows: list[dict[str, Any]] = _rows_from_metrics(trainer.metrics)
    t_start = time.perf_counter()
    steps_start = trainer.agent_steps
    window: collections.deque[tuple[int, float]] = collections.deque()  # (episodes, successes) per iteration
    title = f"{task} ({n_agents} agent{'s' if n_agents > 1 else ''}), seed {seed}"

    def extra_now() -> dict[str, Any]:
        return {**meta, "train_command": command, "seed": int(seed), "agent_steps": int(trainer.agent_steps),
                "wall_time_s": wall_before + time.perf_counter() - t_start, "workers": workers,
                "envs": per_worker * workers}

    def on_iteration(m: dict[str, Any]) -> bool:
        wall = wall_before + time.perf_counter() - t_start
        row = {**m, "wall_time_s": wall}
        rows.append(row)
        writer.writerow({k: _fmt(row.get(k, math.nan)) for k in CSV_FIELDS})
        csv_file.flush()
        tb.log(row)
        if log is not None:
            done = trainer.agent_steps - steps_start
            rate = done / max(time.perf_counter() - t_start, 1e-9)
            eta = (steps - trainer.agent_steps) / max(rate, 1e-9)
            frac = min(trainer.agent_steps / max(steps, 1), 1.0)
            bar = "#" * int(frac * 20)
            print(f"[{bar:<20}] {trainer.agent_steps:>9}/{steps} it {m['iteration']:>4} "
                  f"succ {m['success_rate']:.3f} ret {m['mean_return']:+.2f} ep {m['episodes']:>4} "
                  f"{rate:,.0f} ag-st/s {wall:6.0f}s eta {eta:5.0f}s", file=log, flush=True)
        if checkpoint_every and m["iteration"] % checkpoint_every == 0:
            trainer.save(out_dir / "checkpoint.pt", extra=extra_now())
            plot_learning_curve(rows, out_dir / "learning_curve.png", title)
        if target_success is not None and m["episodes"] > 0:
            window.append((int(m["episodes"]), float(m["success_rate"]) * int(m["episodes"])))
            while sum(n for n, _ in window) - window[0][0] >= TARGET_WINDOW_EPISODES:
                window.popleft()
            n_eps = sum(n for n, _ in window)
            if n_eps >= TARGET_WINDOW_EPISODES and sum(s for _, s in window) / n_eps >= target_success:
                return True
        return False

    if config.imitation_steps > 0 and resume is None:
        meta["imitation"] = _imitate(trainer, factory, config, seed, log)
    try:
        trainer.train(int(steps), callback=on_iteration)
    finally:
        csv_file.close()
        tb.close()
        trainer.close()
    wall = wall_before + time.perf_counter() - t_start
    final = out_dir / "final.pt"
    trainer.save(final, extra=extra_now())
    trainer.save(out_dir / "checkpoint.pt", extra=extra_now())
    plot_learning_curve(rows, out_dir / "learning_curve.png", title)
    done = trainer.agent_steps - steps_start
    last = [r["success_rate"] for r in rows[-5:] if r.get("episodes")]
    return TrainResult(out_dir, final, trainer.agent_steps, wall, done / max(time.perf_counter() - t_start, 1e-9),
                       float(sum(last) / len(last)) if last else math.nan, rows, meta.get("imitation"))


def _imitate(trainer: Any, factory: Callable[[], Any], config: MAPPOConfig, seed: int,
             log: TextIO | None) -> dict[str, Any]:
    """DAgger warm start of the trainer's actor in an env of its own (`rl_agents.imitation`)."""
    from rl_agents.imitation import dagger
    env = factory()
    try:
        return dagger(trainer.actor, env, config.imitation_steps, rounds=config.imitation_rounds, seed=seed, log=log)
    finally:
        env.close()


def _rows_from_metrics(metrics: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [dict(m) for m in metrics]


TrainFn = Callable[..., TrainResult]
