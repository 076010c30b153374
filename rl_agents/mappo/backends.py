"""Rollout backends for the command line: ``--backend {local,ray} --address ADDR --workers N``.

``swarm train`` (or any script) adds the options with `add_backend_arguments` and turns the parsed args into
what `MAPPOTrainer` takes as its first argument with `make_collector`::

    add_backend_arguments(parser)
    args = parser.parse_args()
    trainer = MAPPOTrainer(make_collector(args, env_factory, config), config)

Nothing here imports Ray; asking for ``--backend ray`` without it installed raises `RayUnavailableError`.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from types import ModuleType
from typing import Any

from rl_agents.errors import OptionError

from .config import MAPPOConfig
from .parallel import SubprocVecMAEnv
from .rollout import Collector
from .vec_env import VecMAEnv

BACKENDS = ("local", "ray")
RAY_INSTALL_HINT = "install the extra: pip install '.[ray]' (or pip install 'ray>=2.9,<3')"


class RayUnavailableError(ImportError):
    """The Ray backend was asked for but Ray is not installed."""

    user_error = True      # swarm_cli prints it as one line, exit 2


def require_ray() -> ModuleType:
    """Import and return ``ray``, or raise `RayUnavailableError` saying how to install it."""
    try:
        import ray
    except ImportError as exc:
        raise RayUnavailableError(f"the Ray backend needs Ray, which is not installed; {RAY_INSTALL_HINT}") from exc
    return ray


def ray_available() -> bool:
    """True when ``import ray`` works."""
    try:
        require_ray()
    except RayUnavailableError:
        return False
    return True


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


def make_collector(
    args: argparse.Namespace, env_factory: Callable[[], VecMAEnv], config: MAPPOConfig
) -> VecMAEnv | Collector:
    """The trainer's rollout source for parsed `add_backend_arguments` options.

    Local: ``env_factory()`` (workers <= 1) or ``SubprocVecMAEnv(env_factory, workers)``; ray: a
    `RayRolloutPool` of ``workers`` actors. Each worker builds its own ``env_factory()``, so the total number
    of envs is ``workers`` x the factory's ``num_envs`` on both backends. The factory must be picklable for
    workers > 1 or ray (a module-level callable or ``functools.partial``). Pass the result as
    ``MAPPOTrainer``'s first argument; ``trainer.close()`` releases it.
    """
    backend = getattr(args, "backend", "local")
    address = getattr(args, "address", None)
    workers = int(getattr(args, "workers", 1))
    if backend not in BACKENDS:
        raise OptionError(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    if backend == "local":
        if address is not None:
            raise ValueError("--address only applies to --backend ray")
        return SubprocVecMAEnv(env_factory, workers) if workers > 1 else env_factory()
    try:
        require_ray()
    except RayUnavailableError as exc:
        raise RayUnavailableError(f"--backend ray needs Ray, which is not installed; {RAY_INSTALL_HINT}") from exc
    from .ray_backend import RayRolloutPool

    return RayRolloutPool(env_factory, workers, address=address, seed=config.seed, config=config)
