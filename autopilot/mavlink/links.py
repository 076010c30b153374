"""Sockets a vehicle endpoint talks through: one UDP socket (push target + every sender) and a TCP
server with any number of clients (up to a cap). Non-blocking; the runner polls them with one selector
and lets each socket read only within its receive budget (`RxBudget`) per tick, so no peer can stall the
loop (sitl_runner.link_poller).

Who keeps a place when peers crowd in (what ArduPilot does and what this does: docs/architecture.md, "Links and
peers"): each `on_data` call returns what the bytes held (`RX_NOTHING`, `RX_MAVLINK`: a well-formed message that
passed signing, `RX_GCS`: among them a HEARTBEAT from MAV_GCS_SYSID; VehicleEndpoint.handle_bytes does). A UDP
sender that heartbeats as the GCS keeps its place (up to MAX_GCS_PEERS of them) until it falls silent; the others
give way to newcomers, those that never sent valid MAVLink first. A TCP client that sent no valid MAVLink for
TCP_IDLE_S (a GCS: UDP_PEER_TIMEOUT_S) is closed when the cap is reached and another connects."""

from __future__ import annotations

import errno
import itertools
import logging
import math
import socket
import struct
import sys
import time
from collections import Counter
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from autopilot.mavlink.udp_sender import UdpSender

log = logging.getLogger("swarm.links")
Address = tuple[str, int]
MAX_UDP_PEERS = 16          # senders remembered per vehicle beyond the push targets (least recently heard go first)
MAX_GCS_PEERS = 4           # of those, how many that heartbeat as MAV_GCS_SYSID are never displaced by newcomers
UDP_PEER_TIMEOUT_S = 5.0    # wall seconds: a sender silent this long gets no more telemetry (as FS_GCS_TIMEOUT)
UDP_MAX_DATAGRAM = 2048     # bytes read of one datagram (one is parsed in one go); longer ones are cut and counted
TCP_OUT_LIMIT = 256 * 1024  # bytes queued per TCP client before whole frames are dropped (a client not reading)
TCP_MAX_CLIENTS = 8         # per TCP port by default (ArduPilot SITL and MAVProxy's tcpin serve one)
TCP_IDLE_S = 3.0            # wall s without valid MAVLink after which a client gives way to a new one at the cap
TCP_BACKLOG = 16            # connections the kernel holds for accept()
ACCEPTS_PER_POLL = 16       # accept() calls per poll, so a connection storm cannot hog the loop either
ACCEPT_RETRY_S = 1.0        # after accept() fails for lack of resources (EMFILE...), wait this long before retrying
RX_LINK_S = 0.001           # receive time per socket per tick (ArduPilot: GCS_MAVLINK::update_receive(1000 us))
RX_LINK_BYTES = 8192        # receive bytes per socket per tick (ArduPilot SITL reads <= 10000 per port per tick)
RX_CHUNK_BYTES = 512        # TCP bytes per recv(): the budget is checked between chunks
# Linux tells, on each recvmsg, how many datagrams the kernel has dropped for lack of socket buffer
SO_RXQ_OVFL: int | None = getattr(socket, "SO_RXQ_OVFL", 40 if sys.platform.startswith("linux") else None)
_OVFL_SPACE = socket.CMSG_SPACE(4)
# accept() errors that concern one connection only (the next may succeed), as the Linux accept(2) page lists them
RX_NOTHING, RX_MAVLINK, RX_GCS = 0, 1, 2      # what on_data found in bytes: see the module's docstring
OnData = Callable[[bytes, str], object]      # returns one of RX_* (anything else counts as RX_NOTHING)
_TRANSIENT_ACCEPT = {getattr(errno, name) for name in ("ECONNABORTED", "EPROTO", "EPERM", "ETIMEDOUT", "ENETDOWN",
                     "ENETUNREACH", "EHOSTUNREACH", "EHOSTDOWN", "ENONET", "EOPNOTSUPP", "ENOPROTOOPT")
                     if hasattr(errno, name)}


