"""The state-derived telemetry of a vehicle packed into MAVLink 2 frames by one compiled call.

Positions, velocities, attitude, truth, range finders, the controller's targets, SYS_STATUS and MISSION_CURRENT
make most of what a swarm sends: 16 of the 21 frames of a vehicle's default streams, and all of what the planner
asks for at 50 Hz. TelemetryBuilder computes each in Python and fastpack packs them (about 150 us for one update's
worth); here the same formulas, evaluated in the same floating-point order, and the packing (field layout from
fastpack's reading of pymavlink's message classes, trailing-zero truncation, header, X.25 CRC with the message's
CRC extra) run in one numba call of a few microseconds. Byte for byte the frames TelemetryBuilder and fastpack
make (tests/test_stream_kernel.py compares them on random states). SYS_STATUS's and MISSION_CURRENT's values come
from the autopilot's Python state (TelemetryBuilder computes them and hands them in); the rest of what a vehicle
sends (HEARTBEAT, battery, home, system time: 1 Hz or less) stays in TelemetryBuilder.
"""

from __future__ import annotations

import math
import struct

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.control import POS, VEL, YAW_ANGLE
from autopilot.mavlink.fastpack import packer_for
from autopilot.mavlink.telemetry import RANGE_ORIENTATIONS as ORIENTATIONS
from frames import EARTH_RADIUS_M

# the messages encoded here, in slot order (the kernel's message numbers)
KERNEL_MESSAGES = (mav.MAVLink_sys_status_message, mav.MAVLink_mission_current_message,
                   mav.MAVLink_gps_raw_int_message, mav.MAVLink_global_position_int_message,
                   mav.MAVLink_local_position_ned_message, mav.MAVLink_attitude_message, mav.MAVLink_vfr_hud_message,
                   mav.MAVLink_simstate_message, mav.MAVLink_sim_state_message, mav.MAVLink_distance_sensor_message,
                   mav.MAVLink_position_target_local_ned_message)
SYS_STATUS, MISSION_CURRENT, GPS_RAW_INT, GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ATTITUDE, VFR_HUD, SIMSTATE, \
    SIM_STATE, DISTANCE_SENSOR, POSITION_TARGET_LOCAL_NED = range(len(KERNEL_MESSAGES))
SLOT_OF: dict[int, int] = {cls.id: k for k, cls in enumerate(KERNEL_MESSAGES)}   # MAVLink message id -> slot

INT_BYTES = {"b": 1, "B": 1, "h": 2, "H": 2, "i": 4, "I": 4, "q": 8, "Q": 8}
KIND_F32, KIND_F64 = 100, 101      # other kinds: the byte count of an integer field
MAX_FRAMES = 16                   # per call: 10 messages + 6 DISTANCE_SENSOR
BUFFER_BYTES = MAX_FRAMES * (10 + 255 + 2)

# as CPython's math module: degrees(x) = x * (180 / pi), radians(x) = x * (pi / 180)
RAD_TO_DEG = 180.0 / math.pi
DEG_TO_RAD = math.pi / 180.0
HALF_PI = math.pi / 2
TWO_PI = 2 * math.pi


def _plan(cls: type[mav.MAVLink_message]) -> tuple[list[tuple[int, int, int]], int]:
    """(wire offset, kind, index into the declared-order values) per field, and the payload's full length, from
    fastpack's packer of `cls` (its fields in wire order and one struct code each). Fields the telemetry builders
    leave out are extensions defaulting to zero: their bytes stay zero."""
    packer = packer_for(cls)
    rows, offset = [], 0
    for (k, _), token in zip(packer.plan, packer.tokens, strict=True):
        kind = KIND_F32 if token == "f" else KIND_F64 if token == "d" else INT_BYTES.get(token, -1)   # -1: array
        rows.append((offset, kind, k))
        offset += struct.calcsize("<" + token)
    return rows, offset


