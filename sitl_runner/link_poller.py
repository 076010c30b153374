"""`LinkPoller`: how the `swarm sim` loop reads every vehicle's sockets between two physics ticks.

The loop waits on the sockets until a tick's deadline (`poll(timeout)`), reading whatever arrives, within a
receive budget per tick as ArduPilot's GCS_MAVLINK::update_receive(max_time_us) has per channel:
- each socket (a vehicle's UDP socket, each TCP client) reads at most RX_LINK_BYTES and RX_SHARE of the tick
  period per tick (at most RX_LINK_S, at least RX_LINK_MIN_S; at 1x that is 1 ms of 4.17), so a flooded link
  takes at most a quarter of the wall time at any speed-up; one that has used its share sits out of the wait
  until a later tick, its data left in the kernel (TCP slows the sender down; UDP drops what overflows the
  socket buffer, and the vehicle counts it), so a flood slows only its own link;
- all sockets together read at most RX_TICK_BYTES per tick, and once the loop is behind its deadline (a
  `poll(0)`; always so at speedup 0) for at most RX_LATE_SHARE of the tick period (at least RX_LATE_MIN_S). A
  late loop still gives most of a tick to its links: what they carry is the ground station's commands, and a
  sim that is behind already misses its schedule. (At RX_SHARE, a quarter of the tick, a 128-vehicle sim at 1x
  on 2 cores, late on most ticks, read its GUIDED setpoints 0.3 s late: vehicles answered their commands 0.76 s
  after they were sent instead of 0.44 s, beyond what the planner's guard allows for, and closed to 0.05-0.09 m.
  At 0.6: 0.46 s, and the same flight's closest approach was 0.59 m.)
- sockets that are ready at once share the time left in turn, the first of them rotating from tick to tick.
Anything else registered on the selector with a callable as its data (a wake-up socket, say) is called, unbudgeted.
"""

from __future__ import annotations

import math
import selectors
import socket
import time
from collections.abc import Callable

from autopilot.mavlink.links import RX_LINK_BYTES, RX_LINK_S, OnData, RxBudget, TcpServerLink, UdpLink

RX_SHARE = 0.25             # of the tick period: receive time per tick of one socket, and of all once the loop is late
RX_LINK_MIN_S = 0.0001      # the least per socket per tick (speedup 0 has no tick period)
RX_LATE_SHARE = 0.6         # of the tick period: receive time per tick of all sockets once the loop is late
RX_LATE_MIN_S = 0.0002      # the least for all sockets together per tick once the loop is late
RX_TICK_BYTES = 64 * 1024   # all sockets together per tick


def _accepts_last(reader: object) -> bool:
    return isinstance(reader, _Reader) and reader.budget is None      # a listening socket has no read budget


class _Reader:
    __slots__ = ("sock", "read", "budget")

    def __init__(self, sock: socket.socket, read: Callable[[RxBudget | None], object], budget: RxBudget | None):
        self.sock, self.read, self.budget = sock, read, budget


