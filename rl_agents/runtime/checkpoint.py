"""Checkpoint files written by `MAPPOTrainer.save`: read one, and build its deployable actor without an env."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from frames.safe_input import short_repr
from rl_agents.errors import OptionError
from rl_agents.mappo.config import MAPPOConfig
from rl_agents.mappo.networks import Actor, Critic, PooledCritic

CHECKPOINT_FORMAT = "mappo/1"
# What a checkpoint may declare, checked before any network is built from it (a crafted 145 KB file declaring
# hidden sizes of 60,000 used to allocate 14.4 GB first): these policies are MLPs of a few hundred units.
MAX_HIDDEN_SIZE = 4096
MAX_HIDDEN_LAYERS = 16
MAX_DIMS = {"obs_dim": 100_000, "act_dim": 256, "state_dim": 1_000_000, "num_agents": 4096}


class CheckpointError(ValueError):
    """A file is not a readable checkpoint; the one-line message names the file and the reason."""

    user_error = True      # swarm_cli prints it as one line, exit 2


def _first_sentence(exc: BaseException, limit: int = 100) -> str:
    """`Class: first sentence of the message`, on one line (torch's unpickling errors run to paragraphs)."""
    lines = str(exc).strip().splitlines()
    text = lines[0] if lines else ""
    if len(text) > limit and ". " in text:
        text = text[:text.index(". ") + 1]
    text = text if len(text) <= limit else text[:limit - 3] + "..."
    return f"{exc.__class__.__name__}: {text}" if text else exc.__class__.__name__


def load_checkpoint(path: str | Path, weights_only: bool = True) -> dict[str, Any]:
    """Read a checkpoint written by ``MAPPOTrainer.save`` (safe unpickling by default); CheckpointError if the
    file is missing, unreadable or not a checkpoint of this format."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=weights_only)
    except Exception as exc:       # torch raises UnpicklingError, RuntimeError, KeyError, EOFError, ... on bad files
        raise CheckpointError(f"{path}: not a readable checkpoint ({_first_sentence(exc)})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not a {CHECKPOINT_FORMAT} checkpoint")
    check_declared_sizes(ckpt, path)
    return ckpt


def _int_in(value: Any, lo: int, hi: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and lo <= value <= hi


def _hidden_sizes_problem(value: Any) -> str | None:
    if not isinstance(value, (list, tuple)) or not 1 <= len(value) <= MAX_HIDDEN_LAYERS or not all(
            _int_in(h, 1, MAX_HIDDEN_SIZE) for h in value):
        return (f"must be 1..{MAX_HIDDEN_LAYERS} layer sizes, each an integer 1..{MAX_HIDDEN_SIZE}, "
                f"got {short_repr(value)}")
    return None


def _shapes_problem(what: str, declared: torch.nn.Module, stored: Any) -> str | None:
    """Why the tensors `stored` are not the state dict of `declared` (a module on the meta device), or None."""
    if not isinstance(stored, dict):
        return f"{what}: not a state dict, got {short_repr(stored)}"
    want = {k: tuple(v.shape) for k, v in declared.state_dict().items()}
    for key, shape in want.items():
        tensor = stored.get(key)
        if not isinstance(tensor, torch.Tensor):
            return f"{what}.{key}: missing (the config declares a tensor of shape {shape})"
        if tuple(tensor.shape) != shape:
            return f"{what}.{key}: shape {tuple(tensor.shape)}, but the config declares {shape}"
    extra = sorted(str(k) for k in stored if k not in want)
    if extra:
        return f"{what}: unexpected tensor {short_repr(extra[0])} (not in the network the config declares)"
    return None


def check_declared_sizes(ckpt: dict[str, Any], path: str | Path) -> None:
    """The sizes a checkpoint declares (its `dims` and the config's hidden sizes) are within sane limits and
    agree with the shapes of its stored tensors, checked without allocating anything: the declared networks
    are built on torch's meta device. CheckpointError naming the file, the field and the reason."""
    def bad(reason: str) -> CheckpointError:
        return CheckpointError(f"{path}: {reason}")
    config, dims = ckpt.get("config"), ckpt.get("dims")
    if not isinstance(config, dict):
        raise bad(f"config: must be a mapping, got {short_repr(config)}")
    if not isinstance(dims, dict):
        raise bad(f"dims: must be a mapping, got {short_repr(dims)}")
    for key, hi in MAX_DIMS.items():
        if key in dims or key in ("obs_dim", "act_dim"):
            if not _int_in(dims.get(key), 1, hi):
                raise bad(f"dims.{key}: must be an integer 1..{hi}, got {short_repr(dims.get(key))}")
    for key in ("hidden_sizes", "critic_hidden_sizes"):
        if key in config and not (key == "critic_hidden_sizes" and config[key] is None):
            problem = _hidden_sizes_problem(config[key])
            if problem:
                raise bad(f"config.{key}: {problem}")
    try:
        cfg = MAPPOConfig.from_dict(config)
    except (OptionError, TypeError, ValueError) as exc:
        raise bad(f"config: {short_repr(str(exc), 160)}") from None
    with torch.device("meta"):      # shapes only: no memory is allocated
        actor = Actor(dims["obs_dim"], dims["act_dim"], cfg.hidden_sizes, cfg.layer_norm, cfg.log_std_init)
        critic: torch.nn.Module | None = None
        if "critic" in ckpt and cfg.critic == "pooled":
            critic = PooledCritic(dims["obs_dim"] + 1, cfg.critic_hidden, cfg.layer_norm)
        elif "critic" in ckpt and "state_dim" in dims and "num_agents" in dims:
            critic = Critic(dims["state_dim"], dims["num_agents"], cfg.critic_hidden, cfg.layer_norm)
    problem = _shapes_problem("actor", actor, ckpt.get("actor"))
    if problem is None and critic is not None:
        problem = _shapes_problem("critic", critic, ckpt["critic"])
    if problem:
        raise bad(problem)


def actor_from_checkpoint(ckpt: dict[str, Any]) -> Actor:
    """The deployed policy of a loaded checkpoint (eval mode)."""
    cfg = MAPPOConfig.from_dict(ckpt["config"])
    d = ckpt["dims"]
    actor = Actor(d["obs_dim"], d["act_dim"], cfg.hidden_sizes, cfg.layer_norm, cfg.log_std_init)
    actor.load_state_dict(ckpt["actor"])
    return actor.eval()


def load_actor(path: str | Path) -> Actor:
    """Build the deployed policy from a checkpoint, without an env (eval mode)."""
    return actor_from_checkpoint(load_checkpoint(path))
