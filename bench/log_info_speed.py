"""How long `swarm log info` takes on a demo-sized flight log (goal: <= 2 s on 14 MB; issue 33.4).

Without FILE, a demo-like log is synthesised with the project's own FlightLogWriter until it reaches --mb
megabytes: --vehicles vehicles sending what `swarm demo` logs (LOCAL_POSITION_NED at 30 Hz with its pose,
tf and state records, ATTITUDE, DISTANCE_SENSOR x6, GLOBAL_POSITION_INT with its fix, VFR_HUD, SYS_STATUS,
HEARTBEAT, a STATUSTEXT now and then, planner setpoints at 10 Hz), chunks flushed every second of log time.
`swarm log info` then runs as a fresh process --runs times (imports included, as a user runs it); the
wall time and the child's CPU time are printed. With --unfinished, the same log cut before its summary is
timed too (the streaming path).

    PYTHONPATH=. .venv/bin/python bench/log_info_speed.py [FILE] [--mb 14] [--vehicles 8] [--runs 3]
"""

from __future__ import annotations

import argparse
import math
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
T0 = 1_800_000_000 * 10**9


def synthesise(path: Path, mb: float, vehicles: int) -> None:
    sys.path.insert(0, str(REPO))
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    from ground_station.flightlog import FlightLogWriter

    mavs = {s: mavlink2.MAVLink(None, srcSystem=s, srcComponent=1) for s in range(1, vehicles + 1)}
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    meta = {"task": "swap", "vehicles": vehicles, "seed": 0, "speedup": 4.0, "scenario": "empty"}
    with FlightLogWriter(path, meta, flush_interval_s=3600.0) as w:
        w.add_scene(T0, [], [[1, 1, 1.5]] * vehicles, {})
        k = 0
        while True:
            t = T0 + k * 33_333_333                        # 30 Hz of wall time; sim runs 4x
            boot_ms = 4 * k * 33
            for s, mav in mavs.items():
                a = 0.05 * k + s
                x, y, z = 2 * math.cos(a), 2 * math.sin(a), 1.5
                lpn = mav.local_position_ned_encode(boot_ms, y, x, -z, 0.1, 0.2, 0.0)
                w.add_mavlink(s, "in", lpn.pack(mav), lpn, log_time_ns=t)
                w.add_pose(s, t, (x, y, z), (0, 0, 0, 1))
                w.add_state(s, t, {"pos": (x, y, z), "vel": (0.2, 0.1, 0.0), "mode": "GUIDED", "armed": True})
                msgs = [mav.attitude_encode(boot_ms, 0.01, 0.02, a, 0, 0, 0)]
                if k % 3 == 0:
                    msgs += [mav.distance_sensor_encode(boot_ms, 10, 800, 300, 0, i, i, 0) for i in range(6)]
                if k % 6 == 0:
                    gpi = mav.global_position_int_encode(boot_ms, 473977420, 85455940, 505000, 1500, 0, 0, 0, 0)
                    msgs += [gpi, mav.vfr_hud_encode(0.3, 0.3, 90, 50, 1.5, 0.0)]
                    w.add_fix(s, t, 47.397742, 8.545594, 505.0)
                if k % 15 == 0:
                    msgs += [mav.sys_status_encode(0, 0, 0, 500, 12000, -1, 90, 0, 0, 0, 0, 0, 0),
                             mav.heartbeat_encode(2, 3, 217, 4, 4, 3)]
                if k % 300 == 0:
                    msgs.append(mav.statustext_encode(6, f"vehicle {s} at step {k}".encode()))
                for m in msgs:
                    w.add_mavlink(s, "in", m.pack(mav), m, log_time_ns=t)
                if k % 3 == 0:
                    nan = math.nan
                    spt = gcs.set_position_target_local_ned_encode(
                        boot_ms, s, 1, 1, 0b0000111111000111, nan, nan, nan, 0.2, 0.1, 0.0, 0, 0, 0, 0, 0)
                    w.add_mavlink(s, "out", spt.pack(gcs), spt, log_time_ns=t)
                    w.add_event(t, "planner/setpoint", {"sysid": s, "vx": 0.1, "vy": 0.2, "vz": 0.0})
            if k % 30 == 29:
                w.flush()
                if path.stat().st_size >= mb * 1e6:
                    break
            k += 1


def time_info(path: Path, runs: int) -> list[tuple[float, float]]:
    """(wall s, CPU s) of `swarm log info PATH` as a fresh process, per run."""
    out = []
    for _ in range(runs):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "swarm_cli.main", "log", "info", str(path)], cwd=REPO,
                              capture_output=True, text=True, timeout=600)
        wall = time.perf_counter() - t
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if proc.returncode != 0:
            raise SystemExit(f"swarm log info failed: {proc.stderr.strip()[-500:]}")
        out.append((wall, after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime))
    return out


def report(label: str, path: Path, times: list[tuple[float, float]]) -> None:
    walls, cpus = [w for w, _ in times], [c for _, c in times]
    print(f"{label}: {path.stat().st_size / 1e6:.1f} MB, swarm log info wall median {statistics.median(walls):.2f} s "
          f"(min {min(walls):.2f}), CPU median {statistics.median(cpus):.2f} s over {len(times)} runs; "
          f"load average {', '.join(f'{x:.1f}' for x in __import__('os').getloadavg())}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("file", nargs="?", help="an existing log (default: synthesise one)")
    ap.add_argument("--mb", type=float, default=14.0)
    ap.add_argument("--vehicles", type=int, default=8)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--unfinished", action="store_true", help="also time the log cut before its summary")
    ap.add_argument("--out", default="/tmp/log_info_speed.mcap")
    args = ap.parse_args()
    path = Path(args.file) if args.file else Path(args.out)
    if not args.file:
        t = time.perf_counter()
        synthesise(path, args.mb, args.vehicles)
        print(f"synthesised {path} ({path.stat().st_size / 1e6:.1f} MB, {args.vehicles} vehicles) "
              f"in {time.perf_counter() - t:.1f} s")
    report("finished", path, time_info(path, args.runs))
    if args.unfinished:
        data = path.read_bytes()
        cut = path.with_suffix(".unfinished.mcap")
        cut.write_bytes(data[:int.from_bytes(data[-8 - 20:-8 - 12], "little")])   # the footer's summary_start
        report("unfinished", cut, time_info(cut, args.runs))


if __name__ == "__main__":
    main()
