"""`swarm sim` against its own flight core, side by side: what the MAVLink layer costs.

    .venv/bin/python bench/sim_vs_core.py [--vehicles 8,32,64] [--rounds 10] [--no-128] [--no-startup]

For each N, one child process holds a SwarmServer (N Crazyflies, `empty`, speedup 0, default streams) and the
in-process SimSwarm of bench/speed_vs_pyflyt.py (`airborne_swarm`: the same N, no MAVLink), both flying that
bench's flight (GUIDED, airborne at 1 m, 0.5 m/s east renewed each round). It alternates chunks of CHUNK_S sim seconds,
`server.run(2.0)` (the whole `swarm sim` loop: sockets, endpoints, telemetry) and `swarm.run_for(2.0)`, so both
sides see the same machine load; the ratio of their RTFs is the share of the in-process RTF that `swarm sim`
keeps, by wall clock and by this process's CPU time (the machine is shared; the CPU side counts `swarm sim`'s
UDP sender thread too, autopilot.mavlink.udp_sender).
- "no client": nobody listens on the push ports (a plain `swarm sim`);
- "GCS 50 Hz": another process binds every vehicle's push port, sends a 1 Hz HEARTBEAT and asks each vehicle for
  LOCAL_POSITION_NED and ATTITUDE at 50 Hz (SET_MESSAGE_INTERVAL), and counts what arrives (the planner's load).
  That process keeps the machine's other core busy during the server's chunks only; on a 2-vCPU VM whose two
  vCPUs share a core, that alone slows the physics. So each round also runs a third chunk, the core again while
  the GCS process replays its measured CPU share (busy that fraction of every millisecond): "core RTF beside that
  load", and the server's share of it.
Then: 128 vehicles at speedup 0 (no client), 128 vehicles at 1x with bench/mavlink_loop.py's GCS (deadline misses)
and what lies under that row, paced by the same loop rule: `swarm sim` with no client, the in-process core alone, and
the core beside the GCS process's measured CPU load replayed (a 2-vCPU VM's vCPUs can share a core), with how long
one tick's work takes; and the time from process start to the first HEARTBEAT of `swarm sim --vehicles 1` (5 runs)
next to the time to import the libraries underneath (numpy, numba, pybullet, pymavlink).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for _p in (ROOT, ROOT / "bench"):
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))

from mavlink_loop import idle_loop_misses, paced_at_1x, process_cpu_s, run_case  # noqa: E402

SETPOINT = (0.5, 0.0, 0.0)
CHUNK_S = 2.0               # sim s per chunk: 80 ms of wall at 8 vehicles (half a second was 20 ms)
GCS_RATE_HZ = 50.0


def bound_block(n: int) -> tuple[int, list[socket.socket]]:
    """n UDP sockets bound at base + 10 k (kept open: bind first, then use)."""
    import random
    rng = random.Random()
    for _ in range(200):
        base = rng.randrange(20000, 60000 - 10 * n, 10)
        socks: list[socket.socket] = []
        try:
            for k in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + 10 * k))
            return base, socks
        except OSError:
            for s in socks:
                s.close()
    raise RuntimeError("no free block of UDP ports")


# ---- the GCS process ----------------------------------------------------------------------------
def busy_for(duty, stop) -> None:
    """While duty.value > 0: keep this CPU busy that fraction of every millisecond (the GCS's load, replayed)."""
    while duty.value > 0 and not stop.is_set():
        t0 = time.perf_counter()
        busy_until = t0 + duty.value * 1e-3
        while time.perf_counter() < busy_until:
            pass
        rest = t0 + 1e-3 - time.perf_counter()
        if rest > 0:
            time.sleep(rest)


def gcs_main(base: int, n: int, ready, stop, start_ms, out, duty) -> None:
    """Bind every push port, heartbeat at 1 Hz, ask for LOCAL_POSITION_NED and ATTITUDE at 50 Hz, count those
    stamped (time_boot_ms) from `start_ms` on, by a header scan (no full decode, so this process stays light).
    While `duty` is set, replay that CPU load instead (busy_for)."""
    import select

    from pymavlink.dialects.v20 import ardupilotmega as mav
    socks = []
    for k in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.bind(("127.0.0.1", base + 10 * k))
        s.setblocking(False)
        socks.append(s)
    index = {s: k for k, s in enumerate(socks)}
    me = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    hb = me.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(me)
    addrs: list = [None] * n
    asked = [False] * n
    counts = {mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0, mav.MAVLINK_MSG_ID_ATTITUDE: 0}
    frames = 0
    next_hb = 0.0
    ready.set()
    while not stop.is_set():
        if duty.value > 0:
            busy_for(duty, stop)
        now = time.monotonic()
        if now >= next_hb:
            next_hb = now + 1.0
            for k, a in enumerate(addrs):
                if a is not None:
                    socks[k].sendto(hb, a)
        readable, _, _ = select.select(socks, [], [], 0.05)
        for s in readable:
            k = index[s]
            while True:
                try:
                    data, addr = s.recvfrom(65535)
                except BlockingIOError:
                    break
                if addrs[k] is None:
                    addrs[k] = addr
                if not asked[k]:
                    asked[k] = True
                    sysid = data[5] if data[:1] == b"\xfd" else 1
                    for mid in counts:
                        s.sendto(me.command_long_encode(sysid, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid,
                                                        1e6 / GCS_RATE_HZ, 0, 0, 0, 0, 0).pack(me), addr)
                    s.sendto(hb, addr)
                i = 0
                while i + 12 <= len(data) and data[i] == 0xFD:      # MAVLink 2 frames, unsigned
                    mid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
                    if mid in counts and int.from_bytes(data[i + 10:i + 14], "little") >= start_ms.value:
                        counts[mid] += 1
                    frames += 1
                    i += 12 + data[i + 1]
    out.put({"counts": counts, "frames": frames, "asked": sum(asked)})
    for s in socks:
        s.close()


# ---- one N: server chunks against core chunks ---------------------------------------------------
def airborne_server(n: int, udp_base: int, speedup: float = 0.0, send_thread: bool = True):
    """A SwarmServer built for `speedup` (its telemetry schedule: one batch at 0, each vehicle its own phase
    paced), every vehicle airborne at 1 m flying SETPOINT; the take-off runs flat out whatever `speedup`."""
    from autopilot.modes import LandedState, Mode
    from sitl_runner.server import SimConfig, SwarmServer

    server = SwarmServer(SimConfig(vehicles=n, speedup=speedup, udp_base=udp_base, tcp_base=0, param_dir=None,
                                   send_thread=send_thread))
    server.cfg.speedup = 0.0
    for v in server.swarm.vehicles:
        v.set_mode(Mode.GUIDED)
        ok, why = v.arm()
        if not ok:
            raise RuntimeError(why)
        v.takeoff(1.0)
    for _ in range(20):
        server.run(0.5, install_signals=False)
        if all(v.landed_state == LandedState.IN_AIR for v in server.swarm.vehicles):
            break
    else:
        raise RuntimeError("not every vehicle got airborne")
    for v in server.swarm.vehicles:
        v.guided_velocity(SETPOINT)
    server.run(1.0, install_signals=False)
    server.cfg.speedup = speedup
    return server


def compare(n: int, rounds: int, gcs: bool) -> dict:
    base, holders = bound_block(n)
    for s in holders:            # the block was free a moment ago; the GCS (or nobody) binds it again now
        s.close()
    proc = None
    if gcs:
        ctx = mp.get_context("spawn")
        ready, stop, out, start_ms = ctx.Event(), ctx.Event(), ctx.Queue(), ctx.Value("d", float("inf"))
        duty = ctx.Value("d", 0.0)
        proc = ctx.Process(target=gcs_main, args=(base, n, ready, stop, start_ms, out, duty), daemon=True)
        proc.start()
        ready.wait(60)
    server = airborne_server(n, base)
    from speed_vs_pyflyt import airborne_swarm
    core = airborne_swarm(n)
    for prm in [*server.swarm.params, *core.params]:
        prm.set("SIM_BATT_DRAIN", 0.0)           # every vehicle flies every round
    try:
        if gcs:
            server.run(1.0, install_signals=False)      # requests answered, rates switched to 50 Hz
        sw = server.swarm
        t_sim = {"server": 0.0, "core": 0.0, "core_loaded": 0.0}
        wall = {"server": 0.0, "core": 0.0, "core_loaded": 0.0}
        cpu = {"server": 0.0, "core": 0.0, "core_loaded": 0.0}
        gcs_cpu_s = 0.0
        frames0 = sum(ep.tx_frames for ep in server.endpoints)
        if gcs:
            start_ms.value = sw.time_s * 1000 + 1      # the GCS counts what is stamped from here on
        for _ in range(rounds):
            for v in [*sw.vehicles, *core.vehicles]:
                v.guided_velocity(SETPOINT)
            s0, w0, c0 = sw.time_s, time.perf_counter(), time.process_time()
            g0 = process_cpu_s(proc.pid) if proc is not None else 0.0
            server.run(CHUNK_S, install_signals=False)
            wall["server"] += time.perf_counter() - w0
            cpu["server"] += time.process_time() - c0
            t_sim["server"] += sw.time_s - s0
            if proc is not None:
                gcs_cpu_s += process_cpu_s(proc.pid) - g0
            sides = [("core", 0.0)]
            if proc is not None:       # the core again, the GCS's CPU load so far replayed on the other core
                sides.append(("core_loaded", min(1.0, gcs_cpu_s / wall["server"])))
            for side, load in sides:
                if proc is not None:
                    duty.value = load
                s0, w0, c0 = core.time_s, time.perf_counter(), time.process_time()
                core.run_for(CHUNK_S)
                wall[side] += time.perf_counter() - w0
                cpu[side] += time.process_time() - c0
                t_sim[side] += core.time_s - s0
            if proc is not None:
                duty.value = 0.0
        frames = sum(ep.tx_frames for ep in server.endpoints) - frames0
        airborne = int((sw.world.state.pos_m[:, 2] > 0.5).sum() + (core.world.state.pos_m[:, 2] > 0.5).sum())
        got = None
        if proc is not None:
            stop.set()
            got = out.get(timeout=60)
    finally:
        server.close()
        core.close()
        if proc is not None:
            proc.join(10)
            if proc.is_alive():
                proc.terminate()
    rtf = {k: t_sim[k] / wall[k] for k in wall if wall[k] > 0}
    cpu_rtf = {k: t_sim[k] / cpu[k] for k in cpu if cpu[k] > 0}
    row = {"vehicles": n, "gcs": gcs, "rtf_server": rtf["server"], "rtf_core": rtf["core"],
           "ratio_wall": rtf["server"] / rtf["core"], "cpu_rtf_server": cpu_rtf["server"],
           "cpu_rtf_core": cpu_rtf["core"], "ratio_cpu": cpu_rtf["server"] / cpu_rtf["core"],
           "mavlink_ms_per_vehicle_sim_s": (cpu["server"] / t_sim["server"] - cpu["core"] / t_sim["core"]) / n * 1e3,
           "frames_per_vehicle_sim_s": frames / n / t_sim["server"], "airborne": airborne, "of": 2 * n}
    if got is not None:
        row["gcs_cpu_share"] = gcs_cpu_s / wall["server"]
        row["rtf_core_loaded"] = rtf["core_loaded"]
        row["ratio_wall_loaded"] = rtf["server"] / rtf["core_loaded"]
        # per sim second of the server's chunks (the core chunks send nothing)
        row["gcs_hz_per_vehicle"] = {str(k): v / n / t_sim["server"] for k, v in got["counts"].items()}
        row["gcs_asked"] = got["asked"]
    return row


# ---- the training path --------------------------------------------------------------------------
TRAINING = (("goto", 64, {}), ("swap-8", 8, {"n_agents": 8}), ("swarm_goto-16", 8, "preset"))   # preset: swarm train's


def training_path(label: str, rounds: int = 16, seconds: float = 1.0) -> dict:
    """Agent-steps/s of the packed training env (random actions) against two PyBullet-only floors for the same
    vehicles, as vehicle-ticks per second, in one process: bench/speed_vs_pyflyt.py's (that many vehicles in
    an empty world, rays at 20 Hz) and the same calls in a copy of the env's own world (its obstacles, its
    parked vehicles, rays only if it casts them: `speed_vs_pyflyt.floor_in_world`). `rounds` alternations of
    `seconds` of the env and half that of each floor, so all see the same machine load; each round's own share
    (its env rate over the floors measured right after it) is returned too, since one slow second of the VM
    moves a whole run's share by several points."""
    import numpy as np

    from rl_agents.registry import make_vec_env
    sys.path.insert(0, str(ROOT / "bench"))
    from speed_vs_pyflyt import floor_in_world, pybullet_floor
    task, num_envs, opts = next((t.split("-")[0], e, o) for t, e, o in TRAINING if t == label)
    if opts == "preset":                        # what `swarm train TASK` flies (16 slots, 2-16 flying, 120 Hz)
        from rl_agents.registry import resolve_task
        opts = dict(resolve_task(task).preset.task)
    env = make_vec_env(task, num_envs=num_envs, seed=0, **opts)
    twin = make_vec_env(task, num_envs=num_envs, seed=0, **opts)        # the world the second floor flies
    twin.reset()
    vehicles = num_envs * (env.num_agents + env.core.task.n_npcs)
    ticks = env.core.sim.cfg.ticks_per_step
    rng = np.random.default_rng(0)
    env.reset()
    act = lambda: rng.uniform(-1, 1, (num_envs, env.num_agents, env.act_dim))   # noqa: E731
    for _ in range(10):
        env.step(act())
    steps, wall, floor_us, world_us, round_ratios, round_world_ratios = 0, 0.0, [], [], [], []
    for _ in range(rounds):
        t0, n = time.perf_counter(), 0
        while time.perf_counter() - t0 < seconds:
            env.step(act())
            n += 1
        took = time.perf_counter() - t0
        steps, wall = steps + n, wall + took
        floor_us.append(pybullet_floor(vehicles, seconds / 2)["us_per_vehicle_tick"])
        world = twin.core.sim.world
        world_us.append(floor_in_world(world, seconds / 2, rays=world.range_finders))
        round_us = took / (n * ticks * vehicles) * 1e6
        round_ratios.append(floor_us[-1] / round_us)
        round_world_ratios.append(world_us[-1] / round_us)
    twin.close()
    ours_vt = steps * ticks * vehicles / wall
    floor_vt, world_vt = 1e6 / statistics.mean(floor_us), 1e6 / statistics.mean(world_us)
    return {"label": label, "vehicles": vehicles, "agent_steps_per_s": steps * num_envs * env.num_agents / wall,
            "vehicle_ticks_per_s": ours_vt, "floor_vehicle_ticks_per_s": floor_vt, "ratio": ours_vt / floor_vt,
            "world_floor_vehicle_ticks_per_s": world_vt, "world_ratio": ours_vt / world_vt,
            "round_ratios": round_ratios, "round_world_ratios": round_world_ratios}


# ---- start-up -----------------------------------------------------------------------------------
def first_heartbeat_s() -> float:
    """Wall seconds from starting `swarm sim --vehicles 1` to its first HEARTBEAT on the push port."""
    from pymavlink.dialects.v20 import ardupilotmega as mav
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(30)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "swarm_cli.main", "sim", "--vehicles", "1", "--udp-base",
                             str(s.getsockname()[1]), "--tcp-base", "0", "--param-dir", "", "--duration", "1"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    parser = mav.MAVLink(None)
    try:
        while True:
            if any(m.get_type() == "HEARTBEAT" for m in parser.parse_buffer(s.recv(4096)) or []):
                return time.perf_counter() - t0
    finally:
        proc.wait(30)
        s.close()


def import_s(modules: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", f"import {modules}"], check=True)
    return time.perf_counter() - t0


def core_at_1x(n: int, sim_s: float, load_share: float = 0.0, landed: bool = False) -> dict:
    """The floor under the 1x rows: the in-process core (no MAVLink; range finders and modes in swarm sim's
    groups) paced by swarm sim's loop rule, airborne or (`landed`) on the ground as `swarm sim` starts; with
    `load_share`, beside another process busy that share of every millisecond (a GCS's measured CPU load,
    replayed)."""
    from speed_vs_pyflyt import airborne_swarm

    from sitl_runner.server import spread_over_ticks
    from sitl_runner.swarm import SimSwarm
    if landed:                   # parked at rest, as swarm sim parks them (sitl.parking)
        s = SimSwarm(n, scenario="empty", model="crazyflie2x", seed=0)
        s.world.sleep_at_rest = True
    else:
        s = airborne_swarm(n)
    spread_over_ticks(s)

    def renew() -> None:
        for v in s.vehicles:
            v.guided_velocity(SETPOINT)
    proc = None
    if load_share > 0:
        ctx = mp.get_context("spawn")
        stop, duty = ctx.Event(), ctx.Value("d", min(load_share, 1.0))
        proc = ctx.Process(target=busy_for, args=(duty, stop), daemon=True)
        proc.start()
        time.sleep(1.0)
    try:
        return paced_at_1x(s.step, s.world.dt, sim_s, renew)
    finally:
        if proc is not None:
            stop.set()
            proc.join(5)


def server_at_1x(n: int, sim_s: float, gcs: bool = False) -> dict:
    """`swarm sim --speedup 1`, airborne, nobody listening or (`gcs`) bench/mavlink_loop.py's GCS process
    decoding everything every vehicle sends."""
    from mavlink_loop import gcs_main

    base, holders = bound_block(n)
    for h in holders:
        h.close()
    proc = None
    if gcs:
        ctx = mp.get_context("spawn")
        ready, stop, out = ctx.Event(), ctx.Event(), ctx.Queue()
        proc = ctx.Process(target=gcs_main, args=(base, n, sim_s + 120.0, 0, ready, stop, out), daemon=True)
        proc.start()
        ready.wait(30)
    server = airborne_server(n, base, speedup=1.0)
    try:
        server.run(0.5, install_signals=False)          # at 1x: the GCS has heard every vehicle
        server.stats = type(server.stats)()
        c0, w0 = time.process_time(), time.perf_counter()
        g0 = process_cpu_s(proc.pid) if proc is not None else 0.0
        st = server.run(sim_s, install_signals=False)
        wall = time.perf_counter() - w0
        res = {"misses": st.deadline_misses, "ticks": st.ticks, "miss_pct": 100.0 * st.deadline_misses / st.ticks,
               "max_late_ms": 1e3 * st.max_lateness_s, "cpu_pct": 100.0 * (time.process_time() - c0) / wall}
        if proc is not None:
            res["gcs_cpu_share"] = (process_cpu_s(proc.pid) - g0) / wall
            stop.set()
            res["gcs_msgs_per_s"] = sum(out.get(timeout=30)["counts"]) / wall
    finally:
        server.close()
        if proc is not None:
            proc.join(10)
            if proc.is_alive():
                proc.terminate()
    return res


def _spread(ratios: list[float]) -> str:
    """min / median / max of per-round shares, in %."""
    return "/".join(f"{100 * x:.0f}" for x in (min(ratios), statistics.median(ratios), max(ratios))) + " %"


def child(args: list[str]) -> dict:
    proc = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"sim_vs_core {' '.join(args)} failed:\n{proc.stderr[-2000:]}")
    return json.loads([ln for ln in proc.stdout.splitlines() if ln.startswith("{")][-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", default="8,32,64")
    ap.add_argument("--rounds", type=int, default=10, help="chunks of CHUNK_S (2) sim seconds per side")
    ap.add_argument("--no-128", action="store_true")
    ap.add_argument("--no-startup", action="store_true")
    ap.add_argument("--training", action="store_true", help="only the training path against the PyBullet floor")
    ap.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--gcs", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--realtime", choices=("gcs", "gcs_airborne", "none", "core", "core_landed"),
                    help=argparse.SUPPRESS)
    ap.add_argument("--load", type=float, default=0.0, help=argparse.SUPPRESS)
    ap.add_argument("--train-worker", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.train_worker:
        print(json.dumps(training_path(args.train_worker)), flush=True)
        return 0
    if args.training:
        for label, _, _ in TRAINING:
            r = child(["--train-worker", label])
            print(f"training path {label}: {r['agent_steps_per_s']:.0f} agent-steps/s, {r['vehicles']} vehicles, "
                  f"{r['vehicle_ticks_per_s']:.0f} vehicle-ticks/s = {100 * r['ratio']:.0f} % of the PyBullet-only "
                  f"floor ({r['floor_vehicle_ticks_per_s']:.0f}), {100 * r['world_ratio']:.0f} % of the floor in "
                  f"its own world ({r['world_floor_vehicle_ticks_per_s']:.0f}) (goal >= 60 %: "
                  f"{'met' if min(r['ratio'], r['world_ratio']) >= 0.6 else 'NOT met'} on both); rounds: "
                  f"{_spread(r['round_ratios'])} of the floor, {_spread(r['round_world_ratios'])} of its own world's",
                  flush=True)
        return 0
    if args.worker is not None:
        if args.realtime in ("core", "core_landed"):
            res = core_at_1x(args.worker, 20.0, args.load, landed=args.realtime == "core_landed")
        elif args.realtime in ("none", "gcs_airborne"):
            res = server_at_1x(args.worker, 20.0, gcs=args.realtime == "gcs_airborne")
        elif args.realtime:
            floor = idle_loop_misses(10.0)
            r = run_case(args.worker, 1.0, 20.0)
            res = {"vehicles": args.worker, "miss_pct": r.miss_pct, "misses": r.misses, "ticks": r.ticks,
                   "max_late_ms": r.max_late_ms, "cpu_pct": r.cpu_pct, "gcs_msgs_per_s": r.gcs_msgs / r.wall_s,
                   "gcs_cpu_share": r.gcs_cpu_s / r.wall_s, "idle_floor_miss_pct": 100 * floor[0] / floor[1]}
        else:
            res = compare(args.worker, args.rounds, args.gcs)
        print(json.dumps(res), flush=True)
        return 0

    print(f"machine: {os.cpu_count()} cores, {platform.processor() or platform.machine()}, Python "
          f"{platform.python_version()}; {time.strftime('%Y-%m-%d %H:%M')}; load average at start "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}", flush=True)
    rows = []
    ns = [int(x) for x in args.vehicles.split(",") if x]
    for n in ns + ([] if args.no_128 else [128]):
        for gcs in (False, True):
            if n == 128 and gcs:
                continue
            r = child(["--worker", str(n), "--rounds", str(args.rounds)] + (["--gcs"] if gcs else []))
            rows.append(r)
            print(json.dumps(r), file=sys.stderr, flush=True)
    print("| vehicles | client | `swarm sim` RTF | in-process core RTF | share (wall) | share (CPU) | goal | "
          "MAVLink CPU per vehicle per sim s | frames sent per vehicle per sim s | GCS got (Hz per vehicle) | "
          "GCS CPU (of a core) | core RTF beside that load | share of it |")
    print("|---:|---|---:|---:|---:|---:|---|---:|---:|---|---:|---:|---:|")
    for r in rows:
        goal = 0.6 if r["gcs"] else 0.8
        got = ", ".join(f"{v:.1f}" for v in r.get("gcs_hz_per_vehicle", {}).values()) or "–"
        ok = "met" if r["ratio_wall"] >= goal else "NOT met"     # RTF is wall time (CPU counts the sender thread)
        print(f"| {r['vehicles']} | {'GCS 50 Hz LPN+ATT' if r['gcs'] else 'none'} | {r['rtf_server']:.2f}× | "
              f"{r['rtf_core']:.2f}× | {100 * r['ratio_wall']:.0f} % | {100 * r['ratio_cpu']:.0f} % | "
              f"≥ {100 * goal:.0f} %: {ok} | {r['mavlink_ms_per_vehicle_sim_s']:.2f} ms | "
              f"{r['frames_per_vehicle_sim_s']:.0f} | {got} | " + (
                  f"{100 * r['gcs_cpu_share']:.0f} % | {r['rtf_core_loaded']:.2f}× | "
                  f"{100 * r['ratio_wall_loaded']:.0f} % |" if r["gcs"] else "– | – | – |"))
    if not args.no_128:
        rt = child(["--worker", "128", "--realtime", "gcs"])
        print(f"128 vehicles at 1x, on the ground, with a GCS (bench/mavlink_loop.py's): deadline misses "
              f"{rt['miss_pct']:.2f} % "
              f"({rt['misses']}/{rt['ticks']}), max late {rt['max_late_ms']:.1f} ms, loop CPU {rt['cpu_pct']:.0f} % "
              f"of a core, GCS got {rt['gcs_msgs_per_s']:.0f} msg/s using {100 * rt['gcs_cpu_share']:.0f} % of a core; "
              f"an idle 240 Hz loop missed {rt['idle_floor_miss_pct']:.2f} % "
              f"(goal < 1 %: {'met' if rt['miss_pct'] < 1 else 'NOT met'})", flush=True)
        r = child(["--worker", "128", "--realtime", "core_landed"])
        print(f"128 vehicles at 1x, on the ground, in-process core (no MAVLink): deadline misses {r['miss_pct']:.2f} % "
              f"({r['misses']}/{r['ticks']}), max late {r['max_late_ms']:.1f} ms, loop CPU {r['cpu_pct']:.0f} % of a "
              f"core; one tick's work p50 / p99 {r['tick_ms']['p50']:.2f} / {r['tick_ms']['p99']:.2f} ms", flush=True)
        load = ["--load", f"{rt['gcs_cpu_share']:.3f}"]
        for kind, extra in (("in-process core (no MAVLink)", ["core"]), ("`swarm sim`, no client", ["none"]),
                            ("`swarm sim`, the same GCS", ["gcs_airborne"]),
                            ("in-process core beside the GCS's CPU load, replayed", ["core", *load])):
            r = child(["--worker", "128", "--realtime", *extra])
            work = "" if "tick_ms" not in r else (
                f"; one tick's work p50 / p99 {r['tick_ms']['p50']:.2f} / {r['tick_ms']['p99']:.2f} ms, "
                f"{r['ticks_over_period_pct']:.1f} % of ticks longer than the 4.17 ms period")
            if "gcs_msgs_per_s" in r:
                work = (f"; GCS got {r['gcs_msgs_per_s']:.0f} msg/s using {100 * r['gcs_cpu_share']:.0f} % of a core "
                        f"(goal < 1 %: {'met' if r['miss_pct'] < 1 else 'NOT met'})")
            print(f"128 vehicles at 1x, airborne, {kind}: deadline misses {r['miss_pct']:.2f} % "
                  f"({r['misses']}/{r['ticks']}), max late {r['max_late_ms']:.1f} ms, loop CPU {r['cpu_pct']:.0f} % "
                  f"of a core{work}", flush=True)
    if not args.no_startup:
        runs = [first_heartbeat_s() for _ in range(5)]
        floor = [import_s("numpy, numba, pybullet, pymavlink.dialects.v20.ardupilotmega") for _ in range(3)]
        med = statistics.median(runs)
        print(f"start-up to the first HEARTBEAT (1 vehicle, from process start): median {med:.2f} s, "
              f"runs {', '.join(f'{x:.2f}' for x in runs)} (goal <= 1.5 s: {'met' if med <= 1.5 else 'NOT met'}); "
              f"importing numpy, numba, pybullet and pymavlink alone: median {statistics.median(floor):.2f} s")
    print(f"load average at the end {' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
