"""Stopping a child process (a `swarm sim`) the way its own signal handler expects: SIGTERM, then a kill."""

from __future__ import annotations

import signal
import subprocess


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
