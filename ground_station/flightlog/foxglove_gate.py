"""The live view's front door: a TCP relay that caps the Foxglove clients and bounds what each one costs.

The foxglove-sdk server (0.30) has no connection limit, tells Python of no connection before its first
subscription, and keeps an unread client's messages in a queue of its own. So the view's public port is this
gate's, and the SDK listens on a free port of 127.0.0.1 behind it:
- at most `max_clients` connections; one more is accepted and closed at once (the first refusal while at the
  cap is logged, the rest counted), so idle connections cannot use up the process's file descriptors;
- accepting pauses for a second when the process is out of descriptors (logged once), and never stops for good;
- what the SDK sends a client waits in at most DOWN_BUFFER_BYTES here (and small socket buffers): a client that
  reads too slowly makes the SDK drop its oldest messages (its per-client backlog), never the sim wait;
- what a client sends is read at most UP_RATE_BYTES_S (bursts of UP_BURST_BYTES), so subscribe/unsubscribe
  churn from one client costs the SDK and the view's callbacks a bounded rate;
- one log line per client, when it connects.
Bytes are relayed unchanged in both directions (the WebSocket handshake and frames are the SDK's).
"""

from __future__ import annotations

import errno
import logging
import selectors
import socket
import threading
import time
from typing import cast

log = logging.getLogger("swarm.foxglove")

MAX_CLIENTS = 16
DOWN_BUFFER_BYTES = 256 * 1024   # SDK -> client, per client, in this relay
SOCKET_BUFFER_BYTES = 64 * 1024  # SO_SNDBUF / SO_RCVBUF of the relay's sockets (the kernel doubles it)
UP_RATE_BYTES_S = 4096           # client -> SDK, per client (the Foxglove app sends a few subscriptions)
UP_BURST_BYTES = 64 * 1024
ACCEPT_PAUSE_S = 1.0             # after EMFILE/ENFILE/ENOBUFS/ENOMEM
_OUT_OF_RESOURCES = {errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM}


class _Pair:
    """A client connection and the relay's connection to the SDK for it."""

    __slots__ = ("client", "upstream", "addr", "down", "up", "tokens", "refill_at", "up_paused", "down_paused")

    def __init__(self, client: socket.socket, upstream: socket.socket, addr: str) -> None:
        self.client, self.upstream, self.addr = client, upstream, addr
        self.down = bytearray()          # SDK -> client, not yet taken by the client's socket
        self.up = bytearray()            # client -> SDK, not yet taken by the upstream socket
        self.tokens = float(UP_BURST_BYTES)
        self.refill_at = time.monotonic()
        self.up_paused = False           # client not read: out of tokens, or `up` not drained
        self.down_paused = False         # upstream not read: `down` full


