"""SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT decoded into GUIDED targets in ENU.

type_mask bits: 0-2 ignore position, 3-5 ignore velocity, 6-8 ignore acceleration, 9 force,
10 ignore yaw, 11 ignore yaw rate. Frames LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED
(body frames rotate x/y by the vehicle's heading; offset frames add the current position, as
ArduCopter does)."""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.guided import setpoint_problems
from autopilot.modes import Result, VehicleAutopilot
from frames import global_to_local_enu, ned_to_enu, yaw_enu_to_ned, yaw_ned_to_enu

IGNORE_POS, IGNORE_VEL, IGNORE_ACC = 0b111, 0b111 << 3, 0b111 << 6
FORCE, IGNORE_YAW, IGNORE_YAW_RATE = 1 << 9, 1 << 10, 1 << 11
LOCAL_FRAMES = (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_OFFSET_NED, mav.MAV_FRAME_BODY_NED,
                mav.MAV_FRAME_BODY_OFFSET_NED)
AMSL_FRAMES = (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT)
GLOBAL_FRAMES = (*AMSL_FRAMES, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                 mav.MAV_FRAME_GLOBAL_TERRAIN_ALT, mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)


def _rotate_heading(ned_xy: np.ndarray, heading_rad: float) -> np.ndarray:
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    return np.array([c * ned_xy[0] - s * ned_xy[1], s * ned_xy[0] + c * ned_xy[1]])


def _yaw(msg, ap: VehicleAutopilot, relative: bool) -> tuple[float | None, float | None]:
    yaw = yaw_rate = None
    if not msg.type_mask & IGNORE_YAW:
        yaw = float(yaw_ned_to_enu(msg.yaw)) if not relative else ap.yaw - msg.yaw
    if not msg.type_mask & IGNORE_YAW_RATE:
        yaw_rate = -float(msg.yaw_rate)          # NED yaw rate is clockwise-positive
    return yaw, yaw_rate


def _check(ap: VehicleAutopilot, msg, pos_fields: list[float]) -> Result | None:
    """Refusal (not GUIDED / not flying: ignored; force bit, NaN or absurd values in the fields the type_mask
    selects: the vehicle stops) or None when the setpoint can be flown. Ignored fields may hold anything.
    The limits are GUIDED's own (`autopilot.guided.setpoint_problems`), the ones every setpoint goes through."""
    why = ap.guided_refusal()
    if why is not None:
        return False, why
    mask = msg.type_mask
    if mask & FORCE:
        return ap.reject_setpoint("force")
    rates: list[float] = []
    if not mask & IGNORE_VEL:
        rates += [msg.vx, msg.vy, msg.vz]
    if not mask & IGNORE_ACC:
        rates += [msg.afx, msg.afy, msg.afz]
    angles = [v for bit, v in ((IGNORE_YAW, msg.yaw), (IGNORE_YAW_RATE, msg.yaw_rate)) if not mask & bit]
    problem = setpoint_problems(1, pos=None if mask & IGNORE_POS else np.array([pos_fields], dtype=float),
                                rates=np.array([rates], dtype=float) if rates else None,
                                angles=np.array([angles], dtype=float) if angles else None)[0]
    return ap.reject_setpoint(problem) if problem else None


def _used_vectors(msg, pos_fields: list[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity, acceleration as arrays; the ones the type_mask ignores are zero (they may hold junk)."""
    mask = msg.type_mask
    zero = np.zeros(3)
    pos = zero.copy() if mask & IGNORE_POS else np.array(pos_fields, dtype=float)
    vel = zero.copy() if mask & IGNORE_VEL else np.array([msg.vx, msg.vy, msg.vz], dtype=float)
    acc = zero.copy() if mask & IGNORE_ACC else np.array([msg.afx, msg.afy, msg.afz], dtype=float)
    return pos, vel, acc


def _apply(ap: VehicleAutopilot, mask: int, pos_enu: np.ndarray | None, vel_ned: np.ndarray, acc_ned: np.ndarray,
           yaw: float | None, yaw_rate: float | None) -> Result:
    use_pos, use_vel, use_acc = not mask & IGNORE_POS, not mask & IGNORE_VEL, not mask & IGNORE_ACC
    vel, acc = ned_to_enu(vel_ned), ned_to_enu(acc_ned)
    if use_pos and pos_enu is not None:
        return ap.guided_position(pos_enu, yaw, yaw_rate, vel_ff=vel if use_vel else None)
    if use_vel:
        return ap.guided_velocity(vel, yaw, yaw_rate)
    if use_acc:
        return ap.guided_accel(acc, yaw, yaw_rate)
    return False, "setpoint selects no position, velocity or acceleration"


def apply_local_ned(ap: VehicleAutopilot, msg) -> Result:
    """SET_POSITION_TARGET_LOCAL_NED: ignored unless flying in GUIDED; frames other than the four local/body
    ones stop the vehicle."""
    refusal = _check(ap, msg, [msg.x, msg.y, msg.z])
    if refusal is not None:
        return refusal
    frame = msg.coordinate_frame
    if frame not in LOCAL_FRAMES:
        return ap.reject_setpoint(f"frame {frame}")
    pos, vel, acc = _used_vectors(msg, [msg.x, msg.y, msg.z])
    body = frame in (mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED)
    if body:
        heading = float(yaw_enu_to_ned(ap.yaw))
        pos[:2], vel[:2], acc[:2] = (_rotate_heading(v[:2], heading) for v in (pos, vel, acc))
    pos_enu = ned_to_enu(pos)
    if frame != mav.MAV_FRAME_LOCAL_NED:
        pos_enu = pos_enu + ap.pos
    yaw, yaw_rate = _yaw(msg, ap, relative=frame == mav.MAV_FRAME_BODY_OFFSET_NED)
    return _apply(ap, msg.type_mask, pos_enu, vel, acc, yaw, yaw_rate)


def apply_global_int(ap: VehicleAutopilot, msg, origin: tuple[float, float, float]) -> Result:
    """SET_POSITION_TARGET_GLOBAL_INT: lat/lon in degE7, altitude AMSL or above home by frame."""
    refusal = _check(ap, msg, [msg.alt])
    if refusal is not None:
        return refusal
    frame = msg.coordinate_frame
    if frame not in GLOBAL_FRAMES:
        return ap.reject_setpoint(f"frame {frame}")
    pos_enu = None
    if not msg.type_mask & IGNORE_POS:
        if abs(msg.lat_int) > 90e7 or abs(msg.lon_int) > 180e7:
            return ap.reject_setpoint("position")
        east, north, _ = global_to_local_enu(msg.lat_int / 1e7, msg.lon_int / 1e7, 0.0, *origin)
        up = msg.alt - origin[2] if frame in AMSL_FRAMES else ap.home[2] + msg.alt
        pos_enu = np.array([float(east), float(north), float(up)])
    _, vel, acc = _used_vectors(msg, [msg.alt, 0.0, 0.0])
    yaw, yaw_rate = _yaw(msg, ap, relative=False)
    return _apply(ap, msg.type_mask, pos_enu, vel, acc, yaw, yaw_rate)
