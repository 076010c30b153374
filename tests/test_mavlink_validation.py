"""What the vehicle answers to values it cannot take, over real pymavlink links on loopback: ArduPilot's
answers on the wire (MESSAGE_INTERVAL within int32 and always a COMMAND_ACK; MISSION_ACK
MAV_MISSION_INVALID_PARAMn for items out of range), and a parameter save that fails (a file too large
under RLIMIT_FSIZE, a directory that became a file) leaving the vehicle flying with the value set in
memory and one STATUSTEXT warning per kind of failure."""

from __future__ import annotations

import math
import os
import resource
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import REPO, Gcs, ThreadedSim, listening_gcs, wait_until
from pymavlink.dialects.v20 import ardupilotmega as mav

MISSION, FENCE = mav.MAV_MISSION_TYPE_MISSION, mav.MAV_MISSION_TYPE_FENCE
REL = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
HOME_LAT, HOME_LON = 473977420, 85455940          # degE7, the empty scenario's home
REAL32 = mav.MAV_PARAM_TYPE_REAL32


@pytest.fixture(scope="module")
def sim() -> Iterator[ThreadedSim]:
    s = ThreadedSim(1, speedup=5.0)
    yield s
    s.close()


@pytest.fixture
def gcs(sim: ThreadedSim) -> Iterator[Gcs]:
    g = Gcs(sim.udp(0))
    assert g.wait("HEARTBEAT", timeout=10) is not None
    yield g
    g.close()


def item(g: Gcs, seq: int, command: int = mav.MAV_CMD_NAV_WAYPOINT, lat: int = HOME_LAT, lon: int = HOME_LON,
         alt: float = 2.0, params: tuple[float, float, float, float] = (0, 0, 0, 0), frame: int = REL,
         mtype: int = MISSION, current: int = 0):
    return g.mav.mission_item_int_encode(1, 1, seq, frame, command, current, 1, *params, lat, lon, alt, mtype)


def command(g: Gcs, cmd: int, *params: float) -> Any:
    """COMMAND_LONG with retries and a timeout generous enough for a loaded 2-core machine."""
    return g.command(cmd, *params, timeout=10.0, retries=4)


def upload(g: Gcs, items: list, mtype: int = MISSION, timeout_s: float = 10.0) -> tuple[list[int], Any]:
    """A GCS's upload: MISSION_COUNT, each requested item, until the MISSION_ACK; returns (seqs requested, ack)."""
    g.mav.mission_count_send(1, 1, len(items), mtype)
    asked: list[int] = []
    kinds = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
    while True:
        m = g.wait(kinds, lambda m: m.mission_type == mtype, timeout_s)
        if m is None or m.get_type() == "MISSION_ACK":
            return asked, m
        asked.append(m.seq)
        g.mav.send(items[m.seq])


def mission_count(g: Gcs, mtype: int = MISSION) -> int | None:
    g.mav.mission_request_list_send(1, 1, mtype)
    m = g.wait("MISSION_COUNT", lambda m: m.mission_type == mtype, 10.0)
    return None if m is None else m.count


# ---- GET_MESSAGE_INTERVAL ---------------------------------------------------------------------------
@pytest.mark.parametrize("interval_us", [2_147_483_648.0, 3e9, 1e15])
def test_get_message_interval_of_a_long_interval_is_capped_and_acked(gcs: Gcs, interval_us: float) -> None:
    """An interval beyond int32 microseconds (2147 s) used to raise struct.error: no MESSAGE_INTERVAL, no ACK.
    ArduPilot caps SET_MESSAGE_INTERVAL at 60 s; so do we, and GET answers that."""
    attitude = mav.MAVLINK_MSG_ID_ATTITUDE
    ack = command(gcs, mav.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, interval_us)
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
    gcs.mav.command_long_send(1, 1, mav.MAV_CMD_GET_MESSAGE_INTERVAL, 0, attitude, 0, 0, 0, 0, 0, 0)
    reply = gcs.wait("MESSAGE_INTERVAL", lambda m: m.message_id == attitude, 3.0)
    ack = gcs.wait("COMMAND_ACK", lambda m: m.command == mav.MAV_CMD_GET_MESSAGE_INTERVAL, 3.0)
    assert reply is not None and reply.interval_us == 60_000_000
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
    ack = command(gcs, mav.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, 0)        # back to the default
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED


