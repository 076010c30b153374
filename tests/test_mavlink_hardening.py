"""Hostile or broken peers on real loopback sockets (issue 13): an input flood on one link slows only that link,
running out of TCP clients or file descriptors never stops the sim, and a UDP peer that falls silent stops
getting telemetry."""

from __future__ import annotations

import os
import resource
import socket
import threading
import time

import pytest
from conftest import Gcs, SimProcess, ThreadedSim, listening_gcs, wait_until
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.mavlink.links import RX_CHUNK_BYTES, TCP_MAX_CLIENTS, UDP_MAX_DATAGRAM, RxBudget, TcpServerLink, UdpLink
from sitl_runner.link_poller import LinkPoller

FLOOD_BYTES_PER_S, FLOOD_S = 2_000_000, 2.5


def heartbeats(n_bytes: int, sysid: int = 250) -> bytes:
    """Valid, unsigned MAVLink 2 HEARTBEATs, back to back."""
    g = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
    frame = g.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(g)
    return frame * (n_bytes // len(frame))


class Flood(threading.Thread):
    """Sends valid HEARTBEATs at up to `rate` bytes/s for `seconds` to `addr`, over TCP or in 1 KB UDP datagrams, and
    reads what comes back (so the flooded link's own telemetry can be checked): bounded in time, whatever the
    server does."""

    def __init__(self, kind: str, addr: tuple[str, int], rate: float = FLOOD_BYTES_PER_S,
                 seconds: float = FLOOD_S) -> None:
        super().__init__(daemon=True)
        self.kind, self.addr = kind, addr
        if kind == "tcp":
            self.sock = socket.create_connection(addr, timeout=5)
        else:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.rate, self.seconds = rate, seconds
        self.sent = 0
        self.received = bytearray()

    def run(self) -> None:
        block = heartbeats(16384 if self.kind == "tcp" else 1024)
        t0 = time.perf_counter()
        try:
            while (elapsed := time.perf_counter() - t0) < self.seconds:
                if self.sent < elapsed * self.rate:
                    try:
                        self.sent += self.sock.send(block) if self.kind == "tcp" else self.sock.sendto(block, self.addr)
                    except (BlockingIOError, ConnectionRefusedError):
                        time.sleep(0.001)
                else:
                    time.sleep(0.001)
                try:
                    self.received += self.sock.recv(65536)
                except (BlockingIOError, ConnectionRefusedError):
                    pass
        finally:
            self.sock.close()

    def received_types(self) -> set[str]:
        p = mav.MAVLink(None)
        p.robust_parsing = True
        return {m.get_type() for m in p.parse_buffer(bytes(self.received)) or []}


@pytest.mark.parametrize("kind", ["tcp", "udp"])
def test_flood_on_one_vehicle_slows_only_that_link(sim_process, gcs_factory, kind: str) -> None:
    """2 MB/s of valid HEARTBEATs at vehicle 1 of 4 at 1x, over TCP or at its UDP socket; vehicle 1 is commanded over
    its other link. Before the fix (TCP): no telemetry from vehicle 2 and no answer from vehicle 1 over UDP for the
    whole flood, the sim at 0.2x."""
    sim: SimProcess = sim_process(4, speedup=1)
    v2: Gcs = gcs_factory(sim.udp(1), target=2)
    v1: Gcs = gcs_factory(sim.udp(0) if kind == "tcp" else sim.tcp(0), target=1)
    assert v1.wait("HEARTBEAT", timeout=15) and v2.wait("HEARTBEAT", timeout=15)
    if kind == "tcp":
        flood = Flood("tcp", ("127.0.0.1", sim.ports[0]["tcp"]))
    else:
        udp_push: Gcs = gcs_factory(sim.udp(0), target=1)
        assert udp_push.wait("HEARTBEAT", timeout=5)
        flood = Flood("udp", udp_push.vehicle_address())     # vehicle 1's own UDP socket
    flood.start()
    t_wall: list[float] = []
    t_boot_ms: list[int] = []
    acks: list[float | None] = []
    next_cmd = time.monotonic() + 0.3
    while flood.is_alive():
        m = v2.recv(0.01)
        if m is not None and m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == 2:
            t_wall.append(time.monotonic())
            t_boot_ms.append(m.time_boot_ms)
        if time.monotonic() > next_cmd:                 # vehicle 1 stays controllable over its other link
            t0 = time.monotonic()
            ack = v1.command(mav.MAV_CMD_GET_HOME_POSITION, timeout=1.0, retries=0)
            acks.append(None if ack is None else time.monotonic() - t0)
            next_cmd = time.monotonic() + 0.5
    flood.join()
    assert flood.sent > 500_000, f"only {flood.sent} bytes of flood went out"
    assert len(t_wall) >= 0.7 * 4 * FLOOD_S, f"vehicle 2 sent {len(t_wall)} GLOBAL_POSITION_INT in {FLOOD_S} s"
    gaps = [b - a for a, b in zip(t_wall, t_wall[1:], strict=False)]
    assert max(gaps) < 0.6, f"vehicle 2 telemetry gap {max(gaps):.2f} s (4 Hz stream)"
    sim_rate = (t_boot_ms[-1] - t_boot_ms[0]) / 1000 / (t_wall[-1] - t_wall[0])
    assert sim_rate > 0.8, f"the sim ran at {sim_rate:.2f}x during the flood"
    assert acks and all(a is not None for a in acks), f"vehicle 1 over {'UDP' if kind == 'tcp' else 'TCP'}: {acks}"
    assert "HEARTBEAT" in flood.received_types()    # the flooded link itself still works, only slower
    out = sim.stop()
    assert "Traceback" not in out and "stopped after" in out


# ---- the receive budget, link by link -------------------------------------------------------------------
def _connected_pair(link: TcpServerLink) -> socket.socket:
    client = socket.create_connection(("127.0.0.1", link.port), timeout=5)
    assert wait_until(lambda: link.accept() or link.clients, 5.0)
    return client


def test_udp_link_reads_within_its_byte_budget_and_cuts_long_datagrams() -> None:
    link = UdpLink("127.0.0.1", [])
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for _ in range(50):
            peer.sendto(b"x" * 100, ("127.0.0.1", link.port))
        peer.sendto(b"y" * 5000, ("127.0.0.1", link.port))
        time.sleep(0.05)
        got: list[bytes] = []
        link.receive(lambda d, _s: got.append(d), RxBudget(1.0, 1000))
        assert sum(map(len, got)) == 1000                # ten datagrams, the rest left in the kernel
        while link.receive(lambda d, _s: got.append(d), RxBudget(1.0, 100_000)):
            pass
        assert len(got) == 51 and got[-1] == b"y" * UDP_MAX_DATAGRAM and link.oversize_datagrams == 1
    finally:
        peer.close()
        link.close()


def test_udp_link_counts_datagrams_the_kernel_dropped() -> None:
    link = UdpLink("127.0.0.1", [])
    link.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)     # room for a few datagrams only
    dropped: list[int] = []
    link.on_overflow = dropped.append
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for _ in range(300):
            peer.sendto(b"z" * 200, ("127.0.0.1", link.port))
        time.sleep(0.05)
        n_read = 0
        for _ in range(2):                               # the count rides on datagrams queued after the drops
            while link.receive(lambda _d, _s: None, RxBudget(1.0, 1 << 20)):
                pass
            n_read = link.kernel_drops
            peer.sendto(b"z" * 200, ("127.0.0.1", link.port))
            time.sleep(0.05)
        assert n_read > 100 and sum(dropped) == link.kernel_drops
    finally:
        peer.close()
        link.close()


