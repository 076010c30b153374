"""Who keeps a place on a vehicle's links when peers crowd in (issue 29 items 1 and 3), on real loopback sockets:
UDP address rows are freed with their peers and never reused under a batch still naming them; a ground station
heartbeating as MAV_GCS_SYSID keeps its UDP place through a flood from many source ports; idle TCP clients give
way to a new one at the cap."""

from __future__ import annotations

import ctypes
import logging
import os
import socket
import threading
import time

import pytest
from conftest import ThreadedSim, wait_until
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.mavlink import links as L
from autopilot.mavlink.links import RX_GCS, RX_MAVLINK, RX_NOTHING, TcpServerLink, UdpLink
from autopilot.mavlink.udp_sender import UdpSender, available

needs_sender = pytest.mark.skipif(not available(), reason="the background sender is Linux only (eventfd)")


def heartbeat(sysid: int) -> bytes:
    g = mav.MAVLink(None, srcSystem=sysid, srcComponent=190)
    return g.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(g)


def _udp(rcvbuf: int = 1 << 20) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.bind(("127.0.0.1", 0))
    return s


def _drain_link(link: UdpLink, on_data=lambda _d, _s: RX_NOTHING) -> None:
    while link.receive(on_data):
        pass


def _gets(sock: socket.socket, want: bytes, timeout_s: float = 2.0) -> bool:
    """Did `want` arrive at `sock` (other datagrams skipped)?"""
    sock.settimeout(timeout_s)
    try:
        while True:
            if sock.recv(4096) == want:
                return True
    except TimeoutError:
        return False


# ---- 29.1: address rows ----------------------------------------------------------------------------------------
@needs_sender
def test_rows_are_freed_with_their_peers_so_fresh_ground_stations_get_telemetry_after_5000_sources() -> None:
    """5,000 one-datagram senders at vehicle 1 (each heard, sent to, then gone). Before the fix the 4,096 rows of the
    whole sender were used up for good: a fresh GCS got nothing, on vehicle 1 and on vehicle 2."""
    sender = UdpSender(max_links=2)
    links = [UdpLink("127.0.0.1", []), UdpLink("127.0.0.1", [])]
    try:
        for link in links:
            link.attach(sender)
        target = ("127.0.0.1", links[0].port)
        for k in range(5000):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.sendto(b"x", target)
            s.close()
            if k % 50 == 49:                          # a tick: read what came, then send telemetry to the peers
                _drain_link(links[0])
                links[0].send(b"telemetry")
        assert sender.drain()
        assert len(links[0].heard) == L.MAX_UDP_PEERS
        for link in links:
            gcs = _udp()
            try:
                gcs.sendto(heartbeat(255), ("127.0.0.1", link.port))
                assert wait_until(lambda lk=link: lk.receive(lambda _d, _s: RX_GCS), 2.0)
                link.send(b"hello, fresh GCS")
                assert sender.drain()
                assert _gets(gcs, b"hello, fresh GCS"), f"udp {link.port}: a fresh GCS got no telemetry"
            finally:
                gcs.close()
        assert sender.free_rows >= len(sender._addrs) // 16 - 2 * (L.MAX_UDP_PEERS + 1)
    finally:
        sender.close()
        for link in links:
            link.close()


@needs_sender
def test_a_freed_row_is_not_rewritten_while_queued_datagrams_still_name_it() -> None:
    """One row in all: peer X's row is freed while 500 datagrams to X are still queued, and needed at once for Z. It
    is rewritten only once they are sent: every one reaches X, none lands at Z, and Z's datagram reaches Z."""
    x, z = _udp(1 << 22), _udp()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind(("127.0.0.1", 0))
    sender = UdpSender(max_links=1, max_addresses=1, addresses_per_link=1)
    try:
        link = sender.new_link()
        sender.batching = True                       # queued, not handed over, until a kick or a full batch
        rows, _ = sender.rows([x.getsockname()], link)
        for k in range(500):
            sender.post(link, tx.fileno(), b"x%d" % k, rows)
        rows_z, unusable = sender.rows([z.getsockname()], link)   # X's row freed; Z waits for X's datagrams to go
        assert unusable == 0 and rows_z == rows
        sender.post(link, tx.fileno(), b"for z", rows_z)
        assert sender.drain()
        x.settimeout(2.0)
        assert [x.recv(100) for _ in range(500)] == [b"x%d" % k for k in range(500)]
        z.settimeout(2.0)
        assert z.recv(100) == b"for z"
    finally:
        sender.close()
        for s in (x, z, tx):
            s.close()


