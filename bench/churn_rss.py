"""Connect/disconnect churn against `swarm sim` (issue 29 item 10): does its memory stay flat while ground stations
come and go on new ports for half an hour?

    PYTHONPATH=. .venv/bin/python bench/churn_rss.py [--duration-s 1800] [--vehicles 2] [--short]

Starts `swarm sim --vehicles N --speedup 1 --udp-base 0 --tcp-base 0` (a subprocess, as a user starts it; every
socket bound by the sim) and, for --duration-s wall seconds, runs one client loop: each cycle, in turn over the
vehicles, either connects to the vehicle's TCP port, sends a GCS HEARTBEAT, reads what comes within --wait-s and
closes, or opens a new UDP socket (a new ephemeral source port), sends a HEARTBEAT to the vehicle's own socket,
reads what comes within --wait-s and closes it. Every --sample-s it reads the sim's VmRSS from /proc.

Prints RSS at the start (the first sample after --warmup-s) and at the end, the growth and the least-squares
slope of the samples after warm-up (MB/h), and the cycles run; `--json FILE` writes them with every sample.
`--short`: 60 s with 15 s of warm-up (a quick look; the slope of so short a run is noise). Exits 1 if the sim
exits or the growth exceeds --max-growth-pct (default 2 %). docs/benchmarks.md ("Connect/disconnect churn")
records runs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from swarm_cli.processes import OutputWatcher, StartError

REPO = Path(__file__).resolve().parents[1]


def rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def slope_mb_h(samples: list[tuple[float, int]]) -> float:
    """Least-squares slope of (seconds, kB) samples, in MB per hour."""
    if len(samples) < 2:
        return 0.0
    ts, rs = [t for t, _ in samples], [r for _, r in samples]
    tm, rm = sum(ts) / len(ts), sum(rs) / len(rs)
    var = sum((t - tm) ** 2 for t in ts)
    return (sum((t - tm) * (r - rm) for t, r in zip(ts, rs, strict=True)) / var) * 3600 / 1024 if var else 0.0


def heartbeat() -> bytes:
    g = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    return g.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(g)


def tcp_cycle(port: int, hb: bytes, wait_s: float) -> int:
    """Connect, heartbeat, read for wait_s, close: the bytes read."""
    n = 0
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=2.0) as s:
            s.sendall(hb)
            s.settimeout(wait_s)
            try:
                n = len(s.recv(65536))
            except (TimeoutError, ConnectionResetError):
                pass
    except OSError:
        pass
    return n


def udp_cycle(port: int, hb: bytes, wait_s: float) -> int:
    """A new UDP socket (a new source port): heartbeat, read for wait_s, close: the bytes read."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.sendto(hb, ("127.0.0.1", port))
        s.settimeout(wait_s)
        try:
            return len(s.recv(65536))
        except (TimeoutError, ConnectionRefusedError):
            return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration-s", type=float, default=1800.0, help="wall seconds of churn (default 1800)")
    ap.add_argument("--warmup-s", type=float, default=120.0, help="wall seconds before the start sample")
    ap.add_argument("--short", action="store_true", help="60 s, 15 s of warm-up")
    ap.add_argument("--vehicles", type=int, default=2)
    ap.add_argument("--wait-s", type=float, default=0.02, help="how long each cycle reads before closing")
    ap.add_argument("--sample-s", type=float, default=5.0)
    ap.add_argument("--max-growth-pct", type=float, default=2.0)
    ap.add_argument("--json", help="write the results and samples here")
    args = ap.parse_args(argv)
    if args.short:
        args.duration_s, args.warmup_s, args.sample_s = 60.0, 15.0, 2.0
    if args.duration_s <= args.warmup_s:
        ap.error(f"--duration-s ({args.duration_s:g}) must exceed --warmup-s ({args.warmup_s:g})")

    cmd = [sys.executable, "-m", "swarm_cli.main", "sim", "--vehicles", str(args.vehicles), "--speedup", "1",
           "--udp-base", "0", "--tcp-base", "0", "--param-dir", ""]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
                            env=env)
    watcher = OutputWatcher(proc)
    try:
        try:
            report = watcher.wait_ready()
        except StartError as exc:
            print(f"churn_rss: swarm sim did not start: {exc}", file=sys.stderr)
            return 1
        ports = report["vehicles"]
        hb = heartbeat()
        samples: list[tuple[float, int]] = []
        cycles = {"tcp": 0, "udp": 0}
        answered = {"tcp": 0, "udp": 0}
        t0 = time.monotonic()
        next_sample = t0
        k = 0
        while (now := time.monotonic()) - t0 < args.duration_s and proc.poll() is None:
            if now >= next_sample:
                r = rss_kb(proc.pid)
                if r is not None:
                    samples.append((now - t0, r))
                next_sample += args.sample_s
                if len(samples) % max(1, round(60 / args.sample_s)) == 0:
                    print(f"  {now - t0:6.0f} s: RSS {r / 1024 if r else 0:.1f} MB, cycles {sum(cycles.values())}",
                          flush=True)
            vehicle = ports[(k // 2) % len(ports)]
            kind = "tcp" if k % 2 == 0 else "udp"
            n = (tcp_cycle(vehicle["tcp"], hb, args.wait_s) if kind == "tcp"
                 else udp_cycle(vehicle["udp"], hb, args.wait_s))
            cycles[kind] += 1
            answered[kind] += n > 0
            k += 1
        crashed = proc.poll() is not None
        end = rss_kb(proc.pid)
        if end is not None:
            samples.append((time.monotonic() - t0, end))
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        watcher.join(5)
    after = [(t, r) for t, r in samples if t >= args.warmup_s]
    if crashed or len(after) < 2:
        print(f"churn_rss: the sim exited (rc {proc.returncode}) or too few samples; its last output:\n"
              f"{watcher.tail()}", file=sys.stderr)
        return 1
    start_mb, end_mb = after[0][1] / 1024, after[-1][1] / 1024
    growth = 100 * (end_mb - start_mb) / start_mb
    slope = slope_mb_h(after)
    total = sum(cycles.values())
    print(f"churn_rss: {args.duration_s:.0f} s, {args.vehicles} vehicles, {total} cycles ({cycles['tcp']} TCP, "
          f"{cycles['udp']} UDP; {answered['tcp']} / {answered['udp']} answered within {args.wait_s:g} s), "
          f"{total / args.duration_s:.0f}/s")
    print(f"  RSS at {after[0][0]:.0f} s: {start_mb:.1f} MB; at the end ({after[-1][0]:.0f} s): {end_mb:.1f} MB; "
          f"growth {growth:+.2f} % (goal <= {args.max_growth_pct:g} %); slope {slope:+.2f} MB/h; "
          f"peak {max(r for _, r in samples) / 1024:.1f} MB")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "duration_s": args.duration_s, "warmup_s": args.warmup_s, "vehicles": args.vehicles,
            "cycles": cycles, "answered": answered, "rss_start_mb": start_mb, "rss_end_mb": end_mb,
            "growth_pct": growth, "slope_mb_h": slope, "samples": samples, "python": platform.python_version(),
        }, indent=1))
    ok = growth <= args.max_growth_pct
    print("churn_rss: " + ("PASS" if ok else "FAIL: RSS grew more than the goal"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
