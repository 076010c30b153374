"""Child processes (a `swarm sim`): waiting for them to be ready, and stopping them.

Waiting never has a fixed wall deadline: a sim compiling its numba kernels on a cold cache, on a busy machine, may
take minutes and says so (sitl_runner.startup). A wait fails only when the process has exited, or has printed
nothing for `silence_s` (a long time: it is stuck); `wait_for_ports_file` fails when nothing has written the file
for that long, or when the file is stale (the sim that wrote it is no longer running) and stays so.

Used by `swarm demo`, `swarm fly --ports-file`, the tests' `SimProcess` and the benches that start a sim.
"""

from __future__ import annotations

import collections
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

READY_PREFIX = "swarm sim: ready "
SILENCE_S = 300.0           # a starting process silent this long (wall) is stuck
PORTS_FILE_WAIT_S = 300.0   # how long `swarm fly --ports-file` waits for a sim to write the file
WAIT_NOTE_EVERY_S = 15.0    # how often a wait says it is still waiting


class StartError(RuntimeError):
    """A child process exited, or went silent, before it was ready; a ports file never came (one line)."""

    user_error = True          # swarm_cli prints it as one line, exit 2


def say(text: str) -> None:
    """A progress line on stdout, flushed."""
    print(text, flush=True)


class OutputWatcher:
    """Reads a child's stdout (stderr merged in, text mode) line by line in a daemon thread, so its pipe never fills
    up, keeps the lines (the last `keep`, or all), hands each to `on_line` (in the reading thread) and lets the
    caller wait for one of them."""

    def __init__(self, proc: subprocess.Popen, name: str = "swarm sim", keep: int | None = None,
                 on_line: Callable[[str], None] | None = None) -> None:
        if proc.stdout is None:
            raise ValueError("OutputWatcher needs a process started with stdout=subprocess.PIPE")
        self.proc = proc
        self.name = name
        self.lines: collections.deque[str] = collections.deque(maxlen=keep)
        self.count = 0                              # lines read so far
        self.last_line_at = time.monotonic()
        self.eof = False
        self.on_line = on_line
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._read, name=f"{name}-output", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        try:
            for raw in self.proc.stdout:
                line = raw.rstrip("\n")
                if self.on_line is not None:
                    self.on_line(line)
                with self._cond:
                    self.lines.append(line)
                    self.count += 1
                    self.last_line_at = time.monotonic()
                    self._cond.notify_all()
        except (OSError, ValueError):        # the pipe was closed under us
            pass
        finally:
            with self._cond:
                self.eof = True
                self._cond.notify_all()

    @property
    def output(self) -> str:
        with self._cond:
            return "\n".join(self.lines)

    def tail(self, n: int = 5) -> str:
        with self._cond:
            last = list(self.lines)[-n:]
        return " | ".join(s.strip() for s in last if s.strip()) or "(nothing)"

    def wait_for(self, match: Callable[[str], bool], silence_s: float = SILENCE_S,
                 progress: Callable[[str], None] | None = None, echo: Callable[[str], bool] | None = None,
                 note_every_s: float = WAIT_NOTE_EVERY_S) -> str:
        """The first line (from the start of the output) for which `match` holds. Lines for which `echo` holds are
        passed to `progress` as they come (the sim's "compiling numba kernels" lines); while nothing comes for
        `note_every_s`, `progress` hears that the wait goes on. Raises StartError if the process exits first, or
        prints nothing for `silence_s`."""
        seen = 0
        t0 = time.monotonic()
        last_note = t0
        while True:
            with self._cond:
                lines = list(self.lines)[max(0, len(self.lines) - (self.count - seen)):]
                seen = self.count
                eof, quiet_s = self.eof, time.monotonic() - self.last_line_at
            for line in lines:
                if match(line):
                    return line
                if progress is not None and echo is not None and echo(line):
                    progress(line)
                    last_note = time.monotonic()
            if eof:
                try:
                    status = f"exited with status {self.proc.wait(5)}"
                except subprocess.TimeoutExpired:
                    status = "closed its output"
                raise StartError(f"{self.name} {status} before it was ready; its last output: {self.tail()}")
            if quiet_s > silence_s:
                raise StartError(f"{self.name} printed nothing for {silence_s:.0f} s and is not ready (stuck?); its "
                                 f"last output: {self.tail()}")
            now = time.monotonic()
            if progress is not None and now - last_note >= note_every_s:
                progress(f"waiting for {self.name} to be ready ({now - t0:.0f} s; it is alive)")
                last_note = now
            with self._cond:
                if self.count == seen and not self.eof:
                    self._cond.wait(0.5)

    def wait_ready(self, silence_s: float = SILENCE_S, progress: Callable[[str], None] | None = None) -> dict:
        """The `swarm sim: ready {...}` report (every socket is bound by then); the sim's compile lines go to
        `progress`."""
        line = self.wait_for(lambda s: s.startswith(READY_PREFIX), silence_s, progress, echo=is_progress_line)
        return json.loads(line[len(READY_PREFIX):])

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)


