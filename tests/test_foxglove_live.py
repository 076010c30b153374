"""The live Foxglove view (`--foxglove`): a client speaking Foxglove's WebSocket protocol subscribes while
vehicles fly and receives what an MCAP log holds, on the same topics with the same schemas; a client that
stops reading never holds up the sim loop."""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import REPO, SimProcess, wait_until
from foxglove_client import FoxgloveClient
from mcap.reader import make_reader
from pymavlink import mavutil
from test_mavlink_client_pymavlink import fly_velocity, take_off, wait_ready_to_arm

from ground_station.flightlog import FlightLogWriter
from ground_station.flightlog.foxglove_live import FoxgloveLiveView, LiveViewError
from sitl_runner.live_feed import LiveFeed
from sitl_runner.server import SimConfig, SwarmServer

URL_RE = re.compile(r"ws://localhost:(\d+)")
TF_PERIOD_NS = 1e9 / 30.0          # the sim's live rate: 30 Hz of sim time


def _port_from(lines: list[str]) -> int | None:
    for ln in lines:
        m = URL_RE.search(ln)
        if m:
            return int(m.group(1))
    return None


def _xyz(tf: dict) -> tuple[float, float, float]:
    t = tf["translation"]
    return t["x"], t["y"], t["z"]


def test_sim_serves_moving_transforms_scene_fixes_and_texts(sim_process) -> None:
    """`swarm sim --foxglove 0 --scenario room`: a subscriber sees vehicle 1 climb and fly east while
    vehicle 2 stays on the ground, the room's pillars and walls, location fixes and the STATUSTEXTs."""
    sim: SimProcess = sim_process(2, speedup=4, extra=["--foxglove", "0", "--scenario", "room"])
    port = wait_until(lambda: _port_from(sim.lines), 10.0)
    assert port, f"no Foxglove URL printed:\n{sim.output}"
    conn = mavutil.mavlink_connection(sim.tcp(0), source_system=255)
    with FoxgloveClient(f"ws://127.0.0.1:{port}", auto_subscribe=True) as client:
        client.wait_topics({"/vehicle1/tf", "/vehicle2/tf", "/vehicle1/pose", "/vehicle1/fix", "/scene"})
        assert client.server_info["name"] == "swarm-sitl"
        client.collect_in_background()
        try:
            assert conn.wait_heartbeat(timeout=10) is not None
            wait_ready_to_arm(conn, 1)
            take_off(conn, 1, 1.5)
            assert wait_until(lambda: any(_xyz(r.message)[2] > 1.3 for r in client.on("/vehicle1/tf")), 30.0)
            fly_velocity(conn, 1, (0.0, 0.5, 0.0), 2.0)             # NED: 0.5 m/s east
        finally:
            conn.close()
        tf1, tf2 = client.on("/vehicle1/tf"), client.on("/vehicle2/tf")
    assert tf1[0].message["parent_frame_id"] == "world" and tf1[0].message["child_frame_id"] == "vehicle1"
    z = [_xyz(r.message)[2] for r in tf1]
    assert min(z) < 0.2 and max(z) > 1.3                            # it was seen on the ground and in the air
    east = [_xyz(r.message)[0] for r in tf1]
    assert east[-1] - east[0] > 0.5                                  # and flying east (ENU x)
    assert max(abs(_xyz(r.message)[2]) for r in tf2) < 0.2           # vehicle 2 never left the ground
    stamps = [r.log_time_ns for r in tf1]
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
    assert min(b - a for a, b in zip(stamps, stamps[1:], strict=False)) >= 0.99 * TF_PERIOD_NS
    assert [r.message["timestamp"]["sec"] for r in tf1[:1]] == [tf1[0].log_time_ns // 1_000_000_000]
    fix = client.on("/vehicle1/fix")[-1].message
    assert fix["latitude"] == pytest.approx(47.397742 - 8.0 / 111_319.5, abs=2e-5)   # room start (-8, -8)
    assert fix["altitude"] > 488.0 + 1.0
    scene = client.on("/scene")[0].message
    pillars = [e for e in scene["entities"] if e["cylinders"]]
    assert len(pillars) == 5 and sum(1 for e in scene["entities"] if e["cubes"]) == 4   # 5 pillars, 4 walls
    texts = [(r.message["name"], r.message["message"]) for r in client.on("/log")]
    assert ("vehicle1", "Arming motors") in texts, texts


def _mission(tmp_path: Path) -> Path:
    path = tmp_path / "hop.yaml"
    path.write_text("name: hop\nvehicles: 1\nsteps:\n  - wait_ready: {}\n  - arm: {}\n  - takeoff: {alt: 1.0}\n"
                    "  - velocity: {vel: [0.5, 0.0, 0.0], duration: 4}\n  - hold: {seconds: 2}\n")
    return path


def test_fly_serves_the_ground_stations_view_on_the_logs_topics(sim_process, tmp_path: Path) -> None:
    """`swarm fly MISSION --foxglove 0`: what a live subscriber gets is on the log's topics, with the log's
    schemas byte for byte, including the mission's setpoints and the vehicle's texts.

    The velocity step's setpoints must outlast the subscription: at 5x its 2 s took 0.4 s of wall time, and a full
    run of the suite with an install beside it subscribed after they were over; at 2x its 4 s take 2 s."""
    sim: SimProcess = sim_process(1, speedup=2)
    log = tmp_path / "hop.mcap"
    fly = subprocess.Popen([sys.executable, "-m", "swarm_cli.main", "fly", str(_mission(tmp_path)), "--ports-file",
                            str(sim.write_ports_file(tmp_path / "ports.json")), "--log", str(log), "--foxglove", "0"],
                           cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(ln.rstrip() for ln in fly.stdout), daemon=True)
    reader.start()
    try:
        port = wait_until(lambda: _port_from(lines), 30.0)
        assert port, f"no Foxglove URL printed: {lines}"
        with FoxgloveClient(f"ws://127.0.0.1:{port}", auto_subscribe=True) as client:
            client.collect_in_background()
            assert fly.wait(120) == 0, "\n".join(lines)
            advertised = {ch["topic"]: ch for ch in client.channels.values()}
    finally:
        if fly.poll() is None:
            fly.kill()
            fly.wait(5)
        reader.join(5)
    got = {r.topic for r in client.received}
    assert {"/vehicle1/tf", "/vehicle1/pose", "/vehicle1/state", "/vehicle1/fix", "/log",
            "/planner/setpoint"} <= got, sorted(got)     # (/mission/result races the exit)
    # (/mission/step is not required: the steps' events can all fire before the subscription lands, and the
    # client forgets channels when the server closes; a CI run got neither)
    tf = [r.message["translation"] for r in client.received if r.topic == "/vehicle1/tf"]
    assert max(t["z"] for t in tf) > 0.8 and max(t["x"] for t in tf) - tf[0]["x"] > 0.4   # up, then 0.5 m/s east
    setpoints = [r.message for r in client.received if r.topic == "/planner/setpoint"]
    assert setpoints and setpoints[0]["sysid"] == 1 and setpoints[0]["vx"] == pytest.approx(0.5)
    with open(log, "rb") as f:
        summary = make_reader(f).get_summary()
    logged = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
    for topic, ch in advertised.items():
        assert topic in logged, f"{topic} is live but not in the log"
        assert (ch["schemaName"], ch["schemaEncoding"], ch["encoding"]) == (logged[topic].name, "jsonschema", "json")
        assert ch["schema"].encode() == logged[topic].data, topic


def test_rate_bound_unsubscribed_topics_and_late_scene() -> None:
    """The ground station's view: at most 30 Hz of message time per topic, nothing built for a topic no
    client subscribed to, and the last scene sent again to a client that subscribes to /scene later."""
    with FoxgloveLiveView(0, max_rate_hz=30.0) as view:
        view.add_scene(None, [{"type": "box", "pos": [1, 2, 0.5], "size": [1, 1, 1]}], [[3, 0, 1]])
        t0 = time.time_ns()
        view.add_pose(1, t0, [0, 0, 0], [0, 0, 0, 1])                  # advertises tf and pose
        with FoxgloveClient(view.url) as client:
            client.wait_topics({"/scene", "/vehicle1/tf", "/vehicle1/pose"})
            client.subscribe(["/vehicle1/tf", "/scene"])
            client.collect_in_background()
            assert wait_until(lambda: view._channels["/scene"].has_sinks(), 5.0)
            for k in range(1, 101):                                    # 1 s of poses at 100 Hz
                view.add_pose(1, t0 + k * 10_000_000, [0.01 * k, 0, 1], [0, 0, 0, 1])
            assert wait_until(lambda: len(client.on("/vehicle1/tf")) >= 30, 5.0)
            time.sleep(0.2)
            tfs = client.on("/vehicle1/tf")
    assert len(tfs) == 30 and view.published == 31                    # tf and the scene: /pose had no subscriber
    span_ns = tfs[-1].log_time_ns - tfs[0].log_time_ns
    assert len(tfs) - 1 <= span_ns / TF_PERIOD_NS + 1                  # never above 30 per second of stamps
    assert tfs[-1].message["translation"]["x"] > 0.9
    scenes = client.on("/scene")
    assert len(scenes) == 1, "the late subscriber got the last scene once"  # on the first pose after subscribing
    assert [e["id"] for e in scenes[0].message["entities"]] == ["obstacle_0", "goal_0"]


def test_a_client_that_stops_reading_never_blocks_the_publisher() -> None:
    """60 MB for a subscriber that reads nothing meanwhile, far more than the sockets buffer: every call
    returns at once (the SDK drops that client's older messages), and the client still gets the newest."""
    blob = "x" * 100_000
    with FoxgloveLiveView(0, max_rate_hz=None, backlog=32) as view:
        view.add_event(None, "big", {"k": -1})                        # advertises /events/big
        with FoxgloveClient(view.url) as client:                       # reads only inside poll()
            client.wait_topics({"/events/big"})
            client.subscribe(["/events/big"])
            assert wait_until(lambda: view._channels["/events/big"].has_sinks(), 5.0)
            publisher = threading.Thread(target=lambda: [view.add_event(None, "big", {"k": k, "blob": blob})
                                                         for k in range(600)], daemon=True)
            publisher.start()
            publisher.join(120)
            assert not publisher.is_alive(), "publishing blocked behind a client that does not read"
            while client.poll(2.0) is not None:
                pass
    ks = [r.message["k"] for r in client.received]
    assert len(ks) < 600 and ks[-1] == 599, (len(ks), ks[-3:])       # dropped in between, the newest arrived
    assert ks == sorted(ks)


def test_sim_publishes_at_30_hz_of_sim_time_to_a_client_that_does_not_read() -> None:
    """The sim's side: 5 s of sim time as fast as it goes, with no wall-clock limit, is 151 publishes (one
    at attach, then every 8th 240 Hz tick: 30 Hz) of 4 transforms and poses, with the 4 fixes in every 6th
    (5 Hz), and the loop finishes."""
    server = SwarmServer(SimConfig(vehicles=4, speedup=0, tcp_base=0, udp_base=0, param_dir=None))
    try:
        with FoxgloveLiveView(0, max_rate_hz=None) as view:
            server.live_feed = LiveFeed(server, view, max_wall_hz=None)
            with FoxgloveClient(view.url) as client:
                client.wait_topics({f"/vehicle{i}/{kind}" for i in range(1, 5) for kind in ("tf", "pose", "fix")})
                client.subscribe(sorted(client.topics()))
                assert wait_until(lambda: view._channels["/vehicle4/fix"].has_sinks(), 5.0)
                runner = threading.Thread(target=server.run, args=(5.0,), kwargs={"install_signals": False},
                                          daemon=True)
                runner.start()
                runner.join(240)
                assert not runner.is_alive(), "the sim loop stalled"
        assert server.stats.sim_s == pytest.approx(5.0, abs=0.01)
        assert server.live_feed.publishes == 151
        assert view.published == 1 + 150 * 8 + 25 * 4                  # the latched /scene, then 150 publishes
    finally:
        server.close()


def test_port_in_use_and_missing_sdk_are_one_line_errors(monkeypatch, capsys) -> None:
    from swarm_cli.main import main
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        assert main(["sim", "--foxglove", str(port), "--duration", "0.1", "--param-dir", "", "--udp-base",
                     "0", "--tcp-base", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("swarm sim: error: Foxglove live view: cannot listen on 127.0.0.1:") and "\n" not in err
    monkeypatch.setitem(sys.modules, "foxglove", None)                # as if foxglove-sdk were not installed
    with pytest.raises(LiveViewError, match=r"pip install 'swarm-sitl\[foxglove\]'"):
        FoxgloveLiveView(0)


def test_log_and_live_view_build_the_same_records(tmp_path: Path) -> None:
    """One call, two sinks: the MCAP file and the live view carry the same message bytes per topic."""
    t = 1_700_000_000_000_000_000
    with FoxgloveLiveView(0, max_rate_hz=None) as view, FlightLogWriter(tmp_path / "same.mcap", {}) as writer:
        for sink in (view, writer):
            sink.add_pose(3, t, [1, 2, 3], [0, 0, 0, 1])
            sink.add_statustext(3, t, 2, "Collision: obstacle 0 at 1.2 m/s")
        with FoxgloveClient(view.url, auto_subscribe=True) as client:
            client.wait_topics({"/vehicle3/tf", "/vehicle3/pose", "/log", "/sim/collision"})
            time.sleep(0.2)                                            # subscriptions reach the server
            for sink in (view, writer):
                sink.add_pose(3, t + 1, [4, 5, 6], [0, 0, 0, 1])
                sink.add_statustext(3, t + 1, 2, "Collision: vehicle 2 at 0.8 m/s")
            client.collect_in_background()
            assert wait_until(lambda: len(client.received) >= 4, 5.0)
            live = {r.topic: (r.log_time_ns, r.message) for r in client.received}
    with open(tmp_path / "same.mcap", "rb") as f:
        logged = {ch.topic: (msg.log_time, json.loads(msg.data))
                  for _s, ch, msg in make_reader(f).iter_messages() if msg.log_time == t + 1}
    assert live == logged
    assert live["/log"][1]["level"] == 4 and live["/sim/collision"][1] == {"sysid": 3, "text": logged[
        "/sim/collision"][1]["text"]}


def test_a_sink_that_fails_is_dropped_and_the_sim_flies_on(tmp_path: Path, caplog) -> None:
    """Any RecordSink can take the sim's feed, the MCAP writer too; once it raises (here: closed under the
    feed) it is logged once and dropped, and the loop runs on."""
    # paced at 4x: flat out, a fast machine runs 1 sim s in under 1/60 wall s and the feed's wall-rate cap (60/s)
    # then lets a single pose through, whatever the sim-time rate
    server = SwarmServer(SimConfig(vehicles=2, speedup=4, tcp_base=0, udp_base=0, param_dir=None))
    try:
        writer = FlightLogWriter(tmp_path / "truth.mcap", {"source": "swarm sim live feed"})
        feed = server.attach_live_view(writer)
        server.run(1.0, install_signals=False)
        writer.close()
        server.run(1.0, install_signals=False)
    finally:
        server.close()
    assert feed.failed and server.stats.sim_s == pytest.approx(2.0, abs=0.01)
    assert caplog.text.count("live view failed") == 1
    with open(tmp_path / "truth.mcap", "rb") as f:
        topics = [ch.topic for _s, ch, _m in make_reader(f).iter_messages()]
    assert {"/scene", "/vehicle1/tf", "/vehicle1/pose", "/vehicle2/fix"} <= set(topics)
    assert 2 <= topics.count("/vehicle1/tf") <= 31                   # 1 s at most 30 Hz of sim time, + the first