@needs_sender
def test_a_link_sends_to_at_most_its_share_of_addresses_and_says_so_once(caplog) -> None:
    rx = [_udp() for _ in range(5)]
    sender = UdpSender(max_links=2, addresses_per_link=4)
    try:
        a, b = sender.new_link("udp 1"), sender.new_link("udp 2")
        with caplog.at_level(logging.WARNING, logger="swarm.links"):
            for _ in range(3):
                rows, unusable = sender.rows([r.getsockname() for r in rx], a)
                assert len(rows) == 4 and unusable == 1
        assert sum("udp 1: no telemetry to" in r.getMessage() for r in caplog.records) == 1
        rows_b, unusable = sender.rows([r.getsockname() for r in rx[:4]], b)     # the other link has its own
        assert len(rows_b) == 4 and unusable == 0
    finally:
        sender.close()
        for r in rx:
            r.close()


# ---- 29.3: UDP peers -------------------------------------------------------------------------------------------
def test_udp_newcomers_take_the_place_of_junk_senders_first_and_never_of_the_gcs() -> None:
    """The peer table, with `on_data`'s verdicts: 64 source ports cycling through 16 places displace neither the
    sender that heartbeats as MAV_GCS_SYSID nor, while junk senders are there to go first, a valid one."""
    link = UdpLink("127.0.0.1", [])
    gcs, valid = _udp(), _udp()
    flood = [_udp() for _ in range(64)]
    verdict = {gcs.getsockname(): RX_GCS, valid.getsockname(): RX_MAVLINK}

    def on_data(_data: bytes, source: str) -> int:
        _, host, port = source.split(":")
        return verdict.get((host, int(port)), RX_NOTHING)
    try:
        for s in (gcs, valid):
            s.sendto(b"hb", ("127.0.0.1", link.port))
        assert wait_until(lambda: link.receive(on_data) or len(link.heard) == 2, 2.0)
        for _ in range(10):
            for s in flood:
                s.sendto(b"junk", ("127.0.0.1", link.port))
            _drain_link(link, on_data)
        assert gcs.getsockname() in link.peers and valid.getsockname() in link.peers
        assert len(link.heard) == L.MAX_UDP_PEERS and link.evicted >= 64 * 10 - L.MAX_UDP_PEERS
        for s in flood:                               # spoofed GCS heartbeats now: L.MAX_GCS_PEERS places at most
            verdict[s.getsockname()] = RX_GCS
        for _ in range(3):
            for s in flood:
                s.sendto(b"hb", ("127.0.0.1", link.port))
            _drain_link(link, on_data)
        assert gcs.getsockname() in link.peers and len(link.gcs) == L.MAX_GCS_PEERS
    finally:
        link.close()
        for s in (gcs, valid, *flood):
            s.close()


class PortCycler(threading.Thread):
    """HEARTBEATs (sysid 250, valid MAVLink) from 64 source ports in turn at `rate` datagrams/s for `seconds`."""

    def __init__(self, target: tuple[str, int], rate: float = 500.0, seconds: float = 3.0) -> None:
        super().__init__(daemon=True)
        self.target, self.rate, self.seconds = target, rate, seconds
        self.socks = [_udp(1 << 16) for _ in range(64)]
        for s in self.socks:
            s.setblocking(False)
        self.sent = 0

    def run(self) -> None:
        frame = heartbeat(250)
        t0 = time.monotonic()
        try:
            while (elapsed := time.monotonic() - t0) < self.seconds:
                while self.sent < elapsed * self.rate:
                    self.socks[self.sent % 64].sendto(frame, self.target)
                    self.sent += 1
                time.sleep(0.002)
        finally:
            for s in self.socks:
                s.close()