def is_progress_line(line: str) -> bool:
    """A line a starting sim prints about its start-up (sitl_runner.startup's compile lines)."""
    return line.startswith("swarm sim: ") and "numba kernel" in line


def start_sim(args: list[str], cwd: str | Path | None = None, env: dict[str, str] | None = None,
              silence_s: float = SILENCE_S, progress: Callable[[str], None] | None = None,
              name: str = "swarm sim") -> tuple[subprocess.Popen, OutputWatcher, dict]:
    """`python -m swarm_cli.main sim ARGS...` as a child with its output read in the background, once it is ready:
    (process, watcher, its ready report). On StartError the process is stopped."""
    cmd = [sys.executable, "-m", "swarm_cli.main", "sim", *args]
    proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            bufsize=1)
    watcher = OutputWatcher(proc, name)
    try:
        report = watcher.wait_ready(silence_s, progress)
    except BaseException:
        stop_process(proc, grace_s=5)
        raise
    return proc, watcher, report


# ---- ports files -------------------------------------------------------------------------------------
def pid_alive(pid: int) -> bool:
    """Whether a process with this pid runs (a zombie, exited but not yet reaped, does not)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:         # someone else's process: it exists
        return True
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True                 # no /proc (not Linux): os.kill said it exists
    return stat.rsplit(")", 1)[-1].split()[0] != "Z"


def read_ports_file(path: Path) -> dict | None:
    """The parsed report, or None while the file does not exist. UserError-like StartError if it is no ports
    file (bad JSON, no vehicles)."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise StartError(f"{path}: cannot read the ports file: {exc.strerror or exc}") from None
    try:
        report = json.loads(text)
        if not isinstance(report, dict) or not isinstance(report.get("vehicles"), list):
            raise ValueError("no 'vehicles' list")
    except ValueError as exc:
        raise StartError(f"{path}: not a swarm sim ports file ({exc})") from None
    return report


def wait_for_ports_file(path: str | Path, wait_s: float = PORTS_FILE_WAIT_S,
                        progress: Callable[[str], None] | None = say, note_every_s: float = WAIT_NOTE_EVERY_S,
                        poll_s: float = 0.1) -> dict:
    """The report in a `swarm sim --ports-file` file, once a running sim has written it. While the file is missing,
    or stale (its `pid` no longer runs: a sim killed with SIGKILL leaves it behind), this waits for a sim to write
    it, saying so through `progress`; after `wait_s` of that it raises StartError saying which. `wait_s` 0 checks
    once."""
    path = Path(path)
    t0 = time.monotonic()
    last_note: float | None = None
    stale_pid: int | None = None
    while True:
        report = read_ports_file(path)
        if report is not None:
            pid = report.get("pid")
            if not isinstance(pid, int) or pid_alive(pid):
                return report
            stale_pid = pid
        now = time.monotonic()
        if now - t0 >= wait_s:
            if stale_pid is not None and report is not None:
                raise StartError(f"{path}: stale ports file: the swarm sim that wrote it (pid {stale_pid}) is not "
                                 f"running, and no sim replaced the file in {wait_s:.0f} s (start one with "
                                 f"`swarm sim --ports-file {path}`)")
            raise StartError(f"{path}: ports file not found after waiting {wait_s:.0f} s (is `swarm sim "
                             f"--ports-file {path}` running? It writes the file once its sockets are bound)")
        if progress is not None and (last_note is None or now - last_note >= note_every_s):
            if report is None:
                what = f"waiting for {path} (`swarm sim --ports-file {path}` writes it once its sockets are bound)"
            else:
                what = (f"{path} is stale: the swarm sim that wrote it (pid {stale_pid}) is not running; waiting for "
                        "a sim to replace it")
            progress(what if last_note is None else f"{what} ({now - t0:.0f} s)")
            last_note = now
        time.sleep(poll_s)


# ---- stopping ------------------------------------------------------------------------------------------
def stop_process(proc: subprocess.Popen, grace_s: float = 15.0) -> int | None:
    """SIGTERM `proc` and wait `grace_s` for it to exit (the sim closes its sockets and logs); kill it if it does
    not. Returns its exit code (None only if even the kill was not reaped within 5 s)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                pass
    return proc.poll()


__all__ = ["OutputWatcher", "PORTS_FILE_WAIT_S", "READY_PREFIX", "SILENCE_S", "StartError", "is_progress_line",
           "pid_alive", "read_ports_file", "start_sim", "stop_process", "wait_for_ports_file"]
