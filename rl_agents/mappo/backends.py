"""Where rollouts run: `RolloutBackend` (local or Ray, how many workers, which cluster) and the one place that
turns it into the trainer's rollout source, `make_collector`.

``swarm train`` (or any script) adds ``--backend {local,ray} --address ADDR --workers N`` with
`add_backend_arguments` and reads them back with `RolloutBackend.from_args`::

    add_backend_arguments(parser)
    backend = RolloutBackend.from_args(parser.parse_args())
    trainer = MAPPOTrainer(make_collector(backend, env_factory, config), config)

`MAPPOTrainer(factory, config, backend="ray", num_workers=N)` goes through `make_collector` too. Nothing here
imports Ray or torch; asking for the Ray backend without Ray installed raises `RayUnavailableError`.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, cast

from rl_agents.errors import OptionError

from .ray_support import RAY_INSTALL_HINT, RayUnavailableError, ray_available, require_ray

if TYPE_CHECKING:
    from .config import MAPPOConfig
    from .rollout import Collector
    from .vec_env import VecMAEnv

__all__ = ["BACKENDS", "RAY_INSTALL_HINT", "RayUnavailableError", "RolloutBackend", "add_backend_arguments",
           "make_collector", "ray_available", "require_ray"]

BackendKind = Literal["local", "ray"]
BACKENDS: tuple[BackendKind, ...] = ("local", "ray")


@dataclass(frozen=True)
class RolloutBackend:
    """Where rollouts run. ``workers`` env copies, each built by the env factory: local: 1 in-process, N > 1 in
    N subprocesses; ray: N Ray actors, on the cluster at ``address`` (None: ``$RAY_ADDRESS`` or a new local
    instance). Checked on construction: a bad value raises ValueError naming the command-line flag."""

    kind: BackendKind = "local"
    workers: int = 1
    address: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in BACKENDS:
            raise OptionError(f"backend must be one of {', '.join(BACKENDS)}, got {self.kind!r}")
        if self.workers < 1:
            raise OptionError(f"--workers must be >= 1, got {self.workers}")
        if self.kind == "local" and self.address is not None:
            raise OptionError("--address only applies to --backend ray")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> RolloutBackend:
        """The backend of parsed `add_backend_arguments` options."""
        return cls(args.backend, int(args.workers), args.address)


def add_backend_arguments(parser: argparse.ArgumentParser | Any) -> Any:
    """Add ``--backend``, ``--address`` and ``--workers`` to an argparse parser (or argument group)."""
    group = parser.add_argument_group("rollout backend") if hasattr(parser, "add_argument_group") else parser
    group.add_argument(
        "--backend", choices=BACKENDS, default="local",
        help="where rollouts run: 'local' (this machine; default) or 'ray' (Ray actors, needs the [ray] extra)",
    )
    group.add_argument(
        "--address", default=None, metavar="ADDR",
        help="Ray cluster to join (host:port of `ray start --head`, 'auto', or ray://host:10001); "
        "default: $RAY_ADDRESS, else a new local Ray instance. Only with --backend ray",
    )
    group.add_argument(
        "--workers", type=int, default=1, metavar="N",
        help="env copies, each built by the env factory: local: 1 in-process, N>1 in N subprocesses; "
        "ray: N rollout actors (default 1)",
    )
    return group


def make_collector(backend: RolloutBackend, env: VecMAEnv | Callable[[], VecMAEnv],
                   config: MAPPOConfig) -> VecMAEnv | Collector:
    """The trainer's rollout source on `backend`, from an env factory (or, local with one worker, an env).

    Local: the env (``env_factory()``) for one worker, else ``SubprocVecMAEnv(env_factory, workers)``; ray: a
    `RayRolloutPool` of ``workers`` actors. Each worker builds its own ``env_factory()``, so the total number of
    envs is ``workers`` x the factory's ``num_envs`` on both backends. The factory must be picklable for
    workers > 1 or ray (a module-level callable or ``functools.partial``). Pass the result as ``MAPPOTrainer``'s
    first argument; ``trainer.close()`` releases it.
    """
    if not is_factory(env):
        if backend.kind == "local" and backend.workers == 1:
            return cast("VecMAEnv", env)
        what = "backend='ray'" if backend.kind == "ray" else "num_workers > 1"
        raise ValueError(f"{what} needs a picklable env factory, not an env instance")
    factory = cast("Callable[[], VecMAEnv]", env)
    if backend.kind == "local":
        if backend.workers == 1:
            return factory()
        from .parallel import SubprocVecMAEnv
        return SubprocVecMAEnv(factory, backend.workers)
    try:
        require_ray()
    except RayUnavailableError as exc:
        raise RayUnavailableError(f"--backend ray needs Ray, which is not installed; {RAY_INSTALL_HINT}") from exc
    from .ray_backend import RayRolloutPool
    return RayRolloutPool(factory, backend.workers, address=backend.address, seed=config.seed, config=config)


def is_factory(obj: Any) -> bool:
    """True for an env factory (a class or a callable without ``step``), False for an env."""
    return isinstance(obj, type) or not hasattr(obj, "step")
