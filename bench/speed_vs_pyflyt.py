"""Speed benchmark: real-time factor (RTF) of our SITL against PyFlyt, side by side, headless.

    .venv/bin/python bench/speed_vs_pyflyt.py [--vehicles 1,8,32,64] [--sim-seconds 10] [--repeats 3]
    .venv/bin/python bench/speed_vs_pyflyt.py --profile 8          # cProfile of ours at N = 8

Ours: `SimSwarm` (PyBullet world + the full autopilot, cascade at the 240 Hz physics rate, modes at
50 Hz, sensors and 20 Hz range finders) with N Crazyflies on a 1 m grid; every vehicle is armed and
taken off to 1 m, then flies a GUIDED velocity setpoint (0.5 m/s east) renewed every second; only that
steady part is timed. PyFlyt: `bench/pyflyt_rtf.py` (N QuadX in mode 6 at vx = 0.5 m/s, 240 Hz physics)
in its own venv (`bench/pyflyt_venv.sh`), parsed from its JSON lines. Every run is a fresh subprocess
(so ru_maxrss is that run's peak); with --repeats the best RTF of each side is kept, runs alternating,
because the machine is shared. Prints one table and the PyBullet calls per vehicle per tick.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench"
SETPOINT = (0.5, 0.0, 0.0)


# ---- our side (runs in a child process) -------------------------------------------------------
def airborne_swarm(n: int):
    """N vehicles armed, taken off to 1 m and flying the velocity setpoint."""
    sys.path.insert(0, str(ROOT))
    from autopilot.modes import LandedState, Mode
    from sitl_runner.swarm import SimSwarm

    s = SimSwarm(n, scenario="empty", model="crazyflie2x", seed=0)
    for v in s.vehicles:
        v.set_mode(Mode.GUIDED)
        ok, why = v.arm()
        if not ok:
            raise RuntimeError(why)
        v.takeoff(1.0)
    if not s.run_for(10.0, until=lambda: all(v.landed_state == LandedState.IN_AIR for v in s.vehicles)):
        raise RuntimeError("not every vehicle got airborne")
    for v in s.vehicles:
        v.guided_velocity(SETPOINT)
    s.run_for(1.0)
    return s


def fly(s, sim_seconds: float) -> float:
    """Fly `sim_seconds` renewing the setpoint each second; returns the wall time."""
    whole, rest = int(sim_seconds), sim_seconds - int(sim_seconds)
    t0 = time.perf_counter()
    for k in range(whole + (1 if rest > 1e-9 else 0)):
        for v in s.vehicles:
            v.guided_velocity(SETPOINT)
        s.run_for(1.0 if k < whole else rest)
    return time.perf_counter() - t0


def run_ours(n: int, sim_seconds: float) -> dict:
    t0 = time.perf_counter()
    s = airborne_swarm(n)
    setup_s = time.perf_counter() - t0
    tick0 = s.world.tick
    wall_s = fly(s, sim_seconds)
    sim_s = (s.world.tick - tick0) * s.world.dt
    airborne = int((s.world.state.pos_m[:, 2] > 0.5).sum())
    s.close()
    rss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"vehicles": n, "sim_s": round(sim_s, 6), "wall_s": round(wall_s, 6), "rtf": round(sim_s / wall_s, 3),
            "peak_rss_mb": round(rss_kb / 1024.0, 1), "airborne": airborne, "setup_s": round(setup_s, 3)}


class CountingPyBullet:
    """Stands in for the pybullet module inside sitl.world and counts every API call by name."""

    def __init__(self, module) -> None:
        self._m, self.counts = module, {}

    def __getattr__(self, name: str):
        attr = getattr(self._m, name)
        if not callable(attr):
            return attr

        def counted(*args, **kwargs):
            self.counts[name] = self.counts.get(name, 0) + 1
            return attr(*args, **kwargs)
        return counted


def count_calls(n: int, seconds: float = 2.0) -> dict:
    """PyBullet API calls per vehicle per tick in the steady flight."""
    sys.path.insert(0, str(ROOT))
    import sitl.world as world_mod

    s = airborne_swarm(n)
    counter = CountingPyBullet(world_mod.p)
    world_mod.p = counter
    try:
        ticks0 = s.world.tick
        fly(s, seconds)
        ticks = s.world.tick - ticks0
    finally:
        world_mod.p = counter._m
    s.close()
    per_tick = {k: v / ticks for k, v in sorted(counter.counts.items())}
    return {"vehicles": n, "ticks": ticks, "per_tick": per_tick,
            "per_vehicle_tick": round(sum(per_tick.values()) / n, 3)}


def pybullet_floor(n: int, sim_seconds: float) -> dict:
    """The same PyBullet work per tick with no Python around it: N bodies held airborne by a constant
    force, 2 state reads + force + torque per body, one step, one contact query, 20 Hz ray batches."""
    sys.path.insert(0, str(ROOT))
    import numpy as np

    from sitl.world import World

    w = World(n, scenario="empty", model="crazyflie2x")
    poses = np.array([w.scenario.start_pose(i, n) for i in range(n)])
    poses[:, 2] = 1.0
    w.reset(poses=poses)
    us = floor_in_world(w, sim_seconds, rays=True)
    w.close()
    return {"vehicles": n, "rtf": round(1e6 / us / n * w.dt, 3), "us_per_vehicle_tick": round(us, 3)}


def floor_in_world(world, sim_seconds: float, rays: bool) -> float:
    """us per vehicle-tick of the PyBullet calls a tick of `world` makes, with no Python around them, on its
    bodies where they are: each vehicle held up by its weight, 2 state reads + force + torque per vehicle, one
    step, one contact query, and with `rays` the range finders' ray batch at 20 Hz."""
    import numpy as np
    import pybullet as p

    from sitl.sensors import RANGE_DIRECTIONS
    from sitl.world import ray_endpoints

    c, bodies, n, st = world.cid, world.bodies, world.n, world.state
    start, end = np.empty((n * 6, 3)), np.empty((n * 6, 3))
    ray_endpoints(st.pos_m, st.rot, RANGE_DIRECTIONS, world.range_offset, world.range_max, start, end)
    ray_from, ray_to, points = start.tolist(), end.tolist(), st.pos_m.tolist()
    weights = [[0.0, 0.0, m.weight_n] for m in world.models]
    zero = [0.0, 0.0, 0.0]
    get_pose, get_vel = p.getBasePositionAndOrientation, p.getBaseVelocity
    force, torque, wf = p.applyExternalForce, p.applyExternalTorque, p.WORLD_FRAME
    every = max(1, round(world.physics_hz / 20))
    ticks = int(round(sim_seconds * world.physics_hz))
    t0 = time.perf_counter()
    for k in range(ticks):
        for b, f, at in zip(bodies, weights, points, strict=True):
            force(b, -1, f, at, wf, c)
            torque(b, -1, zero, wf, c)
        p.stepSimulation(c)
        for b in bodies:
            get_pose(b, c)
            get_vel(b, c)
        p.getContactPoints(-1, -1, -1, -1, c)
        if rays and k % every == 0:
            p.rayTestBatch(ray_from, ray_to, physicsClientId=c)
    return (time.perf_counter() - t0) / ticks / n * 1e6


