"""Missions over MAVLink: upload (MISSION_REQUEST_INT, re-request of a withheld item after 1 s, cancel after
8 s), download, clear, AUTO flying the mission with MISSION_CURRENT and MISSION_ITEM_REACHED, fences, and
MISSION_ITEM current=2 guided gotos. Times are sim time."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import Loop
from pymavlink import mavwp
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.modes import Mode
from frames import global_to_local_enu

DATA = Path(__file__).parent / "data"
MISSION, FENCE = mav.MAV_MISSION_TYPE_MISSION, mav.MAV_MISSION_TYPE_FENCE
REL = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def wpl_items(name: str = "square.waypoints") -> list:
    """A QGC WPL 110 file as MISSION_ITEM_INT messages (what QGC and MAVProxy send)."""
    loader = mavwp.MAVWPLoader(target_system=1, target_component=1)
    loader.load(str(DATA / name))
    out = []
    for w in (loader.wp(i) for i in range(loader.count())):
        out.append(mav.MAVLink_mission_item_int_message(1, 1, w.seq, w.frame if w.frame != 3 else REL, w.command,
                                                        w.current, w.autocontinue, w.param1, w.param2, w.param3,
                                                        w.param4, int(round(w.x * 1e7)), int(round(w.y * 1e7)), w.z,
                                                        MISSION))
    return out


def upload(loop: Loop, items: list, mtype: int = MISSION, withhold_first_request_of: int | None = None,
           float_items: bool = False) -> list:
    """Answer the vehicle's MISSION_REQUEST_INTs as a GCS does; returns (sim time, request) pairs and the ack."""
    g = loop.gcs
    c = loop.cursor()
    loop.send(g.mission_count_encode(1, 1, len(items), mtype))
    requests: list = []
    answered: set[int] = set()
    handled = c
    end = loop.time_s + 20
    while loop.time_s < end:
        new = loop.captures[0].msgs[handled:]
        handled += len(new)
        for t, m in new:
            if m.get_type() == "MISSION_ACK":
                return requests + [(t, m)]
            if m.get_type() != "MISSION_REQUEST_INT":
                continue
            requests.append((t, m))
            if m.seq == withhold_first_request_of and m.seq not in answered:
                answered.add(m.seq)
                continue
            it = items[m.seq]
            it.target_system, it.target_component, it.mission_type = 1, 1, mtype
            if float_items:
                msg = g.mission_item_encode(1, 1, it.seq, 3 if it.frame == REL else it.frame, it.command, it.current,
                                            it.autocontinue, it.param1, it.param2, it.param3, it.param4,
                                            it.x / 1e7, it.y / 1e7, it.z, mtype)
            else:
                msg = it
            loop.send(msg)
        loop.run(0.05)
    return requests


def download(loop: Loop, mtype: int = MISSION) -> list:
    c = loop.cursor()
    loop.send(loop.gcs.mission_request_list_encode(1, 1, mtype))
    counts = loop.after(c, "MISSION_COUNT")
    assert len(counts) == 1
    items = []
    for seq in range(counts[0].count):
        c = loop.cursor()
        loop.send(loop.gcs.mission_request_int_encode(1, 1, seq, mtype))
        got = loop.after(c, "MISSION_ITEM_INT")
        assert len(got) == 1 and got[0].seq == seq
        items.append(got[0])
    loop.send(loop.gcs.mission_ack_encode(1, 1, mav.MAV_MISSION_ACCEPTED, mtype))
    return items


def test_upload_download_clear(loop: Loop) -> None:
    items = wpl_items()
    replies = upload(loop, items)
    reqs = [m for _t, m in replies if m.get_type() == "MISSION_REQUEST_INT"]
    assert [r.seq for r in reqs] == list(range(len(items)))
    assert all((r.target_system, r.target_component) == (255, 190) for r in reqs)
    ack = replies[-1][1]
    assert ack.get_type() == "MISSION_ACK" and ack.type == mav.MAV_MISSION_ACCEPTED and ack.mission_type == MISSION
    assert loop.msgs("MISSION_REQUEST") == []                     # never the float MISSION_REQUEST
    got = download(loop)
    assert len(got) == len(items)
    assert got[0].command == mav.MAV_CMD_NAV_WAYPOINT and got[0].x == pytest.approx(473977420, abs=2)  # home
    for a, b in zip(got[1:], items[1:], strict=True):
        assert (a.command, a.frame, a.x, a.y, a.z) == (b.command, b.frame, b.x, b.y, pytest.approx(b.z))
    loop.run(0.3)
    assert loop.last("MISSION_CURRENT").total == len(items) - 1
    c = loop.cursor()
    loop.send(loop.gcs.mission_clear_all_encode(1, 1, MISSION))
    assert [a.type for a in loop.after(c, "MISSION_ACK")] == [mav.MAV_MISSION_ACCEPTED]
    assert len(download(loop)) == 1                               # home only
    assert loop.result(mav.MAV_CMD_MISSION_START) == mav.MAV_RESULT_FAILED


