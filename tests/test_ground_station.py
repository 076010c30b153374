"""Ground station against a real `swarm sim` on loopback: scripted missions, a WPL mission in AUTO,
a vehicle that stops answering, refused commands and bad mission files; each checks the flight and
the MCAP log."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_events import events
from pymavlink import mavutil
from udp_relay import UdpRelay

from ground_station.flightlog import export_tlog, info, recover
from ground_station.link import LinkError
from ground_station.mission_file import load_mission_file
from ground_station.missions import MissionFileError, load_wpl
from ground_station.station import GroundStation, sitl_urls
from ground_station.vehicle import CommandError
from swarm_cli.main import main as swarm_main

REPO = Path(__file__).resolve().parents[1]


def _events(log: Path, topic: str) -> list[dict]:
    return events(log, topic)


def _poses(log: Path, sysid: int) -> np.ndarray:
    with open(log, "rb") as f:
        out = [json.loads(m.data)["pose"]["position"]
               for _, _ch, m in make_reader(f).iter_messages(topics=[f"/vehicle{sysid}/pose"])]
    return np.array([[p["x"], p["y"], p["z"]] for p in out])


def _raw_types(log: Path, sysid: int, direction: str = "in") -> list:
    from pymavlink.dialects.v20 import ardupilotmega as mav
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    msgs = []
    with open(log, "rb") as f:
        for _, _ch, m in make_reader(f).iter_messages(topics=[f"/vehicle{sysid}/mavlink/{direction}"]):
            msgs.extend(parser.parse_buffer(m.data) or [])
    return msgs


def _urls(urls: dict[int, str]) -> str:
    """A mission file's `urls:` mapping (YAML flow style, integer sysids)."""
    return "{" + ", ".join(f'{k}: "{v}"' for k, v in urls.items()) + "}"


