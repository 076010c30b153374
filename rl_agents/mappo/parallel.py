"""SubprocVecMAEnv: K copies of a VecMAEnv in K worker processes, concatenated along the env axis."""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import traceback
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from .vec_env import VecMAEnv

if TYPE_CHECKING:
    from multiprocessing.context import ForkServerContext, SpawnContext

EnvFactory = Callable[[], VecMAEnv]
_DIMS = ("num_envs", "num_agents", "obs_dim", "state_dim", "act_dim")


def _worker(conn: Connection, factory: EnvFactory) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
    try:
        env = factory()
        if "torch" in sys.modules:
            sys.modules["torch"].set_num_threads(1)
        dims = {k: int(getattr(env, k)) for k in _DIMS}
        conn.send(("ok", dims))
    except Exception:
        conn.send(("error", traceback.format_exc()))
        conn.close()
        return
    while True:
        try:
            cmd, data = conn.recv()
        except (EOFError, KeyboardInterrupt):
            break
        try:
            if cmd == "step":
                conn.send(("ok", env.step(data)))
            elif cmd == "reset":
                conn.send(("ok", env.reset(seed=data)))
            elif cmd == "close":
                close = getattr(env, "close", None)
                if close is not None:
                    close()
                conn.send(("ok", None))
                break
            else:
                conn.send(("error", f"unknown command {cmd!r}"))
        except Exception:
            conn.send(("error", traceback.format_exc()))
    conn.close()


class SubprocVecMAEnv:
    """Runs ``env_factory()`` in each of ``num_workers`` processes (or one process per given factory).

    ``reset(seed)`` resets worker k with ``seed + k``. Results are concatenated along the env axis, so to a
    trainer this is one VecMAEnv with ``sum(num_envs)`` envs. Factories must be picklable (module-level
    functions, classes or ``functools.partial``) because workers start with ``spawn`` or ``forkserver``.
    """

    def __init__(
        self,
        env_factory: EnvFactory | Sequence[EnvFactory],
        num_workers: int = 2,
        context: str = "forkserver",
    ) -> None:
        factories = list(env_factory) if isinstance(env_factory, Sequence) else [env_factory] * num_workers
        if not factories:
            raise ValueError("need at least one env factory")
        if context not in ("spawn", "forkserver"):
            raise ValueError("context must be 'spawn' or 'forkserver' (fork is unsafe with torch threads)")
        ctx = cast("SpawnContext | ForkServerContext", mp.get_context(context))   # (checked just above)
        self._conns: list[Connection] = []
        self._procs: list[Any] = []
        self.closed = False
        for factory in factories:
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, factory), daemon=True)
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)
        dims = [self._recv(c) for c in self._conns]
        first = dims[0]
        for d in dims[1:]:
            for k in ("num_agents", "obs_dim", "state_dim", "act_dim"):
                if d[k] != first[k]:
                    self.close()
                    raise ValueError(f"worker envs disagree on {k}: {d[k]} != {first[k]}")
        self.env_counts = [d["num_envs"] for d in dims]
        self._splits = np.cumsum(self.env_counts)[:-1]
        self.num_envs = int(sum(self.env_counts))
        self.num_agents, self.obs_dim = first["num_agents"], first["obs_dim"]
        self.state_dim, self.act_dim = first["state_dim"], first["act_dim"]

    @property
    def num_workers(self) -> int:
        return len(self._conns)

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reset all workers (worker k with seed + k, or each env's own default when seed is None)."""
        for k, conn in enumerate(self._conns):
            conn.send(("reset", None if seed is None else seed + k))
        parts = [self._recv(c) for c in self._conns]
        obs, state, alive = (np.concatenate([p[i] for p in parts]) for i in range(3))
        return obs, state, alive

    def step(self, actions: np.ndarray) -> tuple[Any, ...]:
        """Scatter actions to the workers, step them concurrently, gather and concatenate."""
        for conn, act in zip(self._conns, np.split(np.asarray(actions), self._splits), strict=True):
            conn.send(("step", act))
        parts = [self._recv(c) for c in self._conns]
        arrays = tuple(np.concatenate([p[i] for p in parts]) for i in range(6))
        infos: list[dict[str, Any]] = [info for p in parts for info in p[6]]
        return (*arrays, infos)

    def close(self) -> None:
        """Stop the workers (idempotent)."""
        if self.closed:
            return
        self.closed = True
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for conn in self._conns:
            try:
                if conn.poll(5.0):
                    conn.recv()
            except (EOFError, OSError):
                pass
            conn.close()
        for proc in self._procs:
            proc.join(timeout=5.0)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=1.0)

    def _recv(self, conn: Connection) -> Any:
        try:
            status, payload = conn.recv()
        except EOFError:
            k = self._conns.index(conn)
            proc = self._procs[k]
            proc.join(timeout=1.0)
            raise RuntimeError(
                f"SubprocVecMAEnv worker {k} died (exit code {proc.exitcode}); see its stderr. With spawn/"
                "forkserver the main script needs an `if __name__ == '__main__':` guard."
            ) from None
        if status != "ok":
            raise RuntimeError(f"SubprocVecMAEnv worker failed:\n{payload}")
        return payload

    def __enter__(self) -> SubprocVecMAEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass
