"""The ground station at swarm scale (issue 28 item 5): our `GroundStation` against a pymavlink thread-per-link
client, side by side, at 16, 64 and 128 vehicles on a real `swarm sim --speedup 1`.

    PYTHONPATH=. .venv/bin/python bench/gcs_scale.py [--vehicles 16 64 128] [--duration-s 30] [--quick]
                                                     [--json FILE] [--keep-logs DIR]

For each N it starts `swarm sim --vehicles N --speedup 1 --udp-base 0 --tcp-base 0 --control` (every socket bound
by the sim, ports read from its ready line through `swarm_cli.processes.start_sim`), then runs each client in its
own subprocess against it, one after the other:

- **ours**: a `GroundStation` (one receive thread for every link, decoding in `ground_station.mavframe`, derived
  records built at arrival, one recorder thread) with its MCAP log, asking every vehicle for the streams a
  flying planner has: `STREAM_RATES_HZ`, LOCAL_POSITION_NED raised to 20 Hz and ATTITUDE to 10 Hz
  (`Planner._stream_rates` at the shipped policies' 10 Hz);
- **baseline**: the design the ground station had before, and MAVProxy's and QGroundControl's: one
  `mavutil.mavlink_connection` and one thread per vehicle doing `recv_match(blocking=True, timeout=0.1)`, every
  message folded into a `VehicleState` (`update_state`) and logged, in that thread, with the project's
  `FlightLogWriter` (`add_mavlink` with decoded JSON, and the pose, state and fix records ours derives), asking
  for the same streams; a heartbeat thread at 1 Hz.

Each client reaches the vehicles on their own UDP sockets (`udpout:`, as MAVProxy's `--master=udpout:`), waits
`--warmup-s` of sim time after asking for its streams, then runs `--duration-s` of sim time with a tick loop in
its main thread that wakes every 0.1 s of sim time (the planner's loop: poll the newest sim time every 2 ms; ours
calls `gs.drain()` first, as the planner does; both then read every vehicle's state).

Printed for each N and client, with the ratio ours/baseline:
- **CPU**: the client process's user+sys time (`resource.getrusage(RUSAGE_SELF)`, every thread) over the wall
  time of the measured window, which ends once the log has caught up (ours: `flush_log`); as % of one core, in
  total and per vehicle. The whole life of the process (start-up, connecting, the stream requests' flood of
  default-rate telemetry, closing) is in the `os.wait4` figure beside it.
- **decoded/s**: messages the client took in per wall second in the window, and that over what the requested
  rates give (38.5 messages per vehicle per sim second: the sim's clock is measured, not assumed).
- **tick lateness**: how far each tick is behind the sim's own clock. The parent asks the sim's control socket
  for its sim time 10 times a second (an independent clock: the sim process, not the telemetry) and maps the
  client's wall times onto it; a tick's lateness is the sim's time when the tick has read every state minus the
  sim time the tick was due at (on the client's own clock). p50/p99/max, and the ticks more than one period
  (0.1 s) late. `age` is the oldest position a tick used, against the sim's clock (p99/max).
- **log**: raw frames read back from the MCAP (mcap's reader) against the frames the client counted, per vehicle;
  and whether every `/vehicleN/state` record agrees with the LOCAL_POSITION_NED frame logged at the same stamp (its
  pos equals that frame's ENU conversion x = ned.y, y = north = ned.x, z = -ned.z), decoded with pymavlink.
- The goal (issue 28): at 128 vehicles with the planner's streams, the GCS (receive, state, log) uses at most 50 %
  of one core.

`--quick`: 16 and 64 vehicles (unless `--vehicles` is given), 6 s windows after 3 s of warm-up: a smoke run.
docs/benchmarks.md ("The ground station at swarm scale") records runs.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import os
import platform
import resource
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

TICK_S = 0.1                    # the tick loop's period (sim s): the shipped policies' 10 Hz
POLL_S = 0.002                  # how often a waiting tick loop looks at the clock (the planner's)
PROBE_S = 0.1                   # how often the parent asks the sim for its clock (wall s)
GOAL_CPU_PCT_128 = 50.0
PLANNER_LATENCY_S = 0.2         # SafetyConfig.latency_s: a tick this long after the previous one is late (Planner)


def planner_rates() -> dict[int, float]:
    """The streams a flying planner has: the ground station's own, position at 20 Hz and attitude at 10 Hz."""
    from pymavlink import mavutil

    from ground_station.station import STREAM_RATES_HZ
    m = mavutil.mavlink
    return {**STREAM_RATES_HZ, m.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 20.0, m.MAVLINK_MSG_ID_ATTITUDE: 10.0}