def _plans() -> tuple[np.ndarray, np.ndarray]:
    """PLAN[slot, row] = (offset, kind, value index), META[slot] = (message id, CRC extra, payload length, rows)."""
    plans = [_plan(cls) for cls in KERNEL_MESSAGES]
    width = max(len(rows) for rows, _ in plans)
    plan = np.zeros((len(plans), width, 3), dtype=np.int64)
    meta = np.zeros((len(plans), 4), dtype=np.int64)
    for s, (cls, (rows, length)) in enumerate(zip(KERNEL_MESSAGES, plans, strict=True)):
        given = [r for r in rows if r[2] < N_VALUES[s]]
        if any(kind < 0 for _, kind, _ in given):
            raise ValueError(f"{cls.msgname}: a field given to the stream kernel is not a scalar")
        plan[s, :len(given)] = given
        meta[s] = (cls.id, cls.crc_extra, length, len(given))
    return plan, meta


# how many declared-order values the kernel gives each message (as TelemetryBuilder does; the rest are zero)
N_VALUES = (13, 4, 10, 9, 7, 7, 6, 11, 23, 8, 14)
AUX_SYS_STATUS, AUX_MISSION_CURRENT = 0, 13       # where their values (computed in Python) sit in `aux`
AUX_SIZE = 17
PLAN, META = _plans()
RANGE_ORIENTATIONS = np.array(ORIENTATIONS, dtype=np.int64)


# ---- compiled -------------------------------------------------------------------------------------
@njit(cache=True)
def _remainder(x: float, y: float) -> float:
    """CPython's math.remainder (Modules/mathmodule.c m_remainder), finite arguments."""
    absx, absy = abs(x), abs(y)
    m = np.fmod(absx, absy)
    c = absy - m
    if m < c:
        r = m
    elif m > c:
        r = -c
    else:
        r = m - 2.0 * np.fmod(0.5 * (absx - m), absy)
    return math.copysign(1.0, x) * r


@njit(cache=True)
def _rpy_ned(q: np.ndarray) -> tuple[float, float, float]:
    """telemetry.rpy_ned_of: NED/FRD roll, pitch, yaw of an xyzw FLU-in-ENU quaternion."""
    x, y, z, w = q[0], q[1], q[2], q[3]
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, -pitch, _remainder(HALF_PI - yaw, TWO_PI)


@njit(cache=True)
def _global(p: np.ndarray, origin: np.ndarray) -> tuple[float, float, float]:
    """telemetry.global_of_enu."""
    lat0 = origin[0]
    return (lat0 + (p[1] / EARTH_RADIUS_M) * RAD_TO_DEG,
            origin[1] + (p[0] / (EARTH_RADIUS_M * math.cos(lat0 * DEG_TO_RAD))) * RAD_TO_DEG, origin[2] + p[2])


@njit(cache=True)
def _crc(crc: int, byte: int) -> int:
    tmp = (byte ^ (crc & 0xFF)) & 0xFF
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


@njit(cache=True)
def _frame(out: np.ndarray, pos: int, vals: np.ndarray, plan: np.ndarray, meta: np.ndarray, seq: int, sysid: int,
           compid: int) -> int:
    """One frame at out[pos:]: the payload from `vals` by `plan`, truncated, header and CRC. Returns its length."""
    msg_id, crc_extra, length, rows = meta[0], meta[1], meta[2], meta[3]
    p0 = pos + 10
    out[p0:p0 + length] = 0
    for r in range(rows):
        offset, kind, v = plan[r, 0], plan[r, 1], vals[plan[r, 2]]
        if kind == KIND_F32:
            bits = np.int64(np.float32(v).view(np.uint32))
            size = 4
        elif kind == KIND_F64:
            bits = np.float64(v).view(np.int64)
            size = 8
        else:
            bits = np.int64(v)                  # as int(v): toward zero
            size = kind
        for b in range(size):
            out[p0 + offset + b] = (bits >> (8 * b)) & 0xFF
    n = length
    while n > 1 and out[p0 + n - 1] == 0:       # MAVLink 2 trailing-zero truncation, one byte at least
        n -= 1
    out[pos] = 0xFD
    out[pos + 1] = n
    out[pos + 2] = 0
    out[pos + 3] = 0
    out[pos + 4] = seq & 0xFF
    out[pos + 5] = sysid
    out[pos + 6] = compid
    out[pos + 7] = msg_id & 0xFF
    out[pos + 8] = (msg_id >> 8) & 0xFF
    out[pos + 9] = msg_id >> 16
    crc = 0xFFFF
    for j in range(pos + 1, p0 + n):
        crc = _crc(crc, out[j])
    crc = _crc(crc, crc_extra)
    out[p0 + n] = crc & 0xFF
    out[p0 + n + 1] = crc >> 8
    return 10 + n + 2


