"""Hostile or broken peers on real loopback sockets (issue 13): an input flood on one link slows only that link,
running out of TCP clients or file descriptors never stops the sim, and a UDP peer that falls silent stops
getting telemetry."""

from __future__ import annotations

import socket
import threading
import time

from conftest import Gcs, SimProcess
from pymavlink.dialects.v20 import ardupilotmega as mav

FLOOD_BYTES_PER_S, FLOOD_S = 2_000_000, 2.5


def heartbeats(n_bytes: int, sysid: int = 250) -> bytes:
    """Valid, unsigned MAVLink 2 HEARTBEATs, back to back."""
    g = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
    frame = g.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(g)
    return frame * (n_bytes // len(frame))


class TcpFlood(threading.Thread):
    """Sends valid HEARTBEATs at up to `rate` bytes/s for `seconds` over one TCP connection, and reads what comes back
    (so the link's telemetry can be checked): bounded in time, whatever the server does."""

    def __init__(self, port: int, rate: float = FLOOD_BYTES_PER_S, seconds: float = FLOOD_S) -> None:
        super().__init__(daemon=True)
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5)
        self.sock.setblocking(False)
        self.rate, self.seconds = rate, seconds
        self.sent = 0
        self.received = bytearray()

    def run(self) -> None:
        block = heartbeats(16384)
        t0 = time.perf_counter()
        try:
            while (elapsed := time.perf_counter() - t0) < self.seconds:
                if self.sent < elapsed * self.rate:
                    try:
                        self.sent += self.sock.send(block)
                    except BlockingIOError:
                        time.sleep(0.001)
                else:
                    time.sleep(0.001)
                try:
                    self.received += self.sock.recv(65536)
                except BlockingIOError:
                    pass
        finally:
            self.sock.close()

    def received_types(self) -> set[str]:
        p = mav.MAVLink(None)
        p.robust_parsing = True
        return {m.get_type() for m in p.parse_buffer(bytes(self.received)) or []}


def test_tcp_flood_on_one_vehicle_slows_only_that_link(sim_process, gcs_factory) -> None:
    """2 MB/s of valid HEARTBEATs over TCP at vehicle 1 of 4 at 1x (before the fix: 0 telemetry from vehicle 2 and
    no answer from vehicle 1 over UDP for the whole flood, the sim at 0.2x)."""
    sim: SimProcess = sim_process(4, speedup=1)
    v1: Gcs = gcs_factory(sim.udp(0), target=1)
    v2: Gcs = gcs_factory(sim.udp(1), target=2)
    assert v1.wait("HEARTBEAT", timeout=15) and v2.wait("HEARTBEAT", timeout=15)
    flood = TcpFlood(sim.tcp_base)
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
        if time.monotonic() > next_cmd:                 # vehicle 1 stays controllable over its UDP link
            t0 = time.monotonic()
            ack = v1.command(mav.MAV_CMD_GET_HOME_POSITION, timeout=1.0, retries=0)
            acks.append(None if ack is None else time.monotonic() - t0)
            next_cmd = time.monotonic() + 0.5
    flood.join()
    assert flood.sent > 0.9 * FLOOD_BYTES_PER_S * FLOOD_S * 0.5 or flood.sent > 200_000, flood.sent
    assert len(t_wall) >= 0.7 * 4 * FLOOD_S, f"vehicle 2 sent {len(t_wall)} GLOBAL_POSITION_INT in {FLOOD_S} s"
    gaps = [b - a for a, b in zip(t_wall, t_wall[1:], strict=False)]
    assert max(gaps) < 0.6, f"vehicle 2 telemetry gap {max(gaps):.2f} s (4 Hz stream)"
    sim_rate = (t_boot_ms[-1] - t_boot_ms[0]) / 1000 / (t_wall[-1] - t_wall[0])
    assert sim_rate > 0.8, f"the sim ran at {sim_rate:.2f}x during the flood"
    assert acks and all(a is not None for a in acks), f"vehicle 1 over UDP: {acks}"
    assert "HEARTBEAT" in flood.received_types()    # the flooded link itself still works, only slower
    out = sim.stop()
    assert "Traceback" not in out and "stopped after" in out
