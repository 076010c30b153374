"""`GroundStation`: links to N vehicles read by one receive thread, our GCS heartbeat at 1 Hz, the telemetry
streams the running step needs, and one MCAP log of the session (raw frames in/out, decoded JSON, poses, fixes,
states, STATUSTEXT, events); optionally a live view (any RecordSink, e.g. flightlog.FoxgloveLiveView) gets the
same poses, fixes, states, texts and events.

The log is true to its stamps. Every record's log time is the vehicle's sim time when it was made (the newest
sim time its telemetry had carried when the frame arrived; the planner's and the mission's events: the swarm's
newest sim time) and its publish time is the wall time, so a log of a 4x flight plays at sim speed in Foxglove.
A frame's derived records (`/vehicleN/pose`, `/state`, `/fix`, `/log`) are built from the frame and the state
it updated, in the receive thread, when the frame arrives; one recorder thread writes them behind. If the writer
falls behind (a slow disk, a busy CPU), derived records are dropped before raw frames, each kind said once and
counted (`log_dropped_derived`, `log_dropped_raw`). Closing waits for every queued record, with a progress line.
"""

from __future__ import annotations

import logging
import math
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from pymavlink import mavutil

from frames import euler_to_quat_one, ned_to_enu_one
from ground_station.flightlog import FlightLogWriter, LogError
from ground_station.flightlog.records import RecordSink
from ground_station.link import LinkError, VehicleLink
from ground_station.receiver import Receiver
from ground_station.vehicle import Vehicle

log = logging.getLogger("swarm.gcs")
mavlink = mavutil.mavlink
# What the ground station itself reads (ground_station.state), at the rates its waits and logs need: every other
# stream of the vehicle is switched off, as MAVProxy's `set streamrate` does. A planner raises position and
# attitude to its own rate while it flies (`GroundStation.set_stream_rates`).
STREAM_RATES_HZ = {mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0, mavlink.MAVLINK_MSG_ID_ATTITUDE: 4.0,
                   mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 2.0, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
                   mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
                   mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0, mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5}
# recorder backlog (queued frames) beyond which derived records are dropped (raw frames are still queued), and
# beyond which raw frames are dropped too (about 5 minutes of 128 vehicles' planner streams)
DERIVED_BACKLOG = 20_000
# /vehicleN/pose, /tf and /state at most this often (sim time): 10 Hz is smooth in Foxglove's 3D panel and plots,
# and the planner's 20 Hz LOCAL_POSITION_NED would otherwise spend most of the recorder on them
POSE_RATE_HZ = 10.0
POSE_PERIOD_NS = int(1e9 / POSE_RATE_HZ)
# a message type's decoded JSON topic (/vehicleN/<message>) at most this often per vehicle (sim time); its raw
# frames all go to /vehicleN/mavlink/in (`swarm log export-tlog` gives every one)
DECODED_RATE_HZ = 5.0
DECODED_PERIOD_NS = int(1e9 / DECODED_RATE_HZ)
# the streams a planner raises, and its setpoints (which /planner/setpoint has in full, in ENU)
RATE_LIMITED_DECODE = frozenset((mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE,
                                 mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR,
                                 mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED))
LOG_QUEUE_MAX = 1_000_000
PROGRESS_EVERY_S = 2.0
# The GIL's switch interval in a ground-station process (Python's default: 5 ms). Every socket send releases the GIL,
# and getting it back waits for the thread holding it (the recorder, the receiver) to reach the interval: 128
# setpoints a tick cost 0.6 ms each at 5 ms (measured, 128 vehicles at 1x).
GIL_SWITCH_S = 0.0005
IDLE_FLUSH_S = 1.0
# The recorder thread takes what has queued up every RECORDER_PERIOD_S (wall) rather than being woken for each
# record: at 128 vehicles a wake per frame was some 2,500 thread switches a second, each a GIL hand-over between
# the receive thread and the recorder (measured at 128 vehicles: the recorder thread 22.5 -> 15.6 % of a core,
# the receive thread 25.9 -> 21.9 %). Flushes and the stop wake it at once.
RECORDER_PERIOD_S = 0.02
HEARTBEAT_SIM_S = 1.0       # the GCS heartbeat's period, sim seconds (and at most this many wall seconds)
HEARTBEAT_POLL_S = 0.05     # how often the heartbeat thread looks at the sim clock (wall s): up to 20x
_STOP_RECORDING = object()


class _Flushed(threading.Event):
    """Queued behind the frames `flush_log` waits for; set when the recorder thread reaches it."""


