"""`swarm train` logic: envs, MAPPO config, progress, metrics CSV / TensorBoard / PNG, checkpoints, resume.

``train(TrainConfig("swap", agents=4, steps=2_000_000, seed=0))`` (or ``train_task("swap", agents=4, ...)``)
builds the vec envs (`rl_agents.registry.vec_env_factory`) on the run's rollout backend (`RolloutBackend`:
in-process for one worker, the default: on the shared 2-core machine in-process was faster, 6.6k vs 5.4k
agent-steps/s for swap-4; ``workers`` > 1 subprocesses; or Ray), a `MAPPOConfig` from the task's preset
(`Task.preset`) plus ``--option`` overrides, and trains. Every iteration prints one progress line to stderr and
appends a row to ``<out>/metrics.csv``; TensorBoard event files go to ``<out>/tb`` when the optional
``tensorboard`` package is installed (nothing is written without it; a ``<out>/tensorboard_unavailable.txt``
only when it is installed and fails); ``<out>/learning_curve.png`` (the iterations in which episodes ended) is
redrawn at every checkpoint. An iteration in which no episode ended prints ``succ -`` (its metrics.csv
row has empty success and return); the rate and ETA count PPO's own steps and time, not the imitation phase.
Checkpoints (``<out>/checkpoint.pt``, then ``<out>/final.pt``) carry the MAPPO config, the metrics and the
policy's `PolicyMeta` (observation and action spec, task options, ``train_command``, ``seed``, ``wall_time_s``,
``agent_steps``). ``resume`` continues a checkpoint towards the same ``steps`` target with its own config and task
options.

With ``imitation_steps`` > 0 a fresh run first warm-starts the actor by DAgger from the task's scripted baseline
(`rl_agents.imitation`; its figures go into the checkpoint's ``imitation`` entry, its wall time into
``wall_time_s``, its steps not into ``agent_steps``); ``critic_warmup_iterations`` then lets the critic catch up
before PPO moves the actor. ``--steps 0`` keeps the imitated actor as it is.

Options (``key=value``) are task options (`rl_agents.tasks.catalog.option_names`) or `MAPPOConfig` fields,
each parsed as its field's type; an unknown key or a bad value raises `OptionError` (a ValueError) naming it.
"""

from __future__ import annotations

import collections
import csv
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from frames.safe_input import did_you_mean
from rl_agents.mappo.backends import RolloutBackend
from rl_agents.mappo.config import MAPPOConfig
from rl_agents.runtime.meta import PolicyMeta
from rl_agents.runtime.options import OptionError, coerce_all, field_types, parse_pairs

VEHICLES_PER_WORLD = 64  # sitl.world.MAX_VEHICLES
TARGET_WINDOW_EPISODES = 100  # --target-success judges at least this many recent training episodes
CSV_FIELDS = ("iteration", "agent_steps", "wall_time_s", "episodes", "success_rate", "mean_return", "mean_length",
              "policy_loss", "value_loss", "entropy", "approx_kl", "clip_frac", "explained_variance", "std", "lr",
              "ent_coef", "collect_time", "update_time", "fps")


# ---- options ------------------------------------------------------------------------------------------------
def parse_options(pairs: Sequence[str] | None) -> dict[str, str]:
    """``["k=v", ...]`` -> ``{k: "v"}``; a pair without '=' is an `OptionError`. Values are typed later, by the
    field they set (`split_options`, `rl_agents.tasks.catalog.make_options`)."""
    return parse_pairs(pairs)


def config_names() -> list[str]:
    return [name for name in field_types(MAPPOConfig) if name not in ("seed", "extra")]


