"""LinkPoller's wait never asks the selector for more than the tick has left: epoll's and poll's selectors
round a timeout up to whole milliseconds, which made `swarm sim --speedup 1` overshoot its 4.17 ms ticks."""

from __future__ import annotations

import math
import selectors
import socket
import time

import pytest

from autopilot.mavlink.links import TcpServerLink, UdpLink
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


def test_a_client_that_left_is_dropped_before_a_new_one_counts_against_the_cap() -> None:
    """A client leaves and another connects between two polls, on a link at its cap of one: whatever the turn
    order of the ready sockets, the one that left is dropped first and the newcomer is served, not refused."""
    for turn in range(4):                         # the first ready socket rotates with the turn
        link = TcpServerLink("127.0.0.1", 0, max_clients=1)
        poller = LinkPoller()
        poller.add_tcp(link, lambda data, source: None)
        for _ in range(turn):
            poller.start_tick(0.00417)
        first = socket.create_connection(("127.0.0.1", link.port), timeout=5)
        newcomer = None
        try:
            deadline = time.monotonic() + 5.0
            while not link.clients and time.monotonic() < deadline:
                poller.poll(0.002)
            assert len(link.clients) == 1
            first.close()                         # its EOF and the new connection are ready in the same poll
            newcomer = socket.create_connection(("127.0.0.1", link.port), timeout=5)
            time.sleep(0.05)
            poller.poll(0.002)
            assert link.refused == 0, f"turn {turn}: the newcomer was refused"
            assert len(link.clients) == 1
        finally:
            if newcomer is not None:
                newcomer.close()
            link.close()
            poller.selector.close()


def test_at_speedup_0_the_loop_reads_every_tick_only_while_something_arrives() -> None:
    """Free-running, the loop reads its sockets at most every FREE_RUN_POLL_S of wall time while they are
    quiet (an empty epoll_wait each tick was a tenth of a small swarm's tick), at the very next tick after a
    read that found something, and what arrives is answered."""
    import select
    import subprocess
    import sys

    from pymavlink.dialects.v20 import ardupilotmega as mav

    from sitl_runner.server import FREE_RUN_POLL_S, SimConfig, SwarmServer

    server = SwarmServer(SimConfig(vehicles=1, speedup=0, udp_base=0, tcp_base=0, param_dir=None))
    polls: list[tuple[float, int, bool]] = []          # (wall s, tick, found something)
    real_poll = server.poller.poll

    def poll(timeout_s: float) -> None:
        t = time.perf_counter()
        real_poll(timeout_s)
        polls.append((t, server.stats.ticks, server.poller.found))
    server.poller.poll = poll
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(5.0)
    me = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    hb = me.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(me)
    peer = None
    try:
        server.run(5.0, install_signals=False)          # quiet: nobody sends (1,200 ticks: some ms of wall)
        quiet = list(polls)
        assert len(quiet) > 10
        gaps = [b[0] - a[0] for a, b in zip(quiet, quiet[1:], strict=False)]
        assert min(gaps) >= 0.9 * FREE_RUN_POLL_S, f"two reads {min(gaps) * 1e6:.0f} us apart with nothing arriving"
        polls.clear()
        # another process sends heartbeats at 2 kHz of wall time: some reads find one
        peer = subprocess.Popen([sys.executable, "-c", (
            "import socket, time\n"
            "s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n"
            f"hb, to = bytes.fromhex('{hb.hex()}'), ('127.0.0.1', {server.ports()[0].udp_port})\n"
            "while True:\n"
            "    s.sendto(hb, to)\n"
            "    time.sleep(0.0005)\n")], stdin=subprocess.DEVNULL)
        assert select.select([server.udp[0].sock], [], [], 30)[0], "the peer process sent nothing"
        gcs.sendto(hb, ("127.0.0.1", server.ports()[0].udp_port))      # the vehicle will answer this socket
        server.run(20.0, install_signals=False)
        found = [(tick, polls[k + 1][1]) for k, (_, tick, hit) in enumerate(polls[:-1]) if hit]
        assert found, "no read found a heartbeat"
        assert all(nxt == tick + 1 for tick, nxt in found), "a read that found something was not followed at once"
        parser = mav.MAVLink(None)
        while True:                                   # the vehicle answers the GCS that spoke to it
            msgs = parser.parse_buffer(gcs.recv(65535)) or []
            if any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == server.sysid(0) for m in msgs):
                break
    finally:
        if peer is not None:
            peer.kill()
            peer.wait(10)
        server.close()
        gcs.close()
