"""Live Foxglove view benchmark: what does `swarm sim --foxglove` cost the sim loop, with and without a client?

    .venv/bin/python bench/foxglove_live.py [--vehicles 16] [--seconds 20] [--repeat 2]

Cases, side by side in one run (a SwarmServer in this process, the Foxglove client in another process, as
the Foxglove app would be):
- flat out (--speedup 0): sim seconds per wall second, and the sim process's CPU time per sim second (its
  own threads and the SDK's, which serialise and send), with no view / a view nobody watches / a client that
  subscribes to every topic and reads all / a client that subscribes to every topic and never reads.
  Ratios are against "no view". Goal: a client that never reads costs no more than one that reads. On a
  shared machine the CPU-time column is the steadier one.
- real time (1x): deadline misses and loop CPU with a reading client vs no view.
docs/benchmarks.md ("Live Foxglove view") records the figures.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "tests"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from mavlink_loop import free_base  # noqa: E402

from ground_station.flightlog.foxglove_live import FoxgloveLiveView  # noqa: E402
from sitl_runner.server import SimConfig, SwarmServer  # noqa: E402


def client_process(port: int, mode: str, ready: mp.Event, stop: mp.Event, out: mp.Queue) -> None:
    """Subscribe to every topic; then read everything ("reads") or nothing at all ("stalls")."""
    from foxglove_client import FoxgloveClient
    client = FoxgloveClient(f"ws://127.0.0.1:{port}", auto_subscribe=True)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not any(t.endswith("/fix") for t in client.topics()):
        client.poll(0.1)
    client.poll(0.5)                         # the subscriptions reach the server
    ready.set()
    n = 0
    if mode == "reads":
        while not stop.is_set():
            if client.poll(0.1) is not None:
                n += 1
            client.received.clear()
    else:
        stop.wait()
    out.put(n)
    client.close()


def run_case(vehicles: int, seconds: float, speedup: float, view_mode: str | None) -> dict:
    """view_mode: None (no view), "idle" (view, no client), "reads", "stalls"."""
    cfg = SimConfig(vehicles=vehicles, speedup=speedup, udp_base=free_base(vehicles), tcp_base=0, param_dir=None)
    server = SwarmServer(cfg)
    view = proc = None
    ctx = mp.get_context("spawn")
    ready, stop, out = ctx.Event(), ctx.Event(), ctx.Queue()
    try:
        if view_mode is not None:
            view = FoxgloveLiveView(0, max_rate_hz=None)
            server.attach_live_view(view)
        if view_mode in ("reads", "stalls"):
            proc = ctx.Process(target=client_process, args=(view.port, view_mode, ready, stop, out), daemon=True)
            proc.start()
            if not ready.wait(60):
                raise RuntimeError("client did not subscribe")
        server.run(1.0, install_signals=False)                # warm-up (numba, first telemetry)
        ticks0, misses0 = server.stats.ticks, server.stats.deadline_misses
        published0 = view.published if view else 0
        wall0, cpu0 = time.perf_counter(), time.process_time()
        server.run(seconds, install_signals=False)
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        ticks = server.stats.ticks - ticks0
        res = {"sim_per_wall": seconds / wall, "cpu_pct": 100 * cpu / wall, "cpu_ms_per_sim_s": 1e3 * cpu / seconds,
               "miss_pct": 100 * (server.stats.deadline_misses - misses0) / ticks,
               "published_per_s": ((view.published - published0) / wall) if view else 0.0, "client_read": None}
        if proc is not None:
            stop.set()
            res["client_read"] = out.get(timeout=30)
            proc.join(10)
        return res
    finally:
        if proc is not None and proc.is_alive():
            proc.kill()
        if view is not None:
            view.close()
        server.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--vehicles", type=int, default=16)
    ap.add_argument("--seconds", type=float, default=20.0, help="sim seconds per case")
    ap.add_argument("--repeat", type=int, default=2, help="best of N")
    args = ap.parse_args()
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"load average {os.getloadavg()[0]:.1f}")
    cases = [("no view", 0.0, None), ("view, no client", 0.0, "idle"), ("view, client reads all", 0.0, "reads"),
             ("view, client never reads", 0.0, "stalls"), ("1x, no view", 1.0, None),
             ("1x, client reads all", 1.0, "reads")]
    best: dict[str, dict] = {}
    for _ in range(args.repeat):                               # interleaved, so every case sees the same load
        for name, speedup, mode in cases:
            r = run_case(args.vehicles, args.seconds, speedup, mode)
            key = "miss_pct" if speedup == 1.0 else "sim_per_wall"
            better = (r[key] < best[name][key]) if speedup == 1.0 and name in best else \
                (name not in best or r[key] > best[name][key])
            if better:
                best[name] = r
    base = best["no view"]["sim_per_wall"]
    print(f"\n{args.vehicles} vehicles, {args.seconds:g} sim s per case, best of {args.repeat}")
    base_cpu = best["no view"]["cpu_ms_per_sim_s"]
    print(f"{'case':28} {'sim s/wall s':>12} {'ratio':>6} {'CPU ms/sim s':>12} {'ratio':>6} {'loop CPU':>9} "
          f"{'misses':>7} {'msgs/s out':>10} {'client got':>10}")
    for name, speedup, _ in cases:
        r = best[name]
        ratio = f"{r['sim_per_wall'] / base:.3f}" if speedup == 0.0 else ""
        cpu_ratio = f"{r['cpu_ms_per_sim_s'] / base_cpu:.3f}" if speedup == 0.0 else ""
        got = "" if r["client_read"] is None else str(r["client_read"])
        print(f"{name:28} {r['sim_per_wall']:12.2f} {ratio:>6} {r['cpu_ms_per_sim_s']:12.1f} {cpu_ratio:>6} "
              f"{r['cpu_pct']:8.0f}% {r['miss_pct']:6.2f}% {r['published_per_s']:10.0f} {got:>10}")
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