def test_tcp_link_reads_within_its_budget_and_leaves_the_rest_in_the_kernel() -> None:
    link = TcpServerLink("127.0.0.1", 0)
    client = _connected_pair(link)
    try:
        client.sendall(heartbeats(60_000))
        time.sleep(0.1)
        server_side = link.clients[0]
        got: list[int] = []
        link.read(server_side, lambda d, _s: got.append(len(d)), RxBudget(1.0, 8192))
        assert 8192 <= sum(got) < 8192 + RX_CHUNK_BYTES and max(got) <= RX_CHUNK_BYTES
        t0 = time.perf_counter()
        link.read(server_side, lambda d, _s: got.append(len(d)), RxBudget(0.002, 1 << 20))
        assert time.perf_counter() - t0 < 0.02          # stops at its time budget (plus one chunk)
        assert sum(got) < 60_000
    finally:
        client.close()
        link.close()


def test_poller_serves_a_quiet_client_while_another_floods() -> None:
    """Two clients on one vehicle's TCP port, one flooding: the other's message is read in the same tick, and the
    flooding one gets no more than its share per tick."""
    link = TcpServerLink("127.0.0.1", 0)
    poller = LinkPoller()
    per_source: dict[str, int] = {}
    poller.add_tcp(link, lambda d, src: per_source.__setitem__(src, per_source.get(src, 0) + len(d)))
    flooder = socket.create_connection(("127.0.0.1", link.port), timeout=5)
    quiet = socket.create_connection(("127.0.0.1", link.port), timeout=5)
    try:
        assert wait_until(lambda: poller.start_tick(0.004) or poller.poll(0.01) or len(link.clients) == 2, 5.0)
        flooder.setblocking(False)
        try:
            while True:
                flooder.send(heartbeats(65536))
        except BlockingIOError:
            pass                                       # its socket buffers are full
        quiet.sendall(heartbeats(21))
        flood_name, quiet_name = link.names[link.clients[0]], link.names[link.clients[1]]
        time.sleep(0.05)
        for _ in range(4):                             # four late ticks (poll(0)), as when the loop is behind
            poller.start_tick(1 / 240)
            before = per_source.get(flood_name, 0)
            poller.poll(0.0)
            assert per_source.get(flood_name, 0) - before <= poller.link_bytes + RX_CHUNK_BYTES
        assert per_source.get(quiet_name) == 21
        assert per_source.get(flood_name, 0) > 0
    finally:
        flooder.close()
        quiet.close()
        link.close()
        poller.selector.close()