def profile(n: int, sim_seconds: float) -> None:
    import cProfile
    import pstats

    s = airborne_swarm(n)
    prof = cProfile.Profile()
    prof.enable()
    fly(s, sim_seconds)
    prof.disable()
    pstats.Stats(prof).sort_stats("tottime").print_stats(20)


def worker(n: int, sim_seconds: float, what: str) -> None:
    """Child entry: one JSON line on the real stdout; PyBullet's C-level chatter goes to stderr."""
    out = os.fdopen(os.dup(1), "w")
    sys.stdout.flush()
    os.dup2(2, 1)
    if what == "calls":
        res = count_calls(n)
    else:
        res = {"rtf": run_ours, "floor": pybullet_floor}[what](n, sim_seconds)
    out.write(json.dumps(res) + "\n")
    out.flush()


def child(args: list[str], python: str = sys.executable, script: Path = Path(__file__)) -> list[dict]:
    proc = subprocess.run([python, str(script), *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{script.name} {' '.join(args)} failed (rc={proc.returncode}):\n{proc.stderr[-2000:]}")
    return [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]


# ---- PyFlyt side ------------------------------------------------------------------------------
def pyflyt_python() -> str | None:
    """The PyFlyt venv's python, creating the venv through bench/pyflyt_venv.sh if needed."""
    proc = subprocess.run(["bash", str(BENCH / "pyflyt_venv.sh")], capture_output=True, text=True)
    if proc.returncode != 0:
        sys.stderr.write(f"PyFlyt venv unavailable:\n{proc.stderr[-1000:]}\n")
        return None
    return proc.stdout.strip().splitlines()[-1]


def run_pyflyt(python: str, n: int, sim_seconds: float) -> dict:
    rows = child(["--vehicles", str(n), "--sim-seconds", str(sim_seconds), "--json"], python=python,
                 script=BENCH / "pyflyt_rtf.py")
    return rows[0]


# ---- driver -----------------------------------------------------------------------------------
def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", default="1,8,32,64")
    ap.add_argument("--sim-seconds", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=1, help="runs per side and N; the best RTF is kept")
    ap.add_argument("--no-pyflyt", action="store_true")
    ap.add_argument("--profile", type=int, metavar="N", help="cProfile ours with N vehicles and exit")
    ap.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--what", default="rtf", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker is not None:
        worker(args.worker, args.sim_seconds, args.what)
        return 0
    if args.profile is not None:
        profile(args.profile, min(args.sim_seconds, 3.0))
        return 0

    ns = [int(v) for v in args.vehicles.split(",") if v.strip()]
    py = None if args.no_pyflyt else pyflyt_python()
    rows = []
    for n in ns:
        ours, theirs = [], []
        for _ in range(args.repeats):
            ours.append(child(["--worker", str(n), "--sim-seconds", str(args.sim_seconds)])[0])
            if py is not None:
                theirs.append(run_pyflyt(py, n, args.sim_seconds))
        best = max(ours, key=lambda r: r["rtf"])
        floor = max((child(["--worker", str(n), "--sim-seconds", str(args.sim_seconds), "--what", "floor"])[0]
                     for _ in range(args.repeats)), key=lambda r: r["rtf"])
        row = {"n": n, "ours": best, "ours_all": [r["rtf"] for r in ours], "floor": floor}
        if theirs:
            row["pyflyt"] = max(theirs, key=lambda r: r["rtf"])
            row["pyflyt_all"] = [r["rtf"] for r in theirs]
        rows.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
    calls = child(["--worker", str(8), "--what", "calls"])[0]

    print(f"machine: {os.cpu_count()} cores, {platform.processor() or platform.machine()}, "
          f"Python {platform.python_version()}; {time.strftime('%Y-%m-%d')}; "
          f"{args.sim_seconds:g} sim s per run, best of {args.repeats}")
    print("| vehicles | ours RTF | PyFlyt RTF | ratio | PyBullet-only floor RTF | ours peak RSS | all airborne |")
    print("|---:|---:|---:|---:|---:|---:|---|")
    for r in rows:
        o, f = r["ours"], r.get("pyflyt")
        theirs = f"{f['rtf']:.2f}×" if f else "n/a"
        ratio = f"{o['rtf'] / f['rtf']:.1f}×" if f else "n/a"
        print(f"| {r['n']} | {o['rtf']:.1f}× | {theirs} | {ratio} | {r['floor']['rtf']:.1f}× | "
              f"{o['peak_rss_mb']:.0f} MB | {'yes' if o['airborne'] == r['n'] else 'NO'} |")
    print(f"PyBullet calls per vehicle per tick (N = 8): {calls['per_vehicle_tick']}  "
          f"per tick: {json.dumps({k: round(v, 3) for k, v in calls['per_tick'].items()})}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
