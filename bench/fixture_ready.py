"""How long until a 3-vehicle test fixture is ready with HEARTBEATs flowing (goal: <= 1.5 s).

Ready = from asking for the sim to every one of three pymavlink TCP clients, connected as soon as the ports
are known, holding a HEARTBEAT from its vehicle. Side by side in one run:
- `SwarmSim(3)` (the swarm_sim fixture): the first one in the process (numba's cached machine code and
  PyBullet loaded on first use) and the next ones (warm, as every later test of a session);
- `swarm sim --vehicles 3 --tcp-base 0` as a subprocess, its ports read from the `ready` line (a fresh
  interpreter: imports, numba cache, PyBullet, every time).

    PYTHONPATH=. .venv/bin/python bench/fixture_ready.py [--runs 10]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def heartbeats(urls: list[str], t0: float) -> float:
    """Seconds since t0 until each URL gave a HEARTBEAT from a vehicle."""
    from pymavlink import mavutil
    conns = [mavutil.mavlink_connection(u, source_system=255) for u in urls]
    try:
        for c in conns:
            if c.wait_heartbeat(timeout=30) is None:
                raise RuntimeError(f"no heartbeat on {c.address}")
        return time.perf_counter() - t0
    finally:
        for c in conns:
            c.close()


def fixture_once() -> tuple[float, float]:
    """(seconds to SwarmSim returned, seconds to heartbeats from all three)."""
    from swarm_testing import SwarmSim
    t0 = time.perf_counter()
    sim = SwarmSim(3, speedup=1)
    try:
        t_ready = time.perf_counter() - t0
        return t_ready, heartbeats([v.pymavlink for v in sim.vehicles], t0)
    finally:
        sim.stop()


def subprocess_once() -> tuple[float, float]:
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "swarm_cli.main", "sim", "--vehicles", "3", "--udp-base", "0",
                             "--tcp-base", "0", "--param-dir", ""], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("swarm sim: ready "):
                report = json.loads(line[len("swarm sim: ready "):])
                break
        else:
            raise RuntimeError("swarm sim exited before it was ready")
        t_ready = time.perf_counter() - t0
        return t_ready, heartbeats([f"tcp:127.0.0.1:{v['tcp']}" for v in report["vehicles"]], t0)
    finally:
        proc.terminate()
        proc.wait(15)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=10)
    args = ap.parse_args()
    t = time.perf_counter()
    import swarm_testing  # noqa: F401  (the imports a pytest session has paid before its first test)
    import_s = time.perf_counter() - t
    first = fixture_once()
    warm = [fixture_once() for _ in range(args.runs)]
    procs = [subprocess_once() for _ in range(max(3, args.runs // 3))]
    print(f"imports (paid once per session, at collection): {import_s:.2f} s")
    print(f"{'route':34} {'to ready':>9} {'to HEARTBEATs':>14}")
    print(f"{'SwarmSim(3), first in process':34} {first[0]:8.2f}s {first[1]:13.2f}s")
    for name, rows in (("SwarmSim(3), warm (median)", warm), ("swarm sim subprocess (median)", procs)):
        print(f"{name:34} {statistics.median(r[0] for r in rows):8.2f}s "
              f"{statistics.median(r[1] for r in rows):13.2f}s   max {max(r[1] for r in rows):.2f}s")
    ratio = statistics.median(r[1] for r in procs) / statistics.median(r[1] for r in warm)
    print(f"subprocess / warm fixture: {ratio:.1f}x; first fixture {'meets' if first[1] <= 1.5 else 'misses'} "
          f"the 1.5 s goal, warm fixtures {'meet' if max(r[1] for r in warm) <= 1.5 else 'miss'} it")
    return 0


if __name__ == "__main__":
    sys.exit(main())
