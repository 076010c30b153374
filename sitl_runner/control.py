"""The control socket of `swarm sim --control` (and `--pace client`): a test in another process pauses,
resumes and steps the sim clock.

One JSON object per line over TCP on 127.0.0.1 (a free port, reported in the ports file as "control"):

    {"cmd": "status"}               -> {"ok": true, "sim_time_s": 1.25, "paused": true, "ticks": 300,
                                        "deadline_misses": 0}
    {"cmd": "pause"}                -> {"ok": true, "sim_time_s": ...}     (sim time frozen from now)
    {"cmd": "resume"}               -> {"ok": true, "sim_time_s": ...}
    {"cmd": "run_for", "sim_s": 2}  -> {"ok": true, "sim_time_s": ...}     (sent once the 2 s have run)
    {"cmd": "stop"}                 -> {"ok": true, "sim_time_s": ...}     (then the sim shuts down)

A bad line gets {"ok": false, "error": "..."} and the connection stays open. Everything runs in the sim's
own loop (the sockets are in its selector), so a command is handled between two ticks.
"""

from __future__ import annotations

import json
import selectors
import socket
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sitl_runner.server import SwarmServer

MAX_CLIENTS = 8
MAX_LINE_BYTES = 4096


class ControlServer:
    """Accepts control clients on 127.0.0.1 and answers their commands from inside the sim loop."""

    def __init__(self, server: SwarmServer, host: str = "127.0.0.1", port: int = 0) -> None:
        self.server = server
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.bind((host, port))
        self.sock.listen(MAX_CLIENTS)
        self.sock.setblocking(False)
        self.port: int = self.sock.getsockname()[1]
        self.clients: dict[socket.socket, bytearray] = {}
        server.selector.register(self.sock, selectors.EVENT_READ, self._accept)

    def _accept(self) -> None:
        try:
            client, _ = self.sock.accept()
        except OSError:                    # BlockingIOError, or out of descriptors: try again on the next event
            return
        if len(self.clients) >= MAX_CLIENTS:
            client.close()
            return
        client.setblocking(False)
        self.clients[client] = bytearray()
        self.server.selector.register(client, selectors.EVENT_READ, lambda c=client: self._read(c))

    def _read(self, client: socket.socket) -> None:
        try:
            data = client.recv(65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._drop(client)
            return
        buf = self.clients[client]
        buf += data
        while b"\n" in buf:
            line, _, rest = bytes(buf).partition(b"\n")
            buf[:] = rest
            self._handle(client, line)
            if client not in self.clients:
                return
        if len(buf) > MAX_LINE_BYTES:
            buf.clear()
            self._reply(client, {"ok": False, "error": f"line longer than {MAX_LINE_BYTES} bytes"})

    def _handle(self, client: socket.socket, line: bytes) -> None:
        srv = self.server
        try:
            req = json.loads(line)
            if not isinstance(req, dict):
                raise ValueError("expected a JSON object")
            cmd = req.get("cmd")
            if cmd == "run_for":
                sim_s = req.get("sim_s")
                if isinstance(sim_s, bool) or not isinstance(sim_s, (int, float)) or not 0 <= sim_s <= 86400:
                    raise ValueError(f"run_for needs sim_s, a number of seconds in 0..86400, got {sim_s!r}")
                srv.run_for_async(float(sim_s), lambda t: self._reply(client, self._status(t)))
                return
            if cmd == "pause":
                srv.pause()
            elif cmd == "resume":
                srv.resume()
            elif cmd == "stop":
                srv.stop()
            elif cmd != "status":
                raise ValueError(f"unknown cmd {cmd!r} (status, pause, resume, run_for, stop)")
        except (ValueError, TypeError) as exc:             # json.JSONDecodeError is a ValueError
            self._reply(client, {"ok": False, "error": str(exc)})
            return
        self._reply(client, self._status(srv.time_s))

    def _status(self, sim_time_s: float) -> dict:
        srv = self.server
        return {"ok": True, "sim_time_s": sim_time_s, "paused": srv.paused, "ticks": srv.stats.ticks,
                "deadline_misses": srv.stats.deadline_misses}

    def _reply(self, client: socket.socket, obj: dict) -> None:
        if client not in self.clients:
            return
        try:
            client.sendall((json.dumps(obj) + "\n").encode())   # small replies; a client that stops reading
        except OSError:                                            # has its connection dropped
            self._drop(client)

    def _drop(self, client: socket.socket) -> None:
        if self.clients.pop(client, None) is not None:
            try:
                self.server.selector.unregister(client)
            except (KeyError, ValueError):
                pass
        client.close()

    def close(self) -> None:
        for client in list(self.clients):
            self._drop(client)
        self.sock.close()