def expected_per_vehicle_hz() -> float:
    """Messages a vehicle sends per sim second with the planner's streams: those rates plus its 1 Hz HEARTBEAT."""
    return sum(planner_rates().values()) + 1.0


# ================================================================================================
# The clients (each runs in its own subprocess: `gcs_scale.py --client ours|baseline SPEC OUT`)
# ================================================================================================
def _cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def tick_loop(sim_now, drain, read_states, duration_sim_s: float) -> tuple[list[list[float]], float]:
    """The planner's loop: every TICK_S of (this client's) sim time, drain, then read every state. Returns
    ([wall after reading, due sim time, client's sim time, oldest position sim time, newest, wall s in drain],
    sim s run)."""
    start = sim_now()
    next_tick = start
    ticks: list[list[float]] = []
    while True:
        now = sim_now()
        if now < next_tick:
            time.sleep(POLL_S)
            continue
        due = next_tick
        d0 = time.monotonic()
        drain()
        d1 = time.monotonic()
        now = sim_now()
        oldest, newest = read_states()
        ticks.append([time.monotonic(), due, now, oldest, newest, d1 - d0])
        next_tick = max(next_tick + TICK_S, now - TICK_S)
        if now - start >= duration_sim_s:
            return ticks, now - start


def wait_sim(sim_now, seconds: float, wall_limit_s: float = 600.0) -> None:
    """Wait `seconds` of the client's sim time (a wall limit only against a sim that died)."""
    t0, w0 = sim_now(), time.monotonic()
    while sim_now() - t0 < seconds:
        if time.monotonic() - w0 > wall_limit_s:
            raise RuntimeError(f"the sim clock did not advance {seconds:g} s in {wall_limit_s:g} wall s")
        time.sleep(0.02)


def run_ours(spec: dict) -> dict:
    """Our GroundStation, streams as a flying planner sets them."""
    import numpy as np

    from ground_station.station import GroundStation, request_streams
    urls = {int(k): v for k, v in spec["urls"].items()}
    rates = planner_rates()
    gs = GroundStation(urls, spec["log"], metadata={"bench": "gcs_scale", "client": "ours"}, request_streams=False)
    notes: list[str] = []
    try:
        gs.wait_connected(timeout_wall_s=spec["connect_wall_s"])
        todo = list(gs.vehicles)
        for _attempt in range(4):          # a vehicle whose requests failed (the default streams' flood) is asked again
            failed: list = []

            def ask(v, failed=failed) -> None:
                try:
                    request_streams(v, rates)
                except Exception as exc:   # reported, and the run goes on: the counts show what came
                    failed.append((v, exc))
            gs.each(ask, todo)
            if failed:
                notes.append(f"stream request failed for {len(failed)} vehicles (asked again), e.g. {failed[0][1]}")
            todo = [v for v, _ in failed]
            if not todo:
                break
        if todo:
            notes.append(f"{len(todo)} vehicles never acknowledged every stream request")
        wait_sim(gs.sim_now, spec["warmup_sim_s"])

        vehicles = gs.vehicles

        def read_states() -> tuple[float, float]:
            oldest, newest = math.inf, -math.inf
            pos = np.empty((len(vehicles), 3))
            for i, v in enumerate(vehicles):         # as Planner.observe: positions, velocities, attitudes, ages
                s = v.state
                pos[i] = s.pos_enu_m
                _ = (s.vel_enu_m_s.copy(), s.rpy_rad.copy(), s.armed, s.mode)
                oldest, newest = min(oldest, s.position_sim_s), max(newest, s.position_sim_s)
            return oldest, newest

        rx0 = sum(v.link.rx_count for v in vehicles)
        cpu0, w0 = _cpu_s(), time.monotonic()
        ticks, sim_run = tick_loop(gs.sim_now, gs.drain, read_states, spec["duration_sim_s"])
        w_end, rx1 = time.monotonic(), sum(v.link.rx_count for v in vehicles)
        backlog = gs.log_backlog
        gs.flush_log(timeout_s=600)
        cpu1, w1 = _cpu_s(), time.monotonic()
    finally:
        c0 = time.monotonic()
        gs.close()
        close_s = time.monotonic() - c0
    return {"cpu_s": cpu1 - cpu0, "wall_s": w1 - w0, "window_wall_s": w_end - w0, "window_sim_s": sim_run,
            "decoded": rx1 - rx0, "backlog_at_end": backlog, "flush_s": w1 - w_end, "close_s": close_s,
            "ticks": ticks, "rx": {v.sysid: v.link.rx_count for v in vehicles},
            "bad_frames": sum(v.link.bad_frames for v in vehicles),
            "log_dropped": [gs.log_dropped_derived, gs.log_dropped_raw], "notes": notes}