def _write_mission(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "mission.yaml"
    path.write_text(body)
    return path


def test_three_vehicles_formation_hold_land(sim_process, tmp_path: Path) -> None:
    sim = sim_process(3, speedup=5)
    mission = _write_mission(tmp_path, f"""
name: formation-test
urls: {_urls(sim.urls("udp"))}
steps:
  - wait_ready: {{timeout: 30}}
  - arm: {{}}
  - takeoff: {{alt: 1.5}}
  - goto: {{formation: line, spacing: 1.5, center: [1.0, 0.0, 1.5], tolerance: 0.2}}
  - hold: {{seconds: 2}}
  - land: {{}}
""")
    log = tmp_path / "flight.mcap"
    assert swarm_main(["fly", str(mission), "--log", str(log)]) == 0
    result = _events(log, "/mission/result")[-1]
    assert result["success"] and result["steps_done"] == 6
    gotos = {e["sysid"]: e["target"] for e in _events(log, "/planner/goto")}
    assert sorted(gotos) == [1, 2, 3]
    assert sorted(round(t[1], 2) for t in gotos.values()) == [-1.5, 0.0, 1.5]
    for sysid, target in gotos.items():
        poses = _poses(log, sysid)
        assert np.min(np.linalg.norm(poses - target, axis=1)) < 0.2, f"vehicle {sysid} never reached {target}"
        assert poses[-1, 2] < 0.1, f"vehicle {sysid} did not land"
        heartbeats = [m for m in _raw_types(log, sysid) if m.get_type() == "HEARTBEAT"]
        assert heartbeats and not heartbeats[-1].base_mode & 128, f"vehicle {sysid} still armed"
    summary = info(log)
    assert summary["vehicles"] == [1, 2, 3]
    assert summary["separation"]["min_3d_m"] > 0.5
    # the wait_ready step asked for the ground station's stream rates (LOCAL_POSITION_NED at 10 Hz, not the
    # vehicle's 4 Hz default) and switched off the streams nothing reads (VFR_HUD, 4 Hz by default)
    types = [m.get_type() for m in _raw_types(log, 1)]
    positions = types.count("LOCAL_POSITION_NED")
    assert positions > 10 * summary["sim_duration_s"] * 0.8, (positions, summary["sim_duration_s"])
    assert types.count("VFR_HUD") < 4 * 2, types.count("VFR_HUD")     # only before the request
    tlog = tmp_path / "flight.tlog"
    frames = export_tlog(log, tlog)
    raw = sum(n for topic, n in summary["channels"].items() if "/mavlink/" in topic)
    assert frames == raw
    conn = mavutil.mavlink_connection(str(tlog))
    parsed = 0
    while conn.recv_match() is not None:
        parsed += 1
    assert parsed == raw


def test_gcs_heartbeat_keeps_a_fast_sim_out_of_its_gcs_failsafe(sim_process, tmp_path: Path) -> None:
    """At speedup 8 a heartbeat a wall second is 8 s of the vehicle's clock apart, past FS_GCS_TIMEOUT (5 s): the
    ground station sends one a second of sim time, so a vehicle with FS_GCS_ENABLE on holds in GUIDED."""
    sim = sim_process(1, speedup=8)
    mission = _write_mission(tmp_path, f"""
name: gcs-heartbeat-fast
urls: {_urls(sim.urls("udp"))}
steps:
  - wait_ready: {{timeout: 30}}
  - set_param: {{name: FS_GCS_ENABLE, value: 1}}
  - arm: {{}}
  - takeoff: {{alt: 1.0}}
  - hold: {{seconds: 15}}
  - land: {{}}
""")
    log = tmp_path / "flight.mcap"
    assert swarm_main(["fly", str(mission), "--log", str(log)]) == 0
    assert _events(log, "/mission/result")[-1]["success"]
    texts = [m.text for m in _raw_types(log, 1) if m.get_type() == "STATUSTEXT"]
    assert not any("GCS Failsafe" in t for t in texts), texts
    out = [m for m in _raw_types(log, 1, direction="out") if m.get_type() == "HEARTBEAT"]
    sim_s = info(log)["sim_duration_s"]
    assert len(out) >= 0.8 * sim_s, (len(out), sim_s)      # about one a sim second (1/8 of that before)


def test_killed_fly_process_log_recovers(sim_process, tmp_path: Path) -> None:
    sim = sim_process(1, speedup=2)
    mission = _write_mission(tmp_path, f"""
urls: {_urls(sim.urls("tcp"))}
steps:
  - wait_ready: {{}}
  - arm: {{}}
  - takeoff: {{alt: 1.0}}
  - hold: {{seconds: 60}}
""")
    log = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "swarm_cli.main", "fly", str(mission), "--log", str(log)],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and (not log.exists() or log.stat().st_size < 50_000):
            time.sleep(0.1)
        time.sleep(1.0)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    killed_at_ns = time.time_ns()
    report = recover(log, tmp_path / "recovered.mcap")
    assert report.messages > 300
    summary = info(tmp_path / "recovered.mcap")
    assert summary["vehicles"] == [1]
    with open(tmp_path / "recovered.mcap", "rb") as f:       # publish times are the wall clock
        last_wall_ns = max(m.publish_time for _s, _c, m in make_reader(f).iter_messages())
    assert (killed_at_ns - last_wall_ns) / 1e9 < 1.5      # at most about a second lost


def test_wpl_mission_in_auto(sim_process, tmp_path: Path) -> None:
    sim = sim_process(1, speedup=5)
    mission = _write_mission(tmp_path, f"""
name: auto-test
urls: {_urls(sim.urls("udp"))}
steps:
  - wait_ready: {{}}
  - set_mode: {{mode: GUIDED}}
  - arm: {{}}
  - auto_mission: {{file: {REPO / 'missions' / 'square.waypoints'}, timeout: 120}}
""")
    log = tmp_path / "auto.mcap"
    assert swarm_main(["fly", str(mission), "--log", str(log)]) == 0
    reached = sorted({m.seq for m in _raw_types(log, 1) if m.get_type() == "MISSION_ITEM_REACHED"})
    assert reached == [1, 2, 3, 4, 5]
    poses = _poses(log, 1)
    for corner in ([0.0, 1.0], [1.0, 1.0], [1.0, 0.0]):
        assert np.min(np.linalg.norm(poses[:, :2] - corner, axis=1)) < 0.35, f"corner {corner} not visited"
    assert poses[:, 2].max() == pytest.approx(1.5, abs=0.15)
    assert poses[-1, 2] < 0.1


