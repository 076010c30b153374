"""The control socket of `swarm sim --control` against crafted input (issue 29.2): every bad line gets an
{"ok": false} answer and the sim goes on; a flood of lines is read within a budget per tick (it spans ticks
instead of stalling one); `run_for 0` while paused is answered; pipelined run_for requests are all answered,
in order, with a bounded number waiting. Real sockets on 127.0.0.1, a real SwarmServer loop in a thread.
Speed (the ATTITUDE gap during a flood, queued run_for throughput): bench/control_flood.py."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Iterator

import pytest

from sitl_runner.control import MAX_CLIENTS, MAX_LINE_BYTES, MAX_PENDING_RUN_FOR, RX_CLIENT_BYTES
from sitl_runner.server import SimConfig, SwarmServer


class Sim:
    def __init__(self, pace: str, speedup: float) -> None:
        self.server = SwarmServer(SimConfig(vehicles=1, speedup=speedup, pace=pace, udp_base=0, tcp_base=0,
                                            param_dir=None, control=True))
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        assert self.server.control is not None
        self.port = self.server.control.port

    def _run(self) -> None:
        try:
            self.server.run(install_signals=False)
        except BaseException as exc:
            self.error = exc

    def close(self) -> None:
        self.server.stop()
        self.thread.join(30)
        self.server.close()


class Ctl:
    """A control client: send lines, read answers (JSON lines)."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=30)
        self.file = self.sock.makefile("rb")

    def send(self, data: bytes | str | dict) -> None:
        if isinstance(data, dict):
            data = json.dumps(data) + "\n"
        self.sock.sendall(data.encode() if isinstance(data, str) else data)

    def answer(self) -> dict:
        line = self.file.readline()
        assert line, "the control socket closed"
        return json.loads(line)

    def call(self, req: dict | str) -> dict:
        self.send(req if isinstance(req, dict) else req + "\n")
        return self.answer()

    def close(self) -> None:
        self.file.close()
        self.sock.close()


@pytest.fixture
def paused() -> Iterator[Sim]:
    sim = Sim("client", 0.0)
    yield sim
    sim.close()


@pytest.fixture
def running() -> Iterator[Sim]:
    sim = Sim("wall", 1.0)
    yield sim
    sim.close()


def test_every_bad_line_is_answered_and_the_sim_goes_on(paused: Sim) -> None:
    ctl = Ctl(paused.port)
    try:
        deep = ctl.call("[" * 3001)                         # RecursionError in json.loads: had killed the sim
        assert deep["ok"] is False and "nested too deeply" in deep["error"]
        assert ctl.call("{" * 2000)["ok"] is False
        long_cmd = ctl.call({"cmd": "x" * 3000})
        assert long_cmd["ok"] is False and "unknown cmd" in long_cmd["error"] and len(long_cmd["error"]) < 200
        assert ctl.call({"cmd": "run_for", "sim_s": [[[[[[1]]]]]]})["ok"] is False
        assert ctl.call({"cmd": "run_for", "sim_s": float("nan")})["ok"] is False     # NaN: json.dumps allows it
        assert ctl.call(b"\xff\xfe{}".decode("latin-1"))["ok"] is False
        assert ctl.call("[1, 2]")["error"] == "expected a JSON object"
        ctl.send("x" * (3 * MAX_LINE_BYTES) + "\n")              # one answer for the over-long line
        assert ctl.answer() == {"ok": False, "error": f"line longer than {MAX_LINE_BYTES} bytes"}
        ctl.send("\n\r\n  \n")                                   # empty lines: ignored
        status = ctl.call({"cmd": "status"})
        assert status["ok"] is True and status["ticks"] == 0
        assert paused.error is None and paused.thread.is_alive()
    finally:
        ctl.close()


def test_run_for_zero_while_paused_is_answered(paused: Sim) -> None:
    ctl = Ctl(paused.port)
    try:
        ans = ctl.call({"cmd": "run_for", "sim_s": 0})
        assert ans["ok"] is True and ans["ticks"] == 0 and ans["paused"] is True
        assert ctl.call({"cmd": "run_for", "sim_s": 0.1})["ticks"] == 24
        assert ctl.call({"cmd": "run_for", "sim_s": 0})["ticks"] == 24
    finally:
        ctl.close()