def test_a_gcs_keeps_getting_telemetry_while_64_source_ports_cycle_through_the_peer_table() -> None:
    """Before the fix the least recently heard sender went first, whoever it was: 500 datagrams/s from 64 ports
    pushed the GCS (1 Hz heartbeats) out within 32 ms of each heartbeat, and it got (almost) nothing."""
    sim = ThreadedSim(1, speedup=1)
    gcs = _udp()
    gcs.setblocking(False)
    vehicle = ("127.0.0.1", sim.server.udp[0].port)
    try:
        gcs.sendto(heartbeat(255), vehicle)
        gcs.settimeout(10.0)
        assert gcs.recv(4096)                         # served before the flood
        gcs.setblocking(False)
        flood = PortCycler(vehicle)
        flood.start()
        got, next_hb, t0 = [], time.monotonic(), time.monotonic()
        while flood.is_alive():
            if time.monotonic() >= next_hb:
                gcs.sendto(heartbeat(255), vehicle)
                next_hb += 1.0
            try:
                while True:
                    got.append((time.monotonic() - t0, len(gcs.recv(65536))))
            except BlockingIOError:
                time.sleep(0.005)
        flood.join()
        assert flood.sent > 1000, f"the flood sent only {flood.sent} datagrams"
        stamps = [0.0] + [t for t, _ in got] + [flood.seconds]
        worst_gap = max(b - a for a, b in zip(stamps, stamps[1:], strict=False))
        assert sum(n for _, n in got) > 1000 and worst_gap < 1.5, (worst_gap, got[:20])
        assert sim.server.udp[0].evicted > 500
    finally:
        gcs.close()
        sim.close()


# ---- 29.3: TCP clients at the cap ------------------------------------------------------------------------------
def _served(sock: socket.socket, timeout_s: float) -> bool | None:
    """True: bytes came; False: closed by the server; None: nothing within the timeout."""
    sock.settimeout(timeout_s)
    try:
        return bool(sock.recv(4096))
    except TimeoutError:
        return None
    except ConnectionResetError:
        return False


