"""Checkpoint files written by `MAPPOTrainer.save`: read one, and build its deployable actor without an env."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from rl_agents.mappo.config import MAPPOConfig
from rl_agents.mappo.networks import Actor

CHECKPOINT_FORMAT = "mappo/1"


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
    return ckpt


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
