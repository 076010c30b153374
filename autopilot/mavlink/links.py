"""Sockets a vehicle endpoint talks through: one UDP socket (push target + every sender) and a TCP
server with any number of clients. Non-blocking; the runner polls them with one selector."""

from __future__ import annotations

import errno
import itertools
import socket
import time
from collections.abc import Callable

Address = tuple[str, int]
MAX_UDP_PEERS = 16          # senders remembered per vehicle beyond the push targets (least recently heard go first)
TCP_OUT_LIMIT = 256 * 1024  # bytes queued per TCP client before whole frames are dropped (a client not reading)
TCP_READS_PER_POLL = 64     # recv() calls per client per poll, so a flooding client cannot starve the loop


class UdpLink:
    """UDP socket bound to an ephemeral (or given) port. Sends every frame to the push targets and to
    every address that has sent us something (replies go to the sender); at most MAX_UDP_PEERS senders
    are remembered, so a flood from many source ports cannot make every frame fan out without bound."""

    def __init__(self, bind_host: str, push_targets: list[Address], bind_port: int = 0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((bind_host, bind_port))
        self.sock.setblocking(False)
        self.push_targets: list[Address] = list(dict.fromkeys(push_targets))
        self.heard: dict[Address, float] = {}        # sender -> monotonic time last heard
        self.peers: list[Address] = list(self.push_targets)
        self.send_errors = 0

    def _heard_from(self, addr: Address) -> None:
        if addr in self.push_targets:
            return
        known = addr in self.heard
        self.heard[addr] = time.monotonic()
        if known:
            return
        if len(self.heard) > MAX_UDP_PEERS:
            del self.heard[min(self.heard, key=self.heard.__getitem__)]
        self.peers = self.push_targets + list(self.heard)

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, frame: bytes) -> None:
        for peer in self.peers:
            try:
                self.sock.sendto(frame, peer)
            except OSError:
                self.send_errors += 1   # e.g. ECONNREFUSED from an ICMP port-unreachable: nobody listening yet

    def receive(self, on_data: Callable[[bytes, str], None], max_packets: int = 256) -> int:
        n = 0
        while n < max_packets:
            try:
                data, addr = self.sock.recvfrom(65535)
            except BlockingIOError:
                break
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue
                break
            n += 1
            self._heard_from(addr)
            on_data(data, f"udp:{addr[0]}:{addr[1]}")
        return n

    def close(self) -> None:
        self.sock.close()


class TcpServerLink:
    """A TCP server (like ArduPilot SITL's SERIAL0 on 5760+10 i); each client gets every frame.

    Writes never block the sim: what the kernel does not take at once waits in a per-client buffer, and a
    client that stops reading loses whole frames (counted in `dropped_frames`), never half of one, so its
    stream stays parseable."""

    def __init__(self, bind_host: str, port: int) -> None:
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind((bind_host, port))
        self.server.listen(4)
        self.server.setblocking(False)
        self.clients: list[socket.socket] = []
        self.names: dict[socket.socket, str] = {}    # a unique source name per connection (fresh parser state)
        self.pending: dict[socket.socket, bytearray] = {}
        self.dropped_frames = 0
        self._ids = itertools.count(1)
        self.port = self.server.getsockname()[1]
        self.on_accept: Callable[[socket.socket], None] | None = None   # e.g. register with a selector
        self.on_close: Callable[[socket.socket], None] | None = None

    def sockets(self) -> list[socket.socket]:
        return [self.server, *self.clients]

    def send(self, frame: bytes) -> None:
        for client in list(self.clients):
            buf = self.pending[client]
            if buf:
                if len(buf) + len(frame) > TCP_OUT_LIMIT:
                    self.dropped_frames += 1      # a slow client loses frames rather than stalling the sim
                else:
                    buf += frame
                self._flush(client)
                continue
            try:
                n = client.send(frame)
            except (BlockingIOError, InterruptedError):
                n = 0
            except OSError:
                self._drop(client)
                continue
            if n < len(frame):
                buf += frame[n:]

    def _flush(self, client: socket.socket) -> None:
        buf = self.pending[client]
        try:
            n = client.send(buf)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop(client)
            return
        del buf[:n]

    def _drop(self, client: socket.socket) -> None:
        if client in self.clients:
            self.clients.remove(client)
            self.names.pop(client, None)
            self.pending.pop(client, None)
            if self.on_close is not None:
                self.on_close(client)
        client.close()

    def receive(self, on_data: Callable[[bytes, str], None]) -> int:
        n = 0
        while True:
            try:
                client, _ = self.server.accept()
            except (BlockingIOError, InterruptedError):
                break
            client.setblocking(False)
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.clients.append(client)
            self.names[client] = f"tcp:{self.port}:{next(self._ids)}"
            self.pending[client] = bytearray()
            if self.on_accept is not None:
                self.on_accept(client)
        for client in list(self.clients):
            for _ in range(TCP_READS_PER_POLL):
                try:
                    data = client.recv(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self._drop(client)
                    break
                if not data:
                    self._drop(client)
                    break
                n += 1
                on_data(data, self.names[client])
        return n

    def close(self) -> None:
        for client in list(self.clients):
            self._drop(client)
        self.server.close()