def split_options(task: str, options: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(task options, MAPPO config overrides), each value as its field's type; an unknown key raises
    `OptionError` listing the valid ones, a bad value one naming the option."""
    from rl_agents.tasks.catalog import option_names, option_values, resolve_task
    cls = resolve_task(task)
    task_keys, cfg_keys = set(option_names(cls)), set(config_names())
    unknown = sorted(k for k in options if k not in task_keys and k not in cfg_keys)
    if unknown:
        valid = [*option_names(cls), *config_names()]
        named = ", ".join(f"{name!r}{did_you_mean(name, valid)}" for name in unknown)
        raise OptionError(f"unknown option{'s' if len(unknown) > 1 else ''} {named} for "
                          f"task {cls.name!r}; valid task options: {', '.join(option_names(cls))}; "
                          f"valid MAPPO options: {', '.join(config_names())}")
    task_opts = option_values(cls, {k: v for k, v in options.items() if k in task_keys})
    cfg = coerce_all(MAPPOConfig, {k: v for k, v in options.items() if k not in task_keys}, "MAPPO")
    return task_opts, cfg


def default_envs_per_worker(task: str, n_agents: int) -> int:
    """As many slots as one world holds (64 vehicles), at most 64."""
    from rl_agents.tasks.catalog import resolve_task
    cls = resolve_task(task)
    return max(1, min(64, VEHICLES_PER_WORLD // (n_agents + cls.n_npcs)))


# ---- outputs ------------------------------------------------------------------------------------------------
class _TensorBoard:
    """SummaryWriter when the optional tensorboard package is installed, else a silent no-op; if it is installed
    but fails, a note in the output dir says why."""

    def __init__(self, out: Path) -> None:
        import importlib.util
        self.writer: Any = None
        if importlib.util.find_spec("tensorboard") is None:   # not installed: not asked for
            return
        try:
            from torch.utils.tensorboard import SummaryWriter
            self.writer = SummaryWriter(str(out / "tb"))
        except Exception as exc:  # installed but broken: say so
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
    """PNG: success rate and mean return against agent steps (matplotlib, Agg), over the iterations that have
    them (those in which episodes ended; the others are skipped, not drawn as gaps)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, key, label in ((a1, "success_rate", "success rate (training episodes)"),
                           (a2, "mean_return", "mean episode return")):
        x, y = curve_points(rows, key)
        ax.plot(x, y, lw=1.2, marker="." if len(x) <= 50 else None)
        ax.set_xlabel("agent steps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    a1.set_ylim(-0.02, 1.02)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def curve_points(rows: list[dict[str, Any]], key: str) -> tuple[list[float], list[float]]:
    """(agent steps, value) of the rows whose ``key`` is a finite number."""
    pts = [(float(r["agent_steps"]), float(r[key])) for r in rows
           if isinstance(r.get(key), (int, float)) and math.isfinite(float(r[key]))]
    return [p[0] for p in pts], [p[1] for p in pts]


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.6g}"
    return str(v)


# ---- training -----------------------------------------------------------------------------------------------
@dataclass
class TrainConfig:
    """One `swarm train` run. ``envs`` is the number of env slots in all (split over the backend's workers;
    None: a full 64-vehicle world each); ``target_success`` stops once the success rate of the latest
    ``TARGET_WINDOW_EPISODES`` training episodes (stochastic actions) reaches it."""

    task: str
    steps: int = 1_000_000                 # agent steps (env steps x agents) to train to
    seed: int = 0
    agents: int | None = None              # n_agents (None: the task's, or the resumed checkpoint's)
    envs: int | None = None
    out: Path | None = None                # None: runs/<task>_<agents>_s<seed>
    resume: Path | None = None             # a checkpoint to continue
    options: Mapping[str, Any] = field(default_factory=dict)   # task options and MAPPOConfig fields
    backend: RolloutBackend = field(default_factory=RolloutBackend)
    command: str = ""                      # the command line, stored in the checkpoint
    checkpoint_every: int = 20             # iterations; 0: only at the end
    target_success: float | None = None
    max_wall_s: float | None = None        # stop (and save final.pt) once this run's wall time reaches it


@dataclass
class TrainResult:
    out_dir: Path
    checkpoint: Path
    agent_steps: int
    wall_time_s: float
    agent_steps_per_s: float
    final_success_rate: float
    metrics: list[dict[str, Any]]
    imitation: dict[str, Any] | None = None  # the DAgger warm start's figures, when one ran


@dataclass
class RunPlan:
    """What a `TrainConfig` resolves to: the task, its options, the MAPPO config, where the envs come from."""

    task: str
    task_options: dict[str, Any]           # as given (preset or checkpoint, then --option, then --agents)
    config: MAPPOConfig
    n_agents: int
    envs_per_worker: int
    out_dir: Path
    factory: Callable[[], Any]
    prior: PolicyMeta | None               # the resumed checkpoint's metadata


def plan_run(cfg: TrainConfig) -> RunPlan:
    """Resolve the task, its options and the MAPPO config (task preset, or the resumed checkpoint's, then the
    overrides), and the env factory; nothing is built yet."""
    from rl_agents.registry import vec_env_factory
    from rl_agents.runtime.checkpoint import load_checkpoint
    from rl_agents.runtime.policy import read_meta
    from rl_agents.tasks.catalog import resolve_task

    cls = resolve_task(cfg.task)
    user_task, user_cfg = split_options(cls.name, cfg.options)
    prior: PolicyMeta | None = None
    if cfg.resume is not None:
        ckpt = load_checkpoint(cfg.resume)
        prior = read_meta(ckpt, cfg.resume)
        if prior.task != cls.name:
            raise OptionError(f"{cfg.resume}: checkpoint was trained for task {prior.task!r}, not {cls.name!r}")
        cfg_dict = {**ckpt["config"], **user_cfg}
        task_opts = {**prior.task_options_given, **user_task}
    else:
        cfg_dict = {**cls.preset.config, **user_cfg}
        task_opts = {**cls.preset.task, **user_task}
    if cfg.agents is not None:
        task_opts["n_agents"] = int(cfg.agents)
    cfg_dict["seed"] = int(cfg.seed)
    config = MAPPOConfig.from_dict({**MAPPOConfig().to_dict(), **cfg_dict})
    n_agents = int(task_opts.get("n_agents", cls.Options().n_agents))
    per_worker = (default_envs_per_worker(cls.name, n_agents) if cfg.envs is None
                  else max(1, math.ceil(cfg.envs / cfg.backend.workers)))
    out_dir = Path(cfg.out) if cfg.out is not None else Path("runs") / f"{cls.name}_{n_agents}_s{cfg.seed}"
    return RunPlan(cls.name, task_opts, config, n_agents, per_worker, out_dir,
                   vec_env_factory(cls.name, per_worker, cfg.seed, **task_opts), prior)


def probe_meta(plan: RunPlan) -> PolicyMeta:
    """The policy metadata the checkpoints carry, from one env built with the run's options (which checks that
    they build)."""
    from rl_agents.policy import policy_meta
    probe = plan.factory()
    try:
        return policy_meta(probe.core).replace(task_options_given=dict(plan.task_options))
    finally:
        probe.close()


class MetricsLog:
    """The run's metrics: ``metrics.csv`` (appended to on resume), TensorBoard, and the rows for the curve."""

    def __init__(self, out_dir: Path, resumed: bool, rows: list[dict[str, Any]]) -> None:
        path = out_dir / "metrics.csv"
        new = not resumed or not path.exists()
        self.file = path.open("w" if new else "a", newline="")
        self.writer = csv.DictWriter(self.file, fieldnames=list(CSV_FIELDS), extrasaction="ignore")
        if new:
            self.writer.writeheader()
        self.tb = _TensorBoard(out_dir)
        self.rows = rows

    def add(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        self.writer.writerow({k: _fmt(row.get(k, math.nan)) for k in CSV_FIELDS})
        self.file.flush()
        self.tb.log(row)

    def close(self) -> None:
        self.file.close()
        self.tb.close()


class SuccessWindow:
    """``--target-success``: the success rate over the latest iterations holding at least
    ``TARGET_WINDOW_EPISODES`` training episodes."""

    def __init__(self, target: float | None) -> None:
        self.target = target
        self.window: collections.deque[tuple[int, float]] = collections.deque()   # (episodes, successes)

    def reached(self, m: dict[str, Any]) -> bool:
        if self.target is None or m["episodes"] <= 0:
            return False
        self.window.append((int(m["episodes"]), float(m["success_rate"]) * int(m["episodes"])))
        while sum(n for n, _ in self.window) - self.window[0][0] >= TARGET_WINDOW_EPISODES:
            self.window.popleft()
        n_eps = sum(n for n, _ in self.window)
        return n_eps >= TARGET_WINDOW_EPISODES and sum(s for _, s in self.window) / n_eps >= self.target


def progress_line(agent_steps: int, m: dict[str, Any], steps: int, ppo_steps: int, ppo_s: float,
                  wall: float) -> str:
    """One iteration's line. The rate and ETA are PPO's own: ``ppo_steps`` agent steps in ``ppo_s`` seconds of
    this run (the imitation phase left out); ``wall`` is the run's wall time in all. An iteration in which no
    episode ended has no success rate or return: ``succ -``, ``ret -``."""
    rate = ppo_steps / max(ppo_s, 1e-9)
    eta = max(steps - agent_steps, 0) / max(rate, 1e-9)
    frac = min(agent_steps / max(steps, 1), 1.0)
    bar = "#" * int(frac * 20)
    if m["episodes"] and math.isfinite(m["success_rate"]) and math.isfinite(m["mean_return"]):
        figures = f"succ {m['success_rate']:.3f} ret {m['mean_return']:+7.2f}"
    else:
        figures = f"succ {'-':<5} ret {'-':<7}"
    return (f"[{bar:<20}] {agent_steps:>9}/{steps} it {m['iteration']:>4} {figures} ep {m['episodes']:>4} "
            f"{rate:,.0f} ag-st/s {wall:6.0f}s eta {eta:5.0f}s")


def train(cfg: TrainConfig, log: TextIO | None = sys.stderr) -> TrainResult:
    """Train MAPPO as `cfg` says; see the module docstring for the files written."""
    from rl_agents.mappo.backends import make_collector
    from rl_agents.mappo.trainer import MAPPOTrainer

    plan = plan_run(cfg)
    plan.out_dir.mkdir(parents=True, exist_ok=True)
    meta = probe_meta(plan)
    trainer = MAPPOTrainer(make_collector(cfg.backend, plan.factory, plan.config), plan.config)
    wall_before = 0.0
    if cfg.resume is not None:
        trainer.load(cfg.resume)
        wall_before = float((plan.prior.wall_time_s if plan.prior else None) or 0.0)
    metrics = MetricsLog(plan.out_dir, cfg.resume is not None, [dict(m) for m in trainer.metrics])
    window = SuccessWindow(cfg.target_success)
    t_start, steps_start = time.perf_counter(), trainer.agent_steps
    title = f"{plan.task} ({plan.n_agents} agent{'s' if plan.n_agents > 1 else ''}), seed {cfg.seed}"

    def meta_now() -> dict[str, Any]:
        return meta.replace(train_command=cfg.command, seed=int(cfg.seed), agent_steps=int(trainer.agent_steps),
                            wall_time_s=wall_before + time.perf_counter() - t_start,
                            workers=cfg.backend.workers, envs=plan.envs_per_worker * cfg.backend.workers).to_dict()

    def on_iteration(m: dict[str, Any]) -> bool:
        wall = wall_before + time.perf_counter() - t_start
        metrics.add({**m, "wall_time_s": wall})
        if log is not None:
            line = progress_line(trainer.agent_steps, m, cfg.steps, trainer.agent_steps - steps_start,
                                 time.perf_counter() - t_ppo, wall)
            print(line, file=log, flush=True)
        if cfg.checkpoint_every and m["iteration"] % cfg.checkpoint_every == 0:
            trainer.save(plan.out_dir / "checkpoint.pt", extra=meta_now())
            plot_learning_curve(metrics.rows, plan.out_dir / "learning_curve.png", title)
        out_of_time = cfg.max_wall_s is not None and time.perf_counter() - t_start >= cfg.max_wall_s
        return window.reached(m) or out_of_time

    if plan.config.imitation_steps > 0 and cfg.resume is None:
        meta = meta.replace(imitation=_imitate(trainer, plan.factory, plan.config, cfg.seed, log))
    t_ppo = time.perf_counter()   # PPO's rate and ETA are measured from here
    try:
        trainer.train(int(cfg.steps), callback=on_iteration)
    finally:
        metrics.close()
        trainer.close()
    t_end = time.perf_counter()
    wall = wall_before + t_end - t_start
    final = plan.out_dir / "final.pt"
    trainer.save(final, extra=meta_now())
    trainer.save(plan.out_dir / "checkpoint.pt", extra=meta_now())
    plot_learning_curve(metrics.rows, plan.out_dir / "learning_curve.png", title)
    done = trainer.agent_steps - steps_start
    last = [r["success_rate"] for r in metrics.rows[-5:] if r.get("episodes")]
    return TrainResult(plan.out_dir, final, trainer.agent_steps, wall, done / max(t_end - t_ppo, 1e-9),
                       float(sum(last) / len(last)) if last else math.nan, metrics.rows, meta.imitation)


def train_task(task: str, *, log: TextIO | None = sys.stderr, workers: int = 1, **fields: Any) -> TrainResult:
    """`train` with the `TrainConfig` fields as keywords (``workers``: local processes)."""
    fields.setdefault("backend", RolloutBackend(workers=workers))
    for name in ("out", "resume"):
        if fields.get(name) is not None:
            fields[name] = Path(fields[name])
    return train(TrainConfig(task, **fields), log)


def _imitate(trainer: Any, factory: Callable[[], Any], config: MAPPOConfig, seed: int,
             log: TextIO | None) -> dict[str, Any]:
    """DAgger warm start of the trainer's actor in an env of its own (`rl_agents.imitation`)."""
    from rl_agents.imitation import dagger
    env = factory()
    try:
        return dagger(trainer.actor, env, config.imitation_steps, rounds=config.imitation_rounds, seed=seed, log=log)
    finally:
        env.close()


