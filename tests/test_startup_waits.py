"""Waiting for a sim to start (swarm_cli.processes): no wall deadline, only a dead or silent process fails; the
ports file of `swarm sim --ports-file` waited for, and a stale one (its sim killed) told apart; numba compiles
reported (sitl_runner.startup) and absent once the cache is warm; no PyBullet banner; the true wall time in the
report of a paused sim."""

from __future__ import annotations

import json
import re
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from sitl_runner.startup import COMPILING, CompileReporter
from swarm_cli.errors import UserError
from swarm_cli.processes import (
    READY_PREFIX,
    OutputWatcher,
    StartError,
    pid_alive,
    start_sim,
    stop_process,
    wait_for_ports_file,
)

REPO = Path(__file__).resolve().parents[1]
SIM_ARGS = ["--vehicles", "2", "--udp-base", "0", "--tcp-base", "0", "--param-dir", ""]


def child(code: str) -> subprocess.Popen:
    """A Python child whose stdout (stderr merged) is a text pipe, as `swarm sim` is started."""
    return subprocess.Popen([sys.executable, "-u", "-c", textwrap.dedent(code)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, bufsize=1)


# ---- the wait helper ----------------------------------------------------------------------------------------
def test_a_process_that_dies_is_a_clear_error_at_once() -> None:
    proc = child("""
        import sys
        print("swarm sim: 1 x crazyflie2x in 'empty'")
        print("error: --scenario nowhere: no such scenario", file=sys.stderr)
        sys.exit(2)
    """)
    t0 = time.monotonic()
    with pytest.raises(StartError) as info:
        OutputWatcher(proc).wait_ready(silence_s=300)
    message = str(info.value)
    assert "exited with status 2 before it was ready" in message
    assert "no such scenario" in message and "\n" not in message          # one line, with its last output
    assert time.monotonic() - t0 < 60                                     # not the silence limit


def test_a_slow_process_that_keeps_talking_is_waited_for_past_the_silence_limit() -> None:
    """Ready after longer than `silence_s` in all: it is never silent that long, so the wait goes on; the sim's
    compile lines reach `progress`."""
    report = {"version": 1, "pid": 0, "vehicles": []}
    proc = child(f"""
        import time
        print("swarm sim: {COMPILING}")
        t0 = time.monotonic()
        while time.monotonic() - t0 < 3.0:
            time.sleep(0.25)
            print("swarm sim: still compiling numba kernels (1 done, 1 s)")
        print({(READY_PREFIX + json.dumps(report))!r})
    """)
    heard: list[str] = []
    t0 = time.monotonic()
    try:
        got = OutputWatcher(proc).wait_ready(silence_s=2.0, progress=heard.append)
    finally:
        stop_process(proc, grace_s=5)
    assert got == report
    assert time.monotonic() - t0 > 2.0                       # longer than the silence limit in all
    assert heard[0] == f"swarm sim: {COMPILING}" and any("still compiling" in h for h in heard)


def test_a_silent_process_fails_after_the_silence_limit_and_says_so() -> None:
    proc = child("""
        import time
        print("swarm sim: 1 x crazyflie2x in 'empty'")
        time.sleep(600)
    """)
    notes: list[str] = []
    try:
        with pytest.raises(StartError, match=r"printed nothing for 1 s and is not ready \(stuck\?\).*crazyflie2x"):
            OutputWatcher(proc).wait_ready(silence_s=1.0, progress=notes.append)
        assert proc.poll() is None              # it was silent, not dead
    finally:
        stop_process(proc, grace_s=5)


def test_start_sim_waits_for_the_ready_line_and_keeps_reading() -> None:
    proc, watcher, report = start_sim([*SIM_ARGS, "--speedup", "4"], cwd=REPO)
    try:
        assert [v["sysid"] for v in report["vehicles"]] == [1, 2] and report["pid"] == proc.pid
        with socket.create_connection(("127.0.0.1", report["vehicles"][0]["tcp"]), timeout=10) as s:
            assert s.recv(1)                    # the vehicle talks: its HEARTBEAT, over the bound port
    finally:
        assert stop_process(proc) == 0
    watcher.join(10)
    assert "stopped after" in watcher.output     # read to the end: the pipe never filled up


# ---- ports files -------------------------------------------------------------------------------------------
def test_pid_alive_tells_a_dead_or_zombie_process() -> None:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    while True:              # exited but not reaped: a zombie still answers kill(pid, 0)
        try:
            state = Path(f"/proc/{proc.pid}/stat").read_text().rsplit(")", 1)[-1].split()[0]
        except FileNotFoundError:
            break
        if state == "Z":
            break
        time.sleep(0.01)
    assert not pid_alive(proc.pid)
    proc.wait()
    assert not pid_alive(proc.pid) and pid_alive(__import__("os").getpid())


def test_fly_waits_for_the_ports_file_of_a_sim_started_just_before(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture) -> None:
    """`swarm sim --ports-file F &` then at once `swarm fly --ports-file F`: the file comes seconds later."""
    from swarm_cli.fly_cmd import urls_from_ports_file
    ports = tmp_path / "ports.json"
    sim = subprocess.Popen([sys.executable, "-m", "swarm_cli.main", "sim", *SIM_ARGS, "--ports-file", str(ports)],
                           cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    watcher = OutputWatcher(sim)
    try:
        existed = ports.exists()
        urls = urls_from_ports_file(ports, [1, 2])
        report = watcher.wait_ready()
        assert urls == {v["sysid"]: f"tcp:127.0.0.1:{v['tcp']}" for v in report["vehicles"]}
        if not existed:
            assert f"swarm fly: waiting for {ports}" in capsys.readouterr().out
    finally:
        stop_process(sim)


def test_a_stale_ports_file_is_reported_and_a_new_sim_replaces_it(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture) -> None:
    """kill -9 leaves the file behind: `swarm fly` says its sim is not running (at once with --ports-wait 0),
    and otherwise waits for a new sim to write it."""
    from swarm_cli.main import main as swarm_main
    ports = tmp_path / "ports.json"
    sim, _w, first = start_sim([*SIM_ARGS, "--ports-file", str(ports)], cwd=REPO)
    sim.send_signal(signal.SIGKILL)
    sim.wait(10)
    assert ports.exists() and json.loads(ports.read_text())["pid"] == first["pid"] == sim.pid

    assert swarm_main(["fly", str(REPO / "missions" / "formation.yaml"), "--ports-file", str(ports),
                       "--ports-wait", "0", "--log", str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err
    assert f"{ports}: stale ports file: the swarm sim that wrote it (pid {sim.pid}) is not running" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.mcap").exists()

    notes: list[str] = []
    second = subprocess.Popen([sys.executable, "-m", "swarm_cli.main", "sim", *SIM_ARGS, "--ports-file", str(ports)],
                              cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        report = wait_for_ports_file(ports, progress=notes.append)
        assert report["pid"] == second.pid
        assert notes and f"{ports} is stale" in notes[0]
    finally:
        stop_process(second)


def test_no_ports_file_at_all_is_an_error_after_the_wait(tmp_path: Path) -> None:
    missing = tmp_path / "none.json"
    with pytest.raises(StartError, match=r"none.json: ports file not found after waiting 0 s"):
        wait_for_ports_file(missing, wait_s=0.0, progress=None)
    from swarm_cli.fly_cmd import urls_from_ports_file
    with pytest.raises(UserError, match=r"none.json: ports file not found"):
        urls_from_ports_file(missing, [1], wait_s=0.3)


# ---- numba compiles, the banner, the report ------------------------------------------------------------
def test_compile_reporter_says_when_a_kernel_compiles() -> None:
    from numba import njit

    @njit                       # no cache: this one compiles whatever the cache holds
    def twice(x: float) -> float:
        return 2.0 * x

    lines: list[str] = []
    with CompileReporter(lines.append, prefix="t") as rep:
        assert twice(2.0) == 4.0
        assert twice(3.0) == 6.0             # already compiled: nothing more
    assert rep.done == 1 and not rep.compiling
    assert lines[0] == f"t: {COMPILING}" and re.fullmatch(r"t: compiled 1 numba kernel in [\d.]+ s", lines[-1])


def test_a_warm_cache_is_used_by_a_new_sim_process() -> None:
    """The session warms the cache (conftest, as `make` does): a new `swarm sim` loads every kernel from it."""
    out = subprocess.run([sys.executable, "-m", "swarm_cli.main", "sim", *SIM_ARGS, "--speedup", "0", "--duration",
                          "1"], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "numba kernel" not in out.stdout, out.stdout          # nothing compiled
    assert "pybullet build time" not in out.stdout + out.stderr


def test_no_pybullet_banner_after_help() -> None:
    out = subprocess.run([sys.executable, "-m", "swarm_cli.main", "--help"], cwd=REPO, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0 and "usage: swarm" in out.stdout
    assert "pybullet" not in out.stdout + out.stderr


def test_a_paused_sim_reports_its_true_wall_time() -> None:
    """`--pace client`: stepping takes a fraction of the time the sim was up; the report counts all of it."""
    proc, watcher, report = start_sim([*SIM_ARGS, "--pace", "client", "--speedup", "4"], cwd=REPO)
    t_ready = time.monotonic()
    try:
        ctl = socket.create_connection(("127.0.0.1", report["control"]), timeout=10).makefile("rw")

        def call(req: dict) -> dict:
            ctl.write(json.dumps(req) + "\n")
            ctl.flush()
            return json.loads(ctl.readline())
        assert call({"cmd": "run_for", "sim_s": 1.0})["sim_time_s"] == pytest.approx(1.0)
        while time.monotonic() - t_ready < 2.0:       # up, paused, for at least 2 wall s
            assert call({"cmd": "status"})["paused"]
            time.sleep(0.05)
        call({"cmd": "stop"})
        assert proc.wait(30) == 0
    finally:
        stop_process(proc)
    watcher.join(10)
    m = re.search(r"stopped after ([\d.]+) sim s in ([\d.]+) wall s \(([\d.]+)x\).*; paused ([\d.]+) wall s",
                  watcher.output)
    assert m is not None, watcher.output
    sim_s, wall_s, speed, paused_s = map(float, m.groups())
    assert sim_s == pytest.approx(1.0) and wall_s >= 2.0 and paused_s > 0.5
    assert speed == pytest.approx(sim_s / wall_s, abs=0.02)
