"""The background UDP sender (autopilot.mavlink.udp_sender) on real loopback sockets: order, ring wrap-around,
failed sends counted per link, nothing lost at close; and UdpLink through it."""

from __future__ import annotations

import socket

import pytest

from autopilot.mavlink.links import UdpLink
from autopilot.mavlink.udp_sender import UdpSender, available

pytestmark = pytest.mark.skipif(not available(), reason="the background sender is Linux only (eventfd)")


def _receiver() -> socket.socket:
    r = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    r.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    r.bind(("127.0.0.1", 0))
    r.settimeout(5.0)
    return r


def _sender_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def test_datagrams_arrive_in_order_from_their_own_socket_across_ring_wraps():
    rx = [_receiver() for _ in range(2)]
    tx = [_sender_socket() for _ in range(2)]
    sender = UdpSender(max_links=2, ring_bytes=4096, ring_entries=16)   # wraps many times below
    try:
        sender.batching = True
        links = [sender.new_link(), sender.new_link()]
        sent = []
        for k in range(300):
            v = k % 2
            data = f"{k}:".encode() + bytes([k % 251]) * (1 + (k * 37) % 900)
            rows, unusable = sender.rows([rx[v].getsockname()])
            assert unusable == 0
            sender.post(links[v], tx[v].fileno(), data, rows)
            sent.append((v, data))
            if k % 7 == 0:
                sender.kick()
        assert sender.drain()
        for v in (0, 1):
            mine = [d for w, d in sent if w == v]
            got = []
            for _ in mine:
                data, addr = rx[v].recvfrom(4096)
                assert addr == tx[v].getsockname()             # sent from the vehicle's own socket
                got.append(data)
            assert got == mine
        assert sender.errors[:2].tolist() == [0, 0]
    finally:
        sender.close()
        for s in rx + tx:
            s.close()


def test_every_peer_gets_the_datagram_and_failures_are_counted_per_link():
    rx = [_receiver() for _ in range(2)]
    tx = _sender_socket()
    sender = UdpSender(max_links=2)
    try:
        ok, bad = sender.new_link(), sender.new_link()
        rows, unusable = sender.rows([r.getsockname() for r in rx])
        assert len(rows) == 2 and unusable == 0
        sender.post(ok, tx.fileno(), b"both", rows)
        # broadcast without SO_BROADCAST: the kernel refuses (EACCES), in the thread
        rows, unusable = sender.rows([("255.255.255.255", 9)])
        assert unusable == 0
        sender.post(bad, tx.fileno(), b"refused", rows)
        # a port out of range or a name that is not an address never reaches the thread: the caller is told
        assert sender.rows([("127.0.0.1", 70000), ("127.0.0.1", 5), ("127.0.0.1",)]) == ([rows[0] + 1], 2)
        assert sender.drain()
        assert [r.recv(100) for r in rx] == [b"both", b"both"]
        assert sender.errors[ok] == 0 and sender.errors[bad] == 1
    finally:
        sender.close()
        tx.close()
        for r in rx:
            r.close()


def test_close_sends_everything_still_queued():
    rx, tx = _receiver(), _sender_socket()
    sender = UdpSender(max_links=1)
    link = sender.new_link()
    sender.batching = True
    rows, _ = sender.rows([rx.getsockname()])
    for k in range(200):
        sender.post(link, tx.fileno(), b"%d" % k, rows)
    sender.close()                                       # never kicked: close still sends it all
    try:
        assert [rx.recv(100) for _ in range(200)] == [b"%d" % k for k in range(200)]
        assert not sender._thread.is_alive()
    finally:
        rx.close()
        tx.close()


def test_a_datagram_longer_than_the_ring_takes_is_refused_with_the_reason():
    sender = UdpSender(max_links=1, ring_bytes=4096)
    try:
        with pytest.raises(ValueError, match="1025-byte datagram"):
            sender.post(sender.new_link(), 0, bytes(1025), sender.rows([("127.0.0.1", 9)])[0])
    finally:
        sender.close()


def test_udp_link_through_the_sender_sends_to_its_peers_and_counts_errors():
    rx = _receiver()
    sender = UdpSender(max_links=1)
    link = UdpLink("127.0.0.1", [rx.getsockname(), ("255.255.255.255", 9), ("127.0.0.1", 70000)])
    late = _receiver()
    try:
        link.attach(sender)
        with pytest.raises(RuntimeError, match="already has a sender"):
            link.attach(sender)
        link.send(b"frame")
        assert sender.drain()
        data, addr = rx.recvfrom(100)
        assert data == b"frame" and addr[1] == link.port
        assert link.send_errors == 2                    # the broadcast the kernel refused; the port out of range
        # a new sender is served too (replies go to whoever sends to the vehicle)
        late.sendto(b"hello", ("127.0.0.1", link.port))
        assert link.receive(lambda data, source: None) == 5
        link.send(b"again")
        assert sender.drain()
        assert rx.recv(100) == b"again" and late.recv(100) == b"again"
    finally:
        sender.close()
        link.close()
        rx.close()
        late.close()


def test_batches_arrive_whether_the_thread_naps_or_sleeps_when_they_are_handed_over():
    """Between batches the thread naps, then blocks on the eventfd once idle; a batch handed over in either
    state, or just as it goes to sleep, is sent at once (no wake-up lost, nothing waits for a later kick)."""
    import random
    import time

    rx, tx = _receiver(), _sender_socket()
    sender = UdpSender(max_links=1)
    try:
        link = sender.new_link()
        sender.batching = True
        rows, _ = sender.rows([rx.getsockname()])
        deadline = time.monotonic() + 5.0
        while not sender.sleeping:                       # idle: it stops napping and blocks
            assert time.monotonic() < deadline, "the idle thread never went to sleep"
            time.sleep(0.001)
        rng = random.Random(3)
        slept = 0
        for k in range(300):
            slept += sender.sleeping
            want = [b"%d.%d" % (k, j) for j in range(rng.randrange(1, 4))]
            for data in want:
                sender.post(link, tx.fileno(), data, rows)
            sender.kick()
            assert [rx.recv(100) for _ in want] == want       # arrives without another kick (5 s timeout)
            time.sleep(rng.choice([0.0, 30e-6, 300e-6, 2e-3, 6e-3]))
        assert slept > 10                                # some batches were handed to a sleeping thread
    finally:
        sender.close()
        rx.close()
        tx.close()
