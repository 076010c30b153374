"""PPO losses with death masking."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from .networks import Actor


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of x over entries where mask is set; 0 (with zero gradient) when the mask is empty."""
    m = mask.to(x.dtype)
    return (x * m).sum() / m.sum().clamp(min=1.0)


def actor_loss(
    actor: Actor,
    obs: torch.Tensor,
    actions: torch.Tensor,
    old_log_probs: torch.Tensor,
    advantages: torch.Tensor,
    alive: torch.Tensor,
    clip: float,
    ent_coef: float,
) -> tuple[torch.Tensor, dict[str, float]]:
    """Clipped surrogate minus entropy bonus, averaged over alive agents only.

    Shapes: obs [..., obs_dim], actions [..., act_dim], the rest [...]. Dead agents contribute nothing.
    Returns (loss, stats with policy_loss, entropy, approx_kl, clip_frac).
    """
    log_probs, entropy = actor.evaluate(obs, actions)
    log_ratio = log_probs - old_log_probs
    ratio = log_ratio.exp()
    surrogate = torch.min(ratio * advantages, ratio.clamp(1.0 - clip, 1.0 + clip) * advantages)
    policy_loss = -masked_mean(surrogate, alive)
    entropy_mean = masked_mean(entropy, alive)
    loss = policy_loss - ent_coef * entropy_mean
    with torch.no_grad():
        approx_kl = masked_mean((ratio - 1.0) - log_ratio, alive)
        clip_frac = masked_mean(((ratio - 1.0).abs() > clip).float(), alive)
    stats = {
        "policy_loss": float(policy_loss.detach()),
        "entropy": float(entropy_mean.detach()),
        "approx_kl": float(approx_kl),
        "clip_frac": float(clip_frac),
    }
    return loss, stats


def value_loss(pred: torch.Tensor, target: torch.Tensor, huber_delta: float | None = None) -> torch.Tensor:
    """Mean Huber (or squared, when huber_delta is None) error; all agents, alive or not."""
    if huber_delta is None:
        return 0.5 * F.mse_loss(pred, target)
    return F.huber_loss(pred, target, delta=huber_delta)