def test_pipelined_run_for_all_answered_in_order_with_a_bounded_queue(paused: Sim) -> None:
    n = 4 * MAX_PENDING_RUN_FOR
    ctl = Ctl(paused.port)
    waiting: list[int] = []
    done = threading.Event()

    def watch() -> None:                      # how many run_for callbacks the loop holds, while it works
        while not done.is_set():
            waiting.append(len(paused.server._done_callbacks))
            time.sleep(0.002)
    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        ctl.send(("".join(json.dumps({"cmd": "run_for", "sim_s": 1 / 240}) + "\n" for _ in range(n))).encode())
        ticks = [ctl.answer()["ticks"] for _ in range(n)]
    finally:
        done.set()
        watcher.join(5)
        ctl.close()
    assert ticks == list(range(1, n + 1))                       # each answered after its own tick, in order
    assert max(waiting) <= MAX_PENDING_RUN_FOR                 # the rest waited in the socket, not in memory
    assert paused.server._done_callbacks == []


def test_a_flood_of_lines_is_read_over_many_ticks(running: Sim) -> None:
    ctl = Ctl(running.port)
    try:
        before = ctl.call({"cmd": "status"})["ticks"]
        flood = b"\n" * 65_000 + (json.dumps({"cmd": "status"}) + "\n").encode()
        ctl.send(flood)
        after = ctl.answer()                                    # the only answer: empty lines are ignored
        assert after["ok"] is True
        control = running.server.control
        assert control is not None
        # at most RX_CLIENT_BYTES a tick: the flood needed that many ticks at least, and did not stall one
        assert after["ticks"] - before >= len(flood) // RX_CLIENT_BYTES
        assert control.rested >= len(flood) // RX_CLIENT_BYTES
        assert ctl.call({"cmd": "status"})["ok"] is True
    finally:
        ctl.close()


def test_a_flood_of_answered_lines_is_spread_over_ticks(running: Sim) -> None:
    ctl = Ctl(running.port)
    n = 20_000
    try:
        ctl.send(b"x\n" * n)
        assert all(ctl.answer()["ok"] is False for _ in range(n))
        assert ctl.call({"cmd": "status"})["ok"] is True
    finally:
        ctl.close()
    control = running.server.control
    assert control is not None
    # an error answer costs some microseconds (parse, encode, send): RX_CLIENT_S allows a few hundred a tick
    assert 0 < control.max_tick_lines <= 1000


def test_a_client_that_never_reads_is_dropped_and_others_are_served(running: Sim) -> None:
    hog = socket.create_connection(("127.0.0.1", running.port), timeout=30)
    hog.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    good = Ctl(running.port)
    try:
        line = b"x\n"                                            # each an error answer it never reads
        sent = 0
        hog.settimeout(0.5)
        try:
            while sent < 20_000_000:
                sent += hog.send(line * 50_000)
        except (TimeoutError, OSError):
            pass                                                 # the sim stopped reading, or dropped it
        deadline = time.monotonic() + 60
        while len(running.server.control.clients) > 1 and time.monotonic() < deadline:   # type: ignore[union-attr]
            assert good.call({"cmd": "status"})["ok"] is True
        assert len(running.server.control.clients) == 1         # type: ignore[union-attr]
        assert good.call({"cmd": "status"})["ok"] is True
        assert running.error is None
    finally:
        hog.close()
        good.close()


def test_connections_beyond_the_cap_are_closed(paused: Sim) -> None:
    ctls = [Ctl(paused.port) for _ in range(MAX_CLIENTS)]
    extra = socket.create_connection(("127.0.0.1", paused.port), timeout=30)
    try:
        for c in ctls:
            assert c.call({"cmd": "status"})["ok"] is True
        extra.sendall(b'{"cmd": "status"}\n')
        assert extra.recv(100) == b""                            # closed at accept
    finally:
        extra.close()
        for c in ctls:
            c.close()
