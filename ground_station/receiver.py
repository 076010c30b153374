"""`Receiver`: one thread that reads every vehicle link's socket, for the whole swarm.

Links register their socket; the thread waits on all of them at once (`selectors`, epoll on Linux), reads one
datagram (or one TCP read) from each socket that is ready, without blocking, and hands the bytes to the link,
stamped with the wall time they were read. A socket with more waiting is ready again at the next round (epoll is
level-triggered), so one busy link cannot starve the others, and no read is spent finding a socket empty: at 128
vehicles nearly every ready socket holds one datagram, and reading on until EAGAIN doubled the receive syscalls,
each one a release and re-take of the GIL.
Every `SILENCE_CHECK_S` it asks each link whether it has gone silent. `drain()` lets another thread (the
planner, just before a tick) read everything already waiting in the sockets itself, so it acts on the newest
telemetry rather than on what the thread last got to.

One thread for 128 links replaces a pymavlink thread per link (each polling `recv_match` every 0.1 s and
contending for the GIL): MAVProxy's and QGroundControl's thread-per-link designs top out at about 10 vehicles.
"""

from __future__ import annotations

import logging
import selectors
import socket
import threading
import time
from typing import Protocol

log = logging.getLogger("swarm.gcs")
SILENCE_CHECK_S = 0.2
DRAIN_WAIT_S = 0.0        # by default drain() skips the read while the receive thread is reading
UDP_MAX = 65535
DRAIN_ROUNDS_MAX = 8      # drain() reads rounds until the sockets are empty, at most this many (a flood cannot hold it)


class ReceivingLink(Protocol):
    def on_datagram(self, data: bytes, addr: object, wall_s: float) -> None: ...
    def on_stream(self, data: bytes, wall_s: float) -> None: ...
    def on_closed(self, reason: str) -> None: ...
    def check_silence(self, wall_s: float) -> None: ...


class Receiver:
    """The swarm's receive path (see the module docstring). Start it once; `close()` stops the thread."""

    def __init__(self, name: str = "gcs-receiver") -> None:
        self._sel = selectors.DefaultSelector()
        self._lock = threading.RLock()          # one reader at a time: the thread or a drain()
        self._links: dict[int, tuple[socket.socket, ReceivingLink, bool]] = {}
        self._stop = threading.Event()
        self._next_silence_check = 0.0
        # the newest sim time any of its links' telemetry has carried (s): each link raises it as it reads a frame,
        # under the read lock, so a station's clock is one attribute, not a max over 128 states every 2 ms
        self.newest_sim_s = 0.0
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    # ---- registration -----------------------------------------------------------------------
    def add(self, sock: socket.socket, link: ReceivingLink) -> None:
        is_udp = sock.type == socket.SOCK_DGRAM
        sock.setblocking(False)
        with self._lock:
            self._links[sock.fileno()] = (sock, link, is_udp)
            self._sel.register(sock, selectors.EVENT_READ, link)

    def remove(self, sock: socket.socket) -> None:
        with self._lock:
            for fd, (s, _, _) in list(self._links.items()):    # by object: a closed socket has no fileno
                if s is sock:
                    del self._links[fd]
            try:
                self._sel.unregister(sock)
            except (KeyError, ValueError, OSError):
                pass

    # ---- reading ----------------------------------------------------------------------------
    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                events = self._sel.select(SILENCE_CHECK_S / 2) if self._links else None
            except (OSError, ValueError):        # a socket closed under select: the next round goes on
                events = []
            if events is None:
                self._stop.wait(0.01)
                events = []
            with self._lock:
                self._read(events)
                now = time.monotonic()
                if now >= self._next_silence_check:
                    self._next_silence_check = now + SILENCE_CHECK_S
                    for _, link, _ in list(self._links.values()):
                        try:
                            link.check_silence(now)
                        except Exception:
                            log.exception("link silence check failed")

    def drain(self, wait_s: float = DRAIN_WAIT_S) -> bool:
        """Read everything already waiting in every socket, in the calling thread. If the receive thread is reading
        right now, wait at most `wait_s` for it (it is taking in the same frames) and return False rather than
        queue behind it: a lock is not fair, and under a flood the thread could hold it round after round."""
        got = self._lock.acquire(timeout=wait_s) if wait_s > 0 else self._lock.acquire(blocking=False)
        if not got:
            return False
        try:
            for _ in range(DRAIN_ROUNDS_MAX):
                try:
                    events = self._sel.select(0)
                except (OSError, ValueError):
                    return False
                if not events:
                    break
                self._read(events)
            return True
        finally:
            self._lock.release()

    def _read(self, events: list) -> None:
        for key, _ in events:
            entry = self._links.get(key.fd)
            if entry is None:
                continue
            sock, link, is_udp = entry
            try:
                if is_udp:
                    self._read_udp(sock, link)
                else:
                    self._read_tcp(sock, link)
            except Exception:
                log.exception("receiving on a vehicle link failed")

    def _read_udp(self, sock: socket.socket, link: ReceivingLink) -> None:
        try:
            data, addr = sock.recvfrom(UDP_MAX)
        except OSError:     # nothing waiting, or an earlier send's ICMP port unreachable (nobody listening yet)
            return
        link.on_datagram(data, addr, time.monotonic())

    def _read_tcp(self, sock: socket.socket, link: ReceivingLink) -> None:
        try:
            data = sock.recv(UDP_MAX)
        except (BlockingIOError, InterruptedError):
            return
        except (ConnectionResetError, BrokenPipeError):
            self.remove(sock)
            link.on_closed("TCP connection reset by the vehicle")
            return
        except OSError:
            return
        if not data:
            self.remove(sock)
            link.on_closed("EOF on TCP socket: the vehicle closed the connection")
            return
        link.on_stream(data, time.monotonic())

    def close(self) -> None:
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        with self._lock:
            try:
                self._sel.close()
            except Exception:
                pass