@njit(cache=True)
def encode(slots, time_s, i, pos, vel, quat, gyro, accel, ranges, range_max, motor_cmd, truth_pos, truth_vel,
           truth_quat, truth_gyro, t_i, t_pos, t_vel, t_acc, t_yaw, t_yaw_rate, t_xy_mode, t_yaw_mode, origin, home_z,
           aux, seq, sysid, compid, plan, meta, orientations, out, lens):
    """The frames of the messages in `slots` (kernel slot numbers) for vehicle i (target row t_i), one after
    another in `out`, their lengths in `lens`. SYS_STATUS and MISSION_CURRENT take their values from `aux`.
    Returns the number of frames and of bytes."""
    return _encode_into(slots, time_s, i, pos, vel, quat, gyro, accel, ranges, range_max, motor_cmd, truth_pos,
                        truth_vel, truth_quat, truth_gyro, t_i, t_pos, t_vel, t_acc, t_yaw, t_yaw_rate, t_xy_mode,
                        t_yaw_mode, origin, home_z, aux, seq, sysid, compid, plan, meta, orientations, out, lens, 0, 0)


@njit(cache=True)
def encode_many(rows, slot_flat, slot_start, time_s, pos, vel, quat, gyro, accel, ranges, range_max, motor_cmd,
                truth_pos, truth_vel, truth_quat, truth_gyro, t_rows, t_pos, t_vel, t_acc, t_yaw, t_yaw_rate, t_xy_mode,
                t_yaw_mode, origins, home_z, aux, seqs, sysids, compid, plan, meta, orientations, out, lens, spans):
    """`encode` for k vehicles in one call: vehicle rows[v] (target row t_rows[v]) the slots
    slot_flat[slot_start[v]:slot_start[v + 1]], its own origin, home, aux, sequence number and sysid. Its frames go
    to out[spans[v, 0]:spans[v, 1]], spans[v, 2] of them, their lengths at lens[v * MAX_FRAMES:]."""
    at = 0
    for v in range(rows.shape[0]):
        n, end = _encode_into(slot_flat[slot_start[v]:slot_start[v + 1]], time_s, rows[v], pos, vel, quat, gyro, accel,
                              ranges, range_max, motor_cmd, truth_pos, truth_vel, truth_quat, truth_gyro, t_rows[v],
                              t_pos, t_vel, t_acc, t_yaw, t_yaw_rate, t_xy_mode, t_yaw_mode, origins[v], home_z[v],
                              aux[v], seqs[v], sysids[v], compid, plan, meta, orientations, out, lens, at,
                              v * MAX_FRAMES)
        spans[v, 0], spans[v, 1], spans[v, 2] = at, end, n
        at = end


