"""`VehicleLink`: one MAVLink connection to one vehicle (udpin/udpout/tcp URL), a receiver thread
that keeps its `VehicleState`, and every frame in and out handed to an optional recorder."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from pymavlink import mavutil

from ground_station.state import VehicleState, update_state

log = logging.getLogger("swarm.gcs")
GCS_SYSID, GCS_COMPID = 255, mavutil.mavlink.MAV_COMP_ID_MISSIONPLANNER

Recorder = Callable[[int, str, bytes, object], None]   # (sysid, "in"/"out", frame, msg)


class LinkError(Exception):
    """A vehicle cannot be reached or stopped answering; names its sysid and URL."""


class VehicleLink:
    def __init__(self, url: str, sysid: int, recorder: Recorder | None = None) -> None:
        self.url, self.sysid, self.recorder = url, sysid, recorder
        try:
            self.conn = mavutil.mavlink_connection(url, source_system=GCS_SYSID, source_component=GCS_COMPID,
                                                   autoreconnect=False)
        except Exception as exc:
            raise LinkError(f"vehicle {sysid} at {url}: cannot open link: {exc}") from None
        self.conn.target_system, self.conn.target_component = sysid, 1
        self.conn.mav.set_send_callback(self._on_send)
        self.state = VehicleState(sysid)
        self.cond = threading.Condition()
        self.listeners: list[Callable[[object], None]] = []
        self.rx_count = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive_loop, name=f"link-{sysid}", daemon=True)
        self._thread.start()

    @property
    def mav(self):
        return self.conn.mav

    def _on_send(self, msg, *_args) -> None:
        if self.recorder is not None:
            try:
                self.recorder(self.sysid, "out", bytes(msg.get_msgbuf()), msg)
            except Exception:
                log.exception("recorder failed on an outgoing %s", msg.get_type())

    def _receive_loop(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.1)
            except Exception as exc:       # socket closed or a decode error: keep going unless stopping
                if self._stop.is_set():
                    break
                log.debug("vehicle %d: receive error %s", self.sysid, exc)
                time.sleep(0.01)
                continue
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            if msg.get_srcSystem() != self.sysid:
                continue                   # another vehicle on a shared port: not ours
            now = time.monotonic()
            self.rx_count += 1
            if self.recorder is not None:
                try:
                    self.recorder(self.sysid, "in", bytes(msg.get_msgbuf()), msg)
                except Exception:
                    log.exception("recorder failed on an incoming %s", msg.get_type())
            with self.cond:
                update_state(self.state, msg, now)
                for listener in list(self.listeners):
                    listener(msg)
                self.cond.notify_all()

    def expect(self, predicate: Callable[[object], bool]) -> Waiter:
        """Start watching for a message before sending the request it answers."""
        return Waiter(self, predicate)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        try:
            self.conn.close()
        except Exception:
            pass


class Waiter:
    """Collects the first received message matching a predicate (register, send, then `wait`)."""

    def __init__(self, link: VehicleLink, predicate: Callable[[object], bool]) -> None:
        self.link, self.predicate, self.msg = link, predicate, None
        with link.cond:
            link.listeners.append(self._listen)

    def _listen(self, msg) -> None:
        if self.msg is None and self.predicate(msg):
            self.msg = msg

    def wait(self, timeout_s: float):
        """The matching message, or None after `timeout_s` wall seconds. Keeps watching afterwards."""
        deadline = time.monotonic() + timeout_s
        with self.link.cond:
            while self.msg is None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self.link.cond.wait(remaining)
        return self.msg

    def reset(self) -> None:
        self.msg = None

    def close(self) -> None:
        with self.link.cond:
            if self._listen in self.link.listeners:
                self.link.listeners.remove(self._listen)

    def __enter__(self) -> Waiter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
