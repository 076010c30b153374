"""`udp_listener`: a pymavlink `udpin` link on a free UDP port that nothing else can share.

For the ground station that listens (QGC on 14550, a plain pymavlink script): bind it first, then tell
the sim to push to it (`SwarmSim(udp_out=[port])`, `swarm sim --out udp:127.0.0.1:PORT`).

Why not just `udpin:127.0.0.1:0`: pymavlink sets SO_REUSEADDR, and on Linux a port-0 bind with
SO_REUSEADDR may be handed a port another SO_REUSEADDR socket already holds (measured: 82 of 40,000 binds
landed on one of 50 held ports). Two sockets on one port split its datagrams, the "telemetry lost for 22 s"
failure. So the listener drops SO_REUSEADDR once bound (from then on no one can join it) and checks, in
/proc/net/udp where there is one, that it is alone on the port; if not it tries another.
"""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Any

from pymavlink import mavutil

ATTEMPTS = 20


def udp_sockets_on(port: int) -> int | None:
    """How many UDP sockets on this machine are bound to `port` (None where /proc/net/udp is missing)."""
    tables = [Path("/proc/net/udp"), Path("/proc/net/udp6")]
    if not tables[0].exists():
        return None
    want = f":{port:04X}"
    n = 0
    for table in tables:
        try:
            lines = table.read_text().splitlines()[1:]
        except OSError:
            continue
        n += sum(1 for line in lines if line.split()[1].endswith(want))
    return n


def udp_listener(host: str = "127.0.0.1", **kwargs: Any) -> tuple[Any, int]:
    """(pymavlink udpin connection, its port), alone on a free port. kwargs go to mavlink_connection."""
    for _ in range(ATTEMPTS):
        conn = mavutil.mavlink_connection(f"udpin:{host}:0", **kwargs)
        conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 0)
        port = conn.port.getsockname()[1]
        if (udp_sockets_on(port) or 1) <= 1:
            return conn, port
        conn.close()                  # it landed on a port someone holds with SO_REUSEADDR: another one
    raise OSError(f"no UDP port of our own found on {host} in {ATTEMPTS} attempts")
