"""Make docs/images/foxglove_live.png: what a Foxglove WebSocket client receives from a live view.

    .venv/bin/python docs/foxglove_live_image.py          # about 1 min; needs the foxglove extra

Starts `swarm sim --vehicles 4 --scenario obstacle_course`, then `swarm fly
missions/obstacle_course_crossing.yaml --foxglove 0`. A client speaking Foxglove's WebSocket protocol
(tests/foxglove_client.py, what the Foxglove app does on "Open connection") subscribes to every topic the
ground station's live view advertises and records what arrives, with the advertised schemas, into an MCAP
file; `swarm log plot` draws that recording. Foxglove's own app (app.foxglove.dev) cannot be reached from
the machine that made the image, so it is a plot of the live stream, not a screenshot of Foxglove.
"""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "tests", ROOT / "bench"):
    sys.path.insert(0, str(p))

from foxglove_client import FoxgloveClient  # noqa: E402
from mavlink_loop import free_base  # noqa: E402
from mcap.writer import Writer  # noqa: E402

from ground_station.flightlog import plot  # noqa: E402

OUT = ROOT / "docs" / "images" / "foxglove_live.png"
URL_RE = re.compile(r"ws://localhost:(\d+)")


def _start(cmd: list[str]) -> tuple[subprocess.Popen, list[str]]:
    proc = subprocess.Popen([sys.executable, "-m", "swarm_cli.main", *cmd], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, bufsize=1)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(ln.rstrip() for ln in proc.stdout), daemon=True).start()
    return proc, lines


def _wait_for(lines: list[str], pattern: re.Pattern | str, timeout_s: float = 60.0) -> re.Match | str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for ln in list(lines):
            m = pattern.search(ln) if isinstance(pattern, re.Pattern) else (ln if pattern in ln else None)
            if m:
                return m
        time.sleep(0.05)
    raise RuntimeError(f"timed out waiting for {pattern!r}:\n" + "\n".join(lines))


def record(client: FoxgloveClient, path: Path) -> int:
    """Write what the client received into an MCAP file, one channel per advertised channel."""
    by_topic = {ch["topic"]: ch for ch in client.channels.values()}
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="swarm-sitl docs/foxglove_live_image.py (live Foxglove stream)")
        ids: dict[str, int] = {}
        for r in client.received:
            if r.topic not in ids:
                ch = by_topic[r.topic]
                sid = w.register_schema(ch["schemaName"], ch["schemaEncoding"], ch["schema"].encode())
                ids[r.topic] = w.register_channel(r.topic, ch["encoding"], sid)
            w.add_message(ids[r.topic], r.log_time_ns, r.payload, r.log_time_ns)
        w.finish()
    return len(client.received)


def main() -> None:
    base = free_base(4)
    sim, sim_lines = _start(["sim", "--vehicles", "4", "--scenario", "obstacle_course", "--speedup", "3",
                             "--param-dir", "", "--udp-base", str(base), "--tcp-base", "0"])
    fly = None
    try:
        _wait_for(sim_lines, "sysid  udp push target")
        with tempfile.TemporaryDirectory() as tmp:
            fly, fly_lines = _start(["fly", str(ROOT / "missions" / "obstacle_course_crossing.yaml"), "--udp-base",
                                     str(base), "--log", str(Path(tmp) / "gcs.mcap"), "--foxglove", "0"])
            port = int(_wait_for(fly_lines, URL_RE).group(1))
            with FoxgloveClient(f"ws://127.0.0.1:{port}", auto_subscribe=True) as client:
                client.collect_in_background()
                if fly.wait(300) != 0:
                    raise RuntimeError("swarm fly failed:\n" + "\n".join(fly_lines))
            live = Path(tmp) / "live.mcap"
            n = record(client, live)
            topics = sorted({r.topic for r in client.received})
            plot(live, OUT)
        print(f"{n} messages on {len(topics)} topics: {', '.join(topics)}")
        print(f"wrote {OUT.relative_to(ROOT)}")
    finally:
        for proc in (fly, sim):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                proc.wait(15)


if __name__ == "__main__":
    main()