class RxBudget:
    """What one socket (or, as `parent`, all of them) may still read this tick, in seconds and bytes.

    `refill()` at each tick adds one tick's allowance, up to one tick's worth; a read that overshoots (one
    datagram or chunk is handled whole) leaves a debt paid back on later ticks, so a flooding socket's
    average stays within its share. `stop_at` (time.perf_counter) is when the caller wants the read to stop."""

    __slots__ = ("per_tick_s", "per_tick_bytes", "s", "bytes", "parent", "stop_at")

    def __init__(self, per_tick_s: float = RX_LINK_S, per_tick_bytes: float = RX_LINK_BYTES,
                 parent: RxBudget | None = None) -> None:
        self.per_tick_s, self.per_tick_bytes = per_tick_s, per_tick_bytes
        self.s, self.bytes = per_tick_s, per_tick_bytes
        self.parent = parent
        self.stop_at = math.inf

    def refill(self) -> None:
        self.s = min(self.s + self.per_tick_s, self.per_tick_s)
        self.bytes = min(self.bytes + self.per_tick_bytes, self.per_tick_bytes)

    @property
    def exhausted(self) -> bool:
        """Its own allowance is used up until a later refill (the parent's and `stop_at` aside)."""
        return self.s <= 0 or self.bytes <= 0

    def left(self) -> bool:
        """May the socket read once more now?"""
        if self.s <= 0 or self.bytes <= 0 or time.perf_counter() >= self.stop_at:
            return False
        return self.parent is None or self.parent.left()

    def max_bytes(self) -> int:
        n = self.bytes if self.parent is None else min(self.bytes, self.parent.bytes)
        return max(1, int(min(n, 1 << 30)))

    def spend(self, seconds: float, nbytes: int) -> None:
        self.s -= seconds
        self.bytes -= nbytes
        if self.parent is not None:
            self.parent.spend(seconds, nbytes)


def _once(seen: set, key: object, msg: str, *args: object) -> None:
    """Log a warning the first time `key` is seen (a peer can repeat an error thousands of times a second)."""
    if key not in seen:
        seen.add(key)
        log.warning(msg, *args)


