"""The example suite under load: `pytest -n WORKERS examples` RUNS times in a row while one busy-loop process
per core keeps every core busy (goal: 20 of 20 pass with -n 2). Prints each run's result and wall time.

    PYTHONPATH=. .venv/bin/python bench/examples_stress.py --runs 20 --workers 2 [--max-minutes 90]

The busy loops run at the tests' own priority and are killed when this script ends (or after
--max-minutes, whichever is first); a run that has not finished by then counts as failed.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BUSY = "import time\nend = time.monotonic() + {s}\nwhile time.monotonic() < end:\n    pass\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--busy", type=int, default=os.cpu_count() or 2, help="busy-loop processes (default: one per core)")
    ap.add_argument("--max-minutes", type=float, default=90.0)
    args = ap.parse_args()
    budget_s = args.max_minutes * 60
    t_start = time.monotonic()
    busy = [subprocess.Popen([sys.executable, "-c", BUSY.format(s=budget_s)]) for _ in range(args.busy)]
    results: list[tuple[int, float, str]] = []
    try:
        for run in range(1, args.runs + 1):
            left = budget_s - (time.monotonic() - t_start)
            if left <= 0:
                results.append((run, 0.0, "not run: time budget spent"))
                continue
            t0 = time.monotonic()
            cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "swarm_testing.pytest_plugin",
                   "-n", str(args.workers), "examples"]
            try:
                proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=left)
                tail = (proc.stdout.strip().splitlines() or ["(no output)"])[-1]
                outcome = "pass" if proc.returncode == 0 else f"FAIL rc={proc.returncode}: {tail}"
                if proc.returncode != 0:
                    print(proc.stdout[-4000:], proc.stderr[-2000:], sep="\n", flush=True)
            except subprocess.TimeoutExpired:
                outcome = "FAIL: time budget spent during the run"
            results.append((run, time.monotonic() - t0, outcome))
            print(f"run {run:2d}: {outcome:8s} {results[-1][1]:6.1f} s", flush=True)
    finally:
        for p in busy:
            p.kill()
            p.wait()
    passed = sum(1 for r in results if r[2] == "pass")
    times = [r[1] for r in results if r[2] == "pass"]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"\n{passed}/{args.runs} runs passed with -n {args.workers} and {args.busy} busy-loop processes "
          f"({platform.processor() or platform.machine()}, {os.cpu_count()} cores, load average now {load:.1f})")
    if times:
        print(f"wall time per run: min {min(times):.0f} s, median {sorted(times)[len(times) // 2]:.0f} s, "
              f"max {max(times):.0f} s")
    return 0 if passed == args.runs else 1


if __name__ == "__main__":
    sys.exit(main())