def _without(msg_id: int) -> Callable[[bytes, bool], bytes]:
    """A relay rewrite that takes every frame of `msg_id` out of what the vehicle sends."""
    from pymavlink.dialects.v20 import ardupilotmega as mav
    parser = mav.MAVLink(None)
    parser.robust_parsing = True

    def rewrite(data: bytes, from_vehicle: bool) -> bytes:
        if not from_vehicle:
            return data
        return b"".join(bytes(m.get_msgbuf()) for m in parser.parse_buffer(data) or [] if m.get_msgId() != msg_id)
    return rewrite


def test_auto_mission_ends_when_its_last_item_reached_message_is_lost(sim_process, tmp_path: Path) -> None:
    """MISSION_ITEM_REACHED is sent once per item; the soak (bench/soak.py, 5 % loss) lost the last one about once in
    twenty missions and the step timed out with the vehicle hovering at its last waypoint. Before the fix this test
    timed out the same way; the streamed MISSION_CURRENT (mission_state COMPLETE) ends it now."""
    sim = sim_process(1, speedup=5)
    relay = UdpRelay(("127.0.0.1", sim.ports[0]["udp"]))
    relay.rewrite = _without(mavutil.mavlink.MAVLINK_MSG_ID_MISSION_ITEM_REACHED)
    (tmp_path / "hover_end.waypoints").write_text(      # ends over a waypoint in AUTO: no LAND, no disarm
        "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t488.0\t1\n"
        "1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t1.5\t1\n2\t0\t3\t16\t0\t0\t0\t0\t47.3977510\t8.5455940\t1.5\t1\n")
    mission = _write_mission(tmp_path, f"""
name: lost-reached
urls: {_urls({1: relay.url})}
steps:
  - wait_ready: {{}}
  - set_mode: {{mode: GUIDED}}
  - arm: {{}}
  - auto_mission: {{file: {tmp_path / 'hover_end.waypoints'}, timeout: 40}}
  - land: {{}}
""")
    log = tmp_path / "lost-reached.mcap"
    try:
        assert swarm_main(["fly", str(mission), "--log", str(log)]) == 0
    finally:
        relay.close()
    msgs = _raw_types(log, 1)
    assert not [m for m in msgs if m.get_type() == "MISSION_ITEM_REACHED"]       # the relay did take them out
    assert [m for m in msgs if m.get_type() == "MISSION_CURRENT" and m.mission_state == 5]
    assert _poses(log, 1)[-1, 2] < 0.1                                            # and it landed


def _dropping(msg_id: int, from_vehicle_side: bool, first_only: bool) -> Callable[[bytes, bool], bytes]:
    """A relay rewrite that takes frames of `msg_id` (the first one only, or all) out of one direction."""
    from pymavlink.dialects.v20 import ardupilotmega as mav
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    dropped: list[int] = []

    def rewrite(data: bytes, from_vehicle: bool) -> bytes:
        if from_vehicle != from_vehicle_side or (first_only and dropped):
            return data
        kept = []
        for m in parser.parse_buffer(data) or []:
            if m.get_msgId() == msg_id and not (first_only and dropped):
                dropped.append(m.get_msgId())
                continue
            kept.append(bytes(m.get_msgbuf()))
        return b"".join(kept)
    rewrite.dropped = dropped        # type: ignore[attr-defined]
    return rewrite


