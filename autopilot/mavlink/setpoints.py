"""SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT decoded into GUIDED targets in ENU.

type_mask bits: 0-2 ignore position, 3-5 ignore velocity, 6-8 ignore acceleration, 9 force,
10 ignore yaw, 11 ignore yaw rate. Frames LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED
(body frames rotate x/y by the vehicle's heading; offset frames add the current position, as
ArduCopter does)."""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.modes import Result, VehicleAutopilot
from frames import global_to_local_enu, ned_to_enu, yaw_enu_to_ned, yaw_ned_to_enu

IGNORE_POS, IGNORE_VEL, IGNORE_ACC = 0b111, 0b111 << 3, 0b111 << 6
FORCE, IGNORE_YAW, IGNORE_YAW_RATE = 1 << 9, 1 << 10, 1 << 11
LOCAL_FRAMES = (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_OFFSET_NED, mav.MAV_FRAME_BODY_NED,
                mav.MAV_FRAME_BODY_OFFSET_NED)
GLOBAL_FRAMES = (mav.MAV_FRAME_GLOBAL_INT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                 mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)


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


def _apply(ap: VehicleAutopilot, mask: int, pos_enu: np.ndarray | None, vel_ned: np.ndarray, acc_ned: np.ndarray,
           yaw: float | None, yaw_rate: float | None) -> Result:
    use_pos, use_vel, use_acc = not mask & IGNORE_POS, not mask & IGNORE_VEL, not mask & IGNORE_ACC
    if mask & FORCE:
        return ap._bad_setpoint("force")
    vel, acc = ned_to_enu(vel_ned), ned_to_enu(acc_ned)
    if use_pos and pos_enu is not None:
        return ap.guided_position(pos_enu, yaw, yaw_rate, vel_ff=vel if use_vel else None)
    if use_vel:
        return ap.guided_velocity(vel, yaw, yaw_rate)
    if use_acc:
        return ap.guided_accel(acc, yaw, yaw_rate)
    return False, "setpoint selects no position, velocity or acceleration"


def apply_local_ned(ap: VehicleAutopilot, msg) -> Result:
    frame = msg.coordinate_frame
    if frame not in LOCAL_FRAMES:
        ap._bad_setpoint(f"frame {frame}")
        return False, f"unsupported coordinate frame {frame}"
    values = [msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz]
    if not all(math.isfinite(v) for v in values):
        return ap._bad_setpoint("non-finite")
    if max(abs(msg.vx), abs(msg.vy), abs(msg.vz), abs(msg.afx), abs(msg.afy), abs(msg.afz)) > 1000:
        return ap._bad_setpoint("out-of-range")
    pos = np.array([msg.x, msg.y, msg.z])
    vel = np.array([msg.vx, msg.vy, msg.vz])
    acc = np.array([msg.afx, msg.afy, msg.afz])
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
    frame = msg.coordinate_frame
    if frame not in GLOBAL_FRAMES:
        ap._bad_setpoint(f"frame {frame}")
        return False, f"unsupported coordinate frame {frame}"
    values = [msg.alt, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz]
    if not all(math.isfinite(v) for v in values) or max(abs(v) for v in values[1:]) > 1000:
        return ap._bad_setpoint("non-finite or out-of-range")
    pos_enu = None
    if not msg.type_mask & IGNORE_POS:
        east, north, _ = global_to_local_enu(msg.lat_int / 1e7, msg.lon_int / 1e7, 0.0, *origin)
        up = msg.alt - origin[2] if frame == mav.MAV_FRAME_GLOBAL_INT else ap.home[2] + msg.alt
        pos_enu = np.array([float(east), float(north), float(up)])
    yaw, yaw_rate = _yaw(msg, ap, relative=False)
    return _apply(ap, msg.type_mask, pos_enu, np.array([msg.vx, msg.vy, msg.vz]),
                  np.array([msg.afx, msg.afy, msg.afz]), yaw, yaw_rate)
