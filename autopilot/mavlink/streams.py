"""Telemetry stream rates: per-message intervals on the sim clock, set by REQUEST_DATA_STREAM groups
or MAV_CMD_SET_MESSAGE_INTERVAL, with non-zero defaults so plain pymavlink scripts see telemetry."""

from __future__ import annotations

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import ardupilotmega as mav

# REQUEST_DATA_STREAM groups, as ArduCopter fills them.
STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    mav.MAV_DATA_STREAM_EXTENDED_STATUS: (mav.MAVLINK_MSG_ID_SYS_STATUS, mav.MAVLINK_MSG_ID_MISSION_CURRENT,
                                          mav.MAVLINK_MSG_ID_GPS_RAW_INT,
                                          mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED),
    mav.MAV_DATA_STREAM_POSITION: (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    mav.MAV_DATA_STREAM_EXTRA1: (mav.MAVLINK_MSG_ID_ATTITUDE, mav.MAVLINK_MSG_ID_SIMSTATE,
                                 mav.MAVLINK_MSG_ID_SIM_STATE),
    mav.MAV_DATA_STREAM_EXTRA2: (mav.MAVLINK_MSG_ID_VFR_HUD,),
    mav.MAV_DATA_STREAM_EXTRA3: (mav.MAVLINK_MSG_ID_SYSTEM_TIME, mav.MAVLINK_MSG_ID_BATTERY_STATUS,
                                 mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT, mav.MAVLINK_MSG_ID_DISTANCE_SENSOR,
                                 mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE),
    mav.MAV_DATA_STREAM_RC_CHANNELS: (mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,),
    mav.MAV_DATA_STREAM_RAW_SENSORS: (mav.MAVLINK_MSG_ID_RAW_IMU, mav.MAVLINK_MSG_ID_SCALED_PRESSURE),
}

DEFAULT_RATE_HZ = 4.0
# Messages we stream by default and at what rate (Hz). Everything in STREAM_GROUPS can be streamed.
DEFAULT_RATES_HZ: dict[int, float] = {
    **{mid: DEFAULT_RATE_HZ for group in STREAM_GROUPS.values() for mid in group},
    mav.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mav.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 1.0,
    mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 0.0,
    mav.MAVLINK_MSG_ID_RAW_IMU: 0.0,
    mav.MAVLINK_MSG_ID_SCALED_PRESSURE: 0.0,
}
STREAMABLE = frozenset(DEFAULT_RATES_HZ) | {mav.MAVLINK_MSG_ID_HEARTBEAT}
# a StreamTable's columns: every streamable message, in the default order, then HEARTBEAT
STREAM_IDS: tuple[int, ...] = (*DEFAULT_RATES_HZ, mav.MAVLINK_MSG_ID_HEARTBEAT)
COLUMN_OF: dict[int, int] = {mid: c for c, mid in enumerate(STREAM_IDS)}
MAX_RATE_HZ = 100.0
MAX_INTERVAL_S = 60.0       # longer intervals are capped, as ArduPilot's set_message_interval caps them at 60 s


GOLDEN = 0.6180339887498949


@njit(cache=True)
def _due_rows(next_s, interval_s, earliest_s, rows, now_s, ahead_s, out, starts):     # pragma: no cover - compiled
    """For each row in `rows`: the columns due at now_s (with those due within ahead_s more when any is), each
    rescheduled one interval on (to now_s + interval if that is past); out[starts[j]:starts[j + 1]] are row j's."""
    k = 0
    for j in range(rows.size):
        r = rows[j]
        starts[j] = k
        limit = now_s + 1e-9
        if limit < earliest_s[r]:
            continue
        limit += ahead_s
        earliest = np.inf
        for c in range(next_s.shape[1]):
            t = next_s[r, c]
            if limit >= t:
                out[k] = c
                k += 1
                interval = interval_s[r, c]
                nxt = t + interval
                t = nxt if nxt > now_s else now_s + interval
                next_s[r, c] = t
            if t < earliest:
                earliest = t
        earliest_s[r] = earliest
    starts[rows.size] = k
    return k


class StreamTable:
    """The stream schedules of `n` vehicles in arrays, a row each and a column per STREAM_IDS message: when each is
    next due (inf: not streamed) and its interval. `due_rows` finds a round's due messages for many vehicles in
    one compiled call (a vehicle's `StreamScheduler` is its row)."""

    def __init__(self, n: int) -> None:
        self.next_s = np.full((n, len(STREAM_IDS)), np.inf)
        self.interval_s = np.zeros((n, len(STREAM_IDS)))
        self.earliest_s = np.full(n, np.inf)
        self._out = np.zeros(n * len(STREAM_IDS), dtype=np.int64)
        self._starts = np.zeros(n + 1, dtype=np.int64)
        self.due_rows([], 0.0)       # compiled (or loaded from numba's cache) now, not at a vehicle's first look

    def due_rows(self, rows: list[int], now_s: float, ahead_s: float = 0.0) -> tuple[list[int], list[int]]:
        """StreamScheduler.due for each of `rows` (distinct): (columns, starts), row j's due messages being
        STREAM_IDS[c] for c in columns[starts[j]:starts[j + 1]], in column order."""
        k = _due_rows(self.next_s, self.interval_s, self.earliest_s, np.array(rows, dtype=np.int64), now_s, ahead_s,
                      self._out, self._starts)
        return self._out[:k].tolist(), self._starts[:len(rows) + 1].tolist()


