"""Shared Gaussian actor and centralised critic."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn
from torch.distributions import Normal

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def _orthogonal(layer: nn.Linear, gain: float) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


def mlp_trunk(in_dim: int, hidden: Sequence[int], layer_norm: bool = False) -> nn.Sequential:
    """Linear [-> LayerNorm] -> tanh per hidden layer, orthogonal init with gain sqrt(2)."""
    layers: list[nn.Module] = []
    width = in_dim
    for h in hidden:
        layers.append(_orthogonal(nn.Linear(width, h), math.sqrt(2.0)))
        if layer_norm:
            layers.append(nn.LayerNorm(h))
        layers.append(nn.Tanh())
        width = h
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """Per-agent policy with parameters shared across agents: obs[..., obs_dim] -> Normal over actions.

    The log std is a state-independent parameter. Actions are sampled unbounded; the env clips to [-1, 1].
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden_sizes: Sequence[int] = (64, 64),
        layer_norm: bool = False,
        log_std_init: float = -0.5,
    ) -> None:
        super().__init__()
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.trunk = mlp_trunk(obs_dim, hidden_sizes, layer_norm)
        width = hidden_sizes[-1] if len(hidden_sizes) else obs_dim
        self.mean = _orthogonal(nn.Linear(width, act_dim), 0.01)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))

    def distribution(self, obs: torch.Tensor) -> Normal:
        """Action distribution for obs[..., obs_dim] as a torch Normal (for analysis)."""
        mean = self.forward(obs)
        return Normal(mean, self.log_std.exp().expand_as(mean))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic (mean) action."""
        return self.mean(self.trunk(obs))

    def log_prob(self, mean: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Diagonal Gaussian log density of actions, summed over the action axis."""
        z = (actions - mean) * torch.exp(-self.log_std)
        return (-0.5 * z.pow(2) - self.log_std - _HALF_LOG_2PI).sum(-1)

    def entropy(self) -> torch.Tensor:
        """Entropy of the (state-independent) Gaussian, summed over the action axis."""
        return (0.5 + _HALF_LOG_2PI + self.log_std).sum()

    @torch.no_grad()
    def act(
        self, obs: torch.Tensor, deterministic: bool = False, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample (or take the mean) action; returns (actions[..., act_dim], log_prob[...])."""
        mean = self.forward(obs)
        if deterministic:
            actions = mean
        else:
            noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
            actions = mean + self.log_std.exp() * noise
        return actions, self.log_prob(mean, actions)

    def evaluate(self, obs: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(log_prob[...], entropy[...]) of given actions, with gradients."""
        log_prob = self.log_prob(self.forward(obs), actions)
        return log_prob, self.entropy().expand_as(log_prob)


class Critic(nn.Module):
    """Centralised value: global state[..., state_dim] -> one value per agent [..., num_agents].

    One head per agent lets agents have their own rewards; with a shared team reward the heads agree.
    """

    def __init__(
        self,
        state_dim: int,
        num_agents: int,
        hidden_sizes: Sequence[int] = (64, 64),
        layer_norm: bool = False,
    ) -> None:
        super().__init__()
        self.state_dim, self.num_agents = int(state_dim), int(num_agents)
        self.trunk = mlp_trunk(state_dim, hidden_sizes, layer_norm)
        width = hidden_sizes[-1] if len(hidden_sizes) else state_dim
        self.head = _orthogonal(nn.Linear(width, num_agents), 1.0)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        """Values [..., num_agents] (in normalised units when the trainer uses value normalisation)."""
        return self.head(self.trunk(state))
