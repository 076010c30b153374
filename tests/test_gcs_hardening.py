"""The ground station on a dead link or a full disk (issue 13, item 6).

Dead link: the vehicle's `swarm sim` is SIGKILLed under a TCP link (pymavlink then printed "EOF on TCP socket"
in a busy loop); a sim that comes back on the same port is reconnected with back-off. Full disk: the flight
log runs into RLIMIT_FSIZE (EFBIG, the same write failure as ENOSPC) in a subprocess, for real.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

from conftest import REPO, wait_until
from mcap_events import events

from ground_station.flightlog import info, recover
from ground_station.link import RECONNECT_FIRST_S
from ground_station.station import GroundStation
from sitl_runner.server import SimConfig, SwarmServer
from swarm_cli.fly_cmd import EXIT_LOG_INCOMPLETE
from swarm_cli.main import main as swarm_main


def _events(log: Path, topic: str) -> list[dict]:
    return events(log, topic)


def _lines(records: list[logging.LogRecord], text: str) -> list[str]:
    return [r.getMessage() for r in records if text in r.getMessage()]


# ---- dead link --------------------------------------------------------------------------------------------
def test_killed_sim_on_tcp_fails_the_mission_naming_the_vehicle_without_spinning(sim_process, tmp_path, capfd,
                                                                                 caplog) -> None:
    sim = sim_process(1, speedup=5)
    url = sim.tcp(0)
    mission = tmp_path / "deadlink.yaml"
    mission.write_text(textwrap.dedent(f"""
        name: deadlink
        urls: {{1: "{url}"}}
        steps:
          - wait_ready: {{}}
          - arm: {{}}
          - takeoff: {{alt: 1.0}}
          - hold: {{seconds: 600}}
    """))
    log = tmp_path / "deadlink.mcap"
    caplog.set_level(logging.INFO)
    rc: list[int] = []
    fly = threading.Thread(target=lambda: rc.append(swarm_main(["fly", str(mission), "--log", str(log)])))
    fly.start()
    try:
        assert wait_until(lambda: _lines(caplog.records, "(hold, line"), 60), "the mission never reached hold"
        time.sleep(0.5)
        sim.proc.send_signal(signal.SIGKILL)
        sim.proc.wait(10)
        killed = time.monotonic()
        cpu0 = time.process_time()
        time.sleep(2.0)
        cpu_s = time.process_time() - cpu0          # this process runs only the ground station now
        fly.join(15)
    finally:
        if fly.is_alive():            # pragma: no cover - the bug: the step never ends
            sim.stop()
    assert not fly.is_alive() and rc == [1]
    assert time.monotonic() - killed < 8.0
    assert cpu_s < 0.6, f"{cpu_s:.2f} s CPU in 2 s wall on a dead link"       # measured 0.01 s (0.74 before)
    out = capfd.readouterr().out
    # a killed process's socket ends in a FIN (EOF) or, with unread data in its buffer, a RST: both are the
    # vehicle closing the link, and the kernel picks which (a CI run saw the RST)
    causes = ("EOF on TCP socket: the vehicle closed the connection", "TCP connection reset by the vehicle")
    assert "TCP socket" not in out.replace("(link lost: EOF on TCP socket", ""), out[:500]   # no pymavlink spam
    assert len(out.splitlines()) <= 4, out[:500]      # the summary and the log path
    assert "mission 'deadlink': FAILED (3/4 steps" in out
    assert f"vehicle 1: step 4 (hold, line 8): vehicle 1 at {url}: no telemetry for" in out
    assert "link lost: EOF on TCP socket" in out or "connection reset by the vehicle" in out, out[:500]
    lost = _lines(caplog.records, "link lost")
    assert lost in [[f"vehicle 1 at {url}: link lost ({cause}); reconnecting"] for cause in causes], lost
    assert [e["sysid"] for e in _events(log, "/link/lost")] == [1]
    assert _events(log, "/mission/result")[-1]["success"] is False


def _server(udp: int, tcp: int) -> tuple[SwarmServer, threading.Thread]:
    server = SwarmServer(SimConfig(vehicles=1, speedup=5, udp_base=udp, tcp_base=tcp, param_dir=None))
    thread = threading.Thread(target=server.run, kwargs={"install_signals": False}, daemon=True)
    thread.start()
    return server, thread


def _stop(server: SwarmServer, thread: threading.Thread) -> None:
    server.stop()
    thread.join(10)
    server.close()


def test_tcp_link_reconnects_with_back_off_when_the_vehicle_comes_back(caplog, capfd) -> None:
    server, thread = _server(0, 0)                   # a free TCP port; the vehicle comes back on it below
    tcp = server.ports()[0].tcp_port
    caplog.set_level(logging.INFO, logger="swarm.gcs")
    url = f"tcp:127.0.0.1:{tcp}"
    with GroundStation({1: url}, request_streams=False) as gs:
        gs.wait_connected(10)
        link = gs.vehicles[0].link
        _stop(server, thread)                          # the vehicle's TCP server closes: EOF at the GCS
        assert wait_until(lambda: link.lost, 2.0)
        lost_at = link.lost_since_s
        # back-off 0.5, 1, 2 s: the 3rd attempt 3.5 s after the loss (a fixed 0.5 s would make 7 by then)
        assert wait_until(lambda: link.reconnect_attempts >= 3, 6.0)
        assert time.monotonic() - lost_at >= 7 * RECONNECT_FIRST_S - 0.1
        assert link.reconnect_attempts == 3
        server, thread = _server(0, tcp)             # the vehicle comes back on the same port
        try:
            heard = link.state.heartbeat_wall_s
            assert wait_until(lambda: not link.lost and link.state.heartbeat_wall_s > heard, 15.0)
            assert link.reconnect_attempts in (4, 5)  # at 7.5 s (or 12.5 s if the sim starts slowly)
            assert len(_lines(caplog.records, "link lost")) == 1
            assert len(_lines(caplog.records, "link restored after")) == 1
            assert "TCP socket" not in capfd.readouterr().out
        finally:
            _stop(server, thread)


# ---- full disk --------------------------------------------------------------------------------------------
_FULL_DISK_WRITER = """
import json, logging, resource, sys
logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s %(message)s")
from ground_station.flightlog import FlightLogWriter, LogError
hard = resource.getrlimit(resource.RLIMIT_FSIZE)[1]
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[2]), hard))
w = FlightLogWriter(sys.argv[1], {"test": "full disk"}, flush_interval_s=0.0)   # a chunk per message
for i in range(400):
    w.add_event(1_000_000 * (i + 1), "mission/step", {"index": i, "pad": "x" * 100})
