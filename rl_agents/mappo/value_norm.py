"""Running mean/std normaliser for value targets (MAPPO's ValueNorm, a PopArt without output rescaling)."""

from __future__ import annotations

import torch
from torch import nn


class ValueNorm(nn.Module):
    """Debiased exponential running mean and mean-square of the returns.

    The critic regresses ``normalize(returns)``; its outputs are mapped back with ``denormalize``.
    With ``beta`` close to 1 (default 0.99999, per batch) this is nearly the mean over all batches seen.
    """

    running_mean: torch.Tensor          # (buffers, registered in __init__)
    running_mean_sq: torch.Tensor
    debias: torch.Tensor

    def __init__(self, beta: float = 0.99999, epsilon: float = 1e-5, var_floor: float = 1e-2) -> None:
        super().__init__()
        self.beta, self.epsilon, self.var_floor = float(beta), float(epsilon), float(var_floor)
        self.register_buffer("running_mean", torch.zeros((), dtype=torch.float64))
        self.register_buffer("running_mean_sq", torch.zeros((), dtype=torch.float64))
        self.register_buffer("debias", torch.zeros((), dtype=torch.float64))

    def _stats(self) -> tuple[torch.Tensor, torch.Tensor]:
        d = self.debias.clamp(min=self.epsilon)
        mean = self.running_mean / d
        var = (self.running_mean_sq / d - mean**2).clamp(min=self.var_floor)
        return mean, var.sqrt()

    @property
    def mean(self) -> float:
        return float(self._stats()[0])

    @property
    def std(self) -> float:
        return float(self._stats()[1])

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Fold one batch of targets (any shape) into the running statistics."""
        x = x.detach().to(torch.float64).reshape(-1)
        b = self.beta
        self.running_mean.mul_(b).add_(x.mean() * (1.0 - b))
        self.running_mean_sq.mul_(b).add_((x**2).mean() * (1.0 - b))
        self.debias.mul_(b).add_(1.0 - b)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """(x - mean) / std, in x's dtype."""
        mean, std = self._stats()
        return ((x - mean.to(x.dtype)) / std.to(x.dtype)).to(x.dtype)

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        """x * std + mean, in x's dtype."""
        mean, std = self._stats()
        return (x * std.to(x.dtype) + mean.to(x.dtype)).to(x.dtype)
