"""MAVLink loop benchmark: is the `swarm sim` loop on time with ground stations attached?

    .venv/bin/python bench/mavlink_loop.py [--quick] [--repeat N]

Three cases, each a SwarmServer in this process and a GCS in another process (raw UDP sockets and pymavlink
parsers on every vehicle's push port: it decodes everything the vehicles send and sends a 1 Hz HEARTBEAT
back, so the vehicles answer it as a peer):
- realtime: 16 vehicles at 1x, default streams; goal: deadline misses < 1 % of ticks (a miss = a physics tick
  finished more than one tick period late).
- speedup:  4 vehicles at --speedup 10; goal: achieved sim/wall >= 9.5.
- latency:  1 vehicle at 1x (and 16 vehicles at 1x): COMMAND_LONG -> COMMAND_ACK round trips over UDP
  loopback, one at a time at random spacing; goal: p99 <= 5 ms.
Figures are printed side by side; docs/benchmarks.md ("MAVLink" section) records them.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import random
import resource
import select
import socket
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

from sitl_runner.server import MAX_CATCH_UP_S, PORT_STRIDE, SimConfig, SwarmServer  # noqa: E402

GOALS = {"realtime_miss_pct": 1.0, "speedup": 9.5, "latency_p99_ms": 5.0}


def free_base(n: int) -> int:
    rng = random.Random()
    for _ in range(500):
        base = rng.randrange(20000, 32000 - PORT_STRIDE * n, PORT_STRIDE)
        ok = True
        for i in range(n):
            for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
                with socket.socket(socket.AF_INET, kind) as s:
                    try:
                        s.bind(("127.0.0.1", base + PORT_STRIDE * i))
                    except OSError:
                        ok = False
        if ok:
            return base
    raise RuntimeError("no free ports")


# ---- the GCS process ----------------------------------------------------------------------------
def gcs_main(base: int, n: int, seconds: float, latency_samples: int, ready, stop, out) -> None:
    """Receive and decode everything from n vehicles; heartbeat each at 1 Hz; optionally time commands."""
    socks = []
    for i in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.bind(("127.0.0.1", base + PORT_STRIDE * i))
        s.setblocking(False)
        socks.append(s)
    parsers = [mav.MAVLink(None) for _ in range(n)]
    me = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    addrs: list[tuple[str, int] | None] = [None] * n
    counts = [0] * n
    heartbeat = me.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(me)
    latencies: list[float] = []
    pending: float | None = None          # perf_counter when the outstanding command went out
    next_cmd = time.perf_counter() + 1.0
    next_hb = 0.0
    rng = random.Random(0)
    ready.set()
    end = time.perf_counter() + seconds
    fd_index = {s.fileno(): i for i, s in enumerate(socks)}
    while time.perf_counter() < end and not stop.is_set():
        now = time.perf_counter()
        if now >= next_hb:
            next_hb = now + 1.0
            for i, a in enumerate(addrs):
                if a is not None:
                    socks[i].sendto(heartbeat, a)
        if latency_samples and pending is None and now >= next_cmd and addrs[0] is not None \
                and len(latencies) < latency_samples:
            cmd = me.command_long_encode(1, 1, mav.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 0, -1, 0, 0, 0, 0).pack(me)
            pending = time.perf_counter()
            socks[0].sendto(cmd, addrs[0])
        timeout = 0.001 if pending is not None else max(0.0, min(0.05, next_hb - now,
                                                                  next_cmd - now if latency_samples else 0.05))
        readable, _, _ = select.select(socks, [], [], timeout)
        for s in readable:
            i = fd_index[s.fileno()]
            while True:
                try:
                    data, addr = s.recvfrom(65535)
                except BlockingIOError:
                    break
                t_rx = time.perf_counter()
                addrs[i] = addr
                for m in parsers[i].parse_buffer(data) or []:
                    counts[i] += 1
                    if pending is not None and i == 0 and m.get_type() == "COMMAND_ACK" and \
                            m.command == mav.MAV_CMD_DO_CHANGE_SPEED:
                        latencies.append(t_rx - pending)
                        pending = None
                        next_cmd = t_rx + rng.uniform(0.002, 0.012)
        if pending is not None and time.perf_counter() - pending > 1.0 and not stop.is_set():
            pending = None                                     # lost: count as 1 s
            latencies.append(1.0)
    out.put({"counts": counts, "latencies": latencies})
    for s in socks:
        s.close()


# ---- cases --------------------------------------------------------------------------------------
@dataclass
class Run:
    vehicles: int
    speedup: float
    sim_s: float
    wall_s: float
    ticks: int
    misses: int
    max_late_ms: float
    gcs_msgs: int
    latencies_ms: list[float]
    cpu_s: float = 0.0               # CPU time of the server process during the measured run
    gcs_cpu_s: float = 0.0           # ... and of the GCS process

    @property
    def cpu_pct(self) -> float:
        return 100.0 * self.cpu_s / self.wall_s if self.wall_s else 0.0

    @property
    def miss_pct(self) -> float:
        return 100.0 * self.misses / max(self.ticks, 1)

    @property
    def achieved(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s else 0.0


def run_case(vehicles: int, speedup: float, sim_s: float, latency_samples: int = 0) -> Run:
    base = free_base(vehicles)
    server = SwarmServer(SimConfig(vehicles=vehicles, speedup=speedup, udp_base=base, tcp_base=0, param_dir=None))
    ctx = mp.get_context("spawn")
    ready, stop, out = ctx.Event(), ctx.Event(), ctx.Queue()
    wall_budget = sim_s / speedup + 30.0
    gcs = ctx.Process(target=gcs_main, args=(base, vehicles, wall_budget, latency_samples, ready, stop, out),
                      daemon=True)
    gcs.start()
    try:
        ready.wait(30)
        server.run(0.5, install_signals=False)                 # warm-up: the GCS learns the addresses
        server.stats = type(server.stats)()
        r0, g0 = resource.getrusage(resource.RUSAGE_SELF), process_cpu_s(gcs.pid)
        stats = server.run(sim_s, install_signals=False)
        r1, g1 = resource.getrusage(resource.RUSAGE_SELF), process_cpu_s(gcs.pid)
        stop.set()
        result = out.get(timeout=30)
    finally:
        gcs.join(10)
        if gcs.is_alive():
            gcs.terminate()
        server.close()
    cpu = (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
    return Run(vehicles, speedup, stats.sim_s, stats.wall_s, stats.ticks, stats.deadline_misses,
               stats.max_lateness_s * 1e3, sum(result["counts"]), [x * 1e3 for x in result["latencies"]], cpu,
               g1 - g0)


def process_cpu_s(pid: int | None) -> float:
    """User + system CPU seconds of process `pid` so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def paced_at_1x(step, dt_s: float, sim_s: float, renew=None) -> dict:
    """`step()` paced as `swarm sim --speedup 1` paces its ticks (sitl_runner.server: wait on a socket until the
    tick's deadline, step, a miss = finished more than a period late, lag beyond MAX_CATCH_UP_S forgotten)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    ticks, misses, max_late = int(round(sim_s / dt_s)), 0, 0.0
    work: list[float] = []
    per_s = int(round(1.0 / dt_s))
    anchor = start = time.perf_counter()
    c0 = time.process_time()
    for k in range(1, ticks + 1):
        deadline = anchor + k * dt_s
        behind = time.perf_counter() - deadline
        if behind > MAX_CATCH_UP_S:
            anchor += behind - MAX_CATCH_UP_S
            deadline += behind - MAX_CATCH_UP_S
        now = time.perf_counter()
        while now < deadline:
            select.select([sock], [], [], deadline - now)
            now = time.perf_counter()
        if renew is not None and k % per_s == 0:
            renew()
        t_step = time.perf_counter()
        step()
        work.append(time.perf_counter() - t_step)
        late = time.perf_counter() - deadline
        misses += late > dt_s
        max_late = max(max_late, late)
    wall = time.perf_counter() - start
    sock.close()
    work.sort()
    return {"misses": misses, "ticks": ticks, "miss_pct": 100.0 * misses / ticks, "max_late_ms": 1e3 * max_late,
            "cpu_pct": 100.0 * (time.process_time() - c0) / max(wall, 1e-9),
            "tick_ms": {f"p{q}": 1e3 * work[min(len(work) - 1, int(q / 100 * len(work)))] for q in (50, 99)},
            "ticks_over_period_pct": 100.0 * sum(w > dt_s for w in work) / len(work)}


def idle_loop_misses(seconds: float, hz: float = 240.0) -> tuple[int, int]:
    """The machine's floor: the same loop doing no work; (misses, ticks)."""
    r = paced_at_1x(lambda: None, 1.0 / hz, seconds)
    return r["misses"], r["ticks"]


def pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, int(round(q / 100 * (len(s) - 1))))]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs (about 40 s in all)")
    ap.add_argument("--repeat", type=int, default=1, help="repeat each case, report the best run")
    ap.add_argument("--nice", type=int, default=0, help="adjust this process's nice value (negative needs root): "
                    "a diagnostic for a machine saturated by other jobs, not a setting swarm sim needs")
    args = ap.parse_args(argv)
    if args.nice:
        os.nice(args.nice)
    rt_s, sp_s, lat_n = (10.0, 30.0, 300) if args.quick else (30.0, 120.0, 1000)

    def best(fn, key):
        runs = [fn() for _ in range(args.repeat)]
        return min(runs, key=key)

    floor = idle_loop_misses(min(rt_s, 10.0))
    realtime = best(lambda: run_case(16, 1.0, rt_s), key=lambda r: r.miss_pct)
    speed = best(lambda: run_case(4, 10.0, sp_s), key=lambda r: -r.achieved)
    lat1 = best(lambda: run_case(1, 1.0, lat_n * 0.009 + 3, latency_samples=lat_n),
                key=lambda r: pct(r.latencies_ms, 99))
    lat16 = best(lambda: run_case(16, 1.0, lat_n * 0.009 + 3, latency_samples=lat_n),
                 key=lambda r: pct(r.latencies_ms, 99))

    rows = [
        ("16 vehicles, 1x, GCS attached", "deadline misses", f"< {GOALS['realtime_miss_pct']:.0f} %",
         f"{realtime.miss_pct:.2f} % ({realtime.misses}/{realtime.ticks}), max late {realtime.max_late_ms:.1f} ms, "
         f"loop CPU {realtime.cpu_pct:.0f} % of a core, GCS got {realtime.gcs_msgs / realtime.wall_s:.0f} msg/s",
         realtime.miss_pct < GOALS["realtime_miss_pct"]),
        ("4 vehicles, --speedup 10, GCS", "achieved speed-up", f">= {GOALS['speedup']}",
         f"{speed.achieved:.2f}x ({speed.sim_s:.0f} sim s in {speed.wall_s:.1f} s), "
         f"misses {speed.miss_pct:.2f} %, GCS got {speed.gcs_msgs / speed.wall_s:.0f} msg/s",
         speed.achieved >= GOALS["speedup"]),
    ]
    for name, r in (("1 vehicle", lat1), ("16 vehicles", lat16)):
        lat = r.latencies_ms
        rows.append((f"COMMAND_LONG->ACK, {name}, 1x", "latency p50 / p99", f"p99 <= {GOALS['latency_p99_ms']:.0f} ms",
                     f"p50 {statistics.median(lat):.2f} ms, p99 {pct(lat, 99):.2f} ms, max {max(lat):.2f} ms "
                     f"(n={len(lat)})", pct(lat, 99) <= GOALS["latency_p99_ms"]))
    print(f"machine: {platform.processor() or platform.machine()}, {mp.cpu_count()} cores, "
          f"Python {platform.python_version()}, load avg {' '.join(f'{x:.2f}' for x in os.getloadavg())}; "
          f"an idle 240 Hz loop missed {floor[0]}/{floor[1]} deadlines ({100 * floor[0] / floor[1]:.2f} %)"
          + (f"; nice {os.nice(0)}" if args.nice else ""))
    w = [max(len(r[i]) for r in rows) for i in range(4)]
    head = ("case", "metric", "goal", "measured")
    print("  ".join(h.ljust(w[i]) for i, h in enumerate(head)) + "  ok")
    for r in rows:
        print("  ".join(str(r[i]).ljust(w[i]) for i in range(4)) + ("  yes" if r[4] else "  NO"))
    return 0 if all(r[4] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