class _BaselineLink:
    """One vehicle of the baseline: a pymavlink connection and its receive thread (the old ground station's)."""

    def __init__(self, sysid: int, url: str, writer, stop: threading.Event) -> None:
        from pymavlink import mavutil

        from ground_station.state import VehicleState
        self.sysid, self.writer, self.stop = sysid, writer, stop
        self.conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        self.state = VehicleState(sysid)
        self.lock = threading.Lock()
        self.rx_count = 0
        self.acks: set[int] = set()
        self.thread = threading.Thread(target=self._loop, name=f"link-{sysid}", daemon=True)

    def _loop(self) -> None:
        import numpy as np

        from frames import euler_to_quat
        from ground_station.state import update_state
        conn, w, sysid = self.conn, self.writer, self.sysid
        while not self.stop.is_set():
            try:
                msg = conn.recv_match(blocking=True, timeout=0.1)
            except Exception:
                if self.stop.is_set():
                    return
                time.sleep(0.01)
                continue
            if msg is None or msg.get_type() == "BAD_DATA" or msg.get_srcSystem() != sysid:
                continue
            now, wall_ns = time.monotonic(), time.time_ns()
            self.rx_count += 1
            with self.lock:
                update_state(self.state, msg, now)
                state = self.state
                sim_ns = int(state.sim_time_s * 1e9)
                kind = msg.get_type()
                snap = state.snapshot() if kind == "LOCAL_POSITION_NED" else None
                rpy = state.rpy_rad if np.all(np.isfinite(state.rpy_rad)) else np.zeros(3)
            if kind == "COMMAND_ACK":
                self.acks.add(msg.command)
            w.add_mavlink(sysid, "in", bytes(msg.get_msgbuf()), msg, log_time_ns=sim_ns, publish_time_ns=wall_ns)
            if snap is not None:
                w.add_pose(sysid, sim_ns, [msg.y, msg.x, -msg.z], euler_to_quat(*rpy).tolist(), wall_ns=wall_ns)
                w.add_state(sysid, sim_ns, snap, wall_ns=wall_ns)
            elif kind == "GLOBAL_POSITION_INT":
                w.add_fix(sysid, sim_ns, msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0, wall_ns=wall_ns)


