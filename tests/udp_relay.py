"""A UDP relay for tests: sits between a ground station and a vehicle's own UDP socket, can drop a share of
packets (seeded) or cut the link entirely, to play a lossy or dead radio.

Both of its sockets are bound on free ports before anything is sent: the ground station sends to `url`
(udpout), the relay forwards to the vehicle, and the vehicle answers the relay (it replies to senders)."""

from __future__ import annotations

import random
import socket
import threading
from collections.abc import Callable


class UdpRelay:
    def __init__(self, vehicle_addr: tuple[str, int], loss: float = 0.0, seed: int = 0) -> None:
        self.vehicle_addr = vehicle_addr
        self.vehicle_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_sock.bind(("127.0.0.1", 0))
        self.gcs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs_sock.bind(("127.0.0.1", 0))
        self.port = self.gcs_sock.getsockname()[1]
        self.url = f"udpout:127.0.0.1:{self.port}"
        self.gcs_addr: tuple[str, int] | None = None      # learnt from the ground station's first packet
        self.loss, self.rng = loss, random.Random(seed)
        self.rewrite: Callable[[bytes, bool], bytes] | None = None   # (datagram, from_vehicle) -> what to forward
        self.cut = threading.Event()
        self.forwarded = self.dropped = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._pump, args=(self.vehicle_sock, True), daemon=True),
                         threading.Thread(target=self._pump, args=(self.gcs_sock, False), daemon=True)]
        for t in self._threads:
            t.start()

    def _pump(self, sock: socket.socket, from_vehicle: bool) -> None:
        sock.settimeout(0.1)
        while not self._stop.is_set():
            try:
                data, addr = sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            if not from_vehicle:
                self.gcs_addr = addr
            with self._lock:                               # one seeded generator for both directions
                lost = self.cut.is_set() or (self.loss > 0 and self.rng.random() < self.loss)
            if lost:
                self.dropped += 1
                continue
            if self.rewrite is not None:
                data = self.rewrite(data, from_vehicle)
            target = self.gcs_addr if from_vehicle else self.vehicle_addr
            if target is None:
                continue
            try:
                (self.gcs_sock if from_vehicle else self.vehicle_sock).sendto(data, target)
                self.forwarded += 1
            except OSError:
                self.dropped += 1

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(1.0)
        self.vehicle_sock.close()
        self.gcs_sock.close()
