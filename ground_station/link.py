"""`VehicleLink`: one MAVLink connection to one vehicle (udpin/udpout/tcp URL) whose socket the swarm's one
`Receiver` thread reads; it keeps the vehicle's `VehicleState` and hands every frame in and out to an optional
recorder, with the state as it stood when the frame arrived.

Received bytes are cut into CRC-checked frames (`ground_station.mavframe`) and decoded, the telemetry types
without pymavlink's generic path; frames of another sysid (a shared port) are counted and ignored.

A link is *lost* when nothing has come from its vehicle for `LINK_TIMEOUT_S`, or at once when its TCP
connection is closed or reset. Losing it and getting it back log one line each, as MAVProxy's "link 1 down" /
"link 1 OK"; `on_status` hears both. A lost TCP link is reconnected in the background with a capped
exponential back-off (`RECONNECT_FIRST_S` doubling to `RECONNECT_MAX_S`: 0.5, 1, 2, 4, 5, 5 ... s; MAVSDK
retries every 1 s and logs every try); UDP links need no reconnecting. Commands and waits on a lost link fail
by their own timeouts (`Vehicle.check_alive`).
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ground_station.mavframe import Frame, FrameDecoder, FrameSplitter
from ground_station.receiver import Receiver
from ground_station.state import VehicleState, update_state

log = logging.getLogger("swarm.gcs")
GCS_SYSID, GCS_COMPID = 255, mavutil.mavlink.MAV_COMP_ID_MISSIONPLANNER

# (sysid, "in"/"out", frame, msg, wall time it arrived or was sent, time.monotonic())
Recorder = Callable[[int, str, bytes, object, float], None]
StatusListener = Callable[[int, bool, str], None]      # (sysid, up, reason): the link was lost / is back
LINK_TIMEOUT_S = 3.0          # silence after which a link is lost (MAVProxy's `timeout` setting is 5 s)
RECONNECT_FIRST_S, RECONNECT_MAX_S = 0.5, 5.0
TCP_CONNECT_TIMEOUT_S = 1.0


class LinkError(Exception):
    """A vehicle cannot be reached or stopped answering; names its sysid and URL."""

    user_error = True      # swarm_cli prints it as one line, exit 2


class VehicleLink:
    def __init__(self, url: str, sysid: int, recorder: Recorder | None = None,
                 on_status: StatusListener | None = None, receiver: Receiver | None = None,
                 on_first_heartbeat: Callable[[VehicleLink], None] | None = None) -> None:
        """`receiver`: the swarm's shared receive thread (a GroundStation's); None starts one for this link.
        `on_first_heartbeat(link)` runs in the receive thread when the vehicle's first HEARTBEAT arrives."""
        self.url, self.sysid, self.recorder, self.on_status = url, sysid, recorder, on_status
        self.on_first_heartbeat = on_first_heartbeat
        try:
            self.conn = mavutil.mavlink_connection(url, source_system=GCS_SYSID, source_component=GCS_COMPID,
                                                   autoreconnect=False)
        except Exception as exc:
            raise LinkError(f"vehicle {sysid} at {url}: cannot open link: {exc}") from None
        self.conn.target_system, self.conn.target_component = sysid, 1
        # MAVLink 2 from the first frame, whatever the process's MAVLINK20 setting: the receiver decodes with the
        # v2 dialect's classes (pymavlink switches a link to them only inside its own recv path, not used here)
        self.conn.mav = mavlink2.MAVLink(self.conn, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self.conn.mav.robust_parsing = True
        self.conn.WIRE_PROTOCOL_VERSION = "2.0"
        self.conn.mav.set_send_callback(self._on_send)
        self.state = VehicleState(sysid)
        self.cond = threading.Condition()
        # called with every message in the receive thread; one that returns True has what it waited for, and the
        # threads waiting on `cond` are woken (only then: 128 links' waiters woken on every frame swamped the GIL)
        self.listeners: list[Callable[[object], bool | None]] = []
        self.rx_count = 0
        self.foreign_frames = 0                  # frames of another sysid on this link's port (ignored)
        self.lost_reason: str | None = None      # why the link is lost; None while it is up
        self.lost_since_s = 0.0                  # time.monotonic() when it was lost
        self.losses = 0                          # times the link was lost
        self.reconnect_attempts = 0              # TCP connection attempts after losses
        self._status_lock = threading.Lock()
        self._splitter = FrameSplitter()
        self._decoder = FrameDecoder(self.conn.mav)
        self._is_tcp = type(self.conn) is mavutil.mavtcp        # (not its Unix-socket subclass)
        self._udp_server = bool(getattr(self.conn, "udp_server", False))
        self._tcp_broken = False                 # the TCP socket is dead: a reconnect thread is at work
        if self._is_tcp:        # a send that finds the connection reset: reconnect in the background, never in
            self.conn.handle_disconnect = lambda: self.on_closed("TCP connection reset by the vehicle")  # the sender
        self._stop = threading.Event()
        self._own_receiver = receiver is None
        self.receiver = receiver or Receiver(name=f"link-{sysid}")
        self.receiver.add(self.conn.port, self)

    @property
    def mav(self):
        return self.conn.mav

    @property
    def bad_frames(self) -> int:
        """Frames dropped: failed CRC, unknown message ids, refused by the decoder."""
        s = self._splitter
        return s.bad_crc + s.unknown + self._decoder.failures

    def _on_send(self, msg, *_args) -> None:
        if self.recorder is not None:
            try:
                self.recorder(self.sysid, "out", bytes(msg.get_msgbuf()), msg, time.time())
            except Exception:
                log.exception("recorder failed on an outgoing %s", msg.get_type())

    @property
    def lost(self) -> bool:
        return self.lost_reason is not None

    # ---- link state -------------------------------------------------------------------------
    def _mark_lost(self, reason: str) -> None:
        with self._status_lock:
            if self.lost_reason is not None:
                return
            self.lost_reason, self.lost_since_s = reason, time.monotonic()
            self.losses += 1
        log.warning("vehicle %d at %s: link lost (%s)%s", self.sysid, self.url, reason,
                    "; reconnecting" if self._tcp_broken else "")
        self._notify(False, reason)

    def _mark_restored(self) -> None:
        with self._status_lock:
            if self.lost_reason is None:
                return
            down_s = time.monotonic() - self.lost_since_s
            self.lost_reason = None
        log.info("vehicle %d at %s: link restored after %.1f s", self.sysid, self.url, down_s)
        self._notify(True, f"restored after {down_s:.1f} s")

    def _notify(self, up: bool, reason: str) -> None:
        if self.on_status is not None:
            try:
                self.on_status(self.sysid, up, reason)
            except Exception:
                log.exception("link status listener failed")

    def on_closed(self, reason: str) -> None:
        """The receiver saw the TCP connection end: mark the link lost and reconnect in the background."""
        if self._stop.is_set() or self._tcp_broken:
            return
        self._tcp_broken = True
        self.receiver.remove(self.conn.port)
        self._mark_lost(reason)
        threading.Thread(target=self._reconnect_tcp, name=f"reconnect-{self.sysid}", daemon=True).start()

    def _reconnect_tcp(self) -> None:
        """Close the dead socket, then try to connect again with back-off until it works or the link closes."""
        try:
            self.conn.port.close()
        except OSError:
            pass
        delay = RECONNECT_FIRST_S
        while not self._stop.wait(delay):
            self.reconnect_attempts += 1
            try:
                sock = socket.create_connection(self.conn.destination_addr, timeout=TCP_CONNECT_TIMEOUT_S)
            except OSError as exc:
                log.debug("vehicle %d at %s: reconnect attempt %d failed: %s", self.sysid, self.url,
                          self.reconnect_attempts, exc)
                delay = min(2.0 * delay, RECONNECT_MAX_S)
                continue
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.conn.port, self.conn.fd = sock, sock.fileno()
            self._splitter = FrameSplitter()
            self._tcp_broken = False
            self.receiver.add(sock, self)
            log.debug("vehicle %d at %s: reconnected (attempt %d)", self.sysid, self.url, self.reconnect_attempts)
            return

    def check_silence(self, now: float) -> None:
        last = self.state.last_message_wall_s
        if self.lost_reason is None and last and now - last > LINK_TIMEOUT_S:
            self._mark_lost(f"no messages for {LINK_TIMEOUT_S:g} s")

    # ---- receiving (in the receiver's thread) -----------------------------------------------
    def on_datagram(self, data: bytes, addr: object, wall_s: float) -> None:
        conn = self.conn
        if self._udp_server:                    # as pymavlink's udpin does: answer whoever sends to us
            conn.clients.add(addr)
            conn.clients_last_alive[addr] = time.time()
        elif getattr(conn, "broadcast", False):
            conn.last_address = addr
        for frame in self._splitter.feed(data, stream=False):
            self._on_frame(frame, wall_s)

    def on_stream(self, data: bytes, wall_s: float) -> None:
        for frame in self._splitter.feed(data):
            self._on_frame(frame, wall_s)

    def _on_frame(self, frame: Frame, now: float) -> None:
        if frame.sysid != self.sysid:
            self.foreign_frames += 1           # (a message of another vehicle on a shared port is not ours)
            return
        msg = self._decoder.decode(frame)
        if msg is None:
            return
        self.rx_count += 1
        if self.lost_reason is not None:
            self._mark_restored()
        first_heartbeat = self.state.heartbeat_wall_s == 0.0
        with self.cond:
            update_state(self.state, msg, now)
            if self.state.sim_time_s > self.receiver.newest_sim_s:
                self.receiver.newest_sim_s = self.state.sim_time_s
            wake = False
            for listener in list(self.listeners):
                wake = bool(listener(msg)) or wake
            if wake or (first_heartbeat and self.state.heartbeat_wall_s):
                self.cond.notify_all()
        if first_heartbeat and self.state.heartbeat_wall_s and self.on_first_heartbeat is not None:
            try:
                self.on_first_heartbeat(self)
            except Exception:
                log.exception("vehicle %d: first-heartbeat hook failed", self.sysid)
        if self.recorder is not None:         # after the update: derived records see the state at arrival
            try:
                self.recorder(self.sysid, "in", frame.raw, msg, time.time())
            except Exception:
                log.exception("recorder failed on an incoming %s", msg.get_type())

    def expect(self, predicate: Callable[[Any], bool]) -> Waiter:
        """Start watching for a message before sending the request it answers."""
        return Waiter(self, predicate)

    def close(self) -> None:
        self._stop.set()
        try:
            self.receiver.remove(self.conn.port)
        except Exception:
            pass
        if self._own_receiver:
            self.receiver.close()
        try:
            self.conn.close()
        except Exception:
            pass


class Waiter:
    """Collects the first received message matching a predicate (register, send, then `wait`)."""

    def __init__(self, link: VehicleLink, predicate: Callable[[Any], bool]) -> None:
        self.link, self.predicate, self.msg = link, predicate, None
        with link.cond:
            link.listeners.append(self._listen)

    def _listen(self, msg) -> bool:
        if self.msg is None and self.predicate(msg):
            self.msg = msg
            return True
        return False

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
