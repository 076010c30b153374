"""UDP datagrams sent from a background thread, so the sim loop does not pay for them.

On loopback a `sendto` that wakes a ground station costs 10-18 us inside the loop (the kernel delivers the
datagram and wakes the reader in the sender's system call), and a GCS asking every vehicle for two messages at
50 Hz makes that 50 calls per vehicle per sim second: the biggest single cost `swarm sim` has over its flight
core. Here the loop only queues them (`post`), and once a tick hands the batch (`kick`) to a thread that makes
the system calls on the machine's other core.

That thread runs one compiled function which never holds the GIL: it sends from a ring the loop fills (one
producer, one consumer: the loop writes only what the thread has finished with), in the order posted, and
counts failed sends per link. So the loop never waits for the GIL either. While batches come less than
NAP_GAP_MAX_NS apart (a swarm at speedup 0 hands one over every few hundred microseconds) the thread naps
between them, NAP_NS at a time, for up to twice the last gap, so the loop only writes a counter: waking a
thread blocked on an eventfd cost the loop 10-18 us per `eventfd_write` on this project's 2-vCPU VM, more than
the batch's own bookkeeping. Otherwise (a paced sim: one batch a tick, 4 ms apart at 1x; paused) it blocks on
the eventfd, as napping through every gap would cost a tenth of a core, and the loop writes the eventfd only
when the thread says it sleeps; a fence on each side (store, fence, load: the loop's count against the
thread's flag) makes sure one of them sees the other, so no batch waits for a wake-up.

Address rows: each link (a vehicle's UDP socket) holds the rows of the addresses it sends to now (`rows(peers,
link)`), at most ADDRESSES_PER_LINK of them (its push targets, `--out`s and heard senders; beyond that the rest
get nothing, logged once for that link), so one vehicle's peers never use up another's. A row the link no longer
needs is freed, but reused only once the thread has sent every entry that was queued when it was freed (`DONE`
has passed that mark): entries go out in order, so by then no entry still queued names the row, and the loop
never rewrites an address the thread may be reading. If every free row is still waiting for that, the loop hands
its queue over and waits for the thread (as it waits for ring space).

Linux only (eventfd; the sockaddr layout). Elsewhere `available()` is False and links send in the loop, as they
do when no sender is attached.
"""

from __future__ import annotations

import logging
import os
import socket
import struct
import sys
import threading
import time
from collections import deque

import numpy as np
from numba import njit, types
from numba.core.extending import intrinsic

log = logging.getLogger("swarm.links")
Address = tuple[str, int]

_read = types.ExternalFunction("read", types.intp(types.int32, types.voidptr, types.uintp))
_nanosleep = types.ExternalFunction("nanosleep", types.int32(types.voidptr, types.voidptr))
_clock_gettime = types.ExternalFunction("clock_gettime", types.int32(types.int32, types.voidptr))
CLOCK_MONOTONIC = 1
_sendto = types.ExternalFunction("sendto", types.intp(types.int32, types.voidptr, types.uintp, types.int32,
                                                      types.voidptr, types.uint32))
MSG_DONTWAIT = 0x40               # Linux: never block the thread on a full socket buffer (counted as an error)
SOCKADDR_IN_BYTES = 16
RING_BYTES = 1 << 21              # datagram bytes handed over and not yet sent, at most (the loop waits beyond)
RING_ENTRIES = 1 << 15            # datagrams (one per peer) handed over and not yet sent, at most
NAP_NS = 50_000                   # the thread's nap between looks for work while batches come close together
NAP_GAP_MAX_NS = 1_000_000        # batches further apart than this: block on the eventfd between them
ADDRESSES_PER_LINK = 64           # addresses one link sends to at once, at most (push targets + MAX_UDP_PEERS fit)
# ctrl slots: DONE, CONSUMED and SLEEPING are written by the thread only, POSTED by the loop only; WAKE is where
# the thread reads the eventfd counter
DONE, CONSUMED, WAKE, POSTED, SLEEPING = range(5)
# entry columns
FD, ADDR, START, LENGTH, LINK = range(5)


@intrinsic
def _fence(typingctx):
    """A sequentially consistent fence (mfence on x86): neither the compiler nor the CPU moves a load before a
    store that precedes it (x86 alone would), and loads after it read memory again."""
    def codegen(context, builder, signature, args):
        builder.fence("seq_cst")
        return context.get_dummy_value()
    return types.void(), codegen