@pytest.mark.parametrize("lost", ["first MISSION_COUNT", "every MISSION_ACK"])
def test_mission_upload_survives_a_lost_count_or_ack(sim_process, lost: str) -> None:
    """At 5 % loss the soak (bench/soak.py) failed 3 of 18 uploads with "mission upload timed out": a lost
    MISSION_COUNT was never sent again, and a lost final MISSION_ACK failed an upload that had worked. Both fail
    before the fix."""
    from ground_station.missions import download_mission, upload_mission
    sim = sim_process(1, speedup=5)
    relay = UdpRelay(("127.0.0.1", sim.ports[0]["udp"]))
    if lost == "first MISSION_COUNT":
        relay.rewrite = _dropping(mavutil.mavlink.MAVLINK_MSG_ID_MISSION_COUNT, False, first_only=True)
    else:
        relay.rewrite = _dropping(mavutil.mavlink.MAVLINK_MSG_ID_MISSION_ACK, True, first_only=False)
    items = load_wpl(REPO / "missions" / "square.waypoints")
    try:
        with GroundStation({1: relay.url}) as gs:
            gs.wait_connected()
            v = gs.vehicles[0]
            assert len(download_mission(v)) == 1                  # nothing but home on a fresh vehicle
            upload_mission(v, items)
            got = download_mission(v)
    finally:
        relay.close()
    assert relay.rewrite.dropped                                  # type: ignore[attr-defined]
    assert [(g.command, g.x_int(), g.y_int()) for g in got[1:]] == [(i.command, i.x_int(), i.y_int())
                                                                    for i in items[1:]]


def test_vehicle_that_stops_answering_is_landed_and_named(sim_process, tmp_path: Path) -> None:
    sim = sim_process(2, speedup=4)
    relay = UdpRelay(("127.0.0.1", sim.ports[1]["udp"]))     # vehicle 2 reaches us only through the relay
    try:
        with GroundStation({1: sim.udp(0), 2: relay.url}, tmp_path / "lost.mcap") as gs:
            gs.wait_ready()
            for v in gs.vehicles:
                v.set_mode("GUIDED")
                v.arm()
                v.takeoff(1.0)
            relay.cut.set()                              # vehicle 2's radio dies
            with pytest.raises(LinkError, match=rf"vehicle 2 at udpout:127\.0\.0\.1:{relay.port}"):
                gs.vehicles[1].goto([0.5, 0.5, 1.0], timeout_sim_s=60)
            gs.vehicles[0].land()                       # the other one flies on and lands
            assert not gs.vehicles[0].state.armed
    finally:
        relay.close()
    assert relay.dropped > 0


def test_mission_runner_lands_the_lost_vehicle_and_reports(sim_process, tmp_path: Path) -> None:
    sim = sim_process(2, speedup=4)
    relay = UdpRelay(("127.0.0.1", sim.ports[1]["udp"]))
    mission = _write_mission(tmp_path, f"""
name: lost-link
urls: {_urls({1: sim.udp(0), 2: relay.url})}
on_failure: land_that_one
steps:
  - wait_ready: {{}}
  - arm: {{}}
  - takeoff: {{alt: 1.0}}
  - hold: {{seconds: 1, vehicles: [1]}}
  - goto: {{positions: {{1: [-0.5, 1.0, 1.0], 2: [0.5, -1.0, 1.0]}}}}
  - land: {{}}
""")
    from ground_station.mission_runner import MissionRunner
    m = load_mission_file(mission)
    try:
        with GroundStation(m.urls, tmp_path / "lost2.mcap") as gs:
            runner = MissionRunner(gs, m)
            original = runner.handlers["goto"]

            def goto_then_cut(v, step, r):
                if v.sysid == 2:
                    relay.cut.set()
                original(v, step, r)
            runner.handlers["goto"] = goto_then_cut
            result = runner.run()
            assert not result.success
            assert list(result.failed) == [2], result.failed
            assert f"vehicle 2 at {relay.url}" in result.failed[2]
            assert result.steps_done == len(m.steps)      # vehicle 1 finished the mission
            assert not gs.vehicles[0].state.armed
    finally:
        relay.close()
    failures = _events(tmp_path / "lost2.mcap", "/mission/failure")
    assert [f["sysid"] for f in failures] == [2]


