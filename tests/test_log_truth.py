"""The flight log is true to its stamps (issue 28 items 2 and 5): a short real flight of three vehicles against a
`swarm sim` subprocess, a `GroundStation` with its MCAP log, read back with mcap's reader.

- every `/vehicleN/state` record agrees with the LOCAL_POSITION_NED frame logged at its log time (its pos is
  that frame's ENU conversion: x = east = ned.y, y = north = ned.x, z = -ned.z), even with a recorder that
  runs behind (a slow disk: the old ground station took its state snapshot when the lagging recorder wrote);
- log times are sim time (metadata clock "sim"; from near 0 to the sim time the flight ended at, never wall
  epoch; a position frame's log time is its own time_boot_ms or just after), publish times wall time, and a
  state record's wall_time_ns is its publish time;
- the raw frames logged per vehicle are exactly the frames its link took in (`rx_count`), nothing dropped.
"""

from __future__ import annotations

import json
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from ground_station.station import GroundStation

LPN_ID = mavutil.mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
SLOW_DISK_S = 0.001           # each raw frame's write waits this long: the recorder runs behind the receiver


def _read(log: Path) -> tuple[dict, dict, dict, dict]:
    """(swarm metadata, raw in-frames per sysid [(log_time, publish_time, frame)], states per sysid
    [(log_time, publish_time, record)], raw out-frame counts per sysid), in file order."""
    meta: dict = {}
    raw_in: dict[int, list] = defaultdict(list)
    states: dict[int, list] = defaultdict(list)
    out: dict[int, int] = defaultdict(int)
    with open(log, "rb") as f:
        for md in make_reader(f).iter_metadata():
            if md.name == "swarm":
                meta = dict(md.metadata)
        f.seek(0)
        for _, ch, m in make_reader(f).iter_messages(log_time_order=False):
            parts = ch.topic.split("/")
            if not parts[1].startswith("vehicle"):
                continue
            sysid = int(parts[1][len("vehicle"):])
            if ch.topic.endswith("/mavlink/in"):
                raw_in[sysid].append((m.log_time, m.publish_time, bytes(m.data)))
            elif ch.topic.endswith("/mavlink/out"):
                out[sysid] += 1
            elif ch.topic.endswith("/state"):
                states[sysid].append((m.log_time, m.publish_time, json.loads(m.data)))
    return meta, raw_in, states, out


def test_state_records_agree_with_their_frames_on_the_sim_clock(sim_process, tmp_path: Path) -> None:
    sim = sim_process(3, speedup=3)
    log = tmp_path / "truth.mcap"
    wall_start_ns = time.time_ns()
    with GroundStation(sim.urls("udp"), log) as gs:
        writer = gs.writer
        assert writer is not None
        add_mavlink = writer.add_mavlink

        def slow_add_mavlink(*args, **kw):            # a slow disk: the recorder thread falls behind
            time.sleep(SLOW_DISK_S)
            return add_mavlink(*args, **kw)
        writer.add_mavlink = slow_add_mavlink          # type: ignore[method-assign]
        gs.wait_ready()
        gs.set_stream_rates({LPN_ID: 20.0})            # as a flying planner raises it

        def fly(v) -> None:
            v.set_mode("GUIDED")
            v.arm()
            v.takeoff(1.0)
            east = 0.6 * (v.sysid - 2)
            v.goto([east, 0.8, 1.3], tolerance_m=0.25, timeout_sim_s=30)
            v.land(timeout_sim_s=60)
        gs.each(fly)
        vehicles = list(gs.vehicles)
    wall_end_ns = time.time_ns()
    sim_end_s = gs.sim_now()                               # after close: the newest sim time any frame carried
    rx = {v.sysid: v.link.rx_count for v in vehicles}      # after close: nothing more comes in
    assert gs.log_dropped == 0 and gs.log_incomplete is None, gs.log_incomplete

    meta, raw_in, states, out = _read(log)
    assert meta.get("clock") == "sim", meta
    parser = mav.MAVLink(None)
    for sysid, n_rx in rx.items():
        frames = raw_in[sysid]
        # every frame the link took in is in the log, once
        assert len(frames) == n_rx, f"vehicle {sysid}: {len(frames)} raw frames logged, link received {n_rx}"
        assert out[sysid] > 0, f"vehicle {sysid}: no frames sent logged"
        # log times: sim time, in arrival order, from near 0 to where the flight ended; publish times: wall
        times = [t for t, _, _ in frames]
        assert all(a <= b for a, b in zip(times, times[1:], strict=False)), f"vehicle {sysid}: log times go back"
        stamped = [t for t in times if t > 0]
        assert stamped and stamped[0] < 30e9, f"vehicle {sysid}: first log time {stamped[:1]} ns is not near 0"
        assert sim_end_s - 1.0 <= times[-1] / 1e9 <= sim_end_s + 1e-6, (times[-1], sim_end_s)
        assert all(wall_start_ns <= p <= wall_end_ns for _, p, _ in frames), f"vehicle {sysid}: publish not wall"
        lpn: dict[int, list[tuple[float, float, float]]] = defaultdict(list)
        for t, _, data in frames:
            if data[0] == 0xFD and int.from_bytes(data[7:10], "little") == LPN_ID:
                m = parser.decode(bytearray(data))
                # stamped with the vehicle's sim time at arrival: its own time (to the microsecond: the station
                # truncates s * 1e9), or a later one of the same burst
                own_ns = m.time_boot_ms * 1_000_000
                assert own_ns - 1_000 <= t <= own_ns + 100_000_000, (sysid, t, m.time_boot_ms)
                lpn[t].append((m.y, m.x, -m.z))
        # every state record agrees with the LOCAL_POSITION_NED frame at its stamp; its wall time is its publish time
        recs = states[sysid]
        assert len(recs) >= 50, f"vehicle {sysid}: only {len(recs)} state records"
        for t, pub, st in recs:
            assert st["wall_time_ns"] == pub, (sysid, t, st["wall_time_ns"], pub)
            cands = lpn.get(t)
            assert cands, f"vehicle {sysid}: state at {t / 1e9:.3f} s has no LOCAL_POSITION_NED frame at its stamp"
            p = st["pos"]
            assert any(np.allclose([p["x"], p["y"], p["z"]], c, rtol=0, atol=1e-9) for c in cands), \
                f"vehicle {sysid}: state at {t / 1e9:.3f} s has pos {p}, the frame(s) there say {cands}"
        zs = [st["pos"]["z"] for _, _, st in recs]
        assert max(zs) - min(zs) > 0.8, f"vehicle {sysid} did not fly (z {min(zs):.2f}..{max(zs):.2f})"