def request_streams(vehicle: Vehicle, rates_hz: Mapping[int, float] | None = None) -> None:
    """Switch off `vehicle`'s default streams (REQUEST_DATA_STREAM, all groups) and ask for the messages the
    ground station reads at their rates (STREAM_RATES_HZ, or `rates_hz`)."""
    _streams_off(vehicle.link)
    vehicle.request_intervals(STREAM_RATES_HZ if rates_hz is None else rates_hz)


def _quiet_streams(link: VehicleLink) -> None:
    """At a vehicle's first heartbeat, at once and unacknowledged: its default streams off and the ground
    station's on, as MAVProxy asks for its stream rates on connect. A swarm's default streams (about 340 messages
    per vehicle per sim second) would otherwise flood the receive path until `request_streams` gets to that
    vehicle; `request_streams` then asks again, acknowledged."""
    _streams_off(link)
    for msg_id, rate in STREAM_RATES_HZ.items():
        link.mav.command_long_send(link.sysid, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / rate,
                              0, 0, 0, 0, 0)


def sitl_urls(n_vehicles: int, udp_base: int = 14550, sysid_base: int = 1) -> dict[int, str]:
    """The `swarm sim` / ArduPilot SITL layout: vehicle i pushes to UDP udp_base + 10 i."""
    return {sysid_base + i: f"udpin:127.0.0.1:{udp_base + 10 * i}" for i in range(n_vehicles)}


def _gate_open(due_ns: dict, key: object, t_ns: int, period_ns: int) -> bool:
    """Whether a record rate-limited to one per `period_ns` of sim time is due at `t_ns` for `key`; if so, the next
    is due a period later (or a period after `t_ns`, after a gap: no burst to catch up)."""
    due = due_ns.get(key, 0)
    if t_ns < due:
        return False
    due_ns[key] = max(due + period_ns, t_ns - period_ns)
    return True


def _streams_off(link: VehicleLink) -> None:
    """REQUEST_DATA_STREAM, all groups, stop: every default stream of the vehicle off (no answer comes)."""
    link.mav.request_data_stream_send(link.sysid, 1, mavlink.MAV_DATA_STREAM_ALL, 0, 0)


def _sim_ns(sim_s: float) -> int:
    return round(sim_s * 1e9) if sim_s > 0 and math.isfinite(sim_s) else 0