@njit(cache=True)
def _encode_into(slots, time_s, i, pos, vel, quat, gyro, accel, ranges, range_max, motor_cmd, truth_pos, truth_vel,
                 truth_quat, truth_gyro, t_i, t_pos, t_vel, t_acc, t_yaw, t_yaw_rate, t_xy_mode, t_yaw_mode, origin,
                 home_z, aux, seq, sysid, compid, plan, meta, orientations, out, lens, at0, f0):
    """`encode`, its frames written from out[at0] and their lengths from lens[f0]: (frames, end offset)."""
    vals = np.zeros(32)
    boot_ms = float(np.int64(time_s * 1000) & 0xFFFFFFFF)      # values are floats; int fields are truncated
    vn, ve, vd = vel[i, 1], vel[i, 0], -vel[i, 2]
    n_frames, at = 0, at0
    for s in slots:
        count = 1
        if s == SYS_STATUS:
            vals[:13] = aux[AUX_SYS_STATUS:AUX_SYS_STATUS + 13]
        elif s == MISSION_CURRENT:
            vals[:4] = aux[AUX_MISSION_CURRENT:AUX_MISSION_CURRENT + 4]
        elif s == GPS_RAW_INT:
            lat, lon, alt = _global(pos[i], origin)
            cog = ((math.atan2(ve, vn) * RAD_TO_DEG) % 360) * 100
            vals[:10] = (time_s * 1e6, 3.0, lat * 1e7, lon * 1e7, alt * 1000, 70.0, 90.0,
                         math.sqrt(vn * vn + ve * ve) * 100, cog, 16.0)
        elif s == GLOBAL_POSITION_INT:
            lat, lon, alt = _global(pos[i], origin)
            heading = ((_rpy_ned(quat[i])[2] * RAD_TO_DEG) % 360) * 100
            vals[:9] = (boot_ms, lat * 1e7, lon * 1e7, alt * 1000, (pos[i, 2] - home_z) * 1000, vn * 100, ve * 100,
                        vd * 100, heading)
        elif s == LOCAL_POSITION_NED:
            vals[:7] = (boot_ms, pos[i, 1], pos[i, 0], -pos[i, 2], vn, ve, vd)
        elif s == ATTITUDE:
            roll, pitch, yaw = _rpy_ned(quat[i])
            vals[:7] = (boot_ms, roll, pitch, yaw, gyro[i, 0], -gyro[i, 1], -gyro[i, 2])
        elif s == VFR_HUD:
            ground = math.sqrt(vn * vn + ve * ve)
            heading = float(np.int64((_rpy_ned(quat[i])[2] * RAD_TO_DEG) % 360))
            c = motor_cmd[i]
            total = 0.0
            for k in range(c.shape[0]):
                total += c[k]
            throttle = np.rint(100 * (total / c.shape[0]))
            vals[:6] = (ground, ground, heading, throttle, origin[2] + pos[i, 2], vel[i, 2])
        elif s == SIMSTATE or s == SIM_STATE:
            roll, pitch, yaw = _rpy_ned(truth_quat[i])
            lat, lon, alt = _global(truth_pos[i], origin)
            a, g = accel[i], truth_gyro[i]
            if s == SIMSTATE:
                vals[:11] = (roll, pitch, yaw, a[0], -a[1], -a[2], g[0], -g[1], -g[2], lat * 1e7, lon * 1e7)
            else:
                cr, sr = math.cos(roll / 2), math.sin(roll / 2)
                cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
                cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
                qw, qx = cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy
                qy, qz = cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy
                if qw < 0:
                    qw, qx, qy, qz = -qw, -qx, -qy, -qz
                tv = truth_vel[i]
                vals[:23] = (qw, qx, qy, qz, roll, pitch, yaw, a[0], -a[1], -a[2], g[0], -g[1], -g[2], lat, lon, alt,
                             0.0, 0.0, tv[1], tv[0], -tv[2], lat * 1e7, lon * 1e7)
        elif s == DISTANCE_SENSOR:
            count = ranges.shape[1]
        else:                                   # POSITION_TARGET_LOCAL_NED
            mode = t_xy_mode[t_i]
            mask = 0b111000000 if mode == POS else 0b111000111 if mode == VEL else 0b000111111
            mask |= 2048 if t_yaw_mode[t_i] == YAW_ANGLE else 1024
            p, v, a = t_pos[t_i], t_vel[t_i], t_acc[t_i]
            vals[:14] = (boot_ms, 1.0, float(mask), p[1], p[0], -p[2], v[1], v[0], -v[2], a[1], a[0], -a[2],
                         HALF_PI - t_yaw[t_i], -t_yaw_rate[t_i])
        for k in range(count):
            if s == DISTANCE_SENSOR:
                max_cm = np.int64(range_max[i] * 100)
                d = ranges[i, k]
                cm = np.int64(d * 100) if d < range_max[i] - 1e-3 else max_cm + 1
                vals[:8] = (boot_ms, 2.0, float(max_cm), float(cm), 0.0, float(k), float(orientations[k]), 0.0)
            size = _frame(out, at, vals, plan[s], meta[s], seq + n_frames, sysid, compid)
            lens[f0 + n_frames] = size
            at += size
            n_frames += 1
    return n_frames, at