# ---- mission items out of range ----------------------------------------------------------------------
BAD_ITEMS = [
    ("latitude 214.7 deg", dict(lat=2_147_000_000), mav.MAV_MISSION_INVALID_PARAM5_X),
    ("latitude -90.0000001 deg", dict(lat=-900_000_001), mav.MAV_MISSION_INVALID_PARAM5_X),
    ("longitude 214.7 deg", dict(lon=2_147_000_000), mav.MAV_MISSION_INVALID_PARAM6_Y),
    ("takeoff to 3.4e38 m", dict(command=mav.MAV_CMD_NAV_TAKEOFF, lat=0, lon=0, alt=3.4e38),
     mav.MAV_MISSION_INVALID_PARAM7),
    ("altitude 83 km", dict(alt=83_000.0), mav.MAV_MISSION_INVALID_PARAM7),
    ("altitude NaN", dict(alt=math.nan), mav.MAV_MISSION_INVALID_PARAM7),
    ("hold time inf", dict(params=(math.inf, 0, 0, 0)), mav.MAV_MISSION_INVALID_PARAM1),
    ("acceptance radius NaN", dict(params=(0, math.nan, 0, 0)), mav.MAV_MISSION_INVALID_PARAM2),
    ("loiter yaw NaN", dict(command=mav.MAV_CMD_NAV_LOITER_TIME, params=(5, 0, 0, math.nan)),
     mav.MAV_MISSION_INVALID_PARAM4),
]


@pytest.mark.parametrize(("what", "fields", "result"), BAD_ITEMS, ids=[b[0] for b in BAD_ITEMS])
def test_mission_item_out_of_range_is_refused_and_the_old_mission_kept(gcs: Gcs, what: str, fields: dict,
                                                                       result: int) -> None:
    good = [item(gcs, 0), item(gcs, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 1.5), item(gcs, 2, alt=1.5)]
    asked, ack = upload(gcs, good)
    assert ack is not None and ack.type == mav.MAV_MISSION_ACCEPTED, what
    bad = [item(gcs, 0), item(gcs, 1, **fields), item(gcs, 2)]
    asked, ack = upload(gcs, bad)
    assert ack is not None, f"{what}: no MISSION_ACK"
    assert ack.type == result, (what, mav.enums["MAV_MISSION_RESULT"][ack.type].name)
    assert asked == [0, 1]                          # refused at the bad item: nothing more is requested
    assert mission_count(gcs) == 3                  # the mission stored before is still there
    assert any(m.get_type() == "STATUSTEXT" and m.text.startswith("Mission: item 1: invalid") for m in gcs.seen)


def test_float_mission_item_with_nan_latitude_is_refused(gcs: Gcs) -> None:
    """MISSION_ITEM (float degrees): NaN used to become 0, "fly from where you are"; ArduPilot refuses it."""
    items = [gcs.mav.mission_item_encode(1, 1, 0, 3, 16, 0, 1, 0, 0, 0, 0, 47.397742, 8.545594, 2.0, MISSION),
             gcs.mav.mission_item_encode(1, 1, 1, 3, 16, 0, 1, 0, 0, 0, 0, math.nan, 8.545594, 2.0, MISSION)]
    _asked, ack = upload(gcs, items)
    assert ack is not None and ack.type == mav.MAV_MISSION_INVALID_PARAM5_X


def test_waypoint_yaw_nan_is_accepted(gcs: Gcs) -> None:
    """The one NaN ArduPilot takes: a waypoint's, takeoff's or landing's yaw (QGC and MAVSDK send it)."""
    items = [item(gcs, 0), item(gcs, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 1.5, params=(0, 0, 0, math.nan)),
             item(gcs, 2, params=(0, 0, 0, math.nan)), item(gcs, 3, mav.MAV_CMD_NAV_LAND, params=(0, 0, 0, math.nan))]
    _asked, ack = upload(gcs, items)
    assert ack is not None and ack.type == mav.MAV_MISSION_ACCEPTED
    assert mission_count(gcs) == 4


def test_guided_mission_item_out_of_range_is_refused(gcs: Gcs) -> None:
    gcs.mav.send(item(gcs, 0, lat=2_147_000_000, current=2))
    ack = gcs.wait("MISSION_ACK", timeout=3.0)
    assert ack is not None and ack.type == mav.MAV_MISSION_INVALID_PARAM5_X


def test_fence_radius_the_vehicle_cannot_take_is_acked_invalid(gcs: Gcs) -> None:
    """A fence circle of 1e9 m (FENCE_RADIUS takes 1..10000) used to raise inside the handler: no MISSION_ACK."""
    circle = item(gcs, 0, mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, params=(1e9, 0, 0, 0), frame=REL, mtype=FENCE)
    _asked, ack = upload(gcs, [circle], mtype=FENCE)
    assert ack is not None and ack.type == mav.MAV_MISSION_INVALID_PARAM1
    assert mission_count(gcs, FENCE) == 0


# ---- a parameter save that fails ----------------------------------------------------------------------
def _param_set(g: Gcs, name: str, value: float) -> Any:
    g.mav.param_set_send(1, 1, name.encode(), value, REAL32)
    return g.wait("PARAM_VALUE", lambda m: m.param_id == name, 3.0)


