"""A Foxglove WebSocket protocol client for tests (protocol v1 of foxglove/ws-protocol's spec).

It does what the Foxglove app does on "Open connection -> Foxglove WebSocket": reads ``serverInfo`` and
``advertise``, sends ``subscribe`` and decodes the binary Message Data frames (opcode 0x01: uint32
subscription id, uint64 log time in ns, payload), all with the ``websockets`` library on loopback.

The spec names the subprotocol ``foxglove.websocket.v1``; the foxglove-sdk server speaks the same v1
messages but accepts only the name ``foxglove.sdk.v1`` (anything else gets HTTP 400), so both are offered.
"""

from __future__ import annotations

import json
import socket
import struct
import threading
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from typing import Any

from websockets.sync.client import ClientConnection, connect

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
OP_MESSAGE_DATA = 0x01
_HEADER = struct.Struct("<BIQ")


@dataclass
class Received:
    topic: str
    log_time_ns: int
    message: Any                  # decoded JSON (every swarm topic is JSON-encoded)
    payload: bytes = b""          # the bytes as sent


@dataclass
class FoxgloveClient:
    """With `auto_subscribe`, every channel is subscribed to as soon as it is advertised; `sock` is an already
    connected TCP socket to speak over (e.g. one with a tiny receive buffer)."""

    url: str
    auto_subscribe: bool = False
    sock: socket.socket | None = None
    ws: ClientConnection = field(init=False)
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)     # channel id -> advertised channel
    subscriptions: dict[int, int] = field(default_factory=dict)           # subscription id -> channel id
    received: list[Received] = field(default_factory=list)                # every message read, in order
    _stop: threading.Event = field(default_factory=threading.Event)
    _stack: ExitStack = field(default_factory=ExitStack)
    _thread: threading.Thread | None = None

    def __post_init__(self) -> None:
        # proxy=None: never route loopback traffic through an HTTP proxy from the environment
        self.ws = self._stack.enter_context(connect(self.url, sock=self.sock, subprotocols=list(SUBPROTOCOLS),
                                                    proxy=None, open_timeout=10, max_queue=64))
        if self.ws.subprotocol not in SUBPROTOCOLS:
            raise AssertionError(f"server chose subprotocol {self.ws.subprotocol!r}")

    # ---- reading --------------------------------------------------------------------------
    def _handle_text(self, text: str) -> None:
        msg = json.loads(text)
        if msg["op"] == "serverInfo":
            self.server_info = msg
        elif msg["op"] == "advertise":
            for ch in msg["channels"]:
                self.channels[ch["id"]] = ch
            if self.auto_subscribe:
                self.subscribe([ch["topic"] for ch in msg["channels"]])
        elif msg["op"] == "unadvertise":
            for cid in msg["channelIds"]:
                self.channels.pop(cid, None)

    def poll(self, timeout_s: float) -> Received | None:
        """Read frames for up to `timeout_s` wall seconds; the first message data frame (also appended to
        `received`), else None."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                frame = self.ws.recv(timeout=left)
            except TimeoutError:
                return None
            if isinstance(frame, str):
                self._handle_text(frame)
                continue
            if frame[0] != OP_MESSAGE_DATA:
                continue
            _, sub_id, log_time = _HEADER.unpack_from(frame)
            channel = self.channels[self.subscriptions[sub_id]]
            if channel["encoding"] != "json":
                raise AssertionError(f"{channel['topic']}: unexpected encoding {channel['encoding']!r}")
            payload = bytes(frame[_HEADER.size:])
            got = Received(channel["topic"], log_time, json.loads(payload), payload)
            self.received.append(got)
            return got
        return None

    def wait_topics(self, topics: set[str], timeout_s: float = 10.0) -> dict[str, dict[str, Any]]:
        """Read until every topic in `topics` is advertised; topic -> advertised channel."""
        deadline = time.monotonic() + timeout_s
        while not topics <= self.topics():
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"not advertised within {timeout_s} s: {sorted(topics - self.topics())}")
            self.poll(min(left, 0.2))
        return {ch["topic"]: ch for ch in self.channels.values() if ch["topic"] in topics}

    def topics(self) -> set[str]:
        return {ch["topic"] for ch in self.channels.values()}

    def collect_in_background(self) -> None:
        """Read in a thread from now on, appending every message to `received` (stopped by close)."""
        def run() -> None:
            while not self._stop.is_set():
                try:
                    self.poll(0.1)
                except Exception:          # connection closed by the server or by close()
                    return
        self._thread = threading.Thread(target=run, name="foxglove-client", daemon=True)
        self._thread.start()

    def on(self, topic: str) -> list[Received]:
        return [r for r in list(self.received) if r.topic == topic]

    # ---- writing --------------------------------------------------------------------------
    def subscribe(self, topics: set[str] | list[str]) -> None:
        by_topic = {ch["topic"]: cid for cid, ch in self.channels.items()}
        subs = []
        for topic in topics:
            sub_id = len(self.subscriptions) + 1
            self.subscriptions[sub_id] = by_topic[topic]
            subs.append({"id": sub_id, "channelId": by_topic[topic]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
        self._stack.close()

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