class StreamEncoder:
    """One vehicle's calls of `encode`: its buffers, origin, autopilot (home, the controller's targets) and
    telemetry builder (SYS_STATUS and MISSION_CURRENT values)."""

    def __init__(self, builder, origin: tuple[float, float, float]) -> None:
        self.builder, self.ap = builder, builder.ap
        self.origin = np.array(origin, dtype=np.float64)
        self.aux = np.zeros(AUX_SIZE, dtype=np.float64)
        self.out = np.zeros(BUFFER_BYTES, dtype=np.uint8)
        self.lens = np.zeros(MAX_FRAMES, dtype=np.int64)

    def fill_aux(self, aux: np.ndarray, slots: list[int], snap, i: int) -> None:
        """SYS_STATUS's and MISSION_CURRENT's values (the autopilot's state, in Python) into `aux`, if in `slots`."""
        if SYS_STATUS in slots:
            aux[AUX_SYS_STATUS:AUX_SYS_STATUS + 13] = self.builder.sys_status_values(float(snap.thrust_ratio[i]))
        if MISSION_CURRENT in slots:
            aux[AUX_MISSION_CURRENT:AUX_MISSION_CURRENT + 4] = self.builder.mission_current_values()

    def frames(self, slots: list[int], snap, i: int, seq: int, sysid: int, compid: int) -> tuple[int, int]:
        """Encode the messages of `slots` for vehicle i of `snap` (a telemetry.SwarmSnapshot): (frames, bytes)
        now in self.out, each frame's length in self.lens."""
        t, ap = self.ap.t, self.ap
        self.fill_aux(self.aux, slots, snap, i)
        return encode(np.array(slots, dtype=np.int64), snap.time_s, i, snap.pos_enu, snap.vel_enu, snap.quat,
                      snap.gyro_flu, snap.accel_flu, snap.ranges_m, snap.range_max_m, snap.motor_cmd,
                      snap.truth_pos_enu, snap.truth_vel_enu, snap.truth_quat, snap.truth_gyro_flu, ap.i, t.pos,
                      t.vel, t.acc, t.yaw, t.yaw_rate, t.xy_mode, t.yaw_mode, self.origin, float(ap.home[2]), self.aux,
                      seq, sysid, compid, PLAN, META, RANGE_ORIENTATIONS, self.out, self.lens)


