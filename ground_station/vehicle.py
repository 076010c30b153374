"""`Vehicle`: commands to one vehicle over its link, with acknowledgement, retry and timeout, and
waits on its telemetry. Errors name the vehicle, the URL, the MAV_RESULT and the STATUSTEXT reason."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from pymavlink import mavutil

from frames import enu_to_ned_one, yaw_enu_to_ned_one
from ground_station.link import LinkError, VehicleLink
from ground_station.state import VehicleState

mavlink = mavutil.mavlink
VEL_ONLY_MASK = 0x0DC7          # velocity only, yaw ignored
YAW_IGNORE_BIT = 0x0400
POS_VEL_MASK = 0x0DC0           # position and velocity (feed-forward), yaw ignored
POS_ONLY_MASK = 0x0DF8          # position only; add 0x0400 to ignore yaw
STALE_LINK_S = 3.0


def result_name(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else str(result)


def command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else str(command)


class CommandError(Exception):
    """A command was refused or never acknowledged."""

    user_error = True      # swarm_cli prints it as one line, exit 2


class NoAckError(CommandError):
    """A command got no COMMAND_ACK after every retry (the vehicle may still have carried it out)."""


class Vehicle:
    def __init__(self, link: VehicleLink) -> None:
        self.link = link
        self.sysid = link.sysid
        self._velocity: np.ndarray | None = None
        self._stream_thread: threading.Thread | None = None
        self._stream_stop = threading.Event()
        self.setpoints_sent = 0

    @property
    def state(self) -> VehicleState:
        return self.link.state

    def __repr__(self) -> str:
        return f"Vehicle(sysid={self.sysid}, url={self.link.url!r})"

    # ---- waiting ----------------------------------------------------------------------------
    def check_alive(self) -> None:
        """Raise LinkError once nothing has come from the vehicle for STALE_LINK_S wall seconds."""
        s = self.state
        if s.last_message_wall_s and time.monotonic() - s.last_message_wall_s > STALE_LINK_S:
            lost = self.link.lost_reason
            raise LinkError(f"vehicle {self.sysid} at {self.link.url}: no telemetry for "
                            f"{time.monotonic() - s.last_message_wall_s:.1f} s"
                            + (f" (link lost: {lost})" if lost else ""))

    def wait_until(self, predicate: Callable[[VehicleState], bool], timeout_sim_s: float, what: str,
                   poll_s: float = 0.05) -> None:
        """Wait until `predicate(state)`, for at most `timeout_sim_s` of the vehicle's sim time (looked at every
        `poll_s` wall seconds: a step of 128 vehicles waits in 128 threads)."""
        start_sim = self.state.sim_time_s
        start_wall = time.monotonic()
        while not predicate(self.state):
            if self.state.last_message_wall_s == 0.0 and time.monotonic() - start_wall > STALE_LINK_S:
                raise LinkError(f"vehicle {self.sysid} at {self.link.url}: no telemetry received")
            self.check_alive()
            if self.state.sim_time_s - start_sim > timeout_sim_s:
                raise TimeoutError(f"vehicle {self.sysid}: timed out after {timeout_sim_s:g} s waiting for {what}")
            time.sleep(poll_s)

    def wait_heartbeat(self, timeout_wall_s: float = 10.0) -> None:
        """Wait (on the link's condition, woken by the first heartbeat) for the vehicle's first HEARTBEAT."""
        deadline = time.monotonic() + timeout_wall_s
        while self.state.heartbeat_wall_s == 0.0:
            with self.link.cond:
                if self.state.heartbeat_wall_s == 0.0:
                    self.link.cond.wait(max(0.0, min(0.5, deadline - time.monotonic())))
            if self.state.heartbeat_wall_s == 0.0 and time.monotonic() > deadline:
                hint = " (is `swarm sim` running, and pushing to this port?)" if self.link.rx_count == 0 else ""
                raise LinkError(f"vehicle {self.sysid} at {self.link.url}: no heartbeat within {timeout_wall_s:g} s"
                                + hint)

    def wait_ready(self, timeout_sim_s: float = 30.0) -> None:
        """Heartbeat, a position, home and the pre-arm check bit: ready to arm."""
        self.wait_heartbeat()
        self.wait_until(lambda s: s.has_position and s.prearm_ok, timeout_sim_s, "ready to arm")

    # ---- commands ---------------------------------------------------------------------------
    def _recent_reason(self, since_wall_s: float) -> str:
        texts = [t for (w, sev, t) in self.state.statustexts if w >= since_wall_s - 0.05 and sev <= 4]
        return texts[-1] if texts else ""

    def command(self, command: int, params: Sequence[float] = (), timeout_s: float = 1.0, retries: int = 5,
                check: bool = True) -> int:
        """COMMAND_LONG with retry until its COMMAND_ACK; raises CommandError unless ACCEPTED (check)."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        sent_at = time.monotonic()
        with self.link.expect(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command) as waiter:
            for attempt in range(retries + 1):
                self.link.mav.command_long_send(self.sysid, 1, command, attempt, *p)
                ack = waiter.wait(timeout_s)
                if ack is not None:
                    break
                self.check_alive()
            else:
                raise NoAckError(f"vehicle {self.sysid} at {self.link.url}: {command_name(command)} not "
                                   f"acknowledged after {retries + 1} tries")
        if check and ack.result != mavlink.MAV_RESULT_ACCEPTED:
            time.sleep(0.05)
            reason = self._recent_reason(sent_at)
            raise CommandError(f"vehicle {self.sysid}: {command_name(command)} refused: {result_name(ack.result)}"
                               + (f" ({reason})" if reason else ""))
        return ack.result

    def set_mode(self, name: str, timeout_sim_s: float = 5.0) -> None:
        mapping = {name: number for number, name in mavutil.mode_mapping_acm.items()}
        if name.upper() not in mapping:
            raise CommandError(f"vehicle {self.sysid}: unknown mode {name!r}; modes: {', '.join(sorted(mapping))}")
        self.command(mavlink.MAV_CMD_DO_SET_MODE, [mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mapping[name.upper()]])
        self.wait_until(lambda s: s.mode == name.upper(), timeout_sim_s, f"mode {name.upper()}")

    def arm(self, force: bool = False, timeout_sim_s: float = 5.0) -> None:
        self._arm_disarm(True, force)
        self.wait_until(lambda s: s.armed, timeout_sim_s, "armed")

    def disarm(self, force: bool = False, timeout_sim_s: float = 5.0) -> None:
        self._arm_disarm(False, force)
        self.wait_until(lambda s: not s.armed, timeout_sim_s, "disarmed")

    def _arm_disarm(self, arm: bool, force: bool) -> None:
        code = (2989 if arm else 21196) if force else 0
        try:
            self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1 if arm else 0, code])
        except NoAckError:
            time.sleep(0.3)     # every ACK lost on a bad link: the heartbeat says whether it worked
            if self.state.armed != arm:
                raise

    def takeoff(self, alt_m: float, wait: bool = True, timeout_sim_s: float = 30.0) -> None:
        try:
            self.command(mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, math.nan, 0, 0, alt_m])
        except CommandError:
            # on a lossy link the first try may have worked and only its ACK was lost: a retry is then
            # refused ("already flying"); accept that when telemetry shows the climb
            time.sleep(0.3)
            if self.state.landed_state not in ("TAKEOFF", "IN_AIR") and not self.state.relative_alt_m > 0.1:
                raise
        if wait:
            self.wait_until(lambda s: s.relative_alt_m >= alt_m * 0.9, timeout_sim_s, f"altitude {alt_m:g} m")

    def land(self, wait: bool = True, timeout_sim_s: float = 60.0) -> None:
        self.command(mavlink.MAV_CMD_NAV_LAND)
        if wait:
            self.wait_until(lambda s: not s.armed, timeout_sim_s, "landed and disarmed")

    def rtl(self, wait: bool = True, timeout_sim_s: float = 120.0) -> None:
        self.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
        if wait:
            self.wait_until(lambda s: not s.armed, timeout_sim_s, "returned, landed and disarmed")

    # ---- setpoints --------------------------------------------------------------------------
    def send_position(self, pos_enu_m: Sequence[float] | np.ndarray, yaw_enu_rad: float | None = None) -> None:
        """A GUIDED position target in the local frame (SET_POSITION_TARGET_LOCAL_NED)."""
        n, e, d = enu_to_ned_one(*pos_enu_m)
        mask = 0x0DF8 if yaw_enu_rad is not None else 0x0DF8 | 0x0400
        yaw = yaw_enu_to_ned_one(yaw_enu_rad) if yaw_enu_rad is not None else 0.0
        self.link.mav.set_position_target_local_ned_send(0, self.sysid, 1, mavlink.MAV_FRAME_LOCAL_NED, mask,
                                                         n, e, d, 0, 0, 0, 0, 0, 0, yaw, 0)
        self.setpoints_sent += 1

    def send_velocity(self, vel_enu_m_s: Sequence[float] | np.ndarray, yaw_enu_rad: float | None = None) -> None:
        """One GUIDED velocity setpoint, with a heading if given (renew it within GUID_TIMEOUT, or use a
        velocity stream)."""
        vn, ve, vd = enu_to_ned_one(*vel_enu_m_s)
        mask = VEL_ONLY_MASK if yaw_enu_rad is None else VEL_ONLY_MASK & ~YAW_IGNORE_BIT
        yaw = 0.0 if yaw_enu_rad is None else yaw_enu_to_ned_one(yaw_enu_rad)
        self.link.mav.set_position_target_local_ned_send(0, self.sysid, 1, mavlink.MAV_FRAME_LOCAL_NED,
                                                         mask, 0, 0, 0, vn, ve, vd, 0, 0, 0, yaw, 0)
        self.setpoints_sent += 1

    def send_position_velocity(self, pos_enu_m: Sequence[float] | np.ndarray,
                               vel_enu_m_s: Sequence[float] | np.ndarray) -> None:
        """A GUIDED position target with a velocity feed-forward (a moving setpoint, as a path follower sends)."""
        n, e, d = enu_to_ned_one(*pos_enu_m)
        vn, ve, vd = enu_to_ned_one(*vel_enu_m_s)
        self.link.mav.set_position_target_local_ned_send(0, self.sysid, 1, mavlink.MAV_FRAME_LOCAL_NED,
                                                         POS_VEL_MASK, n, e, d, vn, ve, vd, 0, 0, 0, 0, 0)
        self.setpoints_sent += 1

    def goto(self, pos_enu_m: Sequence[float], tolerance_m: float = 0.2, timeout_sim_s: float = 60.0,
             wait: bool = True) -> None:
        target = np.asarray(pos_enu_m, dtype=float)
        self.send_position(target)
        if not wait:
            return
        start = self.state.sim_time_s
        what = f"position {target.round(2).tolist()}"
        while True:     # re-send each sim second: a setpoint is a message, not a command, and may be lost
            try:
                self.wait_until(lambda s: bool(np.linalg.norm(s.pos_enu_m - target) <= tolerance_m), 1.0, what)
                return
            except TimeoutError:
                if self.state.sim_time_s - start > timeout_sim_s:
                    raise TimeoutError(f"vehicle {self.sysid}: timed out after {timeout_sim_s:g} s waiting for "
                                       f"{what}") from None
                self.send_position(target)

    def stream_velocity(self, vel_enu_m_s: Sequence[float] | None, rate_hz: float = 10.0) -> None:
        """Set the velocity that a background thread re-sends at `rate_hz` (None stops the stream)."""
        self._velocity = None if vel_enu_m_s is None else np.asarray(vel_enu_m_s, dtype=float)
        if self._velocity is None:
            self._stream_stop.set()
            if self._stream_thread is not None:
                self._stream_thread.join(timeout=1.0)
            self._stream_thread = None
            return
        if self._stream_thread is None:
            self._stream_stop.clear()
            self._stream_thread = threading.Thread(target=self._stream_loop, args=(1.0 / rate_hz,),
                                                   name=f"velocity-{self.sysid}", daemon=True)
            self._stream_thread.start()
        self.send_velocity(self._velocity)

    def _stream_loop(self, period_s: float) -> None:
        while not self._stream_stop.wait(period_s):
            v = self._velocity
            if v is not None:
                self.send_velocity(v)

    # ---- parameters -------------------------------------------------------------------------
    def set_param(self, name: str, value: float, timeout_s: float = 1.0, retries: int = 3) -> float:
        """PARAM_SET and wait for the echo; raises CommandError if the vehicle kept another value."""
        key = name.upper()
        with self.link.expect(lambda m: m.get_type() == "PARAM_VALUE" and _pid(m.param_id) == key) as waiter:
            for _ in range(retries + 1):
                self.link.mav.param_set_send(self.sysid, 1, key.encode(), float(value),
                                             mavlink.MAV_PARAM_TYPE_REAL32)
                echo = waiter.wait(timeout_s)
                if echo is not None:
                    break
            else:
                raise CommandError(f"vehicle {self.sysid}: PARAM_SET {key} not echoed (unknown parameter?)")
        if not math.isclose(echo.param_value, float(value), rel_tol=1e-6, abs_tol=1e-6):
            time.sleep(0.05)
            reason = self._recent_reason(time.monotonic() - 1.0)
            raise CommandError(f"vehicle {self.sysid}: {key}={value} refused, kept {echo.param_value:g}"
                               + (f" ({reason})" if reason else ""))
        return echo.param_value

    def get_param(self, name: str, timeout_s: float = 1.0, retries: int = 3) -> float:
        key = name.upper()
        with self.link.expect(lambda m: m.get_type() == "PARAM_VALUE" and _pid(m.param_id) == key) as waiter:
            for _ in range(retries + 1):
                self.link.mav.param_request_read_send(self.sysid, 1, key.encode(), -1)
                msg = waiter.wait(timeout_s)
                if msg is not None:
                    return msg.param_value
        raise CommandError(f"vehicle {self.sysid}: parameter {key} not received (unknown parameter?)")

    def request_interval(self, msg_id: int, rate_hz: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for one message (rate 0 switches it off)."""
        self.request_intervals({msg_id: rate_hz})

    def request_intervals(self, rates_hz: Mapping[int, float]) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for several messages, one after another (rate 0 switches one off); run it
        for many vehicles at once with `GroundStation.each`."""
        for msg_id, rate in rates_hz.items():
            self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [msg_id, -1.0 if rate <= 0 else 1e6 / rate])

    def close(self) -> None:
        self.stream_velocity(None)


def _pid(raw) -> str:
    text = raw.decode(errors="replace") if isinstance(raw, bytes) else raw
    return text.rstrip("\x00").strip().upper()
