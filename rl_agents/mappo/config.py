"""MAPPO hyper-parameters (defaults after Yu et al. 2022 / marlbenchmark on-policy)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from rl_agents.errors import OptionError

SCHEDULES = ("linear", "constant")
CRITICS = ("central", "pooled")


@dataclass
class MAPPOConfig:
    """Everything the trainer needs besides the env. Step counts are *agent* steps (env steps x agents)."""

    lr_actor: float = 5e-4
    lr_critic: float = 5e-4
    lr_schedule: str = "linear"  # "linear" anneals to 0 at total_steps, "constant" keeps it
    adam_eps: float = 1e-5
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    epochs: int = 5
    num_minibatches: int = 4
    rollout_steps: int = 128  # per env, per iteration
    ent_coef_start: float = 0.005
    ent_coef_end: float = 0.0
    ent_schedule: str = "linear"  # "constant" keeps ent_coef_start
    max_grad_norm: float = 0.5
    hidden_sizes: tuple[int, ...] = (64, 64)
    critic_hidden_sizes: tuple[int, ...] | None = None  # None: same as hidden_sizes
    layer_norm: bool = False
    critic: str = "central"  # "central": MLP on the global state; "pooled": size-independent deep-sets critic
    log_std_init: float = -0.5
    value_norm: bool = True
    value_norm_beta: float = 0.99999
    adv_norm: bool = True
    huber_delta: float | None = 10.0  # None: plain MSE value loss
    target_kl: float | None = None  # stop the epochs of an iteration early once approx_kl exceeds it
    total_steps: int = 0  # schedule horizon in agent steps; 0: the target passed to train()
    critic_warmup_iterations: int = 0  # first iterations update only the critic (e.g. after a warm start)
    imitation_steps: int = 0  # `swarm train`: agent steps of DAgger from the scripted baseline before PPO
    imitation_rounds: int = 4  # DAgger rounds those steps are split into (rl_agents.imitation)
    seed: int = 0
    torch_threads: int = 1
    # Ray backend: a rollout worker whose batch takes longer is killed and replaced, its batch dropped
    # (RLlib's sample_timeout_s, also 60 s); None waits for ever. The local backend ignores it.
    worker_timeout_s: float | None = 60.0
    extra: dict[str, Any] = field(default_factory=dict)  # free-form task settings, carried in checkpoints

    def __post_init__(self) -> None:
        self.hidden_sizes = tuple(int(h) for h in self.hidden_sizes)
        if self.critic_hidden_sizes is not None:
            self.critic_hidden_sizes = tuple(int(h) for h in self.critic_hidden_sizes)
        for name in ("lr_schedule", "ent_schedule"):
            if getattr(self, name) not in SCHEDULES:
                raise OptionError(f"{name} must be one of {SCHEDULES}, got {getattr(self, name)!r}")
        if self.critic not in CRITICS:
            raise OptionError(f"critic must be one of {CRITICS}, got {self.critic!r}")
        if self.rollout_steps < 1 or self.epochs < 1 or self.num_minibatches < 1:
            raise OptionError("rollout_steps, epochs and num_minibatches must be >= 1")
        if self.imitation_steps < 0 or self.imitation_rounds < 1 or self.critic_warmup_iterations < 0:
            raise OptionError("imitation_steps and critic_warmup_iterations must be >= 0, imitation_rounds >= 1")
        if not 0.0 < self.clip < 1.0:
            raise OptionError(f"clip must be in (0, 1), got {self.clip}")
        if self.worker_timeout_s is not None:
            try:
                timeout = float(self.worker_timeout_s)
            except (TypeError, ValueError):
                timeout = math.nan
            if not timeout > 0:
                raise OptionError(f"worker_timeout_s must be a number of seconds > 0, or None to wait for ever; "
                                 f"got {self.worker_timeout_s!r}")
            self.worker_timeout_s = None if math.isinf(timeout) else timeout

    @property
    def critic_hidden(self) -> tuple[int, ...]:
        """Hidden sizes of the critic."""
        return self.hidden_sizes if self.critic_hidden_sizes is None else self.critic_hidden_sizes

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python dict (tuples kept), safe for torch.save(weights_only) and JSON."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MAPPOConfig:
        """Inverse of to_dict; unknown keys are an error."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise OptionError(f"unknown MAPPOConfig keys: {sorted(unknown)}")
        return cls(**data)
