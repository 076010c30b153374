"""MAVProxy 1.8.75, headless and scripted as a user would run it against `swarm sim`.

How it runs headless here: `mavproxy.py --master=udpout:127.0.0.1:PORT --no-state` (PORT: the vehicle's own UDP
socket; MAVProxy's heartbeat tells the vehicle where to send) with its stdin a pipe reads
one command per line (no --daemon: daemon mode ignores stdin; --cmd only runs at start-up, before the
parameters have arrived). It must connect, show the ArduCopter modes, load the parameters (after the MAVFTP
NAK), `param set`, `wp load` a QGC WPL 110 file and fly it in AUTO. The vehicle's side is checked over a
separate pymavlink link on the vehicle's TCP port.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import REPO, Gcs, SimProcess
from pymavlink.dialects.v20 import ardupilotmega as mav

MAVPROXY = Path(sys.executable).with_name("mavproxy.py")
WPL = Path(__file__).parent / "data" / "square.waypoints"


class MavProxy:
    def __init__(self, master: str) -> None:
        env = {k: v for k, v in os.environ.items() if k != "MAVLINK20"}     # let it auto-detect, like a user's shell
        self.proc = subprocess.Popen([sys.executable, str(MAVPROXY), f"--master={master}", "--no-state"],
                                     cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1, env=env)
        self.lines: list[str] = []
        self.times: list[float] = []              # monotonic arrival time of each line
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.times.append(time.monotonic())
            self.lines.append(line.rstrip("\n"))

    def when(self, pattern: str) -> float:
        """Arrival time of the first line matching pattern."""
        rx = re.compile(pattern)
        return next(t for t, ln in zip(self.times, self.lines, strict=False) if rx.search(ln))

    def send(self, command: str) -> int:
        """Type a command; returns the output position to `expect` from."""
        mark = len(self.lines)
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return mark

    def expect(self, pattern: str, timeout: float = 10.0, since: int = 0) -> re.Match:
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in self.lines[since:]:
                m = rx.search(line)
                if m:
                    return m
            time.sleep(0.05)
        raise AssertionError(f"MAVProxy never printed {pattern!r}; output:\n" + "\n".join(self.lines[-60:]))

    def close(self) -> str:
        if self.proc.poll() is None:
            try:
                self.send("exit")
                self.proc.wait(5)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait(5)
        return "\n".join(self.lines)


@pytest.mark.skipif(not MAVPROXY.exists(), reason="mavproxy.py is not installed in this environment")
def test_mavproxy_headless_params_modes_and_auto_mission(sim_process, gcs_factory) -> None:
    sim: SimProcess = sim_process(1, speedup=6)
    observer: Gcs = gcs_factory(sim.tcp())
    assert observer.wait("HEARTBEAT", timeout=10)
    mp = MavProxy(sim.udp())
    try:
        mp.expect(r"Detected vehicle 1:1", 30)
        n = int(mp.expect(r"Received (\d+) parameters", 15).group(1))
        assert n >= 60
        # MAVFTP NAK FileNotFound: MAVProxy falls back to PARAM_REQUEST_LIST at once, no FTP timeout
        assert mp.when(r"Received \d+ parameters") - mp.when(r"Detected vehicle") < 6
        assert not any("fence breach" in ln for ln in mp.lines)         # SYS_STATUS geofence bits as ArduPilot
        modes = mp.expect(r"Available modes:(.*)", 5, mp.send("mode")).group(1)
        for name in ("STABILIZE", "GUIDED", "LOITER", "RTL", "AUTO", "LAND", "POSHOLD", "BRAKE"):
            assert name in modes

        mp.send("param set WPNAV_SPEED 150")
        echo = observer.wait("PARAM_VALUE", lambda m: m.param_id == "WPNAV_SPEED" and m.param_index == 65535, 5)
        assert echo is not None and echo.param_value == 150.0             # the vehicle stored and echoed it
        show_deadline = time.monotonic() + 10         # MAVProxy takes the echo into its cache on its own thread:
        while True:                                    # ask until it shows it (a single ask raced under load)
            try:
                mp.expect(r"WPNAV_SPEED\s+150", 1, mp.send("param show WPNAV_SPEED"))
                break
            except AssertionError:
                if time.monotonic() > show_deadline:
                    raise

        mark = mp.send(f"wp load {WPL}")
        mp.expect(r"Loaded 5 waypoints", 10, mark)
        mp.expect(r"MISSION_ACK.*ACCEPTED", 10, mark)
        mp.expect(r"Requesting 5 waypoints", 10, mp.send("wp list"))

        mp.expect(r"Mode GUIDED", 10, mp.send("mode guided"))
        mark = mp.send("arm throttle")
        mp.expect(r"ARMED", 10, mark)
        mark = mp.send("takeoff 2")
        mp.expect(r"NAV_TAKEOFF: ACCEPTED", 10, mark)
        assert observer.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 1800, timeout=15)
        mark = mp.send("mode auto")
        mp.expect(r"Mode AUTO", 10, mark)
        assert observer.wait("HEARTBEAT", lambda m: m.custom_mode == 3, timeout=5)
        reached: list[int] = []
        peak_alt = 0
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline:
            m = observer.recv(0.2)
            if m is None:
                continue
            if m.get_type() == "MISSION_ITEM_REACHED":
                reached.append(m.seq)
            elif m.get_type() == "GLOBAL_POSITION_INT":
                peak_alt = max(peak_alt, m.relative_alt)
            elif m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and reached and \
                    not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED:
                break
        assert reached[-3:] == [2, 3, 4], reached                          # both waypoints, then the LAND item
        assert 2300 < peak_alt < 2800                                        # flew the 2.5 m leg
        mp.expect(r"DISARMED", 10, mark)
        for text in ("Mission: 2 WAYPOINT", "Mission: 4 LAND", "Landed"):
            assert any(text in ln for ln in mp.lines), text
    finally:
        out = mp.close()
    assert "Traceback" not in out