def test_refused_command_names_result_and_reason(sim_process) -> None:
    sim = sim_process(1, speedup=5)
    with GroundStation({1: sim.udp(0)}) as gs:
        gs.wait_ready()
        v = gs.vehicles[0]
        v.set_mode("LAND")
        with pytest.raises(CommandError, match=r"COMPONENT_ARM_DISARM refused: MAV_RESULT_FAILED.*PreArm: Mode"):
            v.arm()
        with pytest.raises(CommandError, match=r"ANGLE_MAX=1 refused, kept 3000"):
            v.set_param("ANGLE_MAX", 1)
        assert v.get_param("ANGLE_MAX") == 3000


def test_unreachable_vehicle_names_sysid_and_url() -> None:
    with GroundStation({7: "udpin:127.0.0.1:0"}) as gs:          # a free port nobody sends to
        t0 = time.monotonic()
        with pytest.raises(LinkError, match=r"vehicle 7 at udpin:127\.0\.0\.1:0: no heartbeat"):
            gs.wait_connected(timeout_wall_s=1.0)
        assert time.monotonic() - t0 < 3


@pytest.mark.parametrize(("body", "message"), [
    ("steps: [{fly_to_moon: {}}]", r"step 1 \(line 1\): unknown step 'fly_to_moon'"),
    ("steps:\n  - arm: {}\n  - takeoff: {}\n", r"step 2 \(takeoff, line 3\): alt: required option is missing"),
    ("steps:\n  - takeoff: {alt: high}\n", r"alt: must be a finite number, got 'high'"),
    ("vehicles: 2\nsteps:\n  - land: {vehicles: [5]}\n", r"vehicles: sysid 5 is not one of the mission's \[1, 2\]"),
    ("steps:\n  - goto: {spacing: 1}\n", r"needs `formation` or `positions`"),
    ("on_failure: panic\nsteps: [arm]\n", r"on_failure: must be one of abort_all, land_that_one"),
    ("steps:\n  - auto_mission: {file: nowhere.waypoints}\n", r"file: .*nowhere.waypoints: file not found"),
    ("steps: [arm\n", r"not valid YAML"),
])
def test_bad_mission_file_is_refused_before_anything_is_sent(tmp_path: Path, body: str, message: str,
                                                            capsys) -> None:
    path = _write_mission(tmp_path, body)
    with pytest.raises(MissionFileError, match=message):
        load_mission_file(path)
    assert swarm_main(["fly", str(path), "--log", str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "Traceback" not in err
    assert not (tmp_path / "x.mcap").exists()


def test_bad_wpl_lines_name_the_line(tmp_path: Path) -> None:
    good = (REPO / "missions" / "square.waypoints").read_text().splitlines()
    bad = tmp_path / "bad.waypoints"
    bad.write_text("\n".join(good[:3] + ["3\t0\t3\t16\t0\t0\t0"] + good[4:]) + "\n")
    with pytest.raises(MissionFileError, match=r"bad.waypoints:4: expected 12 fields, got 7"):
        load_wpl(bad)
    bad.write_text("\n".join(good[:3] + [good[3].replace("47.3977510", "147.3977510")]) + "\n")
    with pytest.raises(MissionFileError, match=r":4: latitude/longitude out of range"):
        load_wpl(bad)
    items = load_wpl(REPO / "missions" / "square.waypoints")
    assert [it.command for it in items] == [16, 22, 16, 16, 16, 21]
    assert math.isclose(items[2].x, 47.397751)


def test_sitl_url_layout(tmp_path: Path) -> None:
    assert sitl_urls(3, 14550) == {1: "udpin:127.0.0.1:14550", 2: "udpin:127.0.0.1:14560",
                                   3: "udpin:127.0.0.1:14570"}
    m = load_mission_file(_write_mission(tmp_path, "vehicles: 2\nudp_base: 24550\nsteps: [{land: {}}]\n"))
    assert m.urls == {1: "udpin:127.0.0.1:24550", 2: "udpin:127.0.0.1:24560"}     # the swarm sim layout


def test_collision_is_reported_over_mavlink_and_counted_in_the_log(sim_process, tmp_path: Path) -> None:
    off = tmp_path / "no_avoidance.parm"         # swarm sim's onboard avoidance would stop it short of the wall
    off.write_text("AVOID_ENABLE,0\n")
    sim = sim_process(1, speedup=4, extra=["--scenario", "room", "--params", str(off)])  # at (-8, -8), walls at +-10
    log = tmp_path / "crash.mcap"
    with GroundStation(sim.urls("udp"), log) as gs:
        gs.wait_ready()
        v = gs.vehicles[0]
        v.set_mode("GUIDED")
        v.arm()
        v.takeoff(1.0)
        v.stream_velocity([-1.0, 0.0, 0.0])               # into the west wall
        v.wait_until(lambda s: any(t.startswith("Collision:") for _, _, t in s.statustexts), 20, "a collision")
        v.stream_velocity(None)
    texts = [t for _, _, t in v.state.statustexts if t.startswith("Collision:")]
    assert texts[0].startswith("Collision: obstacle "), texts
    speed = float(texts[0].split(" at ")[1].split(" m/s")[0])
    assert 0.5 < speed < 1.5
    assert info(log)["collisions"] >= 1


@pytest.mark.parametrize("path", sorted((REPO / "missions").glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_missions_load(path: Path) -> None:
    mission = load_mission_file(path)
    assert mission.steps and mission.urls
    for step in mission.steps:
        if step.kind == "run_policy":
            assert (path.parent / step.options["checkpoint"]).resolve().is_file()


def test_a_slow_log_writer_never_holds_up_the_receive_threads(tmp_path, monkeypatch) -> None:
    """Frames are logged by one recorder thread: queueing one returns at once however slow the writer is, every
    queued frame is written by flush_log, and beyond the backlog limits frames are dropped and counted, the
    derived records (decoded JSON) first."""
    import threading
    import time

    import ground_station.station as station
    monkeypatch.setattr(station, "LOG_QUEUE_MAX", 10)
    monkeypatch.setattr(station, "DERIVED_BACKLOG", 4)
    gs = station.GroundStation({}, log_path=tmp_path / "slow.mcap")
    written: list[tuple[bytes, bool]] = []
    entered, release = threading.Event(), threading.Event()

    def slow_add_mavlink(sysid, direction, frame, msg=None, log_time_ns=None, publish_time_ns=None, decoded=True):
        entered.set()
        release.wait(10.0)                      # a disk that has stopped taking writes for now
        written.append((frame, decoded))

    monkeypatch.setattr(gs.writer, "add_mavlink", slow_add_mavlink)
    try:
        gs._record(1, "out", b"\xfd0", None)
        assert entered.wait(5.0)                # the recorder thread is stuck inside the first write
        t0 = time.perf_counter()
        for k in range(15):
            gs._record(1, "out", bytes([0xFD, k]), None)
        assert time.perf_counter() - t0 < 0.5   # the callers did not wait for the writer
        assert gs.log_dropped_raw == 5          # 10 queued, 5 over the capacity
        assert gs.log_dropped_derived == 6      # queued at a backlog of 4..9: raw only
        release.set()
        gs.flush_log(10.0)
        assert [f for f, _ in written[1:]] == [bytes([0xFD, k]) for k in range(10)]
        assert [d for _, d in written[1:]] == [True] * 4 + [False] * 6
    finally:
        release.set()
        gs.close()
