"""`GroundStation`: links to N vehicles, our GCS heartbeat at 1 Hz, stream requests, and one MCAP
log of the session (raw frames in/out, decoded JSON, poses, fixes, STATUSTEXT, events); optionally a
live view (any RecordSink, e.g. flightlog.FoxgloveLiveView) gets the same poses, fixes, texts and events."""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from frames import euler_to_quat
from ground_station.flightlog import FlightLogWriter
from ground_station.flightlog.records import RecordSink
from ground_station.link import LinkError, VehicleLink
from ground_station.vehicle import Vehicle

log = logging.getLogger("swarm.gcs")
mavlink = mavutil.mavlink
STREAM_RATES_HZ = {mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0, mavlink.MAVLINK_MSG_ID_ATTITUDE: 10.0,
                   mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
                   mavlink.MAVLINK_MSG_ID_SYS_STATUS: 2.0, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 2.0}
# frames waiting for the recorder thread (about 30 s of 16 vehicles' telemetry); beyond that new ones are dropped
# and counted, as ArduPilot's logger drops what its buffer cannot take, rather than holding up the telemetry
LOG_QUEUE_MAX = 100_000
_STOP_RECORDING = object()


class _Flushed(threading.Event):
    """Queued behind the frames `flush_log` waits for; set when the recorder thread reaches it."""


def request_streams(vehicle: Vehicle) -> None:
    """Ask `vehicle` for the telemetry rates the ground station and the planner rely on (STREAM_RATES_HZ)."""
    for msg_id, rate in STREAM_RATES_HZ.items():
        vehicle.request_interval(msg_id, rate)


def sitl_urls(n_vehicles: int, udp_base: int = 14550, sysid_base: int = 1) -> dict[int, str]:
    """The `swarm sim` / ArduPilot SITL layout: vehicle i pushes to UDP udp_base + 10 i."""
    return {sysid_base + i: f"udpin:127.0.0.1:{udp_base + 10 * i}" for i in range(n_vehicles)}


