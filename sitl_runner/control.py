"""The control socket of `swarm sim --control` (and `--pace client`): a test in another process pauses,
resumes and steps the sim clock.

One JSON object per line over TCP on 127.0.0.1 (a free port, reported in the ports file as "control"):

    {"cmd": "status"}               -> {"ok": true, "sim_time_s": 1.25, "paused": true, "ticks": 300,
                                        "deadline_misses": 0}
    {"cmd": "pause"}                -> {"ok": true, "sim_time_s": ...}     (sim time frozen from now)
    {"cmd": "resume"}               -> {"ok": true, "sim_time_s": ...}
    {"cmd": "run_for", "sim_s": 2}  -> {"ok": true, "sim_time_s": ...}     (sent once the 2 s have run)
    {"cmd": "stop"}                 -> {"ok": true, "sim_time_s": ...}     (then the sim shuts down)

Every other line gets {"ok": false, "error": "..."} and the connection stays open: not JSON, nested too
deeply, not an object, an unknown command, a bad argument, longer than MAX_LINE_BYTES (answered once, when
the limit is passed; the rest of that line is skipped). Empty lines (and a trailing "\\r") are ignored, as
NDJSON readers may. Answers come in the order of the requests, except that a run_for's comes once its ticks
have run (`run_for` 0 at once).

Everything runs in the sim's own loop (the sockets are in its selector), so a command is handled between two
ticks, and within a budget per connection and tick, as the MAVLink links have theirs (sitl_runner.link_poller):
at most RX_CLIENT_BYTES read and RX_CLIENT_S spent parsing and answering. A connection that has used its
budget, or has a complete line still waiting, leaves the selector until the next tick (what it sent waits in
its buffer and the kernel's; TCP slows it down), so a flood of lines delays only its own answers. Parsing is
linear in what arrives. At most MAX_CLIENTS connections; a client that stops reading its answers until the
kernel's send buffer is full is disconnected. A connection with MAX_PENDING_RUN_FOR run_for requests waiting
for their ticks is not read again until one is answered (requests may be pipelined; they wait in TCP).
"""

from __future__ import annotations

import json
import reprlib
import selectors
import socket
import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sitl_runner.server import SwarmServer

MAX_CLIENTS = 8
MAX_LINE_BYTES = 4096
RX_CLIENT_BYTES = 8192          # read per connection per tick (a MAVLink link's RX_LINK_BYTES)
RX_CLIENT_S = 0.0005            # parsing and answering per connection per tick (half a MAVLink link's RX_LINK_S)
MAX_PENDING_RUN_FOR = 256       # run_for requests waiting for their ticks, per connection

_short = reprlib.Repr()
_short.maxstring = _short.maxother = 60
_short.maxlevel = 2


def _nothing() -> None:
    return None


class _Client:
    """One connection: its unparsed bytes and what it has spent of this tick's budget."""

    __slots__ = ("sock", "buf", "skipping", "rx_bytes", "spent_s", "resting", "blocked", "pending_run_for")

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.buf = bytearray()
        self.skipping = False           # inside a line that passed MAX_LINE_BYTES (answered already)
        self.rx_bytes = 0
        self.spent_s = 0.0
        self.resting = False            # out of the selector until the next tick
        self.blocked = False            # resting until one of its MAX_PENDING_RUN_FOR run_for is answered
        self.pending_run_for = 0


