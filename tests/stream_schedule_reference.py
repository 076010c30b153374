"""The stream schedule as it was before autopilot.mavlink.streams kept it in arrays (StreamTable): one vehicle's
messages in groups of (next due s, interval s) in a dict. Kept as the reference the table is checked against
(tests/test_stream_table.py): the same messages due at every call, the same next due times."""

from __future__ import annotations

import math

from autopilot.mavlink.streams import DEFAULT_RATES_HZ, MAX_INTERVAL_S, MAX_RATE_HZ, StreamScheduler


class GroupScheduler:
    """Which streamed messages are due at a given sim time.

    The default streams of one vehicle start at `phase` (in [0, 1)) of the shortest default interval: as every
    default interval is a multiple of it, a vehicle's default messages of all rates fall due together (one
    update, one datagram: the 1 Hz ones ride along with every fourth 4 Hz batch), while the vehicles of a swarm
    are spread over the loop's ticks instead of all of them sending in the same tick four times a second.
    Messages due at the same time with the same interval are kept together, so `due` costs per group, not per
    message."""

    def __init__(self, phase: float = 0.0) -> None:
        self.interval_s: dict[int, float] = {}
        self._groups: dict[tuple[float, float], list[int]] = {}     # (next due s, interval s) -> message ids
        self.earliest_s = math.inf     # the earliest next due time (inf if none): due() is [] before it
        for mid in DEFAULT_RATES_HZ:
            self.set_rate(mid, None)
        offset_s = min(self.interval_s.values(), default=0.0) * (phase % 1.0)
        for mid in list(self.interval_s):
            self._schedule(mid, offset_s)

    def next_due_s(self, msg_id: int) -> float | None:
        """When `msg_id` is next due (None: not streamed)."""
        return next((t for (t, _), mids in self._groups.items() if msg_id in mids), None)

    def _unschedule(self, msg_id: int) -> None:
        for key, mids in self._groups.items():
            if msg_id in mids:
                mids.remove(msg_id)
                if not mids:
                    del self._groups[key]
                break

    def _schedule(self, msg_id: int, due_s: float) -> None:
        self._unschedule(msg_id)
        self._groups.setdefault((due_s, self.interval_s[msg_id]), []).append(msg_id)
        self.earliest_s = min(self._groups)[0]         # keys are (due s, interval s): the earliest due first

    def set_rate(self, msg_id: int, rate_hz: float | None, now_s: float = 0.0) -> None:
        """rate None = default, 0 = off; the interval is kept within 1 / MAX_RATE_HZ .. MAX_INTERVAL_S (so it
        always fits MESSAGE_INTERVAL's int32 microseconds)."""
        rate = DEFAULT_RATES_HZ.get(msg_id, 0.0) if rate_hz is None else min(rate_hz, MAX_RATE_HZ)
        if rate <= 0:
            self.interval_s.pop(msg_id, None)
            self._unschedule(msg_id)
            self.earliest_s = min(self._groups)[0] if self._groups else math.inf
            return
        self.interval_s[msg_id] = min(1.0 / rate, MAX_INTERVAL_S)
        self._schedule(msg_id, now_s)

    def interval_us(self, msg_id: int) -> int:
        """For MESSAGE_INTERVAL: -1 off, else microseconds."""
        interval = self.interval_s.get(msg_id)
        return -1 if interval is None else int(round(interval * 1e6))

    def due(self, now_s: float, ahead_s: float = 0.0) -> list[int]:
        """Message ids to send now; each is rescheduled one interval on (no bursts after a stall). When something is
        due, messages due within `ahead_s` more go with it: the caller's next look comes `ahead_s` later, so each is
        as early as it would otherwise be late, on the same average rate, in one datagram instead of two."""
        limit = now_s + 1e-9
        if limit < self.earliest_s:
            return []
        limit += ahead_s
        groups = self._groups
        out: list[int] = []
        moved = []
        for key in [k for k in groups if limit >= k[0]]:
            mids = groups.pop(key)
            t, interval = key
            nxt = t + interval
            moved.append(((nxt if nxt > now_s else now_s + interval, interval), mids))
            out += mids
        for later, mids in moved:                 # after: a group is rescheduled once per call
            if later in groups:
                groups[later] += mids
            else:
                groups[later] = mids
        self.earliest_s = min(groups)[0]
        return out


# the requests on top of set_rate (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM) are the same code for both
GroupScheduler.set_interval_us = StreamScheduler.set_interval_us
GroupScheduler.set_group = StreamScheduler.set_group
