"""Control-socket flood benchmark (issue 29.2): does one send on `swarm sim --control` stall the sim?

    .venv/bin/python bench/control_flood.py [--seconds S] [--run-for N]

`swarm sim --vehicles 1 --speedup 1 --control` in a subprocess; a pymavlink client on the vehicle's TCP port
notes the wall time of every ATTITUDE; a control client, per phase:
- quiet:    nothing (the baseline);
- empty:    one send of 65,000 empty lines and a status request (issue 29.2: ATTITUDE stopped for 4.25 s,
            baseline worst gap 0.25 s; the GCS's link timeout is 3 s);
- garbage:  one send of 65,000 lines "x", each answered with an error, every answer read;
- deep:     a 3,001-byte line of "[" (issue 29.2: the sim exited with rc 1);
- run_for:  paused, N one-tick run_for requests in one send, timed to the last answer (issue 29.2: 20,000 ran
            at 0.30x of the speedup).
Printed: each phase's length (at least --seconds; until the flood is answered), its worst ATTITUDE gap and its
deadline misses (ticks finished more than a period late) among its ticks; the run_for rate (sim s per wall s).
On a loaded machine the misses of the quiet phase show the load: compare the phases of one run.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import socket
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from pymavlink import mavutil  # noqa: E402

from swarm_cli.processes import StartError, start_sim  # noqa: E402


class Control:
    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=120)
        self.file = self.sock.makefile("rb")

    def send(self, data: bytes) -> None:
        self.sock.sendall(data)

    def answer(self) -> dict:
        line = self.file.readline()
        if not line:
            raise RuntimeError("control socket closed (did the sim exit?)")
        return json.loads(line)

    def call(self, req: dict) -> dict:
        self.send((json.dumps(req) + "\n").encode())
        return self.answer()


def watch_attitude(url: str, stop, out) -> None:
    """In a process of its own (the control client's reading must not delay it): ATTITUDE arrival times."""
    conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
    times: list[float] = []
    while not stop.is_set():
        msg = conn.recv_match(type="ATTITUDE", blocking=True, timeout=0.5)
        if msg is not None:
            times.append(time.monotonic())       # CLOCK_MONOTONIC: the same clock in every process
    conn.close()
    out.send(times)


def worst_gap(times: list[float], t0: float, t1: float) -> float:
    inside = [t for t in times if t0 <= t <= t1]
    edges = [t0, *inside, t1]
    return max(b - a for a, b in zip(edges, edges[1:], strict=False))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="wall seconds watched per phase")
    ap.add_argument("--run-for", type=int, default=20_000, help="one-tick run_for requests in the last phase")
    args = ap.parse_args()
    try:     # its output is read in the background from here on
        proc, _out, ready = start_sim(["--vehicles", "1", "--speedup", "1", "--control", "--udp-base", "0",
                                       "--tcp-base", "0", "--param-dir", ""], cwd=ROOT,
                                      env={**os.environ, "PYTHONPATH": str(ROOT)}, progress=print)
    except StartError as exc:
        print(f"swarm sim did not start: {exc}", file=sys.stderr)
        return 1
    stop = mp.Event()
    times_in, times_out = mp.Pipe(duplex=False)
    watcher = mp.Process(target=watch_attitude, args=(f"tcp:127.0.0.1:{ready['vehicles'][0]['tcp']}", stop,
                                                      times_out), daemon=True)
    watcher.start()
    ctl = Control(ready["control"])
    time.sleep(2.0)                                        # first ATTITUDEs, warm-up
    rows = []

    def phase(name: str, act) -> None:
        status0 = ctl.call({"cmd": "status"})
        t0 = time.monotonic()
        act()
        t1 = max(time.monotonic(), t0 + args.seconds)
        time.sleep(max(0.0, t1 - time.monotonic()))
        status = ctl.call({"cmd": "status"})
        rows.append((name, t0, t1, status["deadline_misses"] - status0["deadline_misses"],
                     status["ticks"] - status0["ticks"], proc.poll()))

    def empty() -> None:
        ctl.send(b"\n" * 65_000 + b'{"cmd": "status"}\n')
        ctl.answer()

    def garbage() -> None:
        ctl.send(b"x\n" * 65_000)
        for _ in range(65_000):
            assert not ctl.answer()["ok"]

    def deep() -> None:
        ctl.send(b"[" * 3001 + b"\n")
        print("  deep answer:", ctl.answer())

    phase("quiet", lambda: None)
    phase("empty", empty)
    phase("garbage", garbage)
    phase("deep", deep)
    stop.set()
    times = times_in.recv()
    watcher.join(10)
    print(f"{'phase':10s} {'wall s':>7s} {'worst ATTITUDE gap':>19s} {'deadline misses':>22s}  sim alive")
    for name, t0, t1, misses, ticks, rc in rows:
        gap = worst_gap(times, t0, t1)
        share = f"{misses}/{ticks} ({100 * misses / max(ticks, 1):.1f} %)"
        print(f"{name:10s} {t1 - t0:7.1f} {gap:18.3f}s {share:>22s}  {'yes' if rc is None else f'no (rc {rc})'}")

    ctl.call({"cmd": "pause"})
    n = args.run_for
    t0 = time.monotonic()
    ctl.send(b'{"cmd": "run_for", "sim_s": 0.004166666666666667}\n' * n)
    first = ctl.answer()["ticks"]
    for _ in range(n - 1):
        last = ctl.answer()
    wall = time.monotonic() - t0
    sim_s = (last["ticks"] - first + 1) / 240.0
    print(f"run_for: {n} one-tick requests answered in {wall:.2f} wall s: {sim_s / wall:.2f}x (speedup 1)")
    zero = ctl.call({"cmd": "run_for", "sim_s": 0})
    print("run_for 0 while paused:", zero)
    ctl.call({"cmd": "stop"})
    print("swarm sim exit code:", proc.wait(30))
    return 0


if __name__ == "__main__":
    sys.exit(main())