class ControlServer:
    """Accepts control clients on 127.0.0.1 and answers their commands from inside the sim loop."""

    def __init__(self, server: SwarmServer, host: str = "127.0.0.1", port: int = 0) -> None:
        self.server = server
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.bind((host, port))
        self.sock.listen(MAX_CLIENTS)
        self.sock.setblocking(False)
        self.port: int = self.sock.getsockname()[1]
        self.clients: dict[socket.socket, _Client] = {}
        self.rested = 0                  # times a connection used up its budget of a tick (a flood's mark)
        self.lines = 0                   # lines handled (empty ones too)
        self.max_tick_lines = 0          # the most lines handled between two start_tick calls
        self._tick_lines0 = 0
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
        c = self.clients[client] = _Client(client)
        self.server.selector.register(client, selectors.EVENT_READ, lambda: self._read(c))

    # ---- receiving, within the budget -----------------------------------------------------------
    def start_tick(self) -> None:
        """Called by the loop where a tick's receive budgets start (and at each wait while paused): every
        connection's budget is refilled; resting ones handle their waiting lines, then rejoin the selector."""
        self.max_tick_lines = max(self.max_tick_lines, self.lines - self._tick_lines0)
        self._tick_lines0 = self.lines
        for c in list(self.clients.values()):
            c.rx_bytes, c.spent_s = 0, 0.0
            if c.resting and not c.blocked:
                c.resting = False
                self._serve(c)                # may rest it again: lines still waiting for the next tick
                if c.sock in self.clients and not c.resting:
                    self.server.selector.register(c.sock, selectors.EVENT_READ, lambda c=c: self._read(c))

    def _read(self, c: _Client) -> None:
        want = RX_CLIENT_BYTES - c.rx_bytes
        if want <= 0:
            self._rest(c)
            return
        try:
            data = c.sock.recv(want)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._drop(c.sock)
            return
        c.rx_bytes += len(data)
        c.buf += data
        self._serve(c)
        if c.sock in self.clients and not c.resting and (c.rx_bytes >= RX_CLIENT_BYTES or c.spent_s >= RX_CLIENT_S):
            self._rest(c)

    def _serve(self, c: _Client) -> None:
        """Handle the complete lines in c's buffer until its time budget is spent; rest c if lines are left."""
        buf = c.buf
        pos = 0
        t0 = time.perf_counter()
        stop_at = t0 + RX_CLIENT_S - c.spent_s
        try:
            while True:
                nl = buf.find(b"\n", pos)
                if nl < 0:
                    break
                if c.pending_run_for >= MAX_PENDING_RUN_FOR:
                    c.blocked = True          # read on once a run_for is answered
                    self._rest(c)
                    break
                line = bytes(buf[pos:nl])     # copies the line only: linear in what arrives
                pos = nl + 1
                self.lines += 1
                if c.skipping:                # the end of an over-long line, answered already
                    c.skipping = False
                elif len(line) > MAX_LINE_BYTES:
                    self._reply(c, {"ok": False, "error": f"line longer than {MAX_LINE_BYTES} bytes"})
                else:
                    line = line.rstrip(b"\r")
                    if line.strip():
                        self._handle(c, line)
                if c.sock not in self.clients:
                    return
                if time.perf_counter() >= stop_at and buf.find(b"\n", pos) >= 0:
                    self._rest(c)
                    break
        finally:
            del buf[:pos]
            c.spent_s += time.perf_counter() - t0
        if not c.skipping and b"\n" not in buf and len(buf) > MAX_LINE_BYTES:
            buf.clear()                       # no end in sight: answer now, skip the rest of the line
            c.skipping = True
            self._reply(c, {"ok": False, "error": f"line longer than {MAX_LINE_BYTES} bytes"})
        elif c.skipping and b"\n" not in buf:
            buf.clear()

    def _rest(self, c: _Client) -> None:
        """Out of the selector until the next tick (start_tick)."""
        if c.resting or c.sock not in self.clients:
            return
        c.resting = True
        self.rested += 1
        try:
            self.server.selector.unregister(c.sock)
        except (KeyError, ValueError):
            pass
        if not c.blocked:
            self._wake_if_paused()

    def _wake_if_paused(self) -> None:
        """Paused, the loop waits up to PAUSED_POLL_S (0.1 s) between budgets: end that wait, so a paused sim
        serves a resting connection at once (a budget per wait, in turn with the links)."""
        if self.server.paused:
            self.server.call_soon(_nothing)

    # ---- commands ------------------------------------------------------------------------------
    def _handle(self, c: _Client, line: bytes) -> None:
        srv = self.server
        try:
            req = json.loads(line)
            if not isinstance(req, dict):
                raise ValueError("expected a JSON object")
            cmd = req.get("cmd")
            if cmd == "run_for":
                sim_s = req.get("sim_s")
                if isinstance(sim_s, bool) or not isinstance(sim_s, (int, float)) or not 0 <= sim_s <= 86400:
                    raise ValueError(f"run_for needs sim_s, a number of seconds in 0..86400, got {_short.repr(sim_s)}")
                c.pending_run_for += 1
                srv.run_for_async(float(sim_s), lambda t: self._run_for_done(c, t))
                return
            if cmd == "pause":
                srv.pause()
            elif cmd == "resume":
                srv.resume()
            elif cmd == "stop":
                srv.stop()
            elif cmd != "status":
                raise ValueError(f"unknown cmd {_short.repr(cmd)} (status, pause, resume, run_for, stop)")
        except RecursionError:
            self._reply(c, {"ok": False, "error": "JSON nested too deeply"})
            return
        except (ValueError, TypeError) as exc:             # json.JSONDecodeError, UnicodeDecodeError: ValueErrors
            self._reply(c, {"ok": False, "error": str(exc)[:200]})
            return
        self._reply(c, self._status(srv.time_s))

    def _run_for_done(self, c: _Client, sim_time_s: float) -> None:
        c.pending_run_for -= 1
        self._reply(c, self._status(sim_time_s))
        if c.blocked and c.sock in self.clients:
            c.blocked = False                 # its next lines at the next tick
            self._wake_if_paused()

    def _status(self, sim_time_s: float) -> dict:
        srv = self.server
        return {"ok": True, "sim_time_s": sim_time_s, "paused": srv.paused, "ticks": srv.stats.ticks,
                "deadline_misses": srv.stats.deadline_misses}

    def _reply(self, c: _Client, obj: dict) -> None:
        if c.sock not in self.clients:
            return
        try:
            c.sock.sendall((json.dumps(obj) + "\n").encode())   # small answers; a client that stops reading
        except OSError:                                        # until the kernel's buffer is full is dropped
            self._drop(c.sock)

    def _drop(self, client: socket.socket) -> None:
        c = self.clients.pop(client, None)
        if c is not None and not c.resting:
            try:
                self.server.selector.unregister(client)
            except (KeyError, ValueError):
                pass
        client.close()

    def close(self) -> None:
        for client in list(self.clients):
            self._drop(client)
        self.sock.close()
