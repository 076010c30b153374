"""Input flood benchmark: does a flood on one vehicle's link slow only that link?

    .venv/bin/python bench/mavlink_flood.py [--seconds S] [--rate BYTES_PER_S]

4 vehicles at 1x (a SwarmServer in this process, as `swarm sim` runs it) and, in other processes, a GCS on
every vehicle's UDP push port (decodes everything, 1 Hz HEARTBEAT back, a COMMAND_LONG to vehicle 1 every
100 ms over UDP, timed to its ACK) and, per case, a flooder sending valid unsigned HEARTBEATs at vehicle 1:
- quiet:     no flood (the baseline, measured in the same run);
- tcp flood: --rate bytes/s over a TCP connection to vehicle 1 (issue 13: 2 MB/s gave 2023 deadline misses in
             2476 ticks and a 1.4 s telemetry gap on vehicle 2 before the receive budget);
- udp flood: --rate bytes/s in 1 KB datagrams at vehicle 1's UDP socket, the one its GCS commands arrive on.
Goals (issue 13): under a flood the other vehicles keep < 1 % deadline misses and steady telemetry (largest
gap between their 4 Hz GLOBAL_POSITION_INT <= 0.5 s), and vehicle 1 answers every command over UDP during a TCP
flood. Figures are printed side by side; docs/benchmarks.md ("Input floods") records them.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import resource
import select
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "bench"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from mavlink_loop import free_base, idle_loop_misses, pct  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

from sitl_runner.server import PORT_STRIDE, SimConfig, SwarmServer  # noqa: E402

VEHICLES = 4
GOALS = {"miss_pct": 1.0, "gap_s": 0.5}


def gcs_main(base: int, n: int, seconds: float, ready, stop, out) -> None:
    """Decode every vehicle's push port; heartbeat each at 1 Hz; command vehicle 1 every 100 ms."""
    socks = []
    for i in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.bind(("127.0.0.1", base + PORT_STRIDE * i))
        s.setblocking(False)
        socks.append(s)
    parsers = [mav.MAVLink(None) for _ in range(n)]
    me = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    heartbeat = me.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(me)
    addrs: list[tuple[str, int] | None] = [None] * n
    position_times: list[list[float]] = [[] for _ in range(n)]
    rtts: list[float] = []
    lost = 0
    pending: float | None = None
    next_cmd = next_hb = 0.0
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
        if pending is None and now >= next_cmd and addrs[0] is not None:
            cmd = me.command_long_encode(1, 1, mav.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0).pack(me)
            pending = time.perf_counter()
            socks[0].sendto(cmd, addrs[0])
        elif pending is not None and now - pending > 1.0:
            lost += 1
            pending, next_cmd = None, now + 0.1
        readable, _, _ = select.select(socks, [], [], 0.005)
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
                    kind = m.get_type()
                    if kind == "GLOBAL_POSITION_INT":
                        position_times[i].append(t_rx)
                    elif kind == "COMMAND_ACK" and i == 0 and pending is not None \
                            and m.command == mav.MAV_CMD_GET_HOME_POSITION:
                        rtts.append(t_rx - pending)
                        pending, next_cmd = None, t_rx + 0.1
    out.put({"position_times": position_times, "rtts": rtts, "lost": lost})
    for s in socks:
        s.close()