@njit(cache=True)
def _publish(ctrl, posted):
    """The loop's side: entries up to `posted` are handed over; True if the thread sleeps (write the eventfd)."""
    ctrl[POSTED] = posted
    _fence()
    return ctrl[SLEEPING] != 0


@njit(cache=True)
def _now_ns(ts):
    _clock_gettime(CLOCK_MONOTONIC, ts.ctypes.data)
    return ts[0] * 1_000_000_000 + ts[1]


@njit(nogil=True, cache=True)
def _serve(efd, ctrl, entries, data, addrs, errors, ts):      # pragma: no cover - runs in the sender thread
    """Send posted entries in order until an entry with fd < 0. Out of work, nap (ts[0:2]: the nap's timespec)
    for up to twice the gap between the last two batches if that was under NAP_GAP_MAX_NS, else sleep on the
    eventfd."""
    n_entries, n_bytes = entries.shape[0], data.shape[0]
    clock = ts[4:]
    last_batch_ns = _now_ns(clock)
    window_ns = 0                 # how long to nap for the next batch
    idle_since_ns = -1            # out of work since (-1: working)
    while True:
        _fence()
        if ctrl[DONE] == ctrl[POSTED]:
            now = _now_ns(clock)
            if idle_since_ns < 0:
                idle_since_ns = now
            if now - idle_since_ns < window_ns:
                _nanosleep(ts.ctypes.data, ts[2:].ctypes.data)
                continue
            ctrl[SLEEPING] = 1
            _fence()
            if ctrl[DONE] == ctrl[POSTED]:       # the loop, after posting, sees the flag and writes the eventfd
                _read(efd, ctrl[WAKE:].ctypes.data, 8)      # (returns early on EINTR: looked at again)
            ctrl[SLEEPING] = 0
            continue
        if idle_since_ns >= 0:                   # a new batch: how far from the last one
            now = _now_ns(clock)
            gap_ns = now - last_batch_ns
            last_batch_ns, idle_since_ns = now, -1
            window_ns = 2 * gap_ns if gap_ns <= NAP_GAP_MAX_NS else 0
        e = ctrl[DONE] % n_entries
        fd = entries[e, FD]
        if fd < 0:
            ctrl[DONE] += 1
            return
        start, length = entries[e, START], entries[e, LENGTH]
        offset = start % n_bytes
        if _sendto(fd, data[offset:].ctypes.data, length, MSG_DONTWAIT,
                   addrs[entries[e, ADDR] * SOCKADDR_IN_BYTES:].ctypes.data, SOCKADDR_IN_BYTES) < 0:
            errors[entries[e, LINK]] += 1
        ctrl[CONSUMED] = start + length
        ctrl[DONE] += 1


def available() -> bool:
    return sys.platform.startswith("linux") and hasattr(os, "eventfd")


