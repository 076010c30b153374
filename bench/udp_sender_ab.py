"""`swarm sim` with its UDP sends in the loop against sends from the background thread, side by side.

    .venv/bin/python bench/udp_sender_ab.py [--vehicles 8,32] [--rounds 16] [--chunk-s 4] [--no-client]

For each N: two SwarmServers (N Crazyflies, `empty`, speedup 0, airborne flying bench/sim_vs_core.py's setpoint),
one with `send_thread=False` (every sendto in the sim loop, as before autopilot.mavlink.udp_sender) and one with
the sender thread, each with its own bench/sim_vs_core.py GCS process (every push port bound, LOCAL_POSITION_NED
and ATTITUDE at 50 Hz asked of every vehicle), and the in-process core (no MAVLink). Chunks of `--chunk-s` sim
seconds of each (4 s: 0.15-1 s of wall at 8-64 vehicles; half a sim second was 20 ms at 8, shorter than this
VM's swings), the two servers' order swapped every round, so all three see the same machine load; batteries do
not drain (SIM_BATT_DRAIN 0), so every vehicle flies the whole run. Prints each one's RTF, the
servers' shares of the core's RTF (the issue's measure), the thread-over-loop ratio with its per-round spread,
and CPU per sim second (the sender thread's time included). With --no-client nobody listens (default streams).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for _p in (ROOT, ROOT / "bench"):
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))

from sim_vs_core import SETPOINT, airborne_server, bound_block, gcs_main  # noqa: E402

SIDES = ("loop", "thread")


def compare(n: int, rounds: int, gcs: bool, chunk_s: float) -> dict:
    from speed_vs_pyflyt import airborne_swarm
    ctx = mp.get_context("spawn")
    servers, gcs_procs = {}, []
    try:
        for side in SIDES:
            base, holders = bound_block(n)
            for h in holders:
                h.close()
            if gcs:
                ready, stop, out = ctx.Event(), ctx.Event(), ctx.Queue()
                start_ms, duty = ctx.Value("d", float("inf")), ctx.Value("d", 0.0)
                proc = ctx.Process(target=gcs_main, args=(base, n, ready, stop, start_ms, out, duty), daemon=True)
                proc.start()
                ready.wait(60)
                gcs_procs.append((proc, stop, out))
            servers[side] = airborne_server(n, base, send_thread=side == "thread")
            for prm in servers[side].swarm.params:
                prm.set("SIM_BATT_DRAIN", 0.0)
            servers[side].run(1.0, install_signals=False)       # requests answered, rates switched
        if servers["thread"].sender is None:
            raise RuntimeError("no background sender on this platform (Linux only)")
        core = airborne_swarm(n)
        for prm in core.params:
            prm.set("SIM_BATT_DRAIN", 0.0)
        sim = {k: 0.0 for k in (*SIDES, "core")}
        wall, cpu = dict(sim), dict(sim)
        per_round: dict[str, list[float]] = {k: [] for k in sim}
        for r in range(rounds):
            for side in (SIDES if r % 2 == 0 else SIDES[::-1]) + ("core",):
                if side == "core":
                    vehicles, clock = core.vehicles, lambda: core.time_s
                    go = lambda: core.run_for(chunk_s)                               # noqa: E731
                else:
                    sv = servers[side]
                    vehicles, clock = sv.swarm.vehicles, lambda sv=sv: sv.swarm.time_s
                    go = lambda sv=sv: sv.run(chunk_s, install_signals=False)       # noqa: E731
                for v in vehicles:
                    v.guided_velocity(SETPOINT)
                s0, w0, c0 = clock(), time.perf_counter(), time.process_time()
                go()
                w, c, s = time.perf_counter() - w0, time.process_time() - c0, clock() - s0
                sim[side] += s
                wall[side] += w
                cpu[side] += c
                per_round[side].append(s / w)
        worlds = [servers[k].swarm.world for k in SIDES] + [core.world]
        airborne = sum(int((w.state.pos_m[:, 2] > 0.5).sum()) for w in worlds)
        core.close()
    finally:
        for proc, stop, out in gcs_procs:
            stop.set()
            try:
                out.get(timeout=30)
            except Exception:          # noqa: BLE001 - the figures are already taken
                pass
            proc.join(10)
        for sv in servers.values():
            sv.close()
    rtf = {k: sim[k] / wall[k] for k in sim}
    ratios = [t / d for t, d in zip(per_round["thread"], per_round["loop"], strict=True)]
    return {"vehicles": n, "gcs": gcs, "rtf": rtf, "share": {k: rtf[k] / rtf["core"] for k in SIDES},
            "thread_over_loop": rtf["thread"] / rtf["loop"], "round_ratios": ratios,
            "cpu_ms_per_sim_s": {k: 1e3 * cpu[k] / sim[k] for k in sim}, "airborne": f"{airborne}/{3 * n}"}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", default="8,32")
    ap.add_argument("--rounds", type=int, default=16, help="half-second chunks per side")
    ap.add_argument("--chunk-s", type=float, default=4.0, help="sim seconds per chunk")
    ap.add_argument("--no-client", action="store_true", help="nobody listening, default streams")
    args = ap.parse_args()
    print(f"machine: {mp.cpu_count()} cores, {platform.machine()}, Python {platform.python_version()}; "
          f"{time.strftime('%Y-%m-%d %H:%M')}")
    print("| vehicles | client | loop sends RTF | thread sends RTF | core RTF | share, loop | share, thread | "
          "thread / loop (rounds min/median/max) | CPU ms per sim s: loop / thread / core | airborne at the end |")
    print("|---:|---|---:|---:|---:|---:|---:|---|---|---|")
    for n in [int(x) for x in args.vehicles.split(",")]:
        row = compare(n, args.rounds, gcs=not args.no_client, chunk_s=args.chunk_s)
        rr, c = row["round_ratios"], row["cpu_ms_per_sim_s"]
        print(f"| {n} | {'GCS 50 Hz LPN+ATT' if row['gcs'] else 'none'} | {row['rtf']['loop']:.2f}× | "
              f"{row['rtf']['thread']:.2f}× | {row['rtf']['core']:.2f}× | {100 * row['share']['loop']:.0f} % | "
              f"{100 * row['share']['thread']:.0f} % | {row['thread_over_loop']:.3f} ({min(rr):.3f} / "
              f"{statistics.median(rr):.3f} / {max(rr):.3f}) | {c['loop']:.1f} / {c['thread']:.1f} / "
              f"{c['core']:.1f} | {row['airborne']} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