def test_upload_with_float_mission_items(loop: Loop) -> None:
    replies = upload(loop, wpl_items(), float_items=True)
    assert replies[-1][1].type == mav.MAV_MISSION_ACCEPTED
    got = download(loop)
    assert got[2].x == pytest.approx(473977690, abs=40) and got[3].y == pytest.approx(85456340, abs=10)  # float32


def test_withheld_item_is_requested_again_after_1s(loop: Loop) -> None:
    replies = upload(loop, wpl_items(), withhold_first_request_of=2)
    reqs = [(t, m.seq) for t, m in replies if m.get_type() == "MISSION_REQUEST_INT"]
    first, again = [t for t, seq in reqs if seq == 2][:2]
    assert again - first == pytest.approx(1.0, abs=0.1)
    assert replies[-1][1].type == mav.MAV_MISSION_ACCEPTED


def test_out_of_order_item_gets_the_expected_one_requested(loop: Loop) -> None:
    items = wpl_items()
    loop.send(loop.gcs.mission_count_encode(1, 1, len(items), MISSION))
    c = loop.cursor()
    loop.send(items[3])                                            # vehicle expects seq 0
    assert [m.seq for m in loop.after(c, "MISSION_REQUEST_INT")] == [0]


def test_upload_cancelled_after_8s_of_silence(loop: Loop) -> None:
    t0 = loop.mark()
    loop.send(loop.gcs.mission_count_encode(1, 1, 4, MISSION))
    loop.run(10.0)
    reqs = loop.stamped("MISSION_REQUEST_INT", since=t0)
    assert all(m.seq == 0 for _t, m in reqs) and 7 <= len(reqs) <= 9              # first + re-requests each 1 s
    acks = loop.stamped("MISSION_ACK", since=t0)
    assert len(acks) == 1 and acks[0][1].type == mav.MAV_MISSION_OPERATION_CANCELLED
    assert acks[0][0] - t0 == pytest.approx(8.0, abs=0.2)
    assert any("upload timed out" in s for s in loop.texts(since=t0))
    assert len(download(loop)) == 1                                # nothing stored


def test_auto_flies_the_mission(loop: Loop) -> None:
    items = wpl_items()
    assert upload(loop, items)[-1][1].type == mav.MAV_MISSION_ACCEPTED
    home = loop.server.swarm.world.scenario.home
    wps = [global_to_local_enu(it.x / 1e7, it.y / 1e7, 0.0, home.lat_deg, home.lon_deg, home.alt_m)[:2]
           for it in items[2:4]]
    assert loop.set_mode(Mode.GUIDED) == mav.MAV_RESULT_ACCEPTED
    assert loop.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    t0 = loop.mark()
    assert loop.set_mode(Mode.AUTO) == mav.MAV_RESULT_ACCEPTED     # on the ground AUTO waits for MISSION_START
    loop.run(0.5)
    assert loop.truth_pos()[2] < 0.05
    assert loop.result(mav.MAV_CMD_MISSION_START, 0, 0) == mav.MAV_RESULT_ACCEPTED
    closest = [1e9, 1e9]
    max_alt = 0.0
    end = loop.time_s + 60
    while loop.time_s < end and loop.ap().armed:
        loop.run(0.1)
        p = loop.truth_pos()
        max_alt = max(max_alt, p[2])
        for k, wp in enumerate(wps):
            closest[k] = min(closest[k], float(np.linalg.norm(p[:2] - wp)))
    assert not loop.ap().armed and loop.truth_pos()[2] < 0.05, "mission should end landed and disarmed"
    assert max_alt == pytest.approx(2.5, abs=0.2)
    assert max(closest) < 2.1                                     # within WPNAV_RADIUS (2 m) of each waypoint
    reached = [m.seq for m in loop.msgs("MISSION_ITEM_REACHED", since=t0)]
    assert reached == [1, 2, 3, 4]
    current = [m.seq for m in loop.msgs("MISSION_CURRENT", since=t0)]
    assert [s for i, s in enumerate(current) if i == 0 or s != current[i - 1]] == [1, 2, 3, 4]
    states = {m.mission_state for m in loop.msgs("MISSION_CURRENT", since=t0)}
    assert mav.MISSION_STATE_ACTIVE in states
    assert any(s.startswith("Mission: 2") for s in loop.texts(since=t0))
    hb_modes = {m.custom_mode for m in loop.msgs("HEARTBEAT", since=t0)}
    assert Mode.AUTO in hb_modes