class GroundStation:
    def __init__(self, urls: Mapping[int, str], log_path: str | Path | None = None,
                 metadata: Mapping[str, object] | None = None, request_streams: bool = True,
                 live: RecordSink | None = None, open_log_on_first_frame: bool = False) -> None:
        """`open_log_on_first_frame`: create the log file only when the first frame from a vehicle arrives (what
        came before waits in the recorder's queue), so a mission whose vehicles never answer writes no file."""
        if sys.getswitchinterval() > GIL_SWITCH_S:
            sys.setswitchinterval(GIL_SWITCH_S)
        meta = {k: str(v) for k, v in (metadata or {}).items()}
        meta.setdefault("clock", "sim")       # log times are sim time; publish times are wall time
        self._log_meta = meta
        self.log_path = Path(log_path) if log_path else None
        self.log_error: str | None = None     # the log could not be opened when the first frame came
        self.writer: FlightLogWriter | None = None
        self._log_pending = bool(log_path) and open_log_on_first_frame
        if log_path and not open_log_on_first_frame:
            self.writer = FlightLogWriter(log_path, meta)
        self.live = live
        self.vehicles: list[Vehicle] = []
        self.by_sysid: dict[int, Vehicle] = {}
        self.recording = self.writer is not None or self._log_pending or live is not None
        self.log_dropped_derived = 0        # derived records (poses, states, decoded JSON) not logged: backlog
        self.log_dropped_raw = 0            # raw frames not logged: the backlog was full
        self._said: set[str] = set()
        self._queue: deque = deque()          # records for the recorder thread (append/popleft: thread-safe)
        self._recorder_wake = threading.Event()   # set for a flush or the stop; otherwise it wakes by its period
        self._held: list[tuple] = []          # records waiting for the log to open (open_log_on_first_frame)
        self._pose_due_ns: dict[int, int] = {}   # sysid -> sim time its next pose and state record is due
        self._decoded_due_ns: dict[tuple[int, str, int], int] = {}   # (sysid, direction, msg id) -> the same
        self._closing = False
        self._recorder: threading.Thread | None = None
        if self.recording:
            self._recorder = threading.Thread(target=self._recorder_loop, name="gcs-recorder", daemon=True)
            self._recorder.start()
        self.receiver = Receiver()
        self.request_streams = request_streams
        try:
            for sysid, url in urls.items():
                v = Vehicle(VehicleLink(url, sysid, self._record if self.recording else None,
                                        on_status=self._link_status, receiver=self.receiver,
                                        on_first_heartbeat=_quiet_streams if request_streams else None))
                self.vehicles.append(v)
                self.by_sysid[sysid] = v
        except LinkError:
            self.close()
            raise
        self._stop = threading.Event()
        self._heartbeat = threading.Thread(target=self._heartbeat_loop, name="gcs-heartbeat", daemon=True)
        self._heartbeat.start()

    # ---- clocks -----------------------------------------------------------------------------
    def sim_now(self) -> float:
        """The newest sim time any vehicle's telemetry has carried (s; 0 before any)."""
        return self.receiver.newest_sim_s

    def drain(self) -> None:
        """Take in every frame already waiting in the links' sockets, in this thread (before acting on states)."""
        self.receiver.drain()

    # ---- logging ----------------------------------------------------------------------------
    @property
    def log_dropped(self) -> int:
        return self.log_dropped_derived + self.log_dropped_raw

    def _say_once(self, key: str, text: str, *args: object) -> None:
        if key not in self._said:
            self._said.add(key)
            log.warning(text, *args)

    def _put(self, item: Any) -> None:
        self._queue.append(item)

    def _put_now(self, item: Any) -> None:
        """`_put`, and wake the recorder thread for it now (a flush, the stop)."""
        self._queue.append(item)
        self._recorder_wake.set()

    @property
    def log_backlog(self) -> int:
        """Records queued for the recorder thread and not yet written (bench/gcs_scale.py waits on it)."""
        return len(self._queue)

    def _record(self, sysid: int, direction: str, frame: bytes, msg, wall_s: float | None = None) -> None:
        """A frame sent or received (any thread) for the recorder thread, with its derived records built now
        from the frame and the vehicle's state as it stands at its arrival."""
        if self._closing:
            return
        backlog = len(self._queue)
        if backlog >= LOG_QUEUE_MAX:
            self.log_dropped_raw += 1
            self._say_once("raw", "flight log: the writer is %d records behind; dropping frames (counted)", backlog)
            return
        wall_ns = time.time_ns() if wall_s is None else int(wall_s * 1e9)
        v = self.by_sysid.get(sysid)
        state = v.state if v is not None else None
        sim_ns = _sim_ns(state.sim_time_s) if state is not None else 0
        derived: list[tuple[str, tuple]] | None = None
        decoded = False
        if backlog >= DERIVED_BACKLOG:
            self.log_dropped_derived += 1
            self._say_once("derived", "flight log: the writer is %d records behind; dropping derived topics "
                           "(poses, states, decoded messages) before raw frames (counted)", backlog)
        else:
            decoded = self._decoded_due(sysid, direction, frame, sim_ns)
            if direction == "in" and msg is not None and state is not None:
                derived = self._derived(sysid, msg, state, sim_ns)
        self._put(("frame", sysid, direction, frame, msg, sim_ns, wall_ns, decoded, derived or ()))

    def _decoded_due(self, sysid: int, direction: str, frame: bytes, sim_ns: int) -> bool:
        """Whether this frame's decoded JSON record is due (DECODED_RATE_HZ per vehicle, direction and type)."""
        if len(frame) < 10:
            return True
        msg_id = frame[7] | (frame[8] << 8) | (frame[9] << 16) if frame[0] == 0xFD else frame[5]
        if msg_id not in RATE_LIMITED_DECODE:
            return True
        return _gate_open(self._decoded_due_ns, (sysid, direction, msg_id), sim_ns, DECODED_PERIOD_NS)

    def _derived(self, sysid: int, msg, state, sim_ns: int) -> list[tuple[str, tuple]]:
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            if not _gate_open(self._pose_due_ns, sysid, sim_ns, POSE_PERIOD_NS):   # (raw frames: all logged)
                return []
            roll, pitch, yaw = state.rpy_rad.tolist()
            finite = math.isfinite(roll) and math.isfinite(pitch) and math.isfinite(yaw)
            quat = list(euler_to_quat_one(roll, pitch, yaw)) if finite else [0.0, 0.0, 0.0, 1.0]
            return [("add_pose", (sysid, sim_ns, list(ned_to_enu_one(msg.x, msg.y, msg.z)), quat)),
                    ("add_state", (sysid, sim_ns, state.snapshot()))]
        if kind == "GLOBAL_POSITION_INT":
            return [("add_fix", (sysid, sim_ns, msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0))]
        if kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            return [("add_statustext", (sysid, sim_ns, msg.severity, text.rstrip("\x00")))]
        return []

    def _recorder_loop(self) -> None:
        queue, wake = self._queue, self._recorder_wake
        last_record = time.monotonic()
        flushed = True
        while True:
            if not queue:
                wake.wait(RECORDER_PERIOD_S)
                wake.clear()
                if not queue:
                    # nothing for a while: put what is written on disk (the writer flushes by itself every second
                    # while records come)
                    w = self.writer
                    if not flushed and time.monotonic() - last_record >= IDLE_FLUSH_S and w is not None \
                            and not w.closed:
                        flushed = True
                        try:
                            w.flush()
                        except Exception:
                            log.exception("flushing the flight log failed")
                    continue
            while queue:
                item = queue.popleft()
                if item is _STOP_RECORDING:
                    return
                if isinstance(item, _Flushed):
                    item.set()
                    continue
                try:
                    self._write_item(item)
                except Exception:
                    log.exception("recorder failed on a %s record", item[0])
            last_record, flushed = time.monotonic(), False

    def _open_log(self) -> None:
        """The first frame from a vehicle came: create the log, then write what waited for it."""
        self._log_pending = False
        assert self.log_path is not None
        try:
            self.writer = FlightLogWriter(self.log_path, self._log_meta)
        except LogError as exc:
            self.log_error = str(exc)
            log.warning("%s; the flight goes on without its log", exc)
        held, self._held = self._held, []
        for item in held:
            self._write_item(item)

    def _sinks(self) -> list[RecordSink]:
        """Where poses, fixes, texts, events and the scene go: the open log and the live view."""
        sinks: list[RecordSink] = [self.writer] if self.writer is not None and not self.writer.closed else []
        if self.live is not None:
            sinks.append(self.live)
        return sinks

    def _write_item(self, item: tuple) -> None:
        kind = item[0]
        if kind == "frame":
            _, sysid, direction, frame, msg, sim_ns, wall_ns, decoded, derived = item
            if self._log_pending:
                if direction != "in":
                    self._held.append(item)       # until a vehicle answers
                    return
                self._open_log()
            w = self.writer
            if w is not None and not w.closed:
                w.add_mavlink(sysid, direction, frame, msg, log_time_ns=sim_ns, publish_time_ns=wall_ns,
                              decoded=decoded)
            for method, args in derived:
                for sink in self._sinks():
                    getattr(sink, method)(*args, wall_ns=wall_ns)
        elif self._log_pending:
            self._held.append(item)
        elif kind == "event":
            _, topic, payload, level, sim_ns, wall_ns = item
            for sink in self._sinks():
                sink.add_event(sim_ns, topic, payload, wall_ns=wall_ns)
                if level is not None:
                    sink.add_log(sim_ns, level, f"{topic}: {payload}", "ground_station", wall_ns=wall_ns)
        elif kind == "scene":
            _, obstacles, goals, vehicles, sim_ns, wall_ns = item
            for sink in self._sinks():
                sink.add_scene(sim_ns, obstacles, goals, vehicles, wall_ns=wall_ns)

    def _link_status(self, sysid: int, up: bool, reason: str) -> None:
        self.event("link/restored" if up else "link/lost", {"sysid": sysid, "reason": reason},
                   level="info" if up else "warning")

    @property
    def log_incomplete(self) -> str | None:
        """Why the flight log is not complete (the disk filled up, or the writer fell behind and records were
        dropped), or None if it is complete."""
        if self.log_error:
            return self.log_error
        if self.writer is not None and self.writer.error:
            return self.writer.error
        if self.log_dropped:
            return (f"the writer fell behind: {self.log_dropped_derived} derived records and {self.log_dropped_raw} "
                    "raw frames were not logged")
        return None

    def event(self, topic: str, payload: Mapping[str, object], level: str | None = None,
              sim_time_s: float | None = None) -> None:
        """A planner/mission decision into the log and the live view (and a foxglove Log line when `level`
        is given), stamped `sim_time_s` (default: the swarm's newest sim time) with the wall time inside."""
        if not self.recording:
            return
        if self._closing:           # (the links are closed: nothing can follow from it)
            return
        sim_ns = _sim_ns(self.sim_now() if sim_time_s is None else sim_time_s)
        self._put(("event", topic, dict(payload), level, sim_ns, time.time_ns()))

    def add_scene(self, obstacles: Sequence[Mapping[str, object]], goals: Sequence[Sequence[float]] = ()) -> None:
        if not self.recording or self._closing:
            return
        vehicles = {v.sysid: v.state.pos_enu_m.tolist() for v in self.vehicles if v.state.has_position}
        self._put(("scene", list(obstacles), [list(g) for g in goals], vehicles, _sim_ns(self.sim_now()),
                   time.time_ns()))

    # ---- link housekeeping ------------------------------------------------------------------
    def _heartbeat_loop(self) -> None:
        """The GCS HEARTBEAT to every vehicle once a second of sim time, and at least once a wall second (before
        the first telemetry, or a paused sim). MAVProxy sends one a wall second; against a sim at 5x that is 5 s of
        sim time apart, the whole of ArduCopter's FS_GCS_TIMEOUT (5 s, on the vehicle's clock): with FS_GCS_ENABLE
        on, every vehicle of a campaign at speedup 5 went into its GCS failsafe (RTL) mid-mission."""
        last_sim, last_wall = -math.inf, -math.inf
        while not self._stop.is_set():
            sim, wall = self.sim_now(), time.monotonic()
            if sim - last_sim >= HEARTBEAT_SIM_S or wall - last_wall >= HEARTBEAT_SIM_S or sim < last_sim:
                last_sim, last_wall = sim, wall
                for v in self.vehicles:
                    try:
                        v.link.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                  mavlink.MAV_STATE_ACTIVE)
                    except OSError:
                        pass       # nobody listening yet (udpout) or the socket is closing
            self._stop.wait(HEARTBEAT_POLL_S)

    def wait_connected(self, timeout_wall_s: float = 15.0) -> None:
        """Every vehicle has sent a heartbeat; then ask for the streams the ground station uses."""
        deadline = time.monotonic() + timeout_wall_s
        for v in self.vehicles:
            v.wait_heartbeat(max(0.1, deadline - time.monotonic()))
        if self.request_streams:
            self.each(request_streams)

    def set_stream_rates(self, rates_hz: Mapping[int, float], vehicles: Sequence[Vehicle] | None = None) -> None:
        """Ask `vehicles` (default all) for these messages at these rates (Hz; 0 switches one off), all at once."""
        self.each(lambda v: v.request_intervals(rates_hz), vehicles)

    def each(self, fn: Callable[[Vehicle], object], vehicles: Sequence[Vehicle] | None = None) -> None:
        """Run `fn(vehicle)` for every vehicle in parallel threads; re-raise the first failure."""
        errors: list[BaseException] = []

        def work(v: Vehicle) -> None:
            try:
                fn(v)
            except BaseException as exc:      # collected and re-raised in the caller's thread
                errors.append(exc)
        threads = [threading.Thread(target=work, args=(v,), daemon=True) for v in (vehicles or self.vehicles)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        if errors:
            raise errors[0]

    def wait_ready(self, timeout_sim_s: float = 30.0) -> None:
        self.wait_connected()
        for v in self.vehicles:
            v.wait_ready(timeout_sim_s)

    def close(self) -> None:
        """Stop the links, then write every queued record (a progress line every PROGRESS_EVERY_S while that
        takes long) and close the log."""
        if hasattr(self, "_stop"):
            self._stop.set()
        for v in self.vehicles:
            v.close()
            v.link.close()
        self.receiver.close()
        if self._recorder is not None:
            self._put_now(_STOP_RECORDING)       # after every record queued: they are written first
            self._closing = True
            started = time.monotonic()
            while self._recorder.is_alive():
                self._recorder.join(PROGRESS_EVERY_S)
                if self._recorder.is_alive():
                    log.info("flight log: writing %d queued records (%.0f s)", len(self._queue),
                             time.monotonic() - started)
            self._recorder = None
        self._closing = True
        if self.writer is not None and not self.writer.closed:
            self.writer.close()
        if self.log_dropped:
            log.warning("flight log: %d derived records and %d raw frames were not logged (the writer fell behind)",
                        self.log_dropped_derived, self.log_dropped_raw)

    def flush_log(self, timeout_s: float = 60.0) -> None:
        """Wait until the recorder thread has written every record queued so far (or `timeout_s` passed)."""
        if self._recorder is None or not self._recorder.is_alive():
            return
        done = _Flushed()
        self._put_now(done)
        done.wait(timeout_s)

    def __enter__(self) -> GroundStation:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
