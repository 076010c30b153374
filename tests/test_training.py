"""`swarm train` / `swarm eval`: files written, resume, spec refusal, bad names, shipped policies."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch

from rl_agents.evaluation import checkpoint_options, evaluate_checkpoint
from rl_agents.mappo.config import MAPPOConfig
from rl_agents.mappo.trainer import load_checkpoint
from rl_agents.policy import PolicyError, PolicyMeta, load_policy
from rl_agents.registry import TASKS, make_options, make_vec_env
from rl_agents.training import config_names
from swarm_cli.main import main

POLICIES = Path(__file__).resolve().parents[1] / "rl_agents" / "policies"
TINY = ["--workers", "1", "--envs", "8", "--option", "rollout_steps=16", "--option", "physics_hz=120",
        "--checkpoint-every", "2", "--quiet"]

# shipped policy -> (task, options, episodes, minimum success rate on fresh seeds); the README has the
# figures over 500 episodes, these thresholds leave a margin for a small sample
SHIPPED = {
    "goto.pt": ("goto", {}, 16, 0.9),
    "goto_motor.pt": ("goto", {}, 16, 0.85),
    "swap_4.pt": ("swap", {"n_agents": 4}, 16, 0.85),
    "swap_8.pt": ("swap", {"n_agents": 8}, 8, 0.85),
    "source_seek.pt": ("source_seek", {}, 16, 0.9),
    "source_seek_ppo.pt": ("source_seek", {}, 16, 0.8),
    "formation_4.pt": ("formation", {"n_agents": 4}, 16, 0.85),
    "moving_target.pt": ("moving_target", {}, 16, 0.8),
    "follow_leader.pt": ("follow_leader", {}, 16, 0.8),
    "obstacle_pair.pt": ("obstacle_pair", {}, 16, 0.75),
    "waypoints.pt": ("waypoints", {}, 16, 0.7),
}
# tasks whose shipped policy touches an obstacle in some episodes (README: 1-11 % of them); the rest must not
CONTACTS_ALLOWED = ("source_seek", "follow_leader", "obstacle_pair")


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("train") / "goto"
    assert main(["train", "goto", "--steps", "256", "--seed", "3", "--out", str(out), *TINY]) == 0
    return out


def test_train_writes_checkpoint_csv_png(tiny_run: Path) -> None:
    for name in ("final.pt", "checkpoint.pt", "metrics.csv", "learning_curve.png"):
        assert (tiny_run / name).is_file(), name
    rows = list(csv.DictReader((tiny_run / "metrics.csv").open()))
    assert len(rows) == 2 and int(rows[-1]["agent_steps"]) == 256
    ckpt = load_checkpoint(tiny_run / "final.pt")
    extra = ckpt["extra"]
    assert ckpt["config"]["rollout_steps"] == 16 and ckpt["config"]["seed"] == 3
    assert extra["task"] == "goto" and extra["seed"] == 3 and extra["agent_steps"] == 256
    assert extra["train_command"].startswith("swarm train goto") and extra["wall_time_s"] > 0
    assert extra["obs_spec"] and extra["task_options"]["physics_hz"] == 120.0
    assert len(ckpt["metrics"]) == 2


def test_train_resumes(tiny_run: Path) -> None:
    out = tiny_run.parent / "resumed"
    assert main(["train", "goto", "--steps", "384", "--seed", "3", "--out", str(out), "--resume",
                 str(tiny_run / "final.pt"), *TINY]) == 0
    ckpt = load_checkpoint(out / "final.pt")
    assert ckpt["agent_steps"] == 384 and ckpt["iteration"] == 3 and len(ckpt["metrics"]) == 3
    assert ckpt["config"]["rollout_steps"] == 16


def test_eval_writes_json_and_refuses_spec_mismatch(tiny_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tiny_run.parent / "eval.json"
    assert main(["eval", "goto", "--checkpoint", str(tiny_run / "final.pt"), "--episodes", "4", "--seed", "9",
                 "--envs", "4", "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert {"policy", "baseline"} <= set(report) and report["policy"]["episodes"] == 4
    assert "success rate" in capsys.readouterr().out
    # attitude-level goto observes the attitude too: refused, naming both layouts
    with pytest.raises(PolicyError, match=r"observation spec mismatch: .*final\.pt has .* task has "):
        evaluate_checkpoint("goto", tiny_run / "final.pt", episodes=1, options={"action_level": "attitude"})
    assert main(["eval", "goto", "--checkpoint", str(tiny_run / "final.pt"), "--episodes", "1",
                 "--option", "action_level=attitude"]) == 2
    err = capsys.readouterr().err
    assert "observation spec mismatch" in err and "task has" in err and len(err.strip().splitlines()) == 1
    assert main(["eval", "swap", "--checkpoint", str(tiny_run / "final.pt"), "--episodes", "1"]) == 2
    assert "trained for task 'goto'" in capsys.readouterr().err


def test_bad_task_and_option_list_valid_ones(tiny_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "nope", "--steps", "10"]) == 2
    err = capsys.readouterr().err
    assert "unknown task 'nope'" in err and "swap" in err and "goto" in err and len(err.strip().splitlines()) == 1
    assert main(["train", "swap", "--steps", "10", "--option", "bogus=1"]) == 2
    err = capsys.readouterr().err
    assert "bogus" in err and "n_agents" in err and "lr_actor" in err
    assert main(["eval", "goto", "--checkpoint", str(tiny_run / "final.pt"), "--option", "bogus=1"]) == 2
    assert "valid options" in capsys.readouterr().err
    assert main(["train", "swap", "--option", "no_equals_sign"]) == 2
    assert "key=value" in capsys.readouterr().err
    # values are checked against the option's type, and the error names the option
    assert main(["train", "swap", "--steps", "10", "--option", "physics_hz=fast"]) == 2
    err = capsys.readouterr().err
    assert "option physics_hz must be a number, got 'fast'" in err and len(err.strip().splitlines()) == 1
    assert main(["train", "swap", "--steps", "10", "--option", "hidden_sizes=(64,x)"]) == 2
    assert "option hidden_sizes must be a tuple" in capsys.readouterr().err
    assert main(["eval", "goto", "--checkpoint", str(tiny_run / "final.pt"), "--option", "random_yaw=maybe"]) == 2
    assert "option random_yaw must be true or false, got 'maybe'" in capsys.readouterr().err


def test_every_task_preset_names_real_options() -> None:
    for name, cls in TASKS.items():
        make_options(cls, **cls.preset.task)                             # typed: a bad name or value raises
        assert set(cls.preset.config) <= set(config_names()), name
        MAPPOConfig(**cls.preset.config)
    assert TASKS["swap"].preset.task["proximity_penalty"] == 1.0 and TASKS["hover"].preset == TASKS["hover"].preset
    assert not TASKS["hover"].preset.task and TASKS["goto"].preset.task == {"physics_hz": 120.0}


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_metadata_reads_typed_and_writes_back_unchanged(name: str) -> None:
    extra = load_checkpoint(POLICIES / name)["extra"]
    meta = PolicyMeta.from_dict(extra, what=name)
    assert meta.task == SHIPPED[name][0] and isinstance(meta.policy_hz, float) and meta.dims in (2, 3)
    assert meta.to_dict() == extra                                   # nothing lost, nothing renamed
    assert meta.options().n_agents == extra["task_options"]["n_agents"]
    with pytest.raises(PolicyError, match="no flyable policy metadata"):
        PolicyMeta.from_dict({**extra, "policy_format": 0}, what=name)
    with pytest.raises(PolicyError, match="lacks act_dim"):
        PolicyMeta.from_dict({k: v for k, v in extra.items() if k != "act_dim"}, what=name)


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_policy_flies(name: str) -> None:
    task, options, episodes, minimum = SHIPPED[name]
    path = POLICIES / name
    assert path.is_file(), f"{path} missing"
    env = make_vec_env(task, num_envs=1, **{**checkpoint_options(path), **options})
    try:
        policy = load_policy(path, task, env.obs_spec, env.act_dim)
    finally:
        env.close()
    assert path.stat().st_size < 2_000_000
    torch.set_num_threads(1)
    report = evaluate_checkpoint(task, path, episodes=episodes, seed=424_242, options=options, baseline=False)
    assert report["policy"]["success_rate"] >= minimum, report["policy"]
    assert report["policy"]["collisions"] == 0 or task in CONTACTS_ALLOWED
    assert policy.meta.train_command.startswith(f"swarm train {task}")


def test_target_success_waits_for_a_window_of_episodes(tmp_path: Path) -> None:
    from rl_agents.training import TARGET_WINDOW_EPISODES, train_task
    result = train_task("goto", steps=200_000, seed=5, envs=8, out=tmp_path / "t", target_success=0.0, log=None,
                        options={"rollout_steps": 16, "physics_hz": 120, "episode_s": 1.0}, checkpoint_every=0)
    episodes = [int(r["episodes"]) for r in result.metrics]
    assert result.agent_steps < 200_000                       # it stopped early ...
    assert sum(episodes) >= TARGET_WINDOW_EPISODES            # ... but only once 100 episodes had been judged
    assert sum(episodes[:-1]) < TARGET_WINDOW_EPISODES


def test_imitation_warm_start_copies_the_baseline_before_ppo(tmp_path: Path) -> None:
    from rl_agents.baselines import scripted_policy
    from rl_agents.training import train_task
    options = {"rollout_steps": 16, "physics_hz": 120, "imitation_steps": 6_000, "imitation_rounds": 2,
               "critic_warmup_iterations": 1, "lr_actor": 1e-9}
    result = train_task("goto", steps=128, seed=2, envs=8, out=tmp_path / "bc", log=None, options=options,
                        checkpoint_every=0)
    ckpt = load_checkpoint(result.checkpoint)
    imitation = ckpt["extra"]["imitation"]
    assert [r["driver"] for r in imitation["rounds"]] == ["expert", "student"]
    assert imitation["agent_steps"] >= 6_000 and imitation["samples"] > 5_000
    assert imitation["rounds"][-1]["mse"] < 0.05
    assert result.agent_steps == 128                     # PPO's own count; the imitation steps are apart
    # the warm-started actor acts like the baseline on observations it has never seen
    env = make_vec_env("goto", num_envs=8, seed=99, **checkpoint_options(result.checkpoint))
    try:
        obs, _, _ = env.reset(99)
        expert = scripted_policy(env.core)(obs)
        policy = load_policy(result.checkpoint, "goto", env.obs_spec, env.act_dim)
        with torch.no_grad():
            student = policy.actor(torch.from_numpy(obs.astype("float32"))).numpy()
    finally:
        env.close()
    assert float(((student.clip(-1, 1) - expert) ** 2).mean()) < 0.05


def test_train_cli_reports_an_imitation_only_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "bc_only"
    assert main(["train", "goto", "--steps", "0", "--seed", "1", "--out", str(out), "--option", "imitation_steps=2000",
                 "--option", "imitation_rounds=1", *TINY]) == 0
    text = capsys.readouterr().out
    assert "imitation: 2,000 agent steps of DAgger" in text and "expert flew" in text
    assert "training success" not in text                  # no PPO episode was played
    assert load_checkpoint(out / "final.pt")["extra"]["agent_steps"] == 0


# ---- issue 33.3: progress and curve on iterations with no finished episode; the PPO rate; TensorBoard ----------
def _blue_pixels(png: Path) -> int:
    """Pixels of matplotlib's first line colour (C0, #1f77b4) in a PNG: the curves' own ink."""
    import matplotlib.image
    import numpy as np
    img = matplotlib.image.imread(str(png))[..., :3]
    return int((np.abs(img - np.array([0x1F, 0x77, 0xB4]) / 255.0).max(axis=-1) < 0.08).sum())


def test_iterations_without_episodes_print_no_nan_and_the_curve_plots_the_others(tmp_path: Path) -> None:
    import io
    import math

    from rl_agents.training import train_task
    log = io.StringIO()
    # episodes of 3 s and rollouts of 16 steps: some iterations end no episode
    result = train_task("swap", agents=2, steps=8 * 2 * 16 * 6, seed=4, envs=8, out=tmp_path / "s", log=log,
                        options={"rollout_steps": 16, "physics_hz": 120, "episode_s": 3.0}, checkpoint_every=0)
    episodes = [int(r["episodes"]) for r in result.metrics]
    assert 0 in episodes and any(episodes)                  # both kinds of iteration happened
    lines = log.getvalue().splitlines()
    progress = [ln for ln in lines if " it " in ln]
    assert len(progress) == len(episodes)
    for line, n in zip(progress, episodes, strict=True):
        assert "nan" not in line, line
        assert ("succ -" in line) == (n == 0), line
    assert math.isfinite(result.final_success_rate)
    assert _blue_pixels(tmp_path / "s" / "learning_curve.png") > 50   # the iterations with episodes are drawn


def test_the_curve_draws_points_between_iterations_without_episodes(tmp_path: Path) -> None:
    from rl_agents.training import plot_learning_curve
    nan = float("nan")
    rows = [{"agent_steps": 100 * i, "episodes": i % 2, "success_rate": 0.5 if i % 2 else nan,
             "mean_return": 1.0 * i if i % 2 else nan} for i in range(1, 9)]
    plot_learning_curve(rows, tmp_path / "c.png", "t")
    assert _blue_pixels(tmp_path / "c.png") > 50
    empty = [{"agent_steps": 100, "episodes": 0, "success_rate": nan, "mean_return": nan}]
    plot_learning_curve(empty, tmp_path / "e.png", "t")      # nothing to draw: a PNG all the same, no error
    assert (tmp_path / "e.png").is_file()


def test_ppo_rate_and_eta_leave_out_the_imitation_phase(tmp_path: Path) -> None:
    import io
    import re

    from rl_agents.training import train_task
    log = io.StringIO()
    options = {"rollout_steps": 16, "physics_hz": 120, "imitation_steps": 2_000, "imitation_rounds": 1}
    result = train_task("goto", steps=256, seed=2, envs=8, out=tmp_path / "bc", log=log, options=options,
                        checkpoint_every=0)
    im_s = float(result.imitation["wall_time_s"])
    assert im_s > 0.2
    ppo_s = result.agent_steps / result.agent_steps_per_s       # the time the rate is measured over
    assert ppo_s <= result.wall_time_s - im_s + 1e-6, (ppo_s, result.wall_time_s, im_s)
    first = next(ln for ln in log.getvalue().splitlines() if " it " in ln)
    rate = float(re.search(r"([\d,]+) ag-st/s", first).group(1).replace(",", ""))
    # iteration 1: 128 agent steps; counted over the imitation's time too, the rate would be below 128 / im_s
    assert rate > 128 / im_s, first


def test_no_tensorboard_note_unless_tensorboard_is_installed(tiny_run: Path) -> None:
    import importlib.util
    installed = importlib.util.find_spec("tensorboard") is not None
    assert (tiny_run / "tb").is_dir() == installed
    assert not (tiny_run / "tensorboard_unavailable.txt").exists()
