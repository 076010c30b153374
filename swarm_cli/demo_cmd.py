"""`swarm demo` (what `make demo` runs): trained agents fly a MAVLink SITL swarm cooperatively.

Starts `swarm sim` as a child process, connects a ground station, arms and takes off every vehicle,
places them on the task's start circle, runs the cooperative planner with the shipped policy until the
task succeeds, lands, disarms, stops the simulator, and prints a summary with the MCAP log and a PNG.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

from ground_station.cooperative import fly_swap
from ground_station.flightlog import info, plot
from ground_station.station import GroundStation, sitl_urls
from rl_agents.policy import PolicyError, load_policy, scripted_baseline
from swarm_cli.errors import UserError
from swarm_cli.live_view import add_foxglove_argument, live_view
from swarm_cli.processes import StartError, start_sim, stop_process

POLICIES_DIR = Path(__file__).resolve().parents[1] / "rl_agents" / "policies"
DEMO_TASKS = ["swap", "swarm_goto"]


def default_task(vehicles: int) -> str:
    """swap where a swap policy is shipped for that many vehicles (swap_4, swap_8: the most reliable at their
    size), else swarm_goto (one policy for any swarm size) once its policy is shipped, else swap."""
    if (POLICIES_DIR / f"swap_{vehicles}.pt").is_file() or not (POLICIES_DIR / "swarm_goto.pt").is_file():
        return "swap"
    return "swarm_goto"


def default_speedup(vehicles: int) -> float:
    """2x up to 8 vehicles, 1x above. A result is SUCCESS only with at most 1 % of planner ticks late (more than the
    guard's 0.2 s of sim time after the previous one): at speedup S a stall of 0.2 / S wall seconds in this process
    makes a tick late, 50 ms at 4x, which a busy 2-core machine gives now and then; 2x allows 100 ms."""
    return 2.0 if vehicles <= 8 else 1.0


class DemoError(Exception):
    """The demo could not fly its mission; the message says what failed."""

    user_error = True      # swarm_cli prints it as one line, exit 2


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicles", type=int, default=4)
    p.add_argument("--task", default=None, choices=DEMO_TASKS,
                   help="cooperative task the demo flies (default: swap where a swap policy is shipped for that "
                        "many vehicles (4, 8), else swarm_goto: random starts and goals of its mixed layouts)")
    p.add_argument("--checkpoint", default=None, help="policy checkpoint (default: the shipped one for --task)")
    p.add_argument("--baseline", action="store_true", help="fly the scripted potential-field baseline instead")
    p.add_argument("--speedup", type=float, default=None,
                   help="sim speed; 1 = real time, to watch in QGC (default 2 up to 8 vehicles, else 1: see "
                        "default_speedup)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--udp-base", type=int, default=14650, help="GCS ports of the vehicles (+10 each)")
    p.add_argument("--tcp-base", type=int, default=5860)
    p.add_argument("--gcs-out", action="append", default=[], metavar="udp:HOST:PORT",
                   help="also push every vehicle to this address, e.g. udp:127.0.0.1:14550 for QGroundControl")
    p.add_argument("--log-dir", default="logs")
    p.add_argument("--timeout", type=float, default=60.0, help="sim seconds the planner may take")
    add_foxglove_argument(p, "the ground station's view (poses, goals, STATUSTEXTs, the planner's setpoints)")


def shipped_checkpoint(task: str, vehicles: int) -> Path:
    return POLICIES_DIR / f"{task}_{vehicles}.pt" if (POLICIES_DIR / f"{task}_{vehicles}.pt").exists() \
        else POLICIES_DIR / f"{task}.pt"


def _start_sim(args: argparse.Namespace) -> subprocess.Popen:
    """`swarm sim` for the demo, once it is ready (its ready line: every socket bound). No wall deadline: a first
    run may compile numba kernels for minutes on a busy machine, and says so; this fails (DemoError) only if the sim
    exits or prints nothing for a long time. Its output is read on in the background, so its pipe never fills."""
    cmd = ["--vehicles", str(args.vehicles), "--speedup", str(args.speedup), "--seed", str(args.seed), "--udp-base",
           str(args.udp_base), "--tcp-base", str(args.tcp_base), "--param-dir", ""]
    for out in args.gcs_out:
        cmd += ["--out", out]
    try:
        proc, _watcher, _report = start_sim(cmd, progress=lambda line: print(f"swarm demo: {line}", flush=True))
    except StartError as exc:
        raise DemoError(f"swarm sim did not start: {exc}") from None
    return proc


def run(args: argparse.Namespace) -> int:
    if args.vehicles < 2:
        raise UserError("--vehicles must be at least 2 for a cooperative task")
    args.task = args.task or default_task(args.vehicles)
    args.speedup = default_speedup(args.vehicles) if args.speedup is None else args.speedup
    if args.baseline:
        policy = scripted_baseline(args.task, args.vehicles, args.seed)
    else:
        path = Path(args.checkpoint) if args.checkpoint else shipped_checkpoint(args.task, args.vehicles)
        try:
            policy = load_policy(path, task=args.task)
        except PolicyError as exc:
            raise DemoError(f"{exc} (train one with `swarm train {args.task}`, or pass --baseline)") from None
    log_dir = Path(args.log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    log_path, png_path = log_dir / f"demo-{args.task}-{stamp}.mcap", log_dir / f"demo-{args.task}-{stamp}.png"
    t0 = time.monotonic()
    with live_view(args.foxglove) as view:
        sim = _start_sim(args)
        try:
            meta = {"task": args.task, "checkpoint": str(policy.path), "vehicles": args.vehicles, "seed": args.seed,
                    "speedup": args.speedup, "scenario": "empty"}
            with GroundStation(sitl_urls(args.vehicles, args.udp_base), log_path, meta, live=view) as gs:
                result, landed = fly_swap(gs, policy, args.seed, args.timeout)
        finally:
            stop_process(sim, grace_s=15)
    wall = time.monotonic() - t0
    summary = info(log_path)
    plot(log_path, png_path)
    collisions = _collisions(summary)
    status = result.status
    if status == "SUCCESS" and (not landed or collisions):
        status = "FAILED" if not landed else "DEGRADED"
    print(f"\nswarm demo: {args.task} with {args.vehicles} vehicles, policy {policy.path}")
    print(f"  result          {status} ({result.reason}; landed and disarmed: {landed})")
    ttg = f"{result.time_to_goal_s:.1f} s" if result.time_to_goal_s is not None else "n/a"
    print(f"  time to goal    {ttg} sim ({result.ticks} planner ticks at {policy.policy_hz:g} Hz)")
    print(f"  min separation  {result.min_separation_m:.2f} m (planner view)")
    print(f"  collisions      {collisions}")
    print(f"  late ticks      {result.late_ticks} of {result.ticks}; stale holds {result.stale_holds} of "
          f"{result.vehicle_ticks} vehicle-ticks")
    print(f"  overrides       {result.overrides}")
    print(f"  duration        {wall:.1f} s wall at speedup {args.speedup:g}")
    print(f"  log             {log_path}" + (f" (incomplete: {gs.log_incomplete})" if gs.log_incomplete else ""))
    print(f"  plot            {png_path}")
    if status != "SUCCESS":
        print(f"swarm demo: mission {status}: {result.reason} {result.failed or ''}", file=sys.stderr)
        return 1
    return 0


def _collisions(summary: dict) -> int:
    return int(summary.get("collisions", 0))