def run_baseline(spec: dict) -> dict:
    """A pymavlink thread-per-link client: the old ground station's receive path and logging."""
    os.environ.setdefault("MAVLINK20", "1")
    import numpy as np
    from pymavlink import mavutil

    from ground_station.flightlog import FlightLogWriter
    m = mavutil.mavlink
    urls = {int(k): v for k, v in spec["urls"].items()}
    writer = FlightLogWriter(spec["log"], {"bench": "gcs_scale", "client": "baseline", "clock": "sim"})
    stop = threading.Event()
    links = [_BaselineLink(s, u, writer, stop) for s, u in urls.items()]
    notes: list[str] = []

    def heartbeats() -> None:
        while not stop.is_set():
            for lk in links:
                try:
                    lk.conn.mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)
                except OSError:
                    pass
            try:
                writer.flush()
            except Exception:
                pass
            stop.wait(1.0)
    hb = threading.Thread(target=heartbeats, name="heartbeat", daemon=True)
    for lk in links:
        lk.thread.start()
    hb.start()

    def sim_now() -> float:
        return max(lk.state.sim_time_s for lk in links)
    try:
        deadline = time.monotonic() + spec["connect_wall_s"]
        while any(lk.state.heartbeat_wall_s == 0.0 for lk in links):
            if time.monotonic() > deadline:
                raise RuntimeError("baseline: not every vehicle sent a heartbeat")
            time.sleep(0.05)
        rates = planner_rates()
        for attempt in range(5):            # as request_streams: default streams off, then each message's rate
            for lk in links:
                if attempt == 0:
                    lk.conn.mav.request_data_stream_send(lk.sysid, 1, m.MAV_DATA_STREAM_ALL, 0, 0)
                if m.MAV_CMD_SET_MESSAGE_INTERVAL in lk.acks and attempt > 1:
                    continue
                for msg_id, hz in rates.items():
                    lk.conn.mav.command_long_send(lk.sysid, 1, m.MAV_CMD_SET_MESSAGE_INTERVAL, attempt, msg_id,
                                                  1e6 / hz, 0, 0, 0, 0, 0)
            time.sleep(0.5)
        missing = [lk.sysid for lk in links if m.MAV_CMD_SET_MESSAGE_INTERVAL not in lk.acks]
        if missing:
            notes.append(f"no SET_MESSAGE_INTERVAL ack from {len(missing)} vehicles")
        wait_sim(sim_now, spec["warmup_sim_s"])

        def read_states() -> tuple[float, float]:
            oldest, newest = math.inf, -math.inf
            pos = np.empty((len(links), 3))
            for i, lk in enumerate(links):
                with lk.lock:
                    s = lk.state
                    pos[i] = s.pos_enu_m
                    _ = (s.vel_enu_m_s.copy(), s.rpy_rad.copy(), s.armed, s.mode)
                    oldest, newest = min(oldest, s.position_sim_s), max(newest, s.position_sim_s)
            return oldest, newest

        rx0 = sum(lk.rx_count for lk in links)
        cpu0, w0 = _cpu_s(), time.monotonic()
        ticks, sim_run = tick_loop(sim_now, lambda: None, read_states, spec["duration_sim_s"])
        w_end, rx1 = time.monotonic(), sum(lk.rx_count for lk in links)
        writer.flush()
        cpu1, w1 = _cpu_s(), time.monotonic()
    finally:
        c0 = time.monotonic()
        stop.set()
        for lk in links:
            lk.thread.join(2.0)
        hb.join(2.0)
        writer.close()
        for lk in links:
            lk.conn.close()
        close_s = time.monotonic() - c0
    return {"cpu_s": cpu1 - cpu0, "wall_s": w1 - w0, "window_wall_s": w_end - w0, "window_sim_s": sim_run,
            "decoded": rx1 - rx0, "backlog_at_end": 0, "flush_s": w1 - w_end, "close_s": close_s, "ticks": ticks,
            "rx": {lk.sysid: lk.rx_count for lk in links}, "bad_frames": 0, "log_dropped": [0, 0],
            "notes": notes}


def client_main(kind: str, spec_path: str, out_path: str) -> int:
    import logging
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    spec = json.loads(Path(spec_path).read_text())
    result = run_ours(spec) if kind == "ours" else run_baseline(spec)
    Path(out_path).write_text(json.dumps(result))
    return 0


# ================================================================================================
# The parent: the sim, its clock, the clients, the read-back
# ================================================================================================
class ClockProbe(threading.Thread):
    """Asks the sim's control socket for its sim time every PROBE_S: (wall at the middle of the round trip, sim s,
    deadline misses, ticks) samples, to map any process's time.monotonic() onto the sim's own clock."""

    def __init__(self, port: int) -> None:
        super().__init__(name="clock-probe", daemon=True)
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=10.0)
        self.file = self.sock.makefile("rb")
        self.samples: list[tuple[float, float, int, int]] = []
        self.lock = threading.Lock()
        self._halt = threading.Event()

    def status(self) -> tuple[float, dict]:
        t0 = time.monotonic()
        self.sock.sendall(b'{"cmd": "status"}\n')
        reply = json.loads(self.file.readline())
        return (t0 + time.monotonic()) / 2, reply

    def run(self) -> None:
        while not self._halt.is_set():
            try:
                w, r = self.status()
            except (OSError, ValueError):
                return
            with self.lock:
                self.samples.append((w, float(r["sim_time_s"]), int(r["deadline_misses"]), int(r["ticks"])))
            self._halt.wait(PROBE_S)

    def stop(self) -> None:
        self._halt.set()
        self.join(5)
        self.sock.close()

    def sim_at(self, walls: list[float]) -> list[float]:
        """The sim's time at each of these wall times (linear between samples; NaN outside them)."""
        with self.lock:
            s = list(self.samples)
        ws = [x[0] for x in s]
        out = []
        for w in walls:
            i = bisect.bisect_left(ws, w)
            if i == 0 or i >= len(s):
                out.append(math.nan)
                continue
            (w0, t0, *_), (w1, t1, *_) = s[i - 1], s[i]
            out.append(t0 + (t1 - t0) * (w - w0) / (w1 - w0) if w1 > w0 else t1)
        return out

    def between(self, w0: float, w1: float) -> dict:
        """The sim's speed (sim s per wall s) and deadline misses between two wall times."""
        with self.lock:
            s = [x for x in self.samples if w0 <= x[0] <= w1]
        if len(s) < 2:
            return {"speed": math.nan, "misses": 0, "ticks": 0}
        return {"speed": (s[-1][1] - s[0][1]) / (s[-1][0] - s[0][0]), "misses": s[-1][2] - s[0][2],
                "ticks": s[-1][3] - s[0][3]}


