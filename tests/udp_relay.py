"""A UDP relay for tests: sits between a vehicle's push port and a ground station, can drop a share
of packets (seeded) or cut the link entirely, to play a lossy or dead radio."""

from __future__ import annotations

import random
import socket
import threading


class UdpRelay:
    """The vehicle pushes to `vehicle_side_port`; the ground station listens (udpin) on `gcs_port`."""

    def __init__(self, vehicle_side_port: int, gcs_port: int, loss: float = 0.0, seed: int = 0) -> None:
        self.vehicle_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_sock.bind(("127.0.0.1", vehicle_side_port))
        self.gcs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs_sock.bind(("127.0.0.1", 0))
        self.gcs_addr = ("127.0.0.1", gcs_port)
        self.vehicle_addr: tuple[str, int] | None = None
        self.loss, self.rng = loss, random.Random(seed)
        self.cut = threading.Event()
        self.forwarded = self.dropped = 0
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
            if from_vehicle:
                self.vehicle_addr = addr
            if self.cut.is_set() or (self.loss > 0 and self.rng.random() < self.loss):
                self.dropped += 1
                continue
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
