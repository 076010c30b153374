"""What a starting sim says while it starts: numba compiles reported as they happen, and PyBullet imported quietly.

A fresh clone compiles every numba kernel on its first run (tens of seconds, minutes on a busy machine); later
runs load them from numba's cache (`__pycache__/*.nbi`, `*.nbc` next to each source file). `make` warms that
cache once (`python -m swarm_cli.warmup`), so this reporter normally stays silent; after an edit of a kernel's
file it says what is going on, and keeps saying it, so that whoever waits for the sim (swarm_cli.processes) knows
it is alive:

    swarm sim: compiling numba kernels, first run only (cached for the next runs)
    swarm sim: still compiling numba kernels (4 done, 15 s)
    swarm sim: compiled 12 numba kernels in 26.1 s

Only numba itself is imported here (lazily), so both `swarm sim` and `swarm_testing` may use it.
"""

from __future__ import annotations

import ctypes
import os
import sys
import threading
import time
from collections.abc import Callable
from types import TracebackType

COMPILING = "compiling numba kernels, first run only (cached for the next runs)"
STILL_COMPILING = "still compiling numba kernels"     # followed by " (N done, T s)"
PROGRESS_EVERY_S = 10.0


class CompileReporter:
    """While active (a context manager), every numba compile (a cache miss, never a cache load) is counted; the
    first prints `prefix: COMPILING`, then every `every_s` of wall time while compiles go on a progress line, and
    at the end one line with the count and the time. `last_activity` (time.monotonic()) is the latest compile
    start or end: a waiter can tell a compiling sim from a stuck one."""

    def __init__(self, emit: Callable[[str], None] | None = None, prefix: str = "swarm sim",
                 every_s: float = PROGRESS_EVERY_S) -> None:
        self.emit = emit
        self.prefix = prefix
        self.every_s = every_s
        self.started = 0                 # compiles started
        self.done = 0                    # compiles finished
        self.first_start: float | None = None      # of the compiles not reported yet
        self._reported = 0
        self.last_activity = time.monotonic()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._listener: object | None = None

    @property
    def compiling(self) -> bool:
        return self.started > self.done

    def _say(self, text: str) -> None:
        if self.emit is not None:
            self.emit(f"{self.prefix}: {text}")

    def _on_start(self) -> None:
        with self._lock:
            self.started += 1
            self.last_activity = time.monotonic()
            first = self.first_start is None
            if first:
                self.first_start = self.last_activity
        if first:
            self._say(COMPILING)

    def _on_end(self) -> None:
        with self._lock:
            self.done += 1
            self.last_activity = time.monotonic()

    def _progress(self) -> None:
        while not self._stop.wait(self.every_s):
            if self.compiling and self.first_start is not None:
                self._say(f"{STILL_COMPILING} ({self.done} done, {time.monotonic() - self.first_start:.0f} s)")

    def __enter__(self) -> CompileReporter:
        from numba.core import event

        reporter = self

        class _Listener(event.Listener):
            def on_start(self, ev: event.Event) -> None:
                reporter._on_start()

            def on_end(self, ev: event.Event) -> None:
                reporter._on_end()

        self._listener = _Listener()
        event.register("numba:compile", self._listener)
        self._thread = threading.Thread(target=self._progress, name="compile-progress", daemon=True)
        self._thread.start()
        return self

    def report_done(self) -> None:
        """Say how many kernels were compiled so far and in how long, once (start-up is over: `swarm sim` says it
        before its ready line); later compiles are reported again."""
        with self._lock:
            done, first = self.done - self._reported, self.first_start
            self._reported = self.done
        if done and first is not None:
            self._say(f"compiled {done} numba kernel{'s' if done != 1 else ''} in {time.monotonic() - first:.1f} s")
            with self._lock:
                self.first_start = None if not self.compiling else self.first_start

    def finish(self) -> None:
        """Stop listening; say how many kernels were compiled since the last report, if any (safe to call twice)."""
        if self._listener is None:
            return
        from numba.core import event
        event.unregister("numba:compile", self._listener)
        self._listener = None
        self._stop.set()
        self.report_done()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.finish()


def print_line(text: str) -> None:
    """An `emit` for CompileReporter: one flushed line on stdout (a waiter reads it at once)."""
    print(text, flush=True)


def quiet_import_pybullet() -> None:
    """Import pybullet with file descriptors 1 and 2 pointed at /dev/null: its C code prints `pybullet build time:
    ...` (to stderr) on import, which every command would show, even `--help`. Later imports find it in
    sys.modules. A no-op once imported, or when it is not installed."""
    if "pybullet" in sys.modules:
        return
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, OSError, ValueError):
            pass
    saved: dict[int, int] = {}
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in (1, 2):
            try:
                saved[fd] = os.dup(fd)
            except OSError:          # no such descriptor: nothing to keep clean
                continue
            os.dup2(devnull, fd)
        try:
            import pybullet  # noqa: F401
        except ImportError:
            pass
        finally:
            try:
                ctypes.CDLL(None).fflush(None)       # anything the C library buffered goes to /dev/null too
            except (OSError, AttributeError):
                pass
    finally:
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)
