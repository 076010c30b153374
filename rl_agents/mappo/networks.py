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


class PooledCritic(nn.Module):
    """Size-independent centralised value (deep sets): per-agent rows of the state -> one value per agent.

    The state is ``A`` rows of ``row_dim`` (an agent's observation, then its alive flag) followed by one shared
    scalar (the elapsed fraction of the episode), so ``A`` is read off the state's size and one critic serves
    any swarm size. Agent i's value is ``head([phi(row_i), mean over live j of phi(row_j), frac])``: its own
    view plus a permutation-invariant summary of the whole team.
    """

    def __init__(self, row_dim: int, hidden_sizes: Sequence[int] = (64, 64), layer_norm: bool = False) -> None:
        super().__init__()
        self.row_dim = int(row_dim)
        self.phi = mlp_trunk(row_dim, hidden_sizes, layer_norm)
        width = hidden_sizes[-1] if len(hidden_sizes) else row_dim
        self.rho = mlp_trunk(2 * width + 1, hidden_sizes[-1:], layer_norm)
        self.head = _orthogonal(nn.Linear(hidden_sizes[-1] if len(hidden_sizes) else 2 * width + 1, 1), 1.0)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        """Values [..., A] for state [..., A * row_dim + 1]."""
        n_rows = (state.shape[-1] - 1) // self.row_dim
        if n_rows * self.row_dim + 1 != state.shape[-1]:
            raise ValueError(f"state size {state.shape[-1]} is not A x {self.row_dim} + 1")
        rows = state[..., :-1].reshape(state.shape[:-1] + (n_rows, self.row_dim))
        frac = state[..., -1:]
        mask = rows[..., -1:]                                     # the alive flag
        h = self.phi(rows)
        pooled = (h * mask).sum(-2) / mask.sum(-2).clamp(min=1.0)
        z = torch.cat([h, pooled.unsqueeze(-2).expand_as(h), frac.unsqueeze(-2).expand(h.shape[:-1] + (1,))], -1)
        return self.head(self.rho(z)).squeeze(-1)