def test_mission_start_and_set_current_in_flight(loop: Loop) -> None:
    assert upload(loop, wpl_items())[-1][1].type == mav.MAV_MISSION_ACCEPTED
    loop.takeoff(2.0)
    assert loop.set_mode(Mode.LOITER) == mav.MAV_RESULT_ACCEPTED
    assert loop.result(mav.MAV_CMD_MISSION_START, 0, 0) == mav.MAV_RESULT_ACCEPTED
    assert loop.ap().mode == Mode.AUTO
    loop.run(0.2)
    assert loop.last("HEARTBEAT").custom_mode == Mode.AUTO
    c = loop.cursor()
    loop.send(loop.gcs.mission_set_current_encode(1, 1, 3))
    loop.run(0.05)
    assert [m.seq for m in loop.after(c, "MISSION_CURRENT")][:1] == [3]
    assert loop.result(mav.MAV_CMD_DO_SET_MISSION_CURRENT, 2) == mav.MAV_RESULT_ACCEPTED
    assert loop.ap().mission_seq == 2
    assert loop.result(mav.MAV_CMD_DO_SET_MISSION_CURRENT, 40) == mav.MAV_RESULT_FAILED


def test_unsupported_mission_command_refused(loop: Loop) -> None:
    items = wpl_items()
    bad = items[2]
    items[2] = mav.MAVLink_mission_item_int_message(1, 1, 2, REL, 999, 0, 1, 0, 0, 0, 0, bad.x, bad.y, 2.0, MISSION)
    replies = upload(loop, items)
    assert replies[-1][1].type == mav.MAV_MISSION_UNSUPPORTED
    assert any("command 999 not supported" in s for s in loop.texts())
    assert len(download(loop)) == 1


def test_fence_upload_sets_the_circle(loop: Loop) -> None:
    fence = [mav.MAVLink_mission_item_int_message(1, 1, 0, mav.MAV_FRAME_GLOBAL_INT,
                                                  mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0, 1, 25.0, 0, 0, 0,
                                                  473977420, 85455940, 0, FENCE)]
    replies = upload(loop, fence, mtype=FENCE)
    assert replies[-1][1].type == mav.MAV_MISSION_ACCEPTED and replies[-1][1].mission_type == FENCE
    assert loop.ap().params["FENCE_RADIUS"] == 25.0 and int(loop.ap().params["FENCE_TYPE"]) & 2
    got = download(loop, FENCE)
    assert len(got) == 1 and got[0].command == mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION and got[0].param1 == 25.0
    assert len(download(loop)) == 1                               # the mission is untouched


def test_mission_item_current_2_is_a_guided_goto(loop: Loop) -> None:
    loop.takeoff(1.0)
    home = loop.server.swarm.world.scenario.home
    c = loop.cursor()
    loop.send(loop.gcs.mission_item_int_encode(1, 1, 0, REL, mav.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0,
                                               473977600, 85455940, 1.8, MISSION))
    assert [a.type for a in loop.after(c, "MISSION_ACK")] == [mav.MAV_MISSION_ACCEPTED]
    loop.run(6.0)
    goal = global_to_local_enu(47.39776, 8.545594, 0.0, home.lat_deg, home.lon_deg, home.alt_m)
    np.testing.assert_allclose(loop.truth_pos(), [goal[0], goal[1], 1.8], atol=0.08)
    c = loop.cursor()
    loop.send(loop.gcs.mission_item_int_encode(1, 1, 0, REL, mav.MAV_CMD_NAV_WAYPOINT, 3, 0, 0, 0, 0, 0, 0, 0,
                                               1.2, MISSION))      # current = 3: change altitude only
    assert [a.type for a in loop.after(c, "MISSION_ACK")] == [mav.MAV_MISSION_ACCEPTED]
    loop.run(4.0)
    np.testing.assert_allclose(loop.truth_pos(), [goal[0], goal[1], 1.2], atol=0.08)
    assert loop.set_mode(Mode.LOITER) == mav.MAV_RESULT_ACCEPTED
    c = loop.cursor()
    loop.send(loop.gcs.mission_item_int_encode(1, 1, 0, REL, mav.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0,
                                               473977420, 85455940, 1.8, MISSION))
    assert [a.type for a in loop.after(c, "MISSION_ACK")] == [mav.MAV_MISSION_ERROR]   # not in GUIDED
