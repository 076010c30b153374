"""Foxglove live-view abuse benchmark (issue 29.4): do many, idle, stalled or churning clients move the sim?

    .venv/bin/python bench/foxglove_churn.py [--seconds S] [--idle N] [--stalled N]

`swarm sim --vehicles 4 --speedup 1 --foxglove 0 --control` in a subprocess; per phase, the sim's deadline
misses among its ticks (from the control socket), its RSS, and the ERROR lines it printed:
- quiet:    one client subscribed to everything, reading (the baseline);
- idle:     --idle TCP connections that never speak (issue 29.4: ~1,010 under `ulimit -n 1024` used up the
            sim's descriptors and the listener died);
- stalled:  --stalled clients subscribed to everything that never read (issue 29.4: 300 added 130 MB and
            raised misses from 2 % to 81 %; closing them logged 37,480 `Broken pipe` ERROR lines);
- churn:    one client subscribing and unsubscribing /scene as fast as it can (issue 29.4: 38,684 pairs in
            15 s took misses from 5 % to 50 %).
On a loaded machine compare the phases of one run: the quiet phase's misses show the load.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "tests"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from foxglove_client import FoxgloveClient  # noqa: E402


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


class Control:
    def __init__(self, port: int) -> None:
        self.file = socket.create_connection(("127.0.0.1", port), timeout=60).makefile("rw")

    def call(self, req: dict) -> dict:
        self.file.write(json.dumps(req) + "\n")
        self.file.flush()
        return json.loads(self.file.readline())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="wall seconds per phase")
    ap.add_argument("--idle", type=int, default=1010)
    ap.add_argument("--stalled", type=int, default=300)
    args = ap.parse_args()
    proc = subprocess.Popen([sys.executable, "-m", "swarm_cli.main", "sim", "--vehicles", "4", "--speedup", "1",
                             "--foxglove", "0", "--control", "--udp-base", "0", "--tcp-base", "0", "--param-dir",
                             ""], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.stdout is not None
    ready, fox_port = None, None
    for line in proc.stdout:
        m = re.search(r"ws://localhost:(\d+)", line)
        if m:
            fox_port = int(m.group(1))
        if line.startswith("swarm sim: ready "):
            ready = json.loads(line[len("swarm sim: ready "):])
        if ready is not None and fox_port is not None:
            break
    if ready is None or fox_port is None:
        print("swarm sim did not start", file=sys.stderr)
        return 1
    lines: list[str] = []
    threading.Thread(target=lambda: [lines.append(s) for s in proc.stdout], daemon=True).start()  # type: ignore
    url = f"ws://127.0.0.1:{fox_port}"
    ctl = Control(ready["control"])
    viewer = FoxgloveClient(url, auto_subscribe=True)
    viewer.collect_in_background()
    time.sleep(3.0)
    rows = []

    def phase(name: str, start, stop=lambda: None) -> None:
        s0, errors0 = ctl.call({"cmd": "status"}), sum("ERROR" in s for s in lines)
        t0 = time.monotonic()
        note = start()
        time.sleep(max(0.0, t0 + args.seconds - time.monotonic()))
        s1, rss = ctl.call({"cmd": "status"}), rss_mb(proc.pid)
        stop()
        time.sleep(1.0)
        errors = sum("ERROR" in s for s in lines) - errors0
        ticks, misses = s1["ticks"] - s0["ticks"], s1["deadline_misses"] - s0["deadline_misses"]
        rows.append((name, misses, ticks, rss, errors, note, proc.poll()))

    phase("quiet", lambda: "1 reading client")

    idle: list[socket.socket] = []

    def open_idle() -> str:
        refused = 0
        for _ in range(args.idle):
            try:
                idle.append(socket.create_connection(("127.0.0.1", fox_port), timeout=5))
            except OSError:
                refused += 1
        time.sleep(1.0)
        closed = 0
        for s in idle:
            s.setblocking(False)
            try:
                closed += s.recv(1) == b""
            except BlockingIOError:
                pass
            except OSError:
                closed += 1
        return f"{len(idle)} connected, {closed} closed by the sim, {refused} failed"
    phase("idle", open_idle, lambda: [s.close() for s in idle])

    stalled: list[FoxgloveClient] = []

    def open_stalled() -> str:
        failed = 0
        for _ in range(args.stalled):
            raw = socket.socket()
            raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            try:
                raw.connect(("127.0.0.1", fox_port))
                c = FoxgloveClient(url, sock=raw)              # never read: the library's queue fills, then TCP
                c.wait_topics({"/scene"}, timeout_s=2)
                c.subscribe(sorted(c.topics()))
                stalled.append(c)
            except Exception:
                raw.close()
                failed += 1
        return f"{len(stalled)} subscribed, {failed} refused"

    def close_stalled() -> None:
        for c in stalled:
            try:
                c.close()
            except Exception:
                pass
    phase("stalled", open_stalled, close_stalled)

    churn_stop = threading.Event()
    pairs = [0]

    def churn() -> str:
        c = FoxgloveClient(url)
        c.wait_topics({"/scene"})
        cid = next(i for i, ch in c.channels.items() if ch["topic"] == "/scene")

        def run() -> None:
            k = 0
            while not churn_stop.is_set():
                k += 1
                try:
                    c.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": k, "channelId": cid}]}))
                    c.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [k]}))
                except Exception:
                    return
                pairs[0] = k
            c.ws.close()
        threading.Thread(target=run, daemon=True).start()
        return "subscribe/unsubscribe /scene"
    phase("churn", churn, churn_stop.set)

    print(f"{'phase':8s} {'deadline misses':>22s} {'RSS MB':>7s} {'ERROR lines':>11s}  notes")
    for name, misses, ticks, rss, errors, note, rc in rows:
        share = f"{misses}/{ticks} ({100 * misses / max(ticks, 1):.1f} %)"
        alive = "" if rc is None else f"; sim exited rc {rc}"
        print(f"{name:8s} {share:>22s} {rss:7.1f} {errors:11d}  {note}{alive}")
    print(f"churn: {pairs[0]} subscribe/unsubscribe pairs sent in {args.seconds:.0f} s; the viewer got "
          f"{len(viewer.on('/scene'))} /scene messages in all")
    viewer.close()
    ctl.call({"cmd": "stop"})
    print("swarm sim exit code:", proc.wait(30))
    return 0


if __name__ == "__main__":
    sys.exit(main())