class UdpLink:
    """UDP socket bound to an ephemeral (or given) port. Sends every frame to the push targets and to every
    address that has sent us something within the last `peer_timeout_s` wall seconds (replies go to the
    sender); at most MAX_UDP_PEERS such senders are kept, so a one-off packet, or a flood from many source
    ports, cannot make the vehicle send to it for ever. A newcomer always gets a place; the one it takes is the
    least recently heard of those that never sent valid MAVLink, else of the others, never one of the (at most
    MAX_GCS_PEERS) senders whose HEARTBEATs came from MAV_GCS_SYSID: those keep theirs until they fall silent."""

    def __init__(self, bind_host: str, push_targets: list[Address], bind_port: int = 0,
                 peer_timeout_s: float = UDP_PEER_TIMEOUT_S) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if bind_port:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        # a free port (0) without SO_REUSEADDR: on Linux a port-0 bind with it may be handed a port another
        # SO_REUSEADDR socket holds, and two sockets on one UDP port split its datagrams
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((bind_host, bind_port))
        self.sock.setblocking(False)
        if SO_RXQ_OVFL is not None:                  # elsewhere kernel drops go uncounted
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
            except OSError:
                pass
        self.port: int = self.sock.getsockname()[1]
        self.push_targets: list[Address] = list(dict.fromkeys(push_targets))
        self.peer_timeout_s = peer_timeout_s
        self.heard: dict[Address, float] = {}        # sender -> monotonic time last heard
        self.valid: set[Address] = set()             # senders in `heard` that sent valid MAVLink
        self.gcs: set[Address] = set()               # senders in `heard` that heartbeat as MAV_GCS_SYSID
        self.evicted = 0                             # senders forgotten for a newcomer (the table was full)
        self.peers: list[Address] = list(self.push_targets)
        self._send_errors = 0
        self.sender: UdpSender | None = None         # while set, datagrams are queued to its thread instead
        self._sender_link = 0
        self._sender_rows: list[int] = []            # the sender's address rows for self.peers
        self._rows_stale = False                     # self.peers changed since: ask the sender at the next send
        self._unusable_peers = 0                     # peers it cannot send to: a failed send each time
        self.oversize_datagrams = 0                  # cut at UDP_MAX_DATAGRAM bytes
        self.kernel_drops = 0                        # datagrams the kernel dropped: the socket buffer was full
        self.on_overflow: Callable[[int], None] | None = None   # told how many more the kernel dropped
        self._next_expiry = math.inf                 # monotonic time the oldest sender falls silent
        self._logged: set = set()

    def _heard_from(self, addr: Address) -> None:
        if addr in self.push_targets:
            return
        now = time.monotonic()
        known = addr in self.heard
        self.heard[addr] = now
        if known:
            return
        if len(self.heard) > MAX_UDP_PEERS:
            self._evict(addr)
        self._next_expiry = min(self._next_expiry, now + self.peer_timeout_s)
        self._set_peers(self.push_targets + list(self.heard))

    def _evict(self, newcomer: Address) -> None:
        """Forget one sender for `newcomer`: of the others not heartbeating as the GCS, one that never sent valid
        MAVLink if there is one, the least recently heard first."""
        heard, valid = self.heard, self.valid
        victim = min((a for a in heard if a not in self.gcs and a != newcomer),
                     key=lambda a: (a in valid, heard[a]), default=None)
        if victim is None:                            # (MAX_GCS_PEERS < MAX_UDP_PEERS: never so)
            return
        del heard[victim]
        valid.discard(victim)
        self.evicted += 1
        _once(self._logged, "evict", "udp %d: %d senders heard (MAX_UDP_PEERS): each new one takes the place of the "
              "least recently heard that is not a ground station (MAV_GCS_SYSID heartbeats), first %s:%d (logged "
              "once)", self.port, MAX_UDP_PEERS, *victim)

    def _rate(self, addr: Address, heard: object) -> None:
        """What `addr`'s datagram held (RX_*, from on_data)."""
        if heard == RX_MAVLINK or heard == RX_GCS:
            if addr in self.heard:
                self.valid.add(addr)
                if heard == RX_GCS and addr not in self.gcs and len(self.gcs) < MAX_GCS_PEERS:
                    self.gcs.add(addr)

    def _set_peers(self, peers: list[Address]) -> None:
        self.peers = peers
        self._rows_stale = self.sender is not None

    def _expire(self, now: float) -> None:
        """Forget senders silent for peer_timeout_s (the push targets stay)."""
        silent = [a for a, t in self.heard.items() if now - t >= self.peer_timeout_s]
        for addr in silent:
            del self.heard[addr]
            self.valid.discard(addr)
            self.gcs.discard(addr)
            log.info("udp %d: %s:%d silent for %.0f s: no more telemetry to it", self.port, *addr,
                     self.peer_timeout_s)
        if silent:
            self._set_peers(self.push_targets + list(self.heard))
        self._next_expiry = min(self.heard.values(), default=math.inf) + self.peer_timeout_s

    def fileno(self) -> int:
        return self.sock.fileno()

    @property
    def send_errors(self) -> int:
        """Sends that failed (in this thread or in an attached sender's)."""
        return self._send_errors + (int(self.sender.errors[self._sender_link]) if self.sender is not None else 0)

    def attach(self, sender: UdpSender) -> None:
        """Queue every datagram to `sender`'s thread from now on (for the rest of this link's life, so none
        overtakes another)."""
        if self.sender is not None:
            raise RuntimeError("this link already has a sender")
        self._sender_link = sender.new_link(f"udp {self.port}")
        self.sender = sender
        self._fd = self.sock.fileno()
        self._set_peers(self.peers)

    def send(self, frame: bytes) -> None:
        now = time.monotonic()
        if now >= self._next_expiry:
            self._expire(now)
        if self.sender is not None:
            if self._rows_stale:                     # rows of the peers gone are freed, new ones found
                self._rows_stale = False
                self._sender_rows, self._unusable_peers = self.sender.rows(self.peers, self._sender_link)
            self.sender.post(self._sender_link, self._fd, frame, self._sender_rows)
            self._send_errors += self._unusable_peers
            return
        for peer in self.peers:
            try:
                self.sock.sendto(frame, peer)
            except OSError:
                self._send_errors += 1   # e.g. ECONNREFUSED from an ICMP port-unreachable: nobody listening yet

    def receive(self, on_data: OnData, budget: RxBudget | None = None) -> int:
        """Hand waiting datagrams to `on_data` while `budget` lasts (default: one socket's share of a tick).
        Returns the bytes read."""
        budget = budget if budget is not None else RxBudget()
        n = 0
        while budget.left():
            t0 = time.perf_counter()
            try:
                data, anc, flags, addr = self.sock.recvmsg(UDP_MAX_DATAGRAM, _OVFL_SPACE)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue
                _once(self._logged, exc.errno, "udp %d: receive error: %s", self.port, exc)
                break
            if anc:
                self._kernel_dropped(anc)
            if flags & socket.MSG_TRUNC:
                self.oversize_datagrams += 1       # what follows the cut is lost (a frame cut: "truncated")
                _once(self._logged, "trunc", "udp %d: datagram from %s:%d longer than %d bytes: cut (logged once)",
                      self.port, *addr, UDP_MAX_DATAGRAM)
            n += len(data)
            self._heard_from(addr)                  # first, so replies to this datagram reach a newcomer
            self._rate(addr, on_data(data, f"udp:{addr[0]}:{addr[1]}"))
            budget.spend(time.perf_counter() - t0, len(data))
        return n

    def _kernel_dropped(self, anc: list[tuple[int, int, bytes]]) -> None:
        for level, kind, value in anc:
            if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(value) >= 4:
                total = struct.unpack("=I", value[:4])[0]
                if total > self.kernel_drops:
                    new, self.kernel_drops = total - self.kernel_drops, total
                    _once(self._logged, "ovfl", "udp %d: more arriving than its receive budget takes: the kernel "
                          "dropped datagrams (counted in SYS_STATUS.errors_comm; logged once)", self.port)
                    if self.on_overflow is not None:
                        self.on_overflow(new)

    def close(self) -> None:
        if self.sender is not None:
            self.sender.release(self._sender_link)
        self.sock.close()