w.close()
result = {"error": w.error, "messages": w.message_count, "dropped": w.dropped}
resource.setrlimit(resource.RLIMIT_FSIZE, (10, hard))                      # no room for the header
try:
    FlightLogWriter(sys.argv[1] + ".2", {})
except LogError as exc:
    result["start_error"] = str(exc)
print(json.dumps(result))
"""


def test_full_disk_stops_the_log_with_one_warning_and_the_file_recovers(tmp_path) -> None:
    path, limit = tmp_path / "full.mcap", 20_000
    proc = subprocess.run([sys.executable, "-c", _FULL_DISK_WRITER, str(path), str(limit)], cwd=REPO,
                          capture_output=True, text=True, timeout=60, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    result = json.loads(proc.stdout)
    warnings = [ln for ln in proc.stderr.splitlines() if ln.startswith("WARNING")]
    assert warnings == [f"WARNING swarm.flightlog flight log {path}: {result['error']}; logging stopped, the flight "
                        f"goes on (the complete chunks can be recovered: swarm log recover {path})"], proc.stderr
    assert "failed after" in result["error"] and "File too large" in result["error"]
    assert 10 < result["messages"] < 400 and result["messages"] + result["dropped"] == 400
    assert result["start_error"] == f"{path}.2: cannot write the flight log: File too large"
    assert path.stat().st_size <= limit
    report = recover(path, tmp_path / "recovered.mcap")
    steps = [e["index"] for e in _events(tmp_path / "recovered.mcap", "/mission/step")]
    assert steps == list(range(report.messages))          # every complete chunk, in order
    assert report.messages >= result["messages"] - 1      # only the chunk the disk cut is lost


# `swarm fly` under a file-size limit; the fly command without swarm_cli.main, whose torch import takes 5-9 s here
_LIMITED_FLY = """
import argparse, logging, resource, sys
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
from swarm_cli import fly_cmd
parser = argparse.ArgumentParser(prog="swarm fly")
fly_cmd.add_arguments(parser)
sys.exit(fly_cmd.run(parser.parse_args(sys.argv[2:])))
"""


def test_full_disk_during_a_flight_keeps_the_flight_and_its_summary(threaded_sim, tmp_path) -> None:
    sim = threaded_sim(1, speedup=5)
    mission = tmp_path / "fulldisk.yaml"
    mission.write_text(textwrap.dedent(f"""
        name: fulldisk
        urls: {{1: "{sim.tcp(0)}"}}
        steps:
          - wait_ready: {{}}
          - arm: {{}}
          - takeoff: {{alt: 1.0}}
          - hold: {{seconds: 10}}
          - land: {{}}
    """))
    log = tmp_path / "fulldisk.mcap"   # about 10 kB a second of flight with the GCS's streams: full in a few seconds
    proc = subprocess.run([sys.executable, "-c", _LIMITED_FLY, "30000", str(mission), "--log", str(log)],
                          cwd=REPO, capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.returncode == EXIT_LOG_INCOMPLETE, (proc.returncode, proc.stdout, proc.stderr[-3000:])
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert "mission 'fulldisk': SUCCESS (5/5 steps" in proc.stdout
    assert "flight log incomplete: " in proc.stdout and "File too large" in proc.stdout
    assert f"log: {log} (incomplete)" in proc.stdout
    warnings = [ln for ln in proc.stderr.splitlines() if "WARNING" in ln]
    assert len(warnings) == 1 and f"flight log {log}" in warnings[0], warnings
    assert "step 5 (land" in proc.stderr          # the flight went on to the end
    assert log.stat().st_size <= 30_000
    report = recover(log, tmp_path / "recovered.mcap")
    assert report.messages > 100
    assert info(tmp_path / "recovered.mcap")["vehicles"] == [1]


def _silent_udp_port() -> tuple[socket.socket, int]:
    """A UDP socket bound on loopback that never answers (a 'vehicle' that is not running), and its port; keep the
    socket open while the port is in use."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    return sock, sock.getsockname()[1]