def _closed_by_server(sock: socket.socket, timeout_s: float) -> bool:
    """Read (and drop) what comes until EOF (True) or `timeout_s` (False)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if _served(sock, max(0.01, deadline - time.monotonic())) is False:
            return True
    return False


def test_idle_tcp_clients_give_way_to_a_new_one_at_the_cap_but_a_gcs_does_not() -> None:
    """Seven idle connections and a GCS (HEARTBEATs from sysid 255) fill vehicle 1's eight TCP places. Before the fix
    a ground station connecting then was closed at once, for as long as the idle ones stayed. Now, once they have
    been idle L.TCP_IDLE_S, it takes the place of one of them; the GCS is never the one closed."""
    sim = ThreadedSim(1, speedup=1)
    tcp = ("127.0.0.1", sim.server.tcp[0].port)
    link = sim.server.tcp[0]
    idle = [socket.create_connection(tcp, timeout=5) for _ in range(L.TCP_MAX_CLIENTS - 1)]
    gcs = socket.create_connection(tcp, timeout=5)
    socks = [*idle, gcs]
    try:
        assert wait_until(lambda: len(link.clients) == L.TCP_MAX_CLIENTS, 5.0)
        early = socket.create_connection(tcp, timeout=5)
        socks.append(early)
        assert _closed_by_server(early, 2.0)          # none idle long enough yet: closed at once, as before
        t0 = time.monotonic()
        while time.monotonic() - t0 < L.TCP_IDLE_S + 0.5:
            gcs.sendall(heartbeat(255))
            _served(gcs, 0.25)
        late = socket.create_connection(tcp, timeout=5)
        socks.append(late)
        assert wait_until(lambda: _served(late, 0.5), 3.0), "the new client is served"
        assert link.evicted == 1 and len(link.clients) == L.TCP_MAX_CLIENTS
        assert sum(_closed_by_server(s, 0.3) for s in idle) == 1    # one idle client made room
        gcs.sendall(heartbeat(255))
        assert _served(gcs, 2.0)                      # the GCS stays
    finally:
        for s in socks:
            s.close()
        sim.close()


def test_tcp_clients_sending_valid_mavlink_keep_their_places() -> None:
    """Link level, a short idle time: clients that send valid MAVLink are not idle; at the cap a newcomer is closed."""
    link = TcpServerLink("127.0.0.1", 0, max_clients=2, idle_s=0.3)
    a = socket.create_connection(("127.0.0.1", link.port), timeout=5)
    b = socket.create_connection(("127.0.0.1", link.port), timeout=5)
    extra: list[socket.socket] = []
    try:
        assert wait_until(lambda: link.accept() or len(link.clients) == 2, 5.0)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.6:
            for s in (a, b):
                s.sendall(heartbeat(250))
            time.sleep(0.05)
            for c in list(link.clients):
                link.read(c, lambda _d, _s: RX_MAVLINK)
        extra.append(socket.create_connection(("127.0.0.1", link.port), timeout=5))
        assert wait_until(lambda: link.accept() is not None and link.refused == 1, 2.0)
        assert link.evicted == 0 and len(link.clients) == 2
    finally:
        for s in (a, b, *extra):
            s.close()
        link.close()


# ---- 29.10: nothing per peer is left behind ---------------------------------------------------------------------
def test_connect_disconnect_churn_leaves_no_per_peer_state_behind() -> None:
    """1,500 UDP ground stations on new source ports and 150 TCP connections come and go at a running sim. Before
    the fix every UDP source kept a row (and a dict entry) in the sender for the sim's life: memory grew with every
    reconnect (issue 29 item 10). Every table a peer adds to is back within its bound after."""
    sim = ThreadedSim(1, speedup=1)
    server = sim.server
    vehicle = ("127.0.0.1", server.udp[0].port)
    hb = heartbeat(255)
    try:
        first = _udp()
        first.sendto(hb, vehicle)
        first.settimeout(10.0)
        assert first.recv(4096)                       # served: the sender thread is attached from here on
        first.close()
        assert wait_until(lambda: server.sender is not None, 5.0)
        for k in range(1500):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.sendto(hb, vehicle)
            s.close()
            if k % 10 == 0:
                with socket.create_connection(("127.0.0.1", server.tcp[0].port), timeout=5) as c:
                    c.sendall(hb)
            if k % 100 == 99:                         # let the sim read them (its receive budget is per tick)
                time.sleep(0.05)
        udp, tcp, sender = server.udp[0], server.tcp[0], server.sender
        assert wait_until(lambda: udp.evicted > 1000 and not tcp.clients, 10.0), (udp.evicted, len(tcp.clients))
        held = sum(len(rows) for rows in sender._held.values())
        assert held <= L.MAX_UDP_PEERS + len(udp.push_targets) + 1, held
        assert len(udp.heard) <= L.MAX_UDP_PEERS and len(udp.valid) <= L.MAX_UDP_PEERS
        assert not tcp.names and not tcp.pending and not tcp.last_valid and not tcp.gcs_clients
        assert len(server.endpoints[0].parsers) <= 64
        assert len(server.poller._readers) == 2       # the UDP socket and the TCP listener
    finally:
        sim.close()


def _resident_share(arr) -> float:
    """The share of the pages of numpy array `arr` that are in memory (mincore(2))."""
    libc = ctypes.CDLL(None, use_errno=True)
    page = os.sysconf("SC_PAGE_SIZE")
    start = arr.ctypes.data - arr.ctypes.data % page
    length = arr.ctypes.data + arr.nbytes - start
    vec = (ctypes.c_ubyte * ((length + page - 1) // page))()
    assert libc.mincore(ctypes.c_void_p(start), ctypes.c_size_t(length), vec) == 0, os.strerror(ctypes.get_errno())
    return sum(v & 1 for v in vec) / len(vec)


@needs_sender
def test_the_senders_rings_are_resident_from_the_start() -> None:
    """Before the fix the rings were zeroed pages the kernel mapped only at their first write, so a sim's RSS crept
    up by their size (2 MB + 1.3 MB by default) over its first minutes, as the rings filled for the first time:
    the growth issue 29 item 10 measured under churn."""
    sender = UdpSender(max_links=1, ring_bytes=16 << 20, ring_entries=1 << 18)     # 16 MB + 10 MB
    try:
        assert _resident_share(sender._data) > 0.99 and _resident_share(sender._entries) > 0.99
    finally:
        sender.close()
