"""Telemetry stream rates: per-message intervals on the sim clock, set by REQUEST_DATA_STREAM groups
or MAV_CMD_SET_MESSAGE_INTERVAL, with non-zero defaults so plain pymavlink scripts see telemetry."""

from __future__ import annotations

import math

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
MAX_RATE_HZ = 100.0
MAX_INTERVAL_S = 60.0       # longer intervals are capped, as ArduPilot's set_message_interval caps them at 60 s


GOLDEN = 0.6180339887498949


class StreamScheduler:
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