class TcpServerLink:
    """A TCP server (like ArduPilot SITL's SERIAL0 on 5760+10 i); each client gets every frame.

    At most `max_clients` clients at once. At the cap a new connection takes the place of the client that has
    gone longest without sending valid MAVLink if that is `idle_s` or more (UDP_PEER_TIMEOUT_S for a client
    that sent a HEARTBEAT from MAV_GCS_SYSID), so idle connections cannot keep a ground station out; otherwise
    it is closed at once (the peer reads EOF rather than waiting in the backlog). accept() errors never escape:
    a lack of descriptors or memory (EMFILE, ENFILE, ENOBUFS, ENOMEM) is logged once and accepting pauses
    ACCEPT_RETRY_S (`accept_paused_until`) while the clients already connected are served on.

    Writes never block the sim: what the kernel does not take at once waits in a per-client buffer, and a
    client that stops reading loses whole frames (counted in `dropped_frames`), never half of one, so its
    stream stays parseable."""

    def __init__(self, bind_host: str, port: int, max_clients: int = TCP_MAX_CLIENTS, idle_s: float = TCP_IDLE_S,
                 gcs_idle_s: float = UDP_PEER_TIMEOUT_S) -> None:
        if max_clients < 1:
            raise ValueError(f"TCP max clients must be >= 1, got {max_clients}")
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind((bind_host, port))
        self.server.listen(TCP_BACKLOG)
        self.server.setblocking(False)
        self.max_clients = max_clients
        self.clients: list[socket.socket] = []
        self.names: dict[socket.socket, str] = {}    # a unique source name per connection (fresh parser state)
        self.pending: dict[socket.socket, bytearray] = {}
        self.idle_s, self.gcs_idle_s = idle_s, gcs_idle_s
        self.last_valid: dict[socket.socket, float] = {}   # monotonic time of its last valid MAVLink (or accept)
        self.gcs_clients: set[socket.socket] = set()       # sent a HEARTBEAT from MAV_GCS_SYSID
        self.evicted = 0                             # idle clients closed to make room for a new connection
        self.dropped_frames = 0
        self.refused = 0                             # connections closed at once: over max_clients
        self.accept_errors: Counter[str] = Counter()  # by errno name
        self.accept_paused_until = 0.0               # monotonic time
        self._ids = itertools.count(1)
        self._logged: set = set()
        self.port = self.server.getsockname()[1]
        self.on_accept: Callable[[socket.socket], None] | None = None   # e.g. register with a selector
        self.on_close: Callable[[socket.socket], None] | None = None

    def sockets(self) -> list[socket.socket]:
        return [self.server, *self.clients]

    def send(self, frame: bytes) -> None:
        if not self.clients:
            return
        for client in list(self.clients):
            buf = self.pending[client]
            if buf:
                if len(buf) + len(frame) > TCP_OUT_LIMIT:
                    self.dropped_frames += 1      # a slow client loses frames rather than stalling the sim
                else:
                    buf += frame
                self._flush(client)
                continue
            try:
                n = client.send(frame)
            except (BlockingIOError, InterruptedError):
                n = 0
            except OSError:
                self._drop(client)
                continue
            if n < len(frame):
                buf += frame[n:]

    def _flush(self, client: socket.socket) -> None:
        buf = self.pending[client]
        try:
            n = client.send(buf)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop(client)
            return
        del buf[:n]

    def _forget(self, client: socket.socket) -> None:
        self.clients.remove(client)
        self.names.pop(client, None)
        self.pending.pop(client, None)
        self.last_valid.pop(client, None)
        self.gcs_clients.discard(client)

    def _drop(self, client: socket.socket) -> None:
        if client in self.clients:
            self._forget(client)
            if self.on_close is not None:
                self.on_close(client)
        client.close()

    def accept(self) -> int:
        """Take the connections waiting (at most ACCEPTS_PER_POLL); returns how many became clients."""
        accepted = 0
        for _ in range(ACCEPTS_PER_POLL):
            try:
                client, addr = self.server.accept()
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                name = errno.errorcode.get(exc.errno or 0, str(exc.errno))
                self.accept_errors[name] += 1
                if exc.errno in _TRANSIENT_ACCEPT:    # that one connection failed; the next may not
                    _once(self._logged, name, "tcp %d: accept failed: %s (logged once)", self.port, exc)
                    continue
                self.accept_paused_until = time.monotonic() + ACCEPT_RETRY_S
                _once(self._logged, name, "tcp %d: accept failed: %s; serving the %d connected clients, retrying "
                      "every %.0f s (logged once)", self.port, exc, len(self.clients), ACCEPT_RETRY_S)
                break
            if len(self.clients) >= self.max_clients and not self._make_room(addr):
                self.refused += 1
                _once(self._logged, "cap", "tcp %d: %d clients connected (the cap, --tcp-max-clients): closing "
                      "further connections, first from %s:%d (logged once)", self.port, self.max_clients, *addr[:2])
                client.close()
                continue
            try:
                client.setblocking(False)
                client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except OSError:                           # reset before we got to it
                client.close()
                continue
            self.clients.append(client)
            self.names[client] = f"tcp:{self.port}:{next(self._ids)}"
            self.pending[client] = bytearray()
            self.last_valid[client] = time.monotonic()
            if self.on_accept is not None:
                try:
                    self.on_accept(client)
                except OSError as exc:                # e.g. the selector cannot watch one more socket
                    _once(self._logged, "watch", "tcp %d: cannot serve a new client: %s (logged once)", self.port, exc)
                    self._forget(client)
                    client.close()
                    continue
            accepted += 1
        return accepted

    def _make_room(self, addr: tuple) -> bool:
        """At the cap: close the client longest without valid MAVLink if it has been idle long enough."""
        now = time.monotonic()
        last = self.last_valid
        idlest = min(self.clients, key=lambda c: last.get(c, 0.0))
        idle = now - last.get(idlest, 0.0)
        if idle < (self.gcs_idle_s if idlest in self.gcs_clients else self.idle_s):
            return False
        self.evicted += 1
        _once(self._logged, "idle", "tcp %d: %d clients connected (the cap): one that sent no valid MAVLink for %.0f s "
              "closed for a new connection from %s:%d; so are others idle %.0f s or more (logged once)", self.port,
              self.max_clients, idle, *addr[:2], self.idle_s)
        self._drop(idlest)
        return True

    def read(self, client: socket.socket, on_data: OnData, budget: RxBudget | None = None) -> int:
        """Hand what one client sent to `on_data`, RX_CHUNK_BYTES at a time while `budget` lasts (default: one
        socket's share of a tick); what is left waits in the kernel, so a flooding client is slowed by TCP
        itself. Returns the bytes read."""
        budget = budget if budget is not None else RxBudget()
        name = self.names.get(client)
        n = 0
        while name is not None and budget.left():
            t0 = time.perf_counter()
            want = min(RX_CHUNK_BYTES, budget.max_bytes())
            try:
                data = client.recv(want)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._drop(client)
                break
            if not data:
                self._drop(client)
                break
            n += len(data)
            heard = on_data(data, name)
            if heard == RX_MAVLINK or heard == RX_GCS:
                self.last_valid[client] = time.monotonic()
                if heard == RX_GCS:
                    self.gcs_clients.add(client)
            budget.spend(time.perf_counter() - t0, len(data))
            if len(data) < want:                      # the kernel had no more
                break
        return n

    def receive(self, on_data: OnData, budget: RxBudget | None = None) -> int:
        """Accept waiting connections and read every client, each within its own `budget`-sized share."""
        self.accept()
        n = 0
        for client in list(self.clients):
            share = RxBudget(budget.per_tick_s, budget.per_tick_bytes) if budget is not None else None
            n += self.read(client, on_data, share)
        return n

    def close(self) -> None:
        for client in list(self.clients):
            self._drop(client)
        self.server.close()