class UdpSender:
    """One background sender for many UDP sockets: `post` queues a datagram, `kick` hands the queue over,
    `drain` waits until all of it is sent, `close` drains and stops the thread. With `batching` off (the
    default) each post is handed over at once; the sim loop turns it on while it runs and kicks once a tick.
    Thread-safe (one lock), though the loop is its only user while it runs."""

    def __init__(self, max_links: int = 4096, max_addresses: int | None = None, ring_bytes: int = RING_BYTES,
                 ring_entries: int = RING_ENTRIES, addresses_per_link: int = ADDRESSES_PER_LINK) -> None:
        """`max_addresses` (rows of the address table): by default `addresses_per_link` for each link, so every
        link can hold its most at once."""
        if not available():
            raise RuntimeError("UdpSender needs Linux (eventfd)")
        if max_addresses is None:
            max_addresses = max_links * addresses_per_link
        self._lock = threading.Lock()
        self._efd = os.eventfd(0)
        self._ctrl = np.zeros(5, dtype=np.int64)       # DONE, CONSUMED, WAKE, POSTED, SLEEPING
        self._ts = np.array([0, NAP_NS, 0, 0, 0, 0], dtype=np.int64)    # the nap, the nap left, the clock
        self._entries = np.zeros((ring_entries, 5), dtype=np.int64)
        self._data = np.zeros(ring_bytes, dtype=np.uint8)
        self.max_datagram = ring_bytes // 4
        self._addrs = np.zeros(max_addresses * SOCKADDR_IN_BYTES, dtype=np.uint8)
        for ring in (self._entries, self._data, self._addrs):   # written now, so resident from the start: the
            ring.fill(0)          # kernel maps zeroed pages at their first write, which made RSS creep up as the
        # rings filled for the first time (3.3 MB over the first minutes of a sim, issue 29 item 10)
        self.errors = np.zeros(max_links, dtype=np.int64)     # failed sends per link id
        self.addresses_per_link = addresses_per_link
        self._held: dict[int | None, dict[Address, int]] = {}   # per link (None: rows() without one): addr -> row
        self._never_used = 0             # rows from here up were never handed out
        self._free: list[int] = []       # rows freed that no queued entry refers to any more
        self._freed: deque[tuple[int, int]] = deque()   # (entry count the thread must reach, row): freed, in use
        self._names: list[str] = []
        self._full_logged: set[int | None] = set()
        self._links = 0
        self._pending_rows: list[tuple[int, int, int, int, int]] = []
        self._pending_data: list[bytes] = []
        self._posted = 0                  # entries handed to the thread
        self._written = 0                 # ring bytes used (monotonic, with the padding at wraps)
        self._pending_bytes = 0
        self.batching = False
        self._thread = threading.Thread(target=_serve, name="udp-sender", daemon=True,
                                        args=(self._efd, self._ctrl, self._entries, self._data, self._addrs,
                                              self.errors, self._ts))
        _publish(np.zeros(5, dtype=np.int64), 0)     # compiled (or loaded from cache) now, not at the first kick
        self._thread.start()

    def new_link(self, name: str = "") -> int:
        """An id whose failed sends are counted in errors[id]; `name` (e.g. "udp 14550") is what log lines call it."""
        with self._lock:
            if self._links >= len(self.errors):
                raise RuntimeError(f"UdpSender: more than {len(self.errors)} links")
            self._links += 1
            self._names.append(name or f"link {self._links - 1}")
            return self._links - 1

    def rows(self, peers: list[Address], link: int | None = None) -> tuple[list[int], int]:
        """The address rows to `post` to for `peers`, and how many of them cannot be sent to (a name that does
        not resolve to IPv4, a port out of range, more than addresses_per_link of them), which the caller counts
        as a failed send each time. For a `link`, `peers` is every address it sends to from now on: the rows of
        the addresses it held and no longer lists are freed (the rows it is given stay valid until its next
        call). Without a link the rows are held for the sender's life."""
        rows = []
        with self._lock:
            held = self._held.setdefault(link, {})
            if link is not None and held:
                wanted = set(peers)
                for addr in [a for a in held if a not in wanted]:
                    self._release(held.pop(addr))
            for peer in peers:
                row = held.get(peer)
                if row is None:
                    row = self._add_address(link, peer, held)
                if row is not None:
                    rows.append(row)
        return rows, len(peers) - len(rows)

    def release(self, link: int) -> None:
        """Free every row `link` holds (the link is closing)."""
        self.rows([], link)

    @property
    def free_rows(self) -> int:
        """Rows not held by any link (some perhaps still named by queued entries)."""
        with self._lock:
            return len(self._free) + len(self._freed) + len(self._addrs) // SOCKADDR_IN_BYTES - self._never_used

    def _release(self, row: int) -> None:
        self._freed.append((self._posted + len(self._pending_rows), row))

    def _reclaim(self) -> None:
        done = int(self._ctrl[DONE])
        while self._freed and self._freed[0][0] <= done:
            self._free.append(self._freed.popleft()[1])

    def _take_row(self) -> int | None:
        self._reclaim()
        if not self._free and self._never_used < len(self._addrs) // SOCKADDR_IN_BYTES:
            self._never_used += 1
            return self._never_used - 1
        if not self._free and self._freed:       # all still named by queued entries: let the thread send them
            self._kick()
            mark = self._freed[0][0]
            while int(self._ctrl[DONE]) < mark:
                if not self._thread.is_alive():
                    raise RuntimeError("UdpSender: its thread has stopped")
                time.sleep(20e-6)
            self._reclaim()
        return self._free.pop() if self._free else None

    def _add_address(self, link: int | None, addr: Address, held: dict[Address, int]) -> int | None:
        try:
            host = socket.gethostbyname(addr[0])
            packed = struct.pack("=H", socket.AF_INET) + struct.pack("!H4s", addr[1], socket.inet_aton(host))
        except (OSError, OverflowError, struct.error, TypeError, IndexError):
            return None
        at_cap = len(held) >= self.addresses_per_link
        row = None if at_cap else self._take_row()
        if row is None:
            if link not in self._full_logged:
                self._full_logged.add(link)
                name = self._names[link] if link is not None else "UdpSender"
                why = (f"it sends to {len(held)} addresses already (the most)" if at_cap else
                       f"all {len(self._addrs) // SOCKADDR_IN_BYTES} address rows are in use")
                log.warning("%s: no telemetry to %s:%d: %s (logged once)", name, addr[0], addr[1], why)
            return None
        self._addrs[row * SOCKADDR_IN_BYTES:row * SOCKADDR_IN_BYTES + 8] = np.frombuffer(packed, np.uint8)
        held[addr] = row
        return row

    def post(self, link: int, fd: int, data: bytes, rows: list[int]) -> None:
        """Queue `data` from socket `fd` to the addresses of `rows` (from `rows()`)."""
        length = len(data)
        if length > self.max_datagram:
            raise ValueError(f"UdpSender: a {length}-byte datagram is longer than its ring takes "
                             f"({self.max_datagram} bytes)")
        if not rows:
            return
        with self._lock:
            ring = len(self._data)
            start = self._written + self._pending_bytes
            if start % ring + length > ring:                  # no datagram wraps: skip to the ring's start
                pad = ring - start % ring
                self._pending_data.append(bytes(pad))
                self._pending_bytes += pad
                start += pad
            self._pending_data.append(data)
            self._pending_bytes += length
            pending = self._pending_rows
            for row in rows:
                pending.append((fd, row, start, length, link))
            if (not self.batching or self._pending_bytes > ring // 4
                    or len(pending) > len(self._entries) // 4):              # a batch never outgrows the ring
                self._kick()

    def kick(self) -> None:
        """Hand what was posted to the thread."""
        if self._pending_rows:
            with self._lock:
                self._kick()

    def _kick(self) -> None:
        rows = self._pending_rows         # every queued byte belongs to one of these (post queues none otherwise)
        n, nbytes = len(rows), self._pending_bytes
        if not n:
            return
        ring, ring_entries = len(self._data), len(self._entries)
        while True:                       # the ring is free up to the end of the last datagram the thread sent
            if (self._posted + n - int(self._ctrl[DONE]) <= ring_entries
                    and self._written + nbytes - int(self._ctrl[CONSUMED]) <= ring):
                break
            if not self._thread.is_alive():
                raise RuntimeError("UdpSender: its thread has stopped")
            time.sleep(50e-6)                                  # the thread is behind: let it catch up
        blob = np.frombuffer(b"".join(self._pending_data), dtype=np.uint8)
        first = self._written % ring
        if first + nbytes <= ring:
            self._data[first:first + nbytes] = blob
        else:                                                  # only padding reaches past the end
            self._data[first:] = blob[:ring - first]
            self._data[:nbytes - (ring - first)] = blob[ring - first:]
        e0 = self._posted % ring_entries
        block = np.array(rows, dtype=np.int64)
        end = min(n, ring_entries - e0)
        self._entries[e0:e0 + end] = block[:end]
        self._entries[:n - end] = block[end:]
        self._written += nbytes
        self._posted += n
        self._pending_rows, self._pending_data, self._pending_bytes = [], [], 0
        if _publish(self._ctrl, self._posted):
            os.eventfd_write(self._efd, 1)

    @property
    def sleeping(self) -> bool:
        """The thread is blocked on the eventfd, not napping between batches."""
        return bool(self._ctrl[SLEEPING])

    def drain(self, timeout_s: float = 5.0) -> bool:
        """Kick, then wait until everything posted is sent (False if that takes longer than timeout_s)."""
        self.kick()
        deadline = time.monotonic() + timeout_s
        while int(self._ctrl[DONE]) < self._posted:
            if time.monotonic() > deadline or not self._thread.is_alive():
                return False
            time.sleep(20e-6)
        return True

    def close(self) -> None:
        """Send what is queued and stop the thread (the sender is not to be used after)."""
        if self._thread.is_alive():
            self.drain()
            with self._lock:
                self._pending_rows.append((-1, 0, self._written, 0, 0))     # the thread returns at this entry
                self._kick()
            self._thread.join(5.0)
        if not self._thread.is_alive() and self._efd >= 0:
            os.close(self._efd)
            self._efd = -1


__all__ = ["UdpSender", "available"]