# ---- TCP clients: the cap and running out of descriptors --------------------------------------------------
def _served(sock: socket.socket, timeout_s: float) -> bool | None:
    """True: MAVLink bytes came; False: closed by the server; None: nothing within the timeout."""
    sock.settimeout(timeout_s)
    try:
        data = sock.recv(4096)
    except TimeoutError:
        return None
    except ConnectionResetError:
        return False
    return bool(data)


def test_tcp_clients_over_the_cap_are_closed_and_the_sim_serves_on(sim_process) -> None:
    sim: SimProcess = sim_process(1, speedup=5)
    tcp = ("127.0.0.1", sim.ports[0]["tcp"])
    socks = [socket.create_connection(tcp, timeout=5) for _ in range(TCP_MAX_CLIENTS + 4)]
    try:
        results = [_served(s, 5.0) for s in socks]
        assert results[:TCP_MAX_CLIENTS] == [True] * TCP_MAX_CLIENTS        # served in the order they came
        assert results[TCP_MAX_CLIENTS:] == [False] * 4                     # closed at once, not left hanging
        for s in socks[:TCP_MAX_CLIENTS]:
            s.close()
        late = socket.create_connection(("127.0.0.1", sim.ports[0]["tcp"]), timeout=5)
        socks.append(late)
        assert wait_until(lambda: _served(late, 2.0), 6.0), "a client after the others left is served"
    finally:
        for s in socks:
            s.close()
    assert sim.proc.poll() is None
    out = sim.stop()
    assert out.count(f"{TCP_MAX_CLIENTS} clients connected (the cap") == 1     # logged once
    assert "Traceback" not in out and "stopped after" in out