class StreamScheduler:
    """Which streamed messages are due at a given sim time: one vehicle's row of a StreamTable (its own one-row
    table if none is given).

    The default streams of one vehicle start at `phase` (in [0, 1)) of the shortest default interval: as every
    default interval is a multiple of it, a vehicle's default messages of all rates fall due together (one
    update, one datagram: the 1 Hz ones ride along with every fourth 4 Hz batch), while the vehicles of a swarm
    are spread over the loop's ticks instead of all of them sending in the same tick four times a second."""

    def __init__(self, phase: float = 0.0, table: StreamTable | None = None, row: int = 0) -> None:
        self.table = table if table is not None else StreamTable(1)
        self.row = row if table is not None else 0
        self._next = self.table.next_s[self.row]           # views of the row
        self._interval = self.table.interval_s[self.row]
        self._next[:] = np.inf
        self._interval[:] = 0.0
        for mid in DEFAULT_RATES_HZ:
            self.set_rate(mid, None)
        on = self._interval > 0
        offset_s = float(self._interval[on].min()) * (phase % 1.0) if on.any() else 0.0
        self._next[on] = offset_s
        self._set_earliest()

    @property
    def earliest_s(self) -> float:
        """The earliest next due time (inf if nothing is streamed): due() is [] before it."""
        return float(self.table.earliest_s[self.row])

    @property
    def interval_s(self) -> dict[int, float]:
        """The streamed messages' intervals (s), by message id."""
        return {STREAM_IDS[c]: float(v) for c, v in enumerate(self._interval.tolist()) if v > 0}

    def _set_earliest(self) -> None:
        self.table.earliest_s[self.row] = self._next.min()

    def next_due_s(self, msg_id: int) -> float | None:
        """When `msg_id` is next due (None: not streamed)."""
        c = COLUMN_OF.get(msg_id)
        return None if c is None or self._interval[c] <= 0 else float(self._next[c])

    def set_rate(self, msg_id: int, rate_hz: float | None, now_s: float = 0.0) -> None:
        """rate None = default, 0 = off; the interval is kept within 1 / MAX_RATE_HZ .. MAX_INTERVAL_S (so it
        always fits MESSAGE_INTERVAL's int32 microseconds). `msg_id` must be in STREAMABLE."""
        c = COLUMN_OF.get(msg_id)
        if c is None:
            raise ValueError(f"message {msg_id} is not streamable")
        rate = DEFAULT_RATES_HZ.get(msg_id, 0.0) if rate_hz is None else min(rate_hz, MAX_RATE_HZ)
        if rate <= 0:
            self._interval[c], self._next[c] = 0.0, np.inf
        else:
            self._interval[c], self._next[c] = min(1.0 / rate, MAX_INTERVAL_S), now_s
        self._set_earliest()

    def set_interval_us(self, msg_id: int, interval_us: float, now_s: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: 0 default, -1 off, else the interval."""
        if interval_us == 0:
            self.set_rate(msg_id, None, now_s)
        elif interval_us < 0:
            self.set_rate(msg_id, 0.0, now_s)
        else:
            self.set_rate(msg_id, 1e6 / interval_us, now_s)

    def set_group(self, stream_id: int, rate_hz: float, start: bool, now_s: float) -> None:
        """REQUEST_DATA_STREAM: one group (or ALL) at `rate_hz`; stop, or rate 0, switches it off."""
        groups = STREAM_GROUPS.values() if stream_id == mav.MAV_DATA_STREAM_ALL else \
            [STREAM_GROUPS.get(stream_id, ())]
        for group in groups:
            for mid in group:
                self.set_rate(mid, rate_hz if start else 0.0, now_s)

    def interval_us(self, msg_id: int) -> int:
        """For MESSAGE_INTERVAL: -1 off, else microseconds."""
        c = COLUMN_OF.get(msg_id)
        return -1 if c is None or self._interval[c] <= 0 else int(round(float(self._interval[c]) * 1e6))

    def due(self, now_s: float, ahead_s: float = 0.0) -> list[int]:
        """Message ids to send now; each is rescheduled one interval on (no bursts after a stall). When something is
        due, messages due within `ahead_s` more go with it: the caller's next look comes `ahead_s` later, so each is
        as early as it would otherwise be late, on the same average rate, in one datagram instead of two."""
        if now_s + 1e-9 < self.table.earliest_s[self.row]:
            return []
        columns, _ = self.table.due_rows([self.row], now_s, ahead_s)
        return [STREAM_IDS[c] for c in columns]