def test_no_sim_running_fails_on_the_steps_timeout_with_a_hint_and_lands_nothing(tmp_path) -> None:
    """Friction 2 of issue 33: with nothing listening, wait_ready waits its own timeout for the first heartbeat,
    says that no sim may be running, and sends no LAND to vehicles it never heard from."""
    silent, port = _silent_udp_port()
    mission = tmp_path / "nosim.yaml"
    mission.write_text(textwrap.dedent(f"""
        name: nosim
        urls: {{1: "udpout:127.0.0.1:{port}"}}
        on_failure: abort_all
        steps:
          - wait_ready: {{timeout: 3}}
          - arm: {{}}
    """))
    proc = subprocess.run([sys.executable, "-m", "swarm_cli.main", "fly", str(mission), "--log",
                           str(tmp_path / "nosim.mcap")], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, (proc.returncode, proc.stdout, proc.stderr[-2000:])
    assert "no heartbeat within 3 s (is `swarm sim` running" in proc.stdout, proc.stdout
    assert "LAND" not in proc.stdout + proc.stderr and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    silent.close()


def test_a_missions_log_field_never_overwrites_a_file_that_is_not_our_log(tmp_path) -> None:
    """Issue 29.6: `log:` naming an unrelated file is refused before anything is sent (the file is untouched);
    --force overrides; a mission whose vehicles never answer writes no log file at all."""
    victim = tmp_path / "notes.txt"
    victim.write_text("precious")
    silent, port = _silent_udp_port()
    mission = tmp_path / "overwrite.yaml"
    mission.write_text(textwrap.dedent(f"""
        name: overwrite
        urls: {{1: "udpout:127.0.0.1:{port}"}}
        log: {victim}
        steps:
          - wait_ready: {{timeout: 1}}
    """))
    fly = [sys.executable, "-m", "swarm_cli.main", "fly", str(mission)]
    proc = subprocess.run(fly, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "not a flight log written by swarm" in proc.stderr, (proc.stdout, proc.stderr)
    assert victim.read_text() == "precious"
    proc = subprocess.run(fly + ["--force"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, (proc.stdout, proc.stderr[-2000:])
    assert victim.read_text() == "precious"         # no vehicle answered: the log was never opened
    assert "log: none written" in proc.stdout
    silent.close()
