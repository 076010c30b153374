"""The Foxglove live view against many, idle, slow and churning clients (issue 29.4): a client cap (idle
connections beyond it are closed at once, so they cannot use up descriptors), a bounded buffer per client,
one log line per client, and a latched message re-sent a bounded number of times however fast a client
subscribes and unsubscribes. Real sockets on 127.0.0.1, the real foxglove-sdk server behind the gate.
The sim's deadline misses under these loads: bench/foxglove_churn.py."""

from __future__ import annotations

import json
import logging
import socket
import threading
import time

import pytest
from foxglove_client import FoxgloveClient

pytest.importorskip("foxglove")

from ground_station.flightlog.foxglove_gate import DOWN_BUFFER_BYTES  # noqa: E402
from ground_station.flightlog.foxglove_live import LATCH_RESEND_S, FoxgloveLiveView  # noqa: E402


def wait_until(cond, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return bool(cond())


def closed_by_peer(sock: socket.socket, timeout_s: float = 10.0) -> bool:
    sock.settimeout(timeout_s)
    try:
        return sock.recv(1) == b""
    except ConnectionResetError:
        return True
    except TimeoutError:
        return False


def test_clients_beyond_the_cap_are_closed_and_logged_once(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="swarm.foxglove")
    with FoxgloveLiveView(0, max_clients=3) as view:
        view.add_scene(None, [], [])
        clients = [FoxgloveClient(view.url) for _ in range(3)]
        try:
            for c in clients:
                c.wait_topics({"/scene"})
            idle = [socket.create_connection(("127.0.0.1", view.port), timeout=10) for _ in range(40)]
            try:
                assert all(closed_by_peer(s) for s in idle)           # accepted and closed: no descriptor kept
                assert view.gate.clients == 3 and view.gate.refused == 40
            finally:
                for s in idle:
                    s.close()
            clients.pop().close()
            assert wait_until(lambda: view.gate.clients == 2, 10)
            with FoxgloveClient(view.url) as again:                   # a place is free again
                again.wait_topics({"/scene"})
        finally:
            for c in clients:
                c.close()
    connected = [r for r in caplog.records if "connected" in r.getMessage()]
    refused = [r for r in caplog.records if "refusing" in r.getMessage()]
    assert len(connected) == 4 and len(refused) == 1               # one line per client, one for the refusals


def test_a_client_that_never_reads_holds_a_bounded_buffer() -> None:
    blob = "x" * 50_000
    with FoxgloveLiveView(0, max_rate_hz=None, backlog=64) as view:
        view.add_event(None, "big", {"k": -1})
        raw = socket.socket()
        raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        raw.connect(("127.0.0.1", view.port))
        client = FoxgloveClient(view.url, sock=raw)
        try:
            client.wait_topics({"/events/big"})
            client.subscribe(["/events/big"])
            assert wait_until(lambda: view._channels["/events/big"].has_sinks(), 5.0)
            for k in range(400):                                      # 20 MB it never reads
                view.add_event(None, "big", {"k": k, "blob": blob})
            time.sleep(0.5)
            assert view.gate.max_buffered <= DOWN_BUFFER_BYTES + 65536
            assert view.gate.clients == 1
        finally:
            client.close()


def test_subscribe_churn_resends_the_latched_scene_a_bounded_number_of_times() -> None:
    with FoxgloveLiveView(0) as view:
        view.add_scene(None, [{"type": "box", "pos": [1, 2, 0.5], "size": [1, 1, 1]}], [])
        with FoxgloveClient(view.url) as watcher, FoxgloveClient(view.url) as churner:
            watcher.wait_topics({"/scene"})
            watcher.subscribe(["/scene"])
            watcher.collect_in_background()
            assert wait_until(lambda: len(watcher.on("/scene")) == 1, 10)
            churner.wait_topics({"/scene"})
            scene_id = next(cid for cid, ch in churner.channels.items() if ch["topic"] == "/scene")
            t0 = time.monotonic()
            pairs = 300
            for sub_id in range(1, pairs + 1):
                churner.subscriptions[sub_id] = scene_id             # a resend may reach a short subscription
                churner.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sub_id,
                                                                                   "channelId": scene_id}]}))
                churner.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [sub_id]}))
            churner.subscriptions[pairs + 1] = scene_id
            churner.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": pairs + 1,
                                                                               "channelId": scene_id}]}))
            got = None
            deadline = time.monotonic() + 30
            while got is None and time.monotonic() < deadline:
                r = churner.poll(0.5)
                if r is not None and r.topic == "/scene":
                    got = r
            assert got is not None, "the last subscription got the latched scene"
            elapsed = time.monotonic() - t0
            time.sleep(2 * LATCH_RESEND_S)
            extra = len(watcher.on("/scene")) - 1
    # without the bound: one resend per subscription (300); with it, one per LATCH_RESEND_S at most
    assert extra <= elapsed / LATCH_RESEND_S + 2, (extra, elapsed)
    assert view.resends <= elapsed / LATCH_RESEND_S + 3


def test_a_slow_client_never_blocks_the_publisher_through_the_gate() -> None:
    with FoxgloveLiveView(0, max_rate_hz=None, backlog=16) as view:
        view.add_event(None, "big", {"k": -1})
        with FoxgloveClient(view.url) as client:
            client.wait_topics({"/events/big"})
            client.subscribe(["/events/big"])
            assert wait_until(lambda: view._channels["/events/big"].has_sinks(), 5.0)
            done = threading.Event()

            def publish() -> None:
                for k in range(300):
                    view.add_event(None, "big", {"k": k, "blob": "y" * 100_000})
                done.set()
            threading.Thread(target=publish, daemon=True).start()
            assert done.wait(60), "publishing blocked behind a client that does not read"
            ks = []
            while (r := client.poll(2.0)) is not None:
                ks.append(r.message["k"])
    assert ks and ks[-1] == 299 and ks == sorted(ks)