def read_log(path: Path) -> dict:
    """Raw frames per vehicle, log-time range, and how many /vehicleN/state records agree with the
    LOCAL_POSITION_NED frame logged at their stamp (pymavlink decodes the frames, mcap's reader reads the file)."""
    from mcap.reader import make_reader
    from pymavlink.dialects.v20 import ardupilotmega as mav

    parser = mav.MAVLink(None)
    raw: dict[int, int] = defaultdict(int)
    lpn: dict[int, dict[int, list[tuple[float, float, float]]]] = defaultdict(lambda: defaultdict(list))
    states: dict[int, list[tuple[int, int, dict]]] = defaultdict(list)
    t_min, t_max, clock = math.inf, -math.inf, None
    with open(path, "rb") as f:
        reader = make_reader(f)
        for md in reader.iter_metadata():
            if md.name == "swarm":
                clock = md.metadata.get("clock")
        f.seek(0)
        reader = make_reader(f)
        for _, ch, msg in reader.iter_messages(log_time_order=False):
            topic = ch.topic
            if topic.endswith("/mavlink/in"):
                sysid = int(topic.split("/")[1][len("vehicle"):])
                raw[sysid] += 1
                if msg.log_time:
                    t_min, t_max = min(t_min, msg.log_time), max(t_max, msg.log_time)
                data = msg.data
                if data[0] == 0xFD and data[7] == 32 and data[8] == 0 and data[9] == 0:   # msgid 32: LPN
                    m = parser.decode(bytearray(data))
                    lpn[sysid][msg.log_time].append((m.y, m.x, -m.z))
            elif topic.endswith("/state"):
                sysid = int(topic.split("/")[1][len("vehicle"):])
                states[sysid].append((msg.log_time, msg.publish_time, json.loads(msg.data)))
    n_states = agree = no_frame = wall_ok = 0
    first_bad: str | None = None
    for sysid, recs in states.items():
        for t, pub, st in recs:
            n_states += 1
            wall_ok += st.get("wall_time_ns") == pub
            cands = lpn[sysid].get(t)
            if not cands:
                no_frame += 1
                first_bad = first_bad or f"vehicle {sysid} state at {t / 1e9:.3f}: no LOCAL_POSITION_NED frame there"
                continue
            p = st["pos"]
            if any(abs(p["x"] - c[0]) <= 1e-6 and abs(p["y"] - c[1]) <= 1e-6 and abs(p["z"] - c[2]) <= 1e-6
                   for c in cands):
                agree += 1
            elif first_bad is None:
                first_bad = f"vehicle {sysid} state at {t / 1e9:.3f}: pos {p} vs frame(s) {cands}"
    return {"raw": dict(raw), "states": n_states, "agree": agree, "no_frame": no_frame, "wall_ok": wall_ok,
            "first_bad": first_bad, "log_time_s": [t_min / 1e9, t_max / 1e9] if raw else None, "clock": clock,
            "size_mb": path.stat().st_size / 1e6}


