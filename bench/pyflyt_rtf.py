"""Peer benchmark: PyFlyt real-time factor (RTF) with N quadx drones.

Runs under PyFlyt's own venv (it imports nothing from this repo):

    bash bench/pyflyt_venv.sh        # creates bench/.venv-pyflyt, prints its python
    bench/.venv-pyflyt/bin/python bench/pyflyt_rtf.py --vehicles 1,8,32 --sim-seconds 5 --json

Each N runs in a fresh subprocess (so ru_maxrss is that N's peak). Drones sit on
a 1 m grid at z=1 m in mode 6 (setpoint [vx, vy, vr, vz], ground frame) with a
fixed vx=0.5 m/s. One ``Aviary.step()`` is one control step of
``updates_per_step`` physics steps (240 Hz physics / 120 Hz control = 2), so sim
time is taken from PyFlyt's own counter: ``physics_steps / physics_hz``. A short
untimed warm-up (numba JIT of the PID jitclass) precedes the timed loop.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time
from importlib.metadata import version

WARMUP_STEPS = 24  # aviary steps (0.2 sim s at 120 Hz) excluded from timing
SETPOINT = (0.5, 0.0, 0.0, 0.0)  # mode 6: vx, vy, yaw rate (rad/s), vz


def run_one(n: int, sim_seconds: float) -> dict[str, float | int | str]:
    """Simulate n drones for sim_seconds (plus warm-up) and return the metrics."""
    import numpy as np
    from PyFlyt.core import Aviary

    side = math.ceil(math.sqrt(n))
    start_pos = np.array(
        [[float(i % side), float(i // side), 1.0] for i in range(n)]
    )
    start_orn = np.zeros((n, 3))
    t0 = time.perf_counter()
    env = Aviary(start_pos=start_pos, start_orn=start_orn, drone_type="quadx", render=False)
    env.set_mode(6)
    env.set_all_setpoints(np.tile(np.array(SETPOINT), (n, 1)))
    for _ in range(WARMUP_STEPS):
        env.step()
    setup_s = time.perf_counter() - t0

    steps = math.ceil(sim_seconds * env.physics_hz / env.updates_per_step)
    start_physics = env.physics_steps
    t1 = time.perf_counter()
    for _ in range(steps):
        env.step()
    wall_s = time.perf_counter() - t1
    sim_s = (env.physics_steps - start_physics) / env.physics_hz
    env.disconnect()

    rss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    return {
        "vehicles": n,
        "sim_s": round(sim_s, 6),
        "wall_s": round(wall_s, 6),
        "rtf": round(sim_s / wall_s, 3),
        "peak_rss_mb": round(rss_kb / 1024.0, 1),
        "pyflyt_version": version("pyflyt"),
        "physics_hz": env.physics_hz,
        "control_hz": round(1.0 / env.step_period),
        "setup_s": round(setup_s, 3),
    }


def worker(n: int, sim_seconds: float) -> None:
    """Child entry: PyFlyt/pybullet chatter goes to stderr, one JSON line to stdout."""
    out = os.fdopen(os.dup(1), "w")
    sys.stdout.flush()
    os.dup2(2, 1)  # pybullet prints at C level, so redirect the fd, not sys.stdout
    out.write(json.dumps(run_one(n, sim_seconds)) + "\n")
    out.flush()


def parse_vehicles(values: list[str]) -> list[int]:
    """Flatten repeatable / comma-separated --vehicles values."""
    return [int(v) for item in values for v in item.split(",") if v.strip()]


def main() -> int:
    """Run each N in a fresh subprocess and print JSON lines or a table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", action="append", default=None,
                    help="drone count(s), repeatable or comma list (default 1,8,32)")
    ap.add_argument("--sim-seconds", type=float, default=10.0)
    ap.add_argument("--json", action="store_true", help="one JSON line per N")
    ap.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()

    if args.worker is not None:
        worker(args.worker, args.sim_seconds)
        return 0

    rc = 0
    for n in parse_vehicles(args.vehicles or ["1,8,32"]):
        cmd = [sys.executable, os.path.abspath(__file__), "--worker", str(n),
               "--sim-seconds", str(args.sim_seconds)]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            sys.stderr.write(f"N={n} failed (rc={proc.returncode}):\n{proc.stderr[-2000:]}\n")
            rc = 1
            continue
        res = json.loads(proc.stdout.strip().splitlines()[-1])
        if args.json:
            print(json.dumps(res), flush=True)
        else:
            print(f"N={res['vehicles']:>4}  sim {res['sim_s']:.2f}s  wall {res['wall_s']:.3f}s  "
                  f"RTF {res['rtf']:.2f}x  peak RSS {res['peak_rss_mb']:.0f} MB", flush=True)
    return rc


if __name__ == "__main__":
    sys.exit(main())