class LinkPoller:
    """Reads links' sockets registered on `selector` (its own if None) within per-socket and per-tick budgets."""

    def __init__(self, selector: selectors.BaseSelector | None = None, link_s: float = RX_LINK_S,
                 link_bytes: int = RX_LINK_BYTES, tick_bytes: int = RX_TICK_BYTES) -> None:
        self.selector = selector if selector is not None else selectors.DefaultSelector()
        self.max_link_s, self.link_bytes = link_s, link_bytes
        self.link_s = link_s                                # per socket per tick, for the current tick period
        self.total = RxBudget(math.inf, tick_bytes)
        self.late_s = RX_LATE_MIN_S
        self._period_s: float | None = None
        self._readers: dict[socket.socket, _Reader] = {}
        self._resting: set[socket.socket] = set()          # used their share: out of the wait until refilled
        self._paused: dict[socket.socket, float] = {}       # listening sockets not accepting until (monotonic)
        self._spent: set[_Reader] = set()                   # read this tick: refilled at the next
        self._turn = 0
        self.rested = 0                                     # times a socket used up its share (a flood's mark)
        self.found = False                                  # the last wait found a socket ready

    # ---- links ------------------------------------------------------------------------------
    def add_udp(self, link: UdpLink, on_data: OnData) -> None:
        self._add(link.sock, lambda budget: link.receive(on_data, budget), self._budget())

    def add_tcp(self, link: TcpServerLink, on_data: OnData,
                on_client: Callable[[socket.socket], None] | None = None) -> None:
        """The listening socket, and each client as it is accepted (with a budget of its own; `on_client` is
        called after)."""
        self._add(link.server, lambda _budget: self._accept(link), None)

        def accepted(client: socket.socket) -> None:
            self._add(client, lambda budget: link.read(client, on_data, budget), self._budget())
            if on_client is not None:
                on_client(client)
        link.on_accept = accepted
        link.on_close = self._remove

    def _budget(self) -> RxBudget:
        return RxBudget(self.link_s, self.link_bytes, parent=self.total)

    def _add(self, sock: socket.socket, read: Callable[[RxBudget | None], object], budget: RxBudget | None) -> None:
        reader = _Reader(sock, read, budget)
        self.selector.register(sock, selectors.EVENT_READ, reader)
        self._readers[sock] = reader

    def _remove(self, sock: socket.socket) -> None:
        reader = self._readers.pop(sock, None)
        if reader is None:
            return
        self._spent.discard(reader)
        if sock in self._resting:
            self._resting.discard(sock)
        elif self._paused.pop(sock, None) is None:
            self.selector.unregister(sock)

    def _accept(self, link: TcpServerLink) -> None:
        link.accept()
        if link.accept_paused_until > time.monotonic():   # out of descriptors or memory: do not spin on it
            self.selector.unregister(link.server)
            self._paused[link.server] = link.accept_paused_until

    # ---- the wait ---------------------------------------------------------------------------
    def start_tick(self, period_s: float) -> None:
        """A new tick of `period_s` wall seconds (0 at speedup 0): refill the budgets spent, bring back the
        sockets that rested or paused long enough."""
        if period_s != self._period_s:
            self._period_s = period_s
            self.late_s = max(RX_LATE_SHARE * period_s, RX_LATE_MIN_S)
            self.link_s = min(self.max_link_s, max(RX_SHARE * period_s, RX_LINK_MIN_S))
            for reader in self._readers.values():
                if reader.budget is not None:
                    reader.budget.per_tick_s = self.link_s
        self.total.refill()
        for reader in self._spent:
            if reader.budget is not None:
                reader.budget.refill()
        self._spent.clear()
        for sock in list(self._resting):
            reader = self._readers[sock]
            if reader.budget is not None and reader.budget.exhausted:
                self._spent.add(reader)                     # still in debt: refilled again next tick
            else:
                self._resting.discard(sock)
                self.selector.register(sock, selectors.EVENT_READ, reader)
        if self._paused:
            now = time.monotonic()
            for sock in [s for s, until in self._paused.items() if now >= until]:
                del self._paused[sock]
                self.selector.register(sock, selectors.EVENT_READ, self._readers[sock])
        self._turn += 1

    def _select(self, timeout_s: float) -> list:
        """`selector.select` that never waits past `timeout_s`: epoll's and poll's selectors round a timeout up to
        whole milliseconds, which at 1x (4.17 ms ticks) made each wait overshoot the tick's deadline by 0.5 ms
        on average and turned the slower ticks into deadline misses. Whole milliseconds go to the selector; under
        one millisecond, what is ready is taken at once, and if nothing is, the rest is slept (to the
        microsecond; what arrives meanwhile is read at the next wait, a tick later at most)."""
        if timeout_s <= 0:
            return self.selector.select(0)
        whole_ms = math.floor(timeout_s * 1e3)
        if whole_ms >= 1:
            return self.selector.select(whole_ms * 1e-3 - 1e-7)     # rounded up, that is whole_ms again
        events = self.selector.select(0)
        if not events:
            time.sleep(timeout_s)
        return events

    def poll(self, timeout_s: float) -> None:
        """Wait up to `timeout_s` and read what is ready until then; `poll(0)` (the loop is late) reads for at
        most the late share of the tick."""
        now = time.perf_counter()
        if timeout_s > 0 and self.total.exhausted:
            time.sleep(timeout_s)                           # nothing more may be read this tick
            return
        stop_at = now + (timeout_s if timeout_s > 0 else self.late_s)
        events = self._select(timeout_s)
        self.found = bool(events)
        if not events:
            return
        readers = [key.data for key, _ in events]
        k = self._turn % len(readers)
        readers = readers[k:] + readers[:k]
        if len(readers) > 1:        # listening sockets last: clients that left are dropped before new ones count
            readers.sort(key=_accepts_last)                 # (a stable sort: the turn order stays)
        self.total.stop_at = stop_at
        for i, reader in enumerate(readers):
            if not isinstance(reader, _Reader):
                reader()                                    # not a link: e.g. a wake-up socket
                continue
            now = time.perf_counter()
            if now >= stop_at:
                break
            if reader.sock not in self._readers or reader.sock in self._resting:
                continue                                    # closed or rested meanwhile
            budget = reader.budget
            if budget is None:                              # a listening socket
                reader.read(None)
                continue
            budget.stop_at = now + (stop_at - now) / (len(readers) - i)
            reader.read(budget)
            self._spent.add(reader)
            if budget.exhausted and reader.sock in self._readers:
                self.selector.unregister(reader.sock)
                self._resting.add(reader.sock)
                self.rested += 1