def limit_with_room(pid: int, room: int) -> int:
    """The descriptor limit that leaves process `pid` exactly `room` more descriptors (new ones take the lowest
    free numbers below the limit)."""
    used = {int(f) for f in os.listdir(f"/proc/{pid}/fd")}
    limit = free = 0
    while free < room:
        free += limit not in used
        limit += 1
    return limit


def test_out_of_file_descriptors_the_sim_serves_on(sim_process, gcs_factory) -> None:
    """Before the fix: `swarm sim: error: [Errno 24] Too many open files` and the sim exited."""
    sim: SimProcess = sim_process(1, speedup=5, extra=["--tcp-max-clients", "1000"])
    gcs: Gcs = gcs_factory(sim.udp())
    assert gcs.wait("HEARTBEAT", timeout=10)
    hard = resource.prlimit(sim.proc.pid, resource.RLIMIT_NOFILE)[1]
    resource.prlimit(sim.proc.pid, resource.RLIMIT_NOFILE, (limit_with_room(sim.proc.pid, 8), hard))
    socks = [socket.create_connection(("127.0.0.1", sim.ports[0]["tcp"]), timeout=5) for _ in range(14)]
    try:
        time.sleep(1.0)
        assert sim.proc.poll() is None, sim.output
        assert wait_until(lambda: "Too many open files" in sim.output, 3.0), sim.output
        got = gcs.collect(1.5)                                               # UDP served on meanwhile
        assert sum(m.get_type() == "GLOBAL_POSITION_INT" for m in got) >= 3
        for s in socks:
            s.close()
        late = socket.create_connection(("127.0.0.1", sim.ports[0]["tcp"]), timeout=5)
        socks.append(late)
        assert wait_until(lambda: _served(late, 1.0), 6.0), "TCP accepts again once descriptors are free"
    finally:
        for s in socks:
            s.close()
    assert sim.proc.poll() is None
    out = sim.stop()
    assert out.count("Too many open files") == 1, out                       # logged once
    assert "Traceback" not in out and "stopped after" in out


# ---- UDP peers that fall silent ----------------------------------------------------------------------
def test_udp_sender_that_falls_silent_stops_getting_telemetry(gcs_factory) -> None:
    """Before the fix one HEARTBEAT bought telemetry for ever (78 kB in 30 s). The push target is unaffected, and a
    sender that keeps sending keeps getting it."""
    push, port = listening_gcs()                  # a push target (bound first, on a port of its own) that never sends
    sim = ThreadedSim(1, speedup=1, udp_peer_timeout_s=1.0, outs=[("127.0.0.1", port)])
    g = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    hb = g.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(g)
    vehicle = ("127.0.0.1", sim.server.udp[0].port)
    once, steady = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    try:
        for s in (once, steady):
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
            s.sendto(hb, vehicle)
        t0 = time.monotonic()
        last = {"once": 0.0, "steady": 0.0}
        next_hb = t0 + 0.4
        while time.monotonic() - t0 < 3.0:
            for name, s in (("once", once), ("steady", steady)):
                try:
                    while s.recv(65536):
                        last[name] = time.monotonic() - t0
                except BlockingIOError:
                    pass
            if time.monotonic() > next_hb:
                steady.sendto(hb, vehicle)
                next_hb += 0.4
            time.sleep(0.01)
        assert sim.server.udp[0].peers == [*sim.server.udp[0].push_targets, steady.getsockname()]
        assert 0.5 < last["once"] < 1.6, last        # served for about the timeout, then nothing for 1.4 s or more
        assert last["steady"] > 2.5, last
        assert push.wait("GLOBAL_POSITION_INT", timeout=1.0) is not None
    finally:
        once.close()
        steady.close()
        sim.close()
        push.close()
