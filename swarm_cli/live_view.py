"""`--foxglove [PORT]` of `swarm sim`, `swarm fly` and `swarm demo`: a live Foxglove view of the flight
(ground_station.flightlog.foxglove_live, imported only when a view is asked for, so `swarm sim` without
`--foxglove` loads nothing of the ground station)."""

from __future__ import annotations

import argparse
import logging
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ground_station.flightlog.foxglove_live import FoxgloveLiveView

FOXGLOVE_PORT = 8765     # Foxglove's default for a WebSocket data source


def _port(text: str) -> int:
    if not text.isdigit() or int(text) > 65535:
        raise argparse.ArgumentTypeError(f"--foxglove takes a TCP port 0-65535 (0 = any free port), got {text!r}")
    return int(text)


def add_foxglove_argument(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--foxglove", type=_port, nargs="?", const=FOXGLOVE_PORT, default=None, metavar="PORT",
                   help=f"serve {what} live to Foxglove on ws://localhost:PORT (PORT defaults to {FOXGLOVE_PORT}; "
                        "0 = any free port; needs the foxglove-sdk package)")


@contextmanager
def live_view(port: int | None, host: str = "127.0.0.1", **options: Any) -> Iterator[FoxgloveLiveView | None]:
    """The view on `port` (None: no view) with FoxgloveLiveView `options`, its URL printed, closed on exit.
    LiveViewError (a user error) when the SDK is missing or the port is taken."""
    if port is None:
        yield None
        return
    from ground_station.flightlog.foxglove_live import FoxgloveLiveView, open_connection_hint
    if not logging.getLogger().isEnabledFor(logging.DEBUG):    # the SDK's per-client lines only with -v: the
        logging.getLogger("foxglove").setLevel(logging.WARNING)  # gate logs one line per client (its address;
        logging.getLogger("foxglove.websocket").setLevel(logging.CRITICAL)  # the SDK sees only the gate's)
    view = FoxgloveLiveView(port, host, name="swarm-sitl", **options)
    try:
        print(open_connection_hint(view.port), flush=True)
        yield view
    finally:
        view.close()
