"""LinkPoller's wait never asks the selector for more than the tick has left: epoll's and poll's selectors
round a timeout up to whole milliseconds, which made `swarm sim --speedup 1` overshoot its 4.17 ms ticks."""

from __future__ import annotations

import math
import selectors
import time

import pytest

from sitl_runner.link_poller import LinkPoller


class RecordingSelector(selectors.DefaultSelector):           # the real selector, its timeouts noted
    def __init__(self) -> None:
        super().__init__()
        self.timeouts: list[float] = []

    def select(self, timeout=None):
        self.timeouts.append(timeout)
        return super().select(timeout)


@pytest.mark.parametrize("timeout_s, waited_ms", [(0.00417, 4), (0.0029999, 2), (0.007, 7), (0.0006, 0), (0.0, 0)])
def test_the_selector_is_never_asked_to_wait_past_the_timeout(timeout_s: float, waited_ms: int) -> None:
    sel = RecordingSelector()
    poller = LinkPoller(sel)
    try:
        poller.start_tick(0.00417)
        t0 = time.perf_counter()
        poller.poll(timeout_s)
        took = time.perf_counter() - t0
        # what epoll waits for the timeout it is given: whole milliseconds, rounded up
        assert [math.ceil(t * 1e3) if t else 0 for t in sel.timeouts] == [waited_ms]
        if waited_ms == 0 and timeout_s > 0:
            assert took >= timeout_s                               # the sub-millisecond rest was slept
    finally:
        sel.close()


@pytest.mark.parametrize("timeout_s", [0.0005, 0.0025])
def test_what_is_waiting_is_read_in_a_short_wait_too(timeout_s: float) -> None:
    """At 5x a tick is 0.83 ms: every wait is under a millisecond, and must still read what has arrived."""
    import socket

    from autopilot.mavlink.links import UdpLink
    link = UdpLink("127.0.0.1", [])
    got: list[bytes] = []
    poller = LinkPoller()
    poller.add_udp(link, lambda data, source: got.append(data))
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        peer.sendto(b"hello", ("127.0.0.1", link.port))
        deadline = time.monotonic() + 5.0
        while not got and time.monotonic() < deadline:      # loopback delivers at once; allow for a loaded machine
            poller.start_tick(0.00083)
            poller.poll(timeout_s)
        assert got == [b"hello"]
    finally:
        peer.close()
        link.close()
        poller.selector.close()
