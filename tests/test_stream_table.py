"""The stream schedule in arrays (autopilot.mavlink.streams: StreamTable, StreamScheduler as its row) against the
group-based schedule it replaced (tests/stream_schedule_reference.py), on random rates, requests and looks."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav
from stream_schedule_reference import GroupScheduler

from autopilot.mavlink.streams import STREAM_GROUPS, STREAM_IDS, STREAMABLE, StreamScheduler, StreamTable


def _same_state(new: StreamScheduler, old: GroupScheduler) -> None:
    assert new.earliest_s == old.earliest_s
    assert new.interval_s == old.interval_s
    for mid in STREAM_IDS:
        assert new.next_due_s(mid) == old.next_due_s(mid)
        assert new.interval_us(mid) == old.interval_us(mid)


@pytest.mark.parametrize("seed", range(6))
def test_a_row_of_the_table_schedules_exactly_as_the_groups_did(seed: int) -> None:
    """The same messages due at every look and the same next due times, bit for bit, through default streams,
    SET_MESSAGE_INTERVAL (default, off, any interval), REQUEST_DATA_STREAM groups, looks with and without
    look-ahead and a stall; in a shared table, the other rows untouched."""
    rng = np.random.default_rng(seed)
    phase = float(rng.random())
    table = StreamTable(3)
    new = StreamScheduler(phase, table, row=1)
    bystanders = [StreamScheduler(0.25, table, row=0), StreamScheduler(0.75, table, row=2)]
    before = [(table.next_s[r].copy(), table.interval_s[r].copy()) for r in (0, 2)]
    old = GroupScheduler(phase)
    _same_state(new, old)
    ids = sorted(STREAMABLE)
    now = 0.0
    for _ in range(3000):
        now += float(rng.choice([1 / 240, 4 / 240, 0.0, 0.3, 2.5], p=[0.4, 0.4, 0.1, 0.08, 0.02]))
        op = rng.random()
        if op < 0.08:
            mid = int(rng.choice(ids))
            interval_us = float(rng.choice([0, -1, 1e6 / 50, 1e6 / 3.7, 12345.0, 9e7, 1.0]))
            new.set_interval_us(mid, interval_us, now)
            old.set_interval_us(mid, interval_us, now)
        elif op < 0.1:
            stream = int(rng.choice([*STREAM_GROUPS, mav.MAV_DATA_STREAM_ALL]))
            rate, start = float(rng.choice([0.0, 2.0, 10.0, 50.0, 200.0])), bool(rng.random() < 0.8)
            new.set_group(stream, rate, start, now)
            old.set_group(stream, rate, start, now)
        else:
            ahead = float(rng.choice([0.0, 3.5 / 240]))
            assert sorted(new.due(now, ahead)) == sorted(old.due(now, ahead))
        _same_state(new, old)
    for r, (nxt, interval) in zip((0, 2), before, strict=True):
        assert np.array_equal(table.next_s[r], nxt) and np.array_equal(table.interval_s[r], interval)
    assert all(b.earliest_s < np.inf for b in bystanders)


def test_one_call_for_many_rows_equals_one_look_each() -> None:
    """StreamTable.due_rows over a round of vehicles gives each the messages its own `due` would, and moves
    each schedule on the same way."""
    rng = np.random.default_rng(11)
    n = 6
    shared, alone = StreamTable(n), StreamTable(n)
    phases = rng.random(n).tolist()
    rows_shared = [StreamScheduler(p, shared, r) for r, p in enumerate(phases)]
    rows_alone = [StreamScheduler(p, alone, r) for r, p in enumerate(phases)]
    for r in range(0, n, 2):
        rows_shared[r].set_rate(mav.MAVLINK_MSG_ID_ATTITUDE, 50.0, 0.01 * r)
        rows_alone[r].set_rate(mav.MAVLINK_MSG_ID_ATTITUDE, 50.0, 0.01 * r)
    for tick in range(0, 240 * 10, 4):
        now = tick / 240
        rows = sorted(rng.choice(n, size=int(rng.integers(1, n + 1)), replace=False).tolist())
        columns, starts = shared.due_rows(rows, now, 3.5 / 240)
        for j, r in enumerate(rows):
            assert [STREAM_IDS[c] for c in columns[starts[j]:starts[j + 1]]] == rows_alone[r].due(now, 3.5 / 240)
    assert np.array_equal(shared.next_s, alone.next_s) and np.array_equal(shared.earliest_s, alone.earliest_s)


def test_a_message_that_is_not_streamable_is_refused_with_its_id() -> None:
    with pytest.raises(ValueError, match="message 76 is not streamable"):
        StreamScheduler().set_rate(mav.MAVLINK_MSG_ID_COMMAND_LONG, 10.0)
