"""The events a flight log holds on one topic, read back with the mcap reader (shared by the flight tests)."""

from __future__ import annotations

import json
from pathlib import Path

from mcap.reader import make_reader


def events(log: Path, topic: str) -> list[dict]:
    """Every event on `topic`, in log order. An event a ground station logged carries the wall time it was made at
    as ``wall_time_ns``, equal to its MCAP publish time (log times are sim time); that key is checked and left
    out."""
    out = []
    with open(log, "rb") as f:
        for _, _ch, m in make_reader(f).iter_messages(topics=[topic]):
            event = json.loads(m.data)
            if "wall_time_ns" in event:
                assert event.pop("wall_time_ns") == m.publish_time, (topic, event)
            out.append(event)
    return out