def flood_main(kind: str, addr: tuple[str, int], rate: float, seconds: float, ready, start, out) -> None:
    """Valid HEARTBEATs at `rate` bytes/s for `seconds` once `start` is set; TCP also drains what comes back."""
    g = mav.MAVLink(None, srcSystem=250, srcComponent=1)
    frame = g.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(g)
    if kind == "tcp":
        sock = socket.create_connection(addr, timeout=5)
        block = frame * (16384 // len(frame))
    else:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        block = frame * (1024 // len(frame))
    sock.setblocking(False)
    ready.set()
    start.wait(120)
    sent = 0
    t0 = time.perf_counter()
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    while (elapsed := time.perf_counter() - t0) < seconds:
        if sent < elapsed * rate:
            try:
                sent += sock.send(block) if kind == "tcp" else sock.sendto(block, addr)
            except (BlockingIOError, OSError):
                time.sleep(0.0005)
        else:
            time.sleep(0.0005)
        if kind == "tcp":
            try:
                sock.recv(65536)
            except BlockingIOError:
                pass
    sock.close()
    ru = resource.getrusage(resource.RUSAGE_SELF)
    out.put({"sent": sent, "seconds": time.perf_counter() - t0,
             "cpu_s": (ru.ru_utime + ru.ru_stime) - (ru0.ru_utime + ru0.ru_stime)})


@dataclass
class Case:
    name: str
    sim_s: float = 0.0
    wall_s: float = 0.0
    ticks: int = 0
    misses: int = 0
    max_late_ms: float = 0.0
    cpu_s: float = 0.0
    others_gap_s: float = 0.0        # largest gap between GLOBAL_POSITION_INT of vehicles 2..4
    rtts_ms: list[float] = field(default_factory=list)
    lost: int = 0
    offered_bps: float = 0.0         # what the flooder got into its socket per second
    consumed_bps: float = 0.0        # flood bytes vehicle 1 parsed per second
    flooder_cpu_s: float = 0.0       # the flooding process's own CPU time (it shares the machine)
    rested: int = 0                  # times a socket used up its share

    @property
    def miss_pct(self) -> float:
        return 100.0 * self.misses / max(self.ticks, 1)


def run_case(name: str, flood: str | None, seconds: float, rate: float) -> Case:
    base = free_base(VEHICLES)
    server = SwarmServer(SimConfig(vehicles=VEHICLES, speedup=1.0, udp_base=base, tcp_base=base, param_dir=None))
    ctx = mp.get_context("spawn")
    ready, stop, out, start, flood_out = ctx.Event(), ctx.Event(), ctx.Queue(), ctx.Event(), ctx.Queue()
    flood_ready = ctx.Event()
    gcs = ctx.Process(target=gcs_main, args=(base, VEHICLES, seconds + 60, ready, stop, out), daemon=True)
    gcs.start()
    flooder = None
    try:
        ready.wait(30)
        if flood is not None:
            target = ("127.0.0.1", base) if flood == "tcp" else ("127.0.0.1", server.udp[0].port)
            flooder = ctx.Process(target=flood_main, args=(flood, target, rate, seconds, flood_ready, start,
                                                           flood_out), daemon=True)
            flooder.start()
            flood_ready.wait(60)                               # connected (TCP: in the listen backlog)
        server.run(1.0, install_signals=False)                 # warm-up: the GCS learns the addresses, TCP connects
        server.stats = type(server.stats)()
        rx0, rested0 = server.endpoints[0].rx_messages, server.poller.rested
        start.set()
        r0 = resource.getrusage(resource.RUSAGE_SELF)
        t0 = time.perf_counter()
        stats = server.run(seconds, install_signals=False)
        t1 = time.perf_counter()
        r1 = resource.getrusage(resource.RUSAGE_SELF)
        rx = server.endpoints[0].rx_messages - rx0
        stop.set()
        result = out.get(timeout=30)
        flooded = flood_out.get(timeout=30) if flooder is not None else {"sent": 0, "seconds": 1.0, "cpu_s": 0.0}
    finally:
        for proc in (gcs, flooder):
            if proc is not None:
                proc.join(10)
                if proc.is_alive():
                    proc.terminate()
        server.close()
    times = result["position_times"]
    gaps = [b - a for ts in times[1:] for a, b in zip([t for t in ts if t >= t0], [t for t in ts if t >= t0][1:],
                                                         strict=False) if b <= t1]
    frame_len = 21
    return Case(name, stats.sim_s, stats.wall_s, stats.ticks, stats.deadline_misses, stats.max_lateness_s * 1e3,
                (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime), max(gaps, default=float("nan")),
                [x * 1e3 for x in result["rtts"]], result["lost"], flooded["sent"] / flooded["seconds"],
                rx * frame_len / stats.wall_s if flood else 0.0, flooded["cpu_s"], server.poller.rested - rested0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="measured seconds per case")
    ap.add_argument("--rate", type=float, default=2e6, help="flood bytes per second offered")
    args = ap.parse_args(argv)
    floor = idle_loop_misses(5.0)
    cases = [run_case("quiet", None, args.seconds, args.rate),
             run_case("tcp flood", "tcp", args.seconds, args.rate),
             run_case("udp flood", "udp", args.seconds, args.rate)]
    print(f"machine: {platform.processor() or platform.machine()}, {mp.cpu_count()} cores, "
          f"Python {platform.python_version()}, load avg {' '.join(f'{x:.2f}' for x in os.getloadavg())}; "
          f"an idle 240 Hz loop missed {floor[0]}/{floor[1]} deadlines ({100 * floor[0] / floor[1]:.2f} %)")
    print(f"{VEHICLES} vehicles at 1x, {args.seconds:g} s per case, "
          f"flood offered {args.rate / 1e6:g} MB/s of HEARTBEATs")
    quiet = cases[0]
    head = f"{'case':<10} {'misses':>16} {'max late':>9} {'speed':>6} {'CPU':>5} {'v2-4 gap':>9} " \
           f"{'v1 cmd p50/p99/lost':>22} {'flood in':>10} {'parsed':>10} {'rested':>7} {'flooder CPU':>11}"
    print(head)
    ok = True
    for c in cases:
        lat = c.rtts_ms
        print(f"{c.name:<10} {c.miss_pct:>7.2f} % {c.misses:>4}/{c.ticks:<4} {c.max_late_ms:>6.1f} ms "
              f"{c.sim_s / c.wall_s:>5.2f}x {100 * c.cpu_s / c.wall_s:>4.0f}% {c.others_gap_s:>7.2f} s "
              f"{pct(lat, 50):>7.2f}/{pct(lat, 99):>6.2f} ms/{c.lost:<3} "
              f"{c.offered_bps / 1e3:>7.0f} kB/s {c.consumed_bps / 1e3:>6.0f} kB/s {c.rested:>7} "
              f"{100 * c.flooder_cpu_s / c.wall_s:>10.0f}%")
        ok &= c.miss_pct < GOALS["miss_pct"] and c.others_gap_s <= GOALS["gap_s"]
    tcp = cases[1]
    ok &= tcp.lost == 0
    udp = cases[2]
    print(f"ratios to quiet: deadline misses tcp {tcp.misses / max(quiet.misses, 1):.2f}, "
          f"udp {udp.misses / max(quiet.misses, 1):.2f} (quiet counted as 1 if 0); "
          f"loop CPU tcp {tcp.cpu_s / quiet.cpu_s:.2f}, udp {udp.cpu_s / quiet.cpu_s:.2f}")
    print(f"goals: misses < {GOALS['miss_pct']:g} %, other vehicles' telemetry gap <= {GOALS['gap_s']:g} s, "
          f"vehicle 1 answers every command over UDP during the TCP flood: {'met' if ok else 'NOT met'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