class GroundStation:
    def __init__(self, urls: Mapping[int, str], log_path: str | Path | None = None,
                 metadata: Mapping[str, object] | None = None, request_streams: bool = True,
                 live: RecordSink | None = None) -> None:
        self.writer = FlightLogWriter(log_path, {k: str(v) for k, v in (metadata or {}).items()}) \
            if log_path else None
        self.log_path = Path(log_path) if log_path else None
        self.live = live
        self.vehicles: list[Vehicle] = []
        recording = self.writer is not None or live is not None
        # the log is written by one recorder thread: each vehicle's receive thread only queues what it got, so a
        # writer falling behind never ages the planner's telemetry (16 receive threads writing under the
        # writer's lock themselves, before updating their vehicle's state, left positions up to 1 s old)
        self.log_dropped = 0
        self._dropped_lock = threading.Lock()        # receive threads of every vehicle count drops
        self._log_queue: queue.Queue = queue.Queue(maxsize=LOG_QUEUE_MAX)
        self._recorder: threading.Thread | None = None
        if recording:
            self._recorder = threading.Thread(target=self._recorder_loop, name="gcs-recorder", daemon=True)
            self._recorder.start()
        try:
            for sysid, url in urls.items():
                self.vehicles.append(Vehicle(VehicleLink(url, sysid, self._record if recording else None,
                                                         on_status=self._link_status)))
        except LinkError:
            self.close()
            raise
        self.by_sysid = {v.sysid: v for v in self.vehicles}
        self._stop = threading.Event()
        self._heartbeat = threading.Thread(target=self._heartbeat_loop, name="gcs-heartbeat", daemon=True)
        self._heartbeat.start()
        self.request_streams = request_streams

    # ---- logging ----------------------------------------------------------------------------
    def _sinks(self) -> list[RecordSink]:
        """Where poses, fixes, texts, events and the scene go: the open log and the live view."""
        sinks: list[RecordSink] = [self.writer] if self.writer is not None and not self.writer.closed else []
        if self.live is not None:
            sinks.append(self.live)
        return sinks

    def _record(self, sysid: int, direction: str, frame: bytes, msg) -> None:
        """Queue a frame sent or received (any thread) for the recorder thread, stamped now."""
        try:
            self._log_queue.put_nowait((sysid, direction, frame, msg, time.time_ns()))
        except queue.Full:
            with self._dropped_lock:
                self.log_dropped += 1
                first = self.log_dropped == 1
            if first:
                log.warning("flight log: the writer is %d frames behind; dropping frames (counted in log_dropped)",
                            LOG_QUEUE_MAX)

    def _recorder_loop(self) -> None:
        while True:
            item = self._log_queue.get()
            if item is _STOP_RECORDING:
                return
            if isinstance(item, _Flushed):
                item.set()
                continue
            try:
                self._write_record(*item)
            except Exception:
                log.exception("recorder failed on a %s frame", item[1])

    def _write_record(self, sysid: int, direction: str, frame: bytes, msg, now: int) -> None:
        w = self.writer
        if w is not None and not w.closed:
            w.add_mavlink(sysid, direction, frame, msg, log_time_ns=now)   # type: ignore[arg-type]
        if direction != "in":
            return
        kind = msg.get_type()
        if kind not in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "STATUSTEXT"):
            return
        sinks = self._sinks()
        if kind == "LOCAL_POSITION_NED":
            state = self.by_sysid[sysid].state if hasattr(self, "by_sysid") else None
            rpy = state.rpy_rad if state is not None and np.all(np.isfinite(state.rpy_rad)) else np.zeros(3)
            quat = euler_to_quat(*rpy).tolist()
            snapshot = state.snapshot() if state is not None else None
            for sink in sinks:
                sink.add_pose(sysid, now, [msg.y, msg.x, -msg.z], quat)
                if snapshot is not None:
                    sink.add_state(sysid, now, snapshot)
        elif kind == "GLOBAL_POSITION_INT":
            for sink in sinks:
                sink.add_fix(sysid, now, msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0)
        else:
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            text = text.rstrip("\x00")
            for sink in sinks:
                sink.add_statustext(sysid, now, msg.severity, text)

    def _link_status(self, sysid: int, up: bool, reason: str) -> None:
        self.event("link/restored" if up else "link/lost", {"sysid": sysid, "reason": reason},
                   level="info" if up else "warning")

    @property
    def log_incomplete(self) -> str | None:
        """Why the flight log stopped before the end (e.g. the disk is full), or None if it is complete."""
        return self.writer.error if self.writer is not None else None

    def event(self, topic: str, payload: Mapping[str, object], level: str | None = None) -> None:
        """A planner/mission decision into the log and the live view (and a foxglove Log line when `level`
        is given)."""
        now = time.time_ns()
        for sink in self._sinks():
            sink.add_event(now, topic, payload)
            if level is not None:
                sink.add_log(now, level, f"{topic}: {payload}", "ground_station")

    def add_scene(self, obstacles: Sequence[Mapping[str, object]], goals: Sequence[Sequence[float]] = ()) -> None:
        vehicles = {v.sysid: v.state.pos_enu_m.tolist() for v in self.vehicles if v.state.has_position}
        for sink in self._sinks():
            sink.add_scene(time.time_ns(), obstacles, goals, vehicles)

    # ---- link housekeeping ------------------------------------------------------------------
    def _heartbeat_loop(self) -> None:
        while not self._stop.is_set():
            for v in self.vehicles:
                try:
                    v.link.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                              mavlink.MAV_STATE_ACTIVE)
                except OSError:
                    pass       # nobody listening yet (udpout) or the socket is closing
            if self.writer is not None and not self.writer.closed:
                try:
                    self.writer.flush()
                except Exception:
                    log.exception("flushing the flight log failed")
            self._stop.wait(1.0)

    def wait_connected(self, timeout_wall_s: float = 15.0) -> None:
        """Every vehicle has sent a heartbeat; then ask for the streams the ground station uses."""
        deadline = time.monotonic() + timeout_wall_s
        for v in self.vehicles:
            v.wait_heartbeat(max(0.1, deadline - time.monotonic()))
        if self.request_streams:
            for v in self.vehicles:
                request_streams(v)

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
        if hasattr(self, "_stop"):
            self._stop.set()
        for v in self.vehicles:
            v.close()
            v.link.close()
        if self._recorder is not None:
            self._log_queue.put(_STOP_RECORDING)        # after every frame queued: they are written first
            self._recorder.join(timeout=60.0)
            self._recorder = None
        if self.writer is not None and not self.writer.closed:
            self.writer.close()

    def flush_log(self, timeout_s: float = 60.0) -> None:
        """Wait until the recorder thread has written every frame queued so far (or `timeout_s` passed)."""
        if self._recorder is None or not self._recorder.is_alive():
            return
        done = _Flushed()
        try:
            self._log_queue.put(done, timeout=timeout_s)
        except queue.Full:
            return
        done.wait(timeout_s)

    def __enter__(self) -> GroundStation:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
