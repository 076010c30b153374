"""Robustness on real sockets: a flood of 10,000 bad packets per second (garbage, truncated frames, bad CRCs,
unknown ids, wrong targets) against a flying swarm: no exception escapes, the vehicles hold position, the drops
show in SYS_STATUS.errors_comm and in the log; the TCP link survives garbage too."""

from __future__ import annotations

import random
import socket
import threading
import time
from collections import Counter

import numpy as np
from conftest import Gcs, SimProcess
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.mavlink.links import TcpServerLink

FLOOD_RATE, FLOOD_S = 10_000, 3.0


def bad_packets(rng: random.Random) -> list[bytes]:
    """One of each kind; every one of them is exactly one drop for the vehicle."""
    g = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    good = g.command_long_encode(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0).pack(g)
    garbage = bytes(rng.choice([b for b in range(256) if b not in (0xFD, 0xFE)]) for _ in range(60))
    truncated = good[: len(good) // 2]
    bad_crc = good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]])
    unknown = bytearray(g.heartbeat_encode(6, 8, 0, 0, 0).pack(g))
    unknown[7:10] = (50000).to_bytes(3, "little")
    wrong_target = g.command_long_encode(9, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0).pack(g)
    return [garbage, truncated, bad_crc, bytes(unknown), wrong_target]


def flood(addr: tuple[str, int], stop: threading.Event, sent: list[int]) -> None:
    rng = random.Random(1)
    packets = bad_packets(rng)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t0 = time.perf_counter()
    n = 0
    while not stop.is_set() and time.perf_counter() - t0 < FLOOD_S:
        due = int((time.perf_counter() - t0) * FLOOD_RATE)
        while n < due:
            try:
                sock.sendto(packets[n % len(packets)], addr)
            except OSError:
                pass
            n += 1
        time.sleep(0.002)
    sent.append(n)
    sent.append(time.perf_counter() - t0)
    sock.close()


def take_off(g: Gcs, alt: float = 1.5) -> None:
    assert g.wait("HEARTBEAT", timeout=10)
    assert g.set_mode("GUIDED")
    ack = g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack and ack.result == mav.MAV_RESULT_ACCEPTED
    ack = g.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt)
    assert ack and ack.result == mav.MAV_RESULT_ACCEPTED


def test_flood_of_bad_packets_while_flying(sim_process, gcs_factory) -> None:
    sim: SimProcess = sim_process(2, speedup=2)
    gcs = [gcs_factory(sim.udp(i), target=i + 1) for i in range(2)]
    for g in gcs:
        take_off(g)
    for g in gcs:
        assert g.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 1400, timeout=15)
    for g in gcs:
        g.collect(0.5)
    def position(g: Gcs) -> np.ndarray:
        m = g.wait("LOCAL_POSITION_NED", timeout=3)
        assert m is not None
        return np.array([m.x, m.y, m.z])
    hover = [position(g) for g in gcs]
    err0 = gcs[0].wait("SYS_STATUS", timeout=3).errors_comm
    ours0 = gcs[0].mav.total_packets_sent                   # the GCS's own packets to vehicle 1 from here on
    addr = gcs[0].vehicle_address()                          # vehicle 1's UDP socket
    stop, sent = threading.Event(), []
    flooder = threading.Thread(target=flood, args=(addr, stop, sent), daemon=True)
    flooder.start()
    worst = [0.0, 0.0]
    answered = None
    t0 = time.monotonic()
    while flooder.is_alive() and time.monotonic() - t0 < FLOOD_S + 5:
        for i, g in enumerate(gcs):
            m = g.recv(0.01)
            if m is not None and m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == i + 1:
                worst[i] = max(worst[i], float(np.linalg.norm(np.array([m.x, m.y, m.z]) - hover[i])))
        if answered is None and time.monotonic() - t0 > FLOOD_S / 2:
            answered = gcs[0].command(mav.MAV_CMD_GET_HOME_POSITION, timeout=3)   # commands still answered
    stop.set()
    flooder.join()
    n_sent, flood_s = sent
    assert n_sent / flood_s > 0.9 * FLOOD_RATE
    assert answered is not None and answered.result == mav.MAV_RESULT_ACCEPTED
    s = gcs[0].wait("SYS_STATUS", lambda m: m.errors_comm - err0 >= 0.8 * n_sent, timeout=5)
    assert s is not None, "drops must be counted in SYS_STATUS.errors_comm"
    # the flood is more than vehicle 1's UDP link takes per tick: the kernel drops the rest and the vehicle counts
    # those too, and the GCS's own packets (heartbeats at 1 Hz, command attempts) if they were dropped with them
    assert s.errors_comm - err0 <= n_sent + (gcs[0].mav.total_packets_sent - ours0)
    for i, g in enumerate(gcs):
        p = position(g)
        worst[i] = max(worst[i], float(np.linalg.norm(p - hover[i])))
        hb = g.wait("HEARTBEAT", timeout=3)
        assert hb.custom_mode == 4 and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED    # still GUIDED, armed
    assert max(worst) < 0.1, worst                       # both held position through the flood
    out = sim.stop()
    assert "dropped packets so far" in out and "garbage" in out and "bad_crc" in out
    assert "Traceback" not in out
    assert "stopped after" in out


def test_tcp_link_survives_garbage(sim_process, gcs_factory) -> None:
    sim: SimProcess = sim_process(1, speedup=5)
    g: Gcs = gcs_factory(sim.tcp())
    assert g.wait("HEARTBEAT", timeout=10)
    rng = random.Random(3)
    for _ in range(20):
        g.conn.write(rng.randbytes(rng.randrange(10, 400)))       # garbage on the stream
    g.collect(0.3)
    ack = None
    for _ in range(5):                                             # the stream resynchronises within a few frames
        ack = g.command(mav.MAV_CMD_GET_HOME_POSITION, timeout=1.0, retries=0)
        if ack is not None:
            break
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
    assert g.wait("GLOBAL_POSITION_INT", timeout=3) is not None
    assert g.wait("SYS_STATUS", lambda m: m.errors_comm > 0, timeout=3) is not None


def test_tcp_client_that_stops_reading_gets_whole_frames_only() -> None:
    """A stalled TCP client must not block the sim nor receive half frames once it reads again."""
    link = TcpServerLink("127.0.0.1", 0)
    client = socket.create_connection(("127.0.0.1", link.port))
    client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    try:
        deadline = time.monotonic() + 2
        while not link.clients and time.monotonic() < deadline:
            link.receive(lambda _d, _s: None)
        link.clients[0].setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)   # small kernel buffers both ends
        g = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        frames = [g.statustext_encode(6, f"frame {i:06d}".encode() * 3).pack(g) for i in range(8_000)]
        t0 = time.perf_counter()
        for f in frames:                                  # ~500 kB while nobody reads
            link.send(f)
        assert time.perf_counter() - t0 < 5.0             # never blocked
        assert link.dropped_frames > 0
        parser = mav.MAVLink(None)
        parser.robust_parsing = True
        client.settimeout(0.3)
        kinds: Counter[str] = Counter()
        while True:
            link.send(b"")                                # let the link flush what it queued
            try:
                data = client.recv(65536)
            except TimeoutError:
                break
            if not data:
                break
            kinds.update(m.get_type() for m in parser.parse_buffer(data) or [])
        assert kinds["BAD_DATA"] == 0 and kinds["STATUSTEXT"] > 100
    finally:
        client.close()
        link.close()