def run_client(kind: str, n: int, ports: list[dict], work: Path, args: argparse.Namespace,
               probe: ClockProbe) -> dict:
    urls = {p["sysid"]: f"udpout:{'127.0.0.1' if p['host'] in ('0.0.0.0', '') else p['host']}:{p['udp']}"
            for p in ports}
    log = work / f"{kind}_{n}.mcap"
    spec = {"urls": urls, "log": str(log), "duration_sim_s": args.duration_s, "warmup_sim_s": args.warmup_s,
            "connect_wall_s": args.connect_wall_s}
    spec_path, out_path, out_log = work / f"{kind}_{n}.spec.json", work / f"{kind}_{n}.out.json", \
        work / f"{kind}_{n}.stdout"
    spec_path.write_text(json.dumps(spec))
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    with open(out_log, "w") as so:
        proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--client", kind, str(spec_path),
                                 str(out_path)], cwd=REPO, stdout=so, stderr=subprocess.STDOUT, env=env)
        t0 = time.monotonic()
        _, status, ru = os.wait4(proc.pid, 0)
        life_s = time.monotonic() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0 or not out_path.exists():
        tail = out_log.read_text()[-2000:]
        raise RuntimeError(f"{kind} client at N={n} failed (exit {proc.returncode}):\n{tail}")
    r = json.loads(out_path.read_text())
    r["life_cpu_s"], r["life_wall_s"], r["maxrss_mb"] = ru.ru_utime + ru.ru_stime, life_s, ru.ru_maxrss / 1024
    ticks = r.pop("ticks")
    walls = [t[0] for t in ticks]
    true = probe.sim_at(walls)
    late = sorted(s - t[1] for s, t in zip(true, ticks, strict=True) if math.isfinite(s))
    age = sorted(s - t[3] for s, t in zip(true, ticks, strict=True) if math.isfinite(s) and math.isfinite(t[3]))
    r["ticks"] = len(ticks)
    gaps = [b[2] - a[2] for a, b in zip(ticks, ticks[1:], strict=False)]
    r["planner_late"] = sum(g > PLANNER_LATENCY_S for g in gaps)          # as Planner counts late ticks
    r["max_gap_s"] = max(gaps, default=math.nan)
    r["drain_max_ms"] = 1e3 * max((t[5] for t in ticks), default=math.nan)
    r["late"] = _pcts(late)
    r["late_over_period"] = sum(x > TICK_S for x in late)
    r["age"] = _pcts(age)
    r["sim"] = probe.between(walls[0], walls[-1]) if walls else {}
    r["log"] = read_log(log)
    if not args.keep_logs:
        log.unlink(missing_ok=True)
    return r


