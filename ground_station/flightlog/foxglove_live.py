"""The live view: the flight log's topics served to Foxglove over its WebSocket protocol.

:class:`FoxgloveLiveView` is a :class:`~.records.RecordSink`, like the MCAP writer: whoever writes poses,
fixes, the scene, status texts and events to a log can hand the same calls to a live view, and Foxglove
(Open connection -> Foxglove WebSocket -> ``ws://localhost:8765``) shows the topics the log would hold,
with the same schemas. The server is the official ``foxglove-sdk`` (``pip install 'swarm-sitl[foxglove]'``).

Publishing never blocks the caller: the SDK queues up to ``backlog`` messages per client and drops the
oldest when a client reads too slowly. The public port is a :class:`~.foxglove_gate.FoxgloveGate`'s: at most
``max_clients`` clients (16), a bounded buffer for each and a bounded rate of what each sends, one log line per
client; the SDK's server listens behind it on a free port of 127.0.0.1.

A periodic topic (pose, fix, state) is sent at most ``max_rate_hz`` times per second of message time, and
its message is not even built while no client subscribes to it.
A topic is advertised when its first message comes, which therefore reaches no client yet; so one-off
topics (the scene, events, log lines) are latched: their last message is sent again when a client
subscribes, so a late subscriber gets the scene and, say, ``/mission/result``. The SDK's Python API cannot
address one client (its ``Client`` has no sink id), so the resend goes to every subscriber of the topic; it is
sent at most once per LATCH_RESEND_S per topic (subscriptions meanwhile are served by one resend at the end of
that time), so subscribe/unsubscribe churn cannot multiply the scene. ``/log`` is advertised at
start, so that "Arming motors" is not lost behind the next line.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from typing import Any, cast

from . import schemas as S
from .foxglove_gate import MAX_CLIENTS, FoxgloveGate
from .records import LOG_TOPIC, Record, RecordSink, dumps_json

DEFAULT_RATE_HZ = 30.0
LINGER_S = 0.25          # close() waits this long after the newest advertisement, for its subscribers
LATCH_RESEND_S = 0.25    # a latched topic's last message is sent again at most this often
INSTALL_HINT = "pip install 'swarm-sitl[foxglove]' (or: pip install foxglove-sdk)"


class LiveViewError(Exception):
    """The live view could not start: the SDK is missing or the port cannot be bound (a user error)."""

    user_error = True


def open_connection_hint(port: int) -> str:
    """The line the commands print so a user knows where to point Foxglove."""
    return (f"Foxglove live view on ws://localhost:{port} "
            "(Foxglove: Open connection -> Foxglove WebSocket -> that URL)")


class _Listener:
    """SDK callbacks, on the server's thread (the SDK has registered the subscription and holds none of its
    locks by then, so logging from here is safe)."""

    def __init__(self, view: FoxgloveLiveView) -> None:
        self.view = view

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.view._send_latched(channel.topic)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        return None


class FoxgloveLiveView(RecordSink):
    """A Foxglove WebSocket server on `host`:`port` (0 = any free port; see ``.port``; Foxglove's usual
    port is 8765)."""

    def __init__(self, port: int, host: str = "127.0.0.1", name: str = "swarm-sitl",
                 max_rate_hz: float | None = DEFAULT_RATE_HZ, backlog: int = 1024,
                 max_clients: int = MAX_CLIENTS) -> None:
        try:
            import foxglove
        except ImportError as exc:
            raise LiveViewError(f"the Foxglove live view needs the foxglove-sdk package: {INSTALL_HINT}") from exc
        if max_rate_hz is not None and max_rate_hz <= 0:
            raise ValueError(f"max_rate_hz must be > 0, got {max_rate_hz}")
        self._fox = foxglove
        self._ctx = foxglove.Context()     # our own: two views in one process never share channels
        self._lock = threading.RLock()
        self._channels: dict[str, Any] = {}
        self._due_ns: dict[str, int] = {}        # periodic topic -> earliest message time it is due again
        self._period_ns = 0 if max_rate_hz is None else int(1e9 / max_rate_hz)
        self._periodic: set[str] = set()   # pose, fix and state topics (rate-bounded, never latched)
        self._latched: dict[str, tuple[int, Record]] = {}   # every other topic -> its last message
        self._closed = False
        self._advertised_at = 0.0
        self._resent_at: dict[str, float] = {}            # latched topic -> when its last resend went out
        self._resend_timers: dict[str, threading.Timer] = {}
        self.published = 0                 # messages handed to the SDK
        self.resends = 0                   # latched messages sent again for new subscribers
        try:
            # (_Listener has only the callbacks it needs; the SDK's ServerListener Protocol lists all of them)
            self._server = foxglove.start_server(name=name, host="127.0.0.1", port=0, context=self._ctx,
                                                 server_listener=_Listener(self),  # type: ignore[arg-type]
                                                 message_backlog_size=backlog)
        except Exception as exc:           # the SDK raises its own error types for a bind failure
            raise LiveViewError(f"Foxglove live view: cannot start its server: {exc}") from None
        try:
            self.gate = FoxgloveGate(host, int(port), int(self._server.port), max_clients)
        except OSError as exc:
            self._server.stop()
            raise LiveViewError(f"Foxglove live view: cannot listen on {host}:{port}: {exc.strerror or exc}") from None
        self.host = host
        self.port = self.gate.port
        # a channel is advertised when first used, so its first message reaches nobody: /log, whose first
        # message may be the only one for a while ("Arming motors"), is advertised from the start
        self._channel(Record(LOG_TOPIC, S.LOG, {}))

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    # ---- RecordSink -------------------------------------------------------------------------
    def _channel(self, record: Record) -> Any:
        ch = self._channels.get(record.topic)
        if ch is None:                     # creating the channel advertises it to every client
            ch = self._fox.Channel(record.topic, schema=dict(record.schema), context=self._ctx)
            self._channels[record.topic] = ch
            self._advertised_at = time.monotonic()
        return ch

    def _due(self, topics: Sequence[str], t_ns: int) -> bool:
        with self._lock:
            if self._closed:
                return False
            self._periodic.update(topics)
            chans = [self._channels.get(t) for t in topics]
            if all(c is not None and not c.has_sinks() for c in chans):
                return False               # advertised, nobody subscribed: build nothing
            due = self._due_ns.get(topics[0])
            if due is not None and t_ns < due:
                return False
            # keep the phase while on schedule (30 Hz from 50 Hz telemetry, not 25), start afresh after a gap
            on_time = due is not None and t_ns - due < self._period_ns
            self._due_ns[topics[0]] = (cast(int, due) if on_time else t_ns) + self._period_ns
            return True

    def _emit(self, t_ns: int, records: Sequence[Record]) -> None:
        with self._lock:
            if self._closed:
                return
            for r in records:
                if r.topic not in self._periodic:
                    self._latched[r.topic] = (t_ns, r)
                ch = self._channel(r)
                if ch.has_sinks():
                    ch.log(dumps_json(r.message), log_time=t_ns)
                    self.published += 1

    def _send_latched(self, topic: str) -> None:
        """The last message of a one-off topic, for a client that has just subscribed to it: at once, or, if
        it was sent less than LATCH_RESEND_S ago, once at the end of that time for every subscriber meanwhile
        (the SDK cannot address one client: a client subscribed before gets it again)."""
        with self._lock:
            if self._closed or topic not in self._latched or topic in self._resend_timers:
                return
            wait_s = self._resent_at.get(topic, -LATCH_RESEND_S) + LATCH_RESEND_S - time.monotonic()
            if wait_s > 0:
                timer = threading.Timer(wait_s, self._resend, args=(topic,))
                timer.daemon = True
                self._resend_timers[topic] = timer
                timer.start()
                return
            self._resend_now(topic)

    def _resend(self, topic: str) -> None:
        with self._lock:
            self._resend_timers.pop(topic, None)
            if not self._closed:
                self._resend_now(topic)

    def _resend_now(self, topic: str) -> None:
        t_ns, r = self._latched[topic]
        self._resent_at[topic] = time.monotonic()
        ch = self._channel(r)
        if ch.has_sinks():
            ch.log(dumps_json(r.message), log_time=t_ns)
            self.published += 1
            self.resends += 1

    # ---- lifecycle ----------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the server (clients see the connection close). Idempotent. A topic advertised just now
        (e.g. ``/mission/result``) gets LINGER_S for its subscribers to receive its latched message."""
        wait_s = LINGER_S - (time.monotonic() - self._advertised_at)
        if wait_s > 0 and not self._closed:
            time.sleep(wait_s)
        with self._lock:
            if self._closed:
                return
            self._closed = True
            channels, self._channels = list(self._channels.values()), {}
            timers, self._resend_timers = list(self._resend_timers.values()), {}
        for timer in timers:
            timer.cancel()
        self.gate.close()                  # the clients first: the SDK then sees each connection close
        for ch in channels:
            ch.close()
        self._server.stop()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> FoxgloveLiveView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