class SwarmEncoder:
    """`encode_many` for the vehicles of one update round of a swarm whose autopilots share one set of target
    arrays: one compiled call instead of one per vehicle (its dispatch is most of a small call's cost)."""

    def __init__(self, n_max: int, targets) -> None:
        self.t = targets
        self.out = np.zeros(n_max * BUFFER_BYTES, dtype=np.uint8)
        self.lens = np.zeros(n_max * MAX_FRAMES, dtype=np.int64)
        self.spans = np.zeros((n_max, 3), dtype=np.int64)
        self.aux = np.zeros((n_max, AUX_SIZE), dtype=np.float64)
        # the (snapshot row, encoder) pairs of the last round and their fixed arrays: rows, targets, origins, sysids
        self._round_key: tuple | None = None
        self._rows = self._t_rows = self._sysids = np.zeros(0, dtype=np.int64)
        self._origins = np.zeros((0, 3))

    def encode(self, jobs: list, snap, compid: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """jobs: (StreamEncoder, snapshot row, slots, first sequence number, sysid) per vehicle. Returns each
        vehicle's frames (back to back) and their lengths. A round of one vehicle is its own call (cheaper than
        gathering a round's arrays)."""
        if len(jobs) == 1:
            enc, row, slots, seq, sysid = jobs[0]
            n, size = enc.frames(slots, snap, row, seq, sysid, compid)
            return [(enc.out[:size], enc.lens[:n])]
        k = len(jobs)
        key = tuple((job[1], id(job[0])) for job in jobs)
        if key != self._round_key:           # the vehicles of a round rarely change: their fixed arrays are kept
            self._round_key = key
            self._rows = np.array([job[1] for job in jobs], dtype=np.int64)
            self._t_rows = np.array([job[0].ap.i for job in jobs], dtype=np.int64)
            self._origins = np.array([job[0].origin for job in jobs])
            self._sysids = np.array([job[4] for job in jobs], dtype=np.int64)
        starts = [0]
        flat: list[int] = []
        for v, (enc, row, slots, _, _) in enumerate(jobs):
            flat += slots
            starts.append(len(flat))
            if SYS_STATUS in slots or MISSION_CURRENT in slots:
                enc.fill_aux(self.aux[v], slots, snap, row)
        t = self.t
        encode_many(self._rows, np.array(flat, dtype=np.int64), np.array(starts, dtype=np.int64), snap.time_s,
                    snap.pos_enu, snap.vel_enu, snap.quat, snap.gyro_flu, snap.accel_flu, snap.ranges_m,
                    snap.range_max_m, snap.motor_cmd, snap.truth_pos_enu, snap.truth_vel_enu, snap.truth_quat,
                    snap.truth_gyro_flu, self._t_rows, t.pos, t.vel, t.acc, t.yaw, t.yaw_rate, t.xy_mode, t.yaw_mode,
                    self._origins, np.array([float(job[0].ap.home[2]) for job in jobs]), self.aux[:k],
                    np.array([job[3] for job in jobs], dtype=np.int64), self._sysids, compid, PLAN, META,
                    RANGE_ORIENTATIONS, self.out, self.lens, self.spans)
        out = []
        for v, (start, end, n) in enumerate(self.spans[:k].tolist()):
            out.append((self.out[start:end], self.lens[v * MAX_FRAMES:v * MAX_FRAMES + n]))
        return out


def warm() -> None:
    """Compile `encode` and `encode_many` for the arrays a swarm passes (or load them from numba's cache: a fraction
    of a second), now rather than at a vehicle's first stream update: a first compile takes seconds."""
    a3, a4, one = np.zeros((1, 3)), np.zeros((1, 4)), np.ones(1)
    a4[:, 3] = 1.0
    modes = np.zeros(1, dtype=np.int64)
    encode(np.zeros(0, dtype=np.int64), 0.0, 0, a3, a3, a4, a3, a3, np.ones((1, 6)), one, a4, a3, a3, a4, a3, 0, a3, a3,
           a3, one, one, modes, modes, np.zeros(3), 0.0, np.zeros(AUX_SIZE), 0, 1, 1, PLAN, META, RANGE_ORIENTATIONS,
           np.zeros(BUFFER_BYTES, dtype=np.uint8), np.zeros(MAX_FRAMES, dtype=np.int64))
    one_i = np.zeros(1, dtype=np.int64)
    encode_many(one_i, np.zeros(0, dtype=np.int64), np.zeros(2, dtype=np.int64), 0.0, a3, a3, a4, a3, a3,
                np.ones((1, 6)), one, a4, a3, a3, a4, a3, one_i, a3, a3, a3, one, one, modes, modes, np.zeros((1, 3)),
                np.zeros(1), np.zeros((1, AUX_SIZE)), one_i, one_i, 1, PLAN, META, RANGE_ORIENTATIONS,
                np.zeros(BUFFER_BYTES, dtype=np.uint8), np.zeros(MAX_FRAMES, dtype=np.int64),
                np.zeros((1, 3), dtype=np.int64))


__all__ = ["BUFFER_BYTES", "KERNEL_MESSAGES", "MAX_FRAMES", "META", "PLAN", "RANGE_ORIENTATIONS", "SLOT_OF",
           "StreamEncoder", "SwarmEncoder", "encode", "encode_many", "warm"]
