"""`PolicyMeta`: what a checkpoint says about the policy it holds, typed; and `PolicyError`.

`swarm train` writes it into a checkpoint's ``extra`` as a plain dict (`PolicyMeta.to_dict`, the keys checkpoints
have always carried, so older code reads new checkpoints); `PolicyMeta.from_dict` reads those dicts back, old
checkpoints included. Keys it does not know are kept in ``other`` and written back unchanged.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rl_agents.tasks.base import TaskOptions

POLICY_FORMAT = 1


class PolicyError(ValueError):
    """A checkpoint cannot be used here; the message names the file and the reason."""

    user_error = True      # swarm_cli prints it as one line, exit 2


@dataclass(frozen=True)
class PolicyMeta:
    """How to fly a checkpoint's actor: its task and options, observation and action spec, rate and limits,
    the task's success rule; plus how it was trained."""

    task: str
    task_options: dict[str, Any]          # every task option as trained (policy_hz resolved)
    obs_spec: dict[str, Any]              # `ObservationSpec.to_dict()`
    act_dim: int
    action_level: str                     # velocity | attitude | motor
    policy_hz: float
    dims: int                             # 3, or 2 for fixed-altitude tasks
    max_speed_m_s: float                  # velocity action +-1, per horizontal axis
    max_climb_m_s: float                  # velocity action +-1 on z
    fixed_altitude_m: float | None        # the altitude a 2-D task holds
    goal_radius_m: float                  # success: every agent this close to its goal ...
    hold_s: float                         # ... for this long
    min_separation_m: float               # ... with no two vehicles ever closer than this
    action_spec: dict[str, Any] | None = None        # `SwarmCore.action_spec()` (older checkpoints lack it)
    task_options_given: dict[str, Any] = field(default_factory=dict)   # the options `swarm train` was given
    train_command: str = ""
    seed: int | None = None
    agent_steps: int | None = None
    wall_time_s: float | None = None
    imitation: dict[str, Any] | None = None          # the DAgger warm start's figures, when one ran
    workers: int | None = None                       # rollout workers and env slots in all
    envs: int | None = None
    other: dict[str, Any] = field(default_factory=dict)   # keys this version does not know, kept as they are
    policy_format: int = POLICY_FORMAT

    @classmethod
    def from_dict(cls, data: dict[str, Any], what: str = "checkpoint") -> PolicyMeta:
        """Read a checkpoint's ``extra`` dict; `PolicyError` naming `what` if it is not flyable metadata."""
        if data.get("policy_format") != POLICY_FORMAT:
            raise PolicyError(f"{what}: checkpoint has no flyable policy metadata (policy_format "
                              f"{data.get('policy_format')!r}, expected {POLICY_FORMAT})")
        names = {f.name for f in dataclasses.fields(cls)} - {"other"}
        required = [f.name for f in dataclasses.fields(cls)
                    if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
        missing = [k for k in required if k not in data]
        if missing:
            raise PolicyError(f"{what}: policy metadata lacks {', '.join(missing)}")
        known = {k: v for k, v in data.items() if k in names}
        try:
            return cls(**known, other={k: v for k, v in data.items() if k not in names}).checked()
        except (TypeError, ValueError) as exc:
            raise PolicyError(f"{what}: bad policy metadata ({exc})") from None

    def checked(self) -> PolicyMeta:
        """This metadata with numbers as their types (checkpoints may hold ints for floats); ValueError if not."""
        fix: dict[str, Any] = {}
        for name in ("act_dim", "dims", "policy_format"):
            fix[name] = int(getattr(self, name))
        for name in ("policy_hz", "max_speed_m_s", "max_climb_m_s", "goal_radius_m", "hold_s", "min_separation_m"):
            fix[name] = float(getattr(self, name))
        if self.fixed_altitude_m is not None:
            fix["fixed_altitude_m"] = float(self.fixed_altitude_m)
        if fix["dims"] not in (2, 3):
            raise ValueError(f"dims must be 2 or 3, got {self.dims}")
        return dataclasses.replace(self, **fix)

    def to_dict(self) -> dict[str, Any]:
        """The checkpoint ``extra`` dict (plain Python: safe for ``torch.load(weights_only=True)``)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "other"}
        for name in ("action_spec", "seed", "agent_steps", "wall_time_s", "imitation", "workers", "envs"):
            if out[name] is None:
                del out[name]
        return {**out, **self.other}

    def replace(self, **changes: Any) -> PolicyMeta:
        return dataclasses.replace(self, **changes)

    def options(self, n_agents: int | None = None) -> TaskOptions:
        """The typed task options the policy was trained with (`n_agents` changed when given)."""
        from rl_agents.tasks.catalog import make_options
        values = dict(self.task_options)
        if n_agents is not None:
            values["n_agents"] = int(n_agents)
        return make_options(self.task, **values)