class FoxgloveGate:
    """Listens on `host`:`port` (0 = a free port; `.port`) and relays each client to 127.0.0.1:`upstream_port`."""

    def __init__(self, host: str, port: int, upstream_port: int, max_clients: int = MAX_CLIENTS) -> None:
        if max_clients < 1:
            raise ValueError(f"max_clients must be >= 1, got {max_clients}")
        self.upstream_port, self.max_clients = upstream_port, max_clients
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.listener.bind((host, port))
            self.listener.listen(64)
        except OSError:
            self.listener.close()
            raise
        self.listener.setblocking(False)
        self.port: int = self.listener.getsockname()[1]
        self.selector = selectors.DefaultSelector()
        self.pairs: dict[socket.socket, _Pair] = {}        # both sockets of each pair -> the pair
        self.accepted = self.refused = 0
        self.max_buffered = 0                              # the most bytes one pair held (`down` + `up`)
        self._refusing = False
        self._accept_paused_until = 0.0
        self._out_of_fds_logged = False
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self.selector.register(self._wake_r, selectors.EVENT_READ)
        self.selector.register(self.listener, selectors.EVENT_READ)
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="foxglove-gate", daemon=True)
        self._thread.start()

    @property
    def clients(self) -> int:
        return len(self.pairs) // 2

    # ---- the loop -------------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._closed:
            try:
                events = self.selector.select(0.05)
            except OSError:
                if self._closed:
                    return
                raise
            for key, mask in events:
                sock = cast(socket.socket, key.fileobj)     # (only sockets are registered)
                if sock is self._wake_r:
                    try:
                        self._wake_r.recv(64)
                    except OSError:
                        pass
                elif sock is self.listener:
                    self._accept()
                else:
                    pair = self.pairs.get(sock)
                    if pair is not None:
                        self._serve(pair, sock, mask)
            self._timers()

    def _timers(self) -> None:
        now = time.monotonic()
        if self._accept_paused_until and now >= self._accept_paused_until:
            self._accept_paused_until = 0.0
            self.selector.register(self.listener, selectors.EVENT_READ)
        for pair in {id(p): p for p in self.pairs.values()}.values():
            if pair.up_paused and not pair.up:
                self._refill(pair, now)
                if pair.tokens > 0:
                    pair.up_paused = False
                    self._update(pair)

    def _accept(self) -> None:
        while True:
            try:
                client, addr = self.listener.accept()
            except BlockingIOError:
                return
            except OSError as exc:
                if exc.errno in _OUT_OF_RESOURCES:
                    if not self._out_of_fds_logged:
                        self._out_of_fds_logged = True
                        log.warning("Foxglove live view: cannot accept a client (%s); trying again every %.0f s",
                                    exc.strerror, ACCEPT_PAUSE_S)
                    self.selector.unregister(self.listener)
                    self._accept_paused_until = time.monotonic() + ACCEPT_PAUSE_S
                return
            name = f"{addr[0]}:{addr[1]}"
            if self.clients >= self.max_clients:
                client.close()
                self.refused += 1
                if not self._refusing:
                    self._refusing = True
                    log.warning("Foxglove live view: %d clients already (the most it serves); refusing %s and any "
                                "more until one leaves", self.max_clients, name)
                continue
            self._refusing = False
            try:
                upstream = socket.create_connection(("127.0.0.1", self.upstream_port), timeout=2.0)
            except OSError as exc:
                client.close()
                log.warning("Foxglove live view: client %s dropped: the view's server cannot be reached (%s)",
                            name, exc)
                continue
            for s in (client, upstream):
                s.setblocking(False)
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SOCKET_BUFFER_BYTES)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SOCKET_BUFFER_BYTES)
            pair = _Pair(client, upstream, name)
            self.pairs[client] = self.pairs[upstream] = pair
            self.selector.register(client, selectors.EVENT_READ)
            self.selector.register(upstream, selectors.EVENT_READ)
            self.accepted += 1
            self._out_of_fds_logged = False
            log.info("Foxglove client %s connected (%d of at most %d)", name, self.clients, self.max_clients)

    # ---- relaying -------------------------------------------------------------------------------
    @staticmethod
    def _refill(pair: _Pair, now: float) -> None:
        pair.tokens = min(UP_BURST_BYTES, pair.tokens + (now - pair.refill_at) * UP_RATE_BYTES_S)
        pair.refill_at = now

    def _serve(self, pair: _Pair, sock: socket.socket, mask: int) -> None:
        try:
            if sock is pair.upstream:
                if mask & selectors.EVENT_READ:
                    data = sock.recv(65536)
                    if not data:
                        return self._close(pair)
                    pair.down += data
                    self._flush(pair.client, pair.down)
                if mask & selectors.EVENT_WRITE:
                    self._flush(pair.upstream, pair.up)
            else:
                if mask & selectors.EVENT_READ:
                    self._refill(pair, time.monotonic())
                    if pair.tokens > 0:
                        data = sock.recv(int(min(pair.tokens, 65536)))
                        if not data:
                            return self._close(pair)
                        pair.tokens -= len(data)
                        pair.up += data
                        self._flush(pair.upstream, pair.up)
                    if pair.tokens <= 0:
                        pair.up_paused = True
                if mask & selectors.EVENT_WRITE:
                    self._flush(pair.client, pair.down)
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:                          # reset, broken pipe: the client (or the SDK) is gone
            return self._close(pair)
        self.max_buffered = max(self.max_buffered, len(pair.down) + len(pair.up))
        pair.down_paused = len(pair.down) >= DOWN_BUFFER_BYTES
        if pair.up:
            pair.up_paused = True
        elif pair.tokens > 0:
            pair.up_paused = False
        self._update(pair)

    @staticmethod
    def _flush(sock: socket.socket, buf: bytearray) -> None:
        if buf:
            try:
                n = sock.send(buf)
            except (BlockingIOError, InterruptedError):
                return
            del buf[:n]

    def _update(self, pair: _Pair) -> None:
        """Each socket's interest: read unless paused, write while something waits for it."""
        if pair.client not in self.pairs:
            return
        up_events = (0 if pair.down_paused else selectors.EVENT_READ) | (selectors.EVENT_WRITE if pair.up else 0)
        cl_events = (0 if pair.up_paused else selectors.EVENT_READ) | (selectors.EVENT_WRITE if pair.down else 0)
        for sock, events in ((pair.upstream, up_events), (pair.client, cl_events)):
            registered = sock in self.selector.get_map()
            if events and registered:
                self.selector.modify(sock, events)
            elif events:
                self.selector.register(sock, events)
            elif registered:
                self.selector.unregister(sock)

    def _close(self, pair: _Pair) -> None:
        for sock in (pair.client, pair.upstream):
            if self.pairs.pop(sock, None) is not None and sock in self.selector.get_map():
                self.selector.unregister(sock)
            sock.close()
        log.debug("Foxglove client %s left", pair.addr)

    # ---- lifecycle ------------------------------------------------------------------------------
    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._wake_w.send(b"\0")
        except OSError:
            pass
        self._thread.join(5)
        for pair in {id(p): p for p in self.pairs.values()}.values():
            for sock in (pair.client, pair.upstream):
                sock.close()
        self.pairs.clear()
        for sock in (self.listener, self._wake_r, self._wake_w):
            sock.close()
        self.selector.close()