def _take_off(g: Gcs, alt_m: float = 1.0) -> None:
    assert g.set_mode("GUIDED")
    ack = command(g, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
    ack = command(g, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m)
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
    assert g.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 800 * alt_m, 20.0) is not None


def _save_warnings(g: Gcs, seconds: float) -> list[Any]:
    return [m for m in g.collect(seconds) if m.get_type() == "STATUSTEXT" and m.text.startswith("Params not saved")]


def _flood_and_check(g: Gcs, reason: str) -> None:
    """In flight: PARAM_SET is set and echoed, one WARNING names the reason, a flood of PARAM_SETs adds none."""
    echo = _param_set(g, "WPNAV_SPEED", 300.0)
    assert echo is not None and echo.param_value == 300.0
    first = [m for m in g.seen if m.get_type() == "STATUSTEXT" and m.text.startswith("Params not saved")]
    # saves run at most once a wall second (PARAM_SAVE_INTERVAL_S), so the warning can come up to 1 s after
    # the echo; a 1.0 s window raced with it on a loaded machine
    warnings = first + _save_warnings(g, 2.5)
    assert [(m.severity, m.text) for m in warnings] == [(mav.MAV_SEVERITY_WARNING, f"Params not saved: {reason}")]
    for k in range(30):                                # at least two more save attempts (one per wall second)
        g.mav.param_set_send(1, 1, b"WPNAV_SPEED", 310.0 + k, REAL32)
        time.sleep(0.04)
    assert _save_warnings(g, 1.5) == []
    g.mav.param_request_read_send(1, 1, b"WPNAV_SPEED", -1)
    read = g.wait("PARAM_VALUE", lambda m: m.param_id == "WPNAV_SPEED", 3.0)
    assert read is not None and read.param_value == 339.0              # the last value, held in memory
    pos = g.wait("GLOBAL_POSITION_INT", timeout=3.0)
    hb = g.wait("HEARTBEAT", timeout=3.0)
    assert pos is not None and pos.relative_alt > 800                   # still flying, at altitude
    assert hb is not None and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED


def test_param_save_file_too_large_keeps_the_vehicle_flying(tmp_path: Path) -> None:
    """RLIMIT_FSIZE of 512 bytes: the start-up check writes a few bytes, the .parm file (~1.5 kB) then fails
    with EFBIG ([Errno 27] File too large), which used to end `swarm sim`."""
    pdir = tmp_path / "params"
    g, port = listening_gcs()                      # listening first, on a port of its own; the sim pushes there
    cmd = [sys.executable, "-m", "swarm_cli.main", "sim", "--speedup", "5", "--udp-base", "0", "--tcp-base", "0",
           "--out", f"udp:127.0.0.1:{port}", "--param-dir", str(pdir)]

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (512, 512))
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=limit, env=env)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(ln.rstrip("\n") for ln in proc.stdout), daemon=True)
    reader.start()
    try:
        assert g.wait("HEARTBEAT", timeout=30) is not None, "\n".join(lines)
        _take_off(g)
        _flood_and_check(g, "File too large")
        assert proc.poll() is None
    finally:
        g.close()
        proc.terminate()
        code = proc.wait(15)
        reader.join(5)
    out = "\n".join(lines)
    assert code in (0, -15), out
    assert "Traceback" not in out and "File too large" in out, out
    assert sum("parameters not saved" in ln for ln in lines) == 1, out       # logged once, not per attempt
    assert not list(pdir.glob("*.tmp")), "a failed save leaves no temporary file"


def _read(path: Path) -> str:
    return path.read_text() if path.is_file() else ""


def test_param_dir_turned_into_a_file_keeps_the_vehicle_flying(tmp_path: Path) -> None:
    """The directory above --param-dir replaced by a regular file after start-up: ENOTDIR on every save."""
    pdir = tmp_path / "state" / "params"
    sim = ThreadedSim(1, speedup=5.0, param_dir=str(pdir))
    g = Gcs(sim.udp(0))
    try:
        assert g.wait("HEARTBEAT", timeout=10) is not None
        _take_off(g)
        assert _param_set(g, "WPNAV_SPEED", 200.0) is not None           # saved as usual
        assert wait_until(lambda: "WPNAV_SPEED,200" in _read(pdir / "vehicle1.parm"), 5.0)
        shutil.rmtree(tmp_path / "state")
        (tmp_path / "state").write_text("not a directory\n")
        _flood_and_check(g, "Not a directory")
        assert sim.thread.is_alive()
        (tmp_path / "state").unlink()                   # the directory is back: the next save succeeds
        assert _param_set(g, "WPNAV_SPEED", 420.0) is not None
        assert wait_until(lambda: "WPNAV_SPEED,420" in _read(pdir / "vehicle1.parm"), 5.0)
    finally:
        g.close()
        sim.close()