def _pcts(xs: list[float]) -> dict:
    if not xs:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan}
    return {"p50": xs[len(xs) // 2], "p99": xs[min(len(xs) - 1, int(0.99 * len(xs)))], "max": xs[-1]}


def summarize(kind: str, n: int, r: dict) -> dict:
    """The printed figures of one client at one N."""
    cpu_pct = 100.0 * r["cpu_s"] / r["wall_s"]
    lg = r["log"]
    counted = sum(int(v) for v in r["rx"].values())
    raw_total = sum(lg["raw"].values())
    per_vehicle_ok = sum(lg["raw"].get(int(s), 0) == int(c) for s, c in r["rx"].items())
    speed = r["sim"].get("speed", math.nan)
    expected = expected_per_vehicle_hz() * n * (speed if math.isfinite(speed) else 1.0)
    return {"client": kind, "n": n, "cpu_pct": cpu_pct, "cpu_pct_per_vehicle": cpu_pct / n,
            "life_cpu_pct": 100.0 * r["life_cpu_s"] / r["life_wall_s"],
            "decoded_per_s": r["decoded"] / r["window_wall_s"],
            "cpu_us_per_msg": 1e6 * r["cpu_s"] / r["decoded"] if r["decoded"] else math.nan,
            "decoded_share": r["decoded"] / r["window_wall_s"] / expected if expected else math.nan,
            "late_p50_ms": 1e3 * r["late"]["p50"], "late_p99_ms": 1e3 * r["late"]["p99"],
            "late_max_ms": 1e3 * r["late"]["max"], "late_ticks": r["late_over_period"], "ticks": r["ticks"],
            "planner_late": r["planner_late"], "max_gap_s": r["max_gap_s"], "drain_max_ms": r["drain_max_ms"],
            "ticks_due": int(r["window_sim_s"] / TICK_S) + 1,
            "age_p99_ms": 1e3 * r["age"]["p99"], "age_max_ms": 1e3 * r["age"]["max"],
            "raw_logged": raw_total, "frames_counted": counted, "vehicles_complete": per_vehicle_ok,
            "states": lg["states"], "states_agree": lg["agree"], "states_wall_ok": lg["wall_ok"],
            "first_bad": lg["first_bad"], "log_clock": lg["clock"], "log_time_s": lg["log_time_s"],
            "log_mb": lg["size_mb"], "flush_s": r["flush_s"], "close_s": r["close_s"], "maxrss_mb": r["maxrss_mb"],
            "log_dropped": r["log_dropped"], "sim_speed": speed, "sim_misses": r["sim"].get("misses", 0),
            "sim_ticks": r["sim"].get("ticks", 0), "notes": r["notes"]}


def print_n(rows: list[dict]) -> None:
    n = rows[0]["n"]
    print(f"\n== {n} vehicles ==", flush=True)
    hdr = (f"{'client':<9} {'CPU %':>6} {'%/veh':>6} {'life %':>6} {'decoded/s':>9} {'of req':>6} "
           f"{'late p50/p99/max ms':>21} {'>0.1s':>7} {'gap>0.2s':>8} {'age p99/max ms':>15} "
           f"{'raw logged/counted':>19} "
           f"{'states agree':>14} {'flush s':>7}")
    print(hdr)
    for s in rows:
        print(f"{s['client']:<9} {s['cpu_pct']:6.1f} {s['cpu_pct_per_vehicle']:6.2f} {s['life_cpu_pct']:6.1f} "
              f"{s['decoded_per_s']:9.0f} {s['decoded_share']:6.1%} "
              f"{s['late_p50_ms']:6.0f}/{s['late_p99_ms']:6.0f}/{s['late_max_ms']:6.0f} "
              f"{s['late_ticks']:3d}/{s['ticks']:<3d} {s['planner_late']:8d} "
              f"{s['age_p99_ms']:7.0f}/{s['age_max_ms']:<7.0f} "
              f"{s['raw_logged']:>9}/{s['frames_counted']:<9} {s['states_agree']:>6}/{s['states']:<7} "
              f"{s['flush_s']:7.1f}")
    for s in rows:
        extra = [f"CPU {s['cpu_us_per_msg']:.0f} us per message taken in",
                 f"sim {s['sim_speed']:.3f}x, {s['sim_misses']} deadline misses of {s['sim_ticks']} ticks",
                 f"{s['ticks']} ticks of {s['ticks_due']} due, longest gap {s['max_gap_s']:.2f} s, longest drain "
                 f"{s['drain_max_ms']:.0f} ms",
                 f"vehicles whose raw frames all logged {s['vehicles_complete']}/{n}",
                 f"log clock {s['log_clock']}, log times {s['log_time_s'][0]:.1f}..{s['log_time_s'][1]:.1f} s"
                 if s["log_time_s"] else "no raw frames", f"log {s['log_mb']:.0f} MB",
                 f"max RSS {s['maxrss_mb']:.0f} MB",
                 f"state wall_time_ns = publish_time {s['states_wall_ok']}/{s['states']}"]
        if s["log_dropped"] != [0, 0]:
            extra.append(f"log dropped derived/raw {s['log_dropped']}")
        if s["first_bad"]:
            extra.append(f"first disagreement: {s['first_bad']}")
        extra += s["notes"]
        print(f"  {s['client']}: " + "; ".join(extra))
    if len(rows) == 2 and rows[0]["client"] == "ours":
        o, b = rows
        def ratio(k: str) -> str:
            return f"{o[k] / b[k]:.2f}" if b[k] else "-"
        print(f"  ours/baseline: CPU {ratio('cpu_pct')}, CPU per message {ratio('cpu_us_per_msg')}, decoded/s "
              f"{ratio('decoded_per_s')} (of requested {ratio('decoded_share')}), "
              f"late p99 {ratio('late_p99_ms')}, age p99 {ratio('age_p99_ms')}", flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--vehicles", type=int, nargs="+", default=None, help="swarm sizes (default 16 64 128)")
    p.add_argument("--duration-s", type=float, default=None, help="measured sim seconds per client (default 30)")
    p.add_argument("--warmup-s", type=float, default=None, help="sim seconds after the stream requests (default 5)")
    p.add_argument("--connect-wall-s", type=float, default=120.0, help="wall limit for every first heartbeat")
    p.add_argument("--clients", nargs="+", default=["ours", "baseline"], choices=["ours", "baseline"])
    p.add_argument("--quick", action="store_true", help="a smoke run: 16 and 64 vehicles, 6 s windows")
    p.add_argument("--json", default=None, metavar="FILE", help="write every figure as JSON")
    p.add_argument("--keep-logs", default=None, metavar="DIR", help="keep the MCAP logs (and client outputs) here")
    p.add_argument("--client", nargs=3, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.client:
        return client_main(*args.client)
    if args.vehicles is None:
        args.vehicles = [16, 64] if args.quick else [16, 64, 128]
    if args.duration_s is None:
        args.duration_s = 6.0 if args.quick else 30.0
    if args.warmup_s is None:
        args.warmup_s = 3.0 if args.quick else 5.0
    if any(not 1 <= n <= 128 for n in args.vehicles):
        p.error("--vehicles: each must be 1..128")
    if args.duration_s <= 0 or args.warmup_s < 0:
        p.error("--duration-s must be > 0 and --warmup-s >= 0")

    from swarm_cli.processes import StartError, say, start_sim, stop_process
    print(f"gcs_scale: {platform.node()} {platform.machine()}, {os.cpu_count()} cores, Python "
          f"{platform.python_version()}; load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)
    print(f"gcs_scale: vehicles {args.vehicles}, {args.duration_s:g} sim s measured after {args.warmup_s:g} s of "
          f"warm-up, streams {expected_per_vehicle_hz():g} msg/s per vehicle", flush=True)
    keep = Path(args.keep_logs) if args.keep_logs else None
    if keep is not None:
        keep.mkdir(parents=True, exist_ok=True)
    tmp = tempfile.TemporaryDirectory(prefix="gcs_scale_")
    work = keep or Path(tmp.name)
    results: list[dict] = []
    try:
        for n in args.vehicles:
            say(f"gcs_scale: starting swarm sim --vehicles {n} --speedup 1")
            try:
                proc, watcher, report = start_sim(
                    ["--vehicles", str(n), "--speedup", "1", "--udp-base", "0", "--tcp-base", "0", "--param-dir", "",
                     "--control"], cwd=REPO, progress=say)
            except StartError as exc:
                print(f"gcs_scale: {exc}", file=sys.stderr)
                return 2
            probe = ClockProbe(int(report["control"]))
            probe.start()
            rows = []
            try:
                for kind in args.clients:
                    say(f"gcs_scale: N={n}: {kind} client")
                    rows.append(summarize(kind, n, run_client(kind, n, report["vehicles"], work, args, probe)))
                    time.sleep(6.0)      # the sim forgets the finished client's UDP peers (5 s of silence)
            finally:
                probe.stop()
                stop_process(proc)
                watcher.join(5)
            last = [ln for ln in watcher.lines if ln.startswith("swarm sim: stopped")]
            if last:
                say(last[-1])
            print_n(rows)
            results.extend(rows)
    finally:
        tmp.cleanup()
    print(f"\ngcs_scale: load average at the end {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    ours128 = [r for r in results if r["client"] == "ours" and r["n"] == 128]
    if ours128:
        o = ours128[0]
        c, speed = o["cpu_pct"], o["sim_speed"]
        at_1x = o["cpu_us_per_msg"] * 128 * expected_per_vehicle_hz() / 1e4     # % of a core at the 1x rate
        held = math.isfinite(speed) and speed >= 0.95
        verdict = ("MET" if c <= GOAL_CPU_PCT_128 else "NOT MET") if held else \
            f"not judged: the sim ran at {speed:.2f}x, not 1x"
        print(f"goal: 128 vehicles with the planner's streams, GCS CPU <= {GOAL_CPU_PCT_128:g} % of one core: "
              f"{c:.1f} % measured, {verdict}; at the 1x message rate ({o['cpu_us_per_msg']:.0f} us per message x "
              f"{128 * expected_per_vehicle_hz():.0f} messages/s) that is {at_1x:.0f} %")
    if args.json:
        Path(args.json).write_text(json.dumps({"args": {k: v for k, v in vars(args).items() if k != "client"},
                                               "load_average": os.getloadavg(), "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
