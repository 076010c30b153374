"""The control cascade, batched over vehicles: position -> velocity -> acceleration/attitude
(thrust vector + yaw) -> body rates -> mixer -> motor commands.

`cascade_step` is one Numba-compiled kernel over all vehicles. Modes (`autopilot.modes`) only
write targets into `Targets`; the kernel shapes them (sqrt controller, acceleration-limited
velocity command, jerk-limited too for velocity targets), runs the PID loops with saturation,
anti-windup and feed-forward (shaped acceleration, plus PSC_VELXY_FF x velocity for rotor drag), and mixes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from autopilot.airframe import GRAVITY_M_S2, Airframe
from autopilot.params import ParamTable

# axis-group modes for Targets.xy_mode / z_mode
POS, VEL, ACC = 0, 1, 2
# yaw modes
YAW_ANGLE, YAW_RATE = 0, 1
# motor states
MOTORS_OFF, MOTORS_IDLE, MOTORS_FLYING = 0, 1, 2

G_RATE_P, G_RATE_I, G_RATE_D, G_RATE_IMAX, G_ANG_P = 0, 3, 6, 9, 12     # each 3 wide (roll, pitch, yaw)
G_RATE_MAX = 15                                                           # 3 wide, rad/s
(G_TILT_MAX, G_POSXY_P, G_VELXY_P, G_VELXY_I, G_VELXY_D, G_VELXY_IMAX, G_POSZ_P, G_VELZ_P, G_VELZ_I,
 G_VELZ_IMAX, G_ACCXY_MAX, G_ACCZ_MAX, G_SPIN_MIN, G_SPIN_ARM, G_JERK_XY, G_JERK_Z, G_VELXY_FF) = range(18, 35)
N_GAINS = 35


def gains_from_params(p: ParamTable) -> np.ndarray:
    """One row of the kernel's gain matrix in SI units, from a parameter table."""
    g = np.zeros(N_GAINS)
    for k, ax in enumerate(("RLL", "PIT", "YAW")):
        g[G_RATE_P + k] = p[f"ATC_RAT_{ax}_P"]
        g[G_RATE_I + k] = p[f"ATC_RAT_{ax}_I"]
        g[G_RATE_D + k] = p[f"ATC_RAT_{ax}_D"]
        g[G_RATE_IMAX + k] = p[f"ATC_RAT_{ax}_IMAX"]
        g[G_ANG_P + k] = p[f"ATC_ANG_{ax}_P"]
    g[G_RATE_MAX:G_RATE_MAX + 2] = math.radians(p["ATC_RATE_RP_MAX"])
    g[G_RATE_MAX + 2] = math.radians(p["ATC_RATE_Y_MAX"])
    g[G_TILT_MAX] = math.radians(p["ANGLE_MAX"] / 100.0)
    g[G_POSXY_P], g[G_VELXY_P] = p["PSC_POSXY_P"], p["PSC_VELXY_P"]
    g[G_VELXY_I], g[G_VELXY_D] = p["PSC_VELXY_I"], p["PSC_VELXY_D"]
    g[G_VELXY_IMAX] = p["PSC_VELXY_IMAX"] / 100.0
    g[G_POSZ_P], g[G_VELZ_P], g[G_VELZ_I] = p["PSC_POSZ_P"], p["PSC_VELZ_P"], p["PSC_VELZ_I"]
    g[G_VELZ_IMAX] = p["PSC_VELZ_IMAX"] / 100.0
    g[G_ACCXY_MAX] = p["WPNAV_ACCEL"] / 100.0
    g[G_ACCZ_MAX] = p["PSC_ACCZ_MAX"] / 100.0
    g[G_SPIN_MIN], g[G_SPIN_ARM] = p["MOT_SPIN_MIN"], p["MOT_SPIN_ARM"]
    g[G_JERK_XY], g[G_JERK_Z] = p["PSC_JERK_XY"], p["PSC_JERK_Z"]
    g[G_VELXY_FF] = p["PSC_VELXY_FF"]
    return g


class Targets:
    """What each vehicle's mode asks of the cascade (arrays, leading axis N). ENU, SI."""

    def __init__(self, n: int) -> None:
        self.motor_state = np.zeros(n, dtype=np.int64)
        self.xy_mode = np.zeros(n, dtype=np.int64)
        self.z_mode = np.zeros(n, dtype=np.int64)
        self.yaw_mode = np.zeros(n, dtype=np.int64)
        self.pos = np.zeros((n, 3))
        self.vel = np.zeros((n, 3))
        self.acc = np.zeros((n, 3))
        self.yaw = np.zeros(n)
        self.yaw_rate = np.zeros(n)
        self.speed_xy = np.full(n, 5.0)      # m/s limits, from WPNAV_* or a mode's own
        self.speed_up = np.full(n, 2.5)
        self.speed_dn = np.full(n, 1.5)


class CascadeState:
    """Controller memory between ticks (integrators, shaped commands), arrays with leading axis N."""

    def __init__(self, n: int) -> None:
        self.vel_shaped = np.zeros((n, 3))
        self.acc_shaped = np.zeros((n, 3))   # feed-forward acceleration of the shaped command
        self.vel_i = np.zeros((n, 3))
        self.vel_err_prev = np.zeros((n, 3))
        self.rate_i = np.zeros((n, 3))
        self.gyro_prev = np.zeros((n, 3))
        self.yaw_cmd = np.zeros(n)
        self.saturated = np.zeros(n, dtype=np.bool_)
        self.thrust_ratio = np.zeros(n)      # collective thrust / weight, for the land detector
        self.att_target = np.zeros((n, 3))   # roll, pitch, yaw of the thrust-vector target (ENU/FLU)
        self.acc_cmd = np.zeros((n, 3))


class AirframeArrays:
    def __init__(self, frames: list[Airframe]) -> None:
        self.mass = np.array([f.mass_kg for f in frames])
        self.inertia = np.array([f.inertia_kg_m2 for f in frames], dtype=float)
        self.kf = np.array([f.kf_n_per_rpm2 for f in frames])
        self.max_rpm = np.array([f.max_rpm for f in frames])
        self.mixer_inv = np.ascontiguousarray(np.array([np.linalg.inv(f.mixer_matrix()) for f in frames]))
        self.rotor_max_n = self.kf * self.max_rpm**2


@njit(cache=True)
def _sqrt_controller(error: float, p: float, accel_max: float) -> float:
    """ArduPilot's sqrt controller: linear near zero, constant deceleration far away."""
    if p <= 0.0:
        return 0.0
    linear = accel_max / (p * p)
    if abs(error) <= linear:
        return p * error
    out = math.sqrt(2.0 * accel_max * (abs(error) - linear / 2.0))
    return out if error > 0 else -out


@njit(cache=True)
def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True)
def _shape_xy(i: int, vdx: float, vdy: float, acc_max: float, jerk: float, dt: float, vel_shaped: np.ndarray,
              acc_shaped: np.ndarray) -> None:
    """Move row i of the shaped horizontal velocity toward (vdx, vdy): |accel| <= acc_max, |jerk| <= jerk.

    jerk <= 0 falls back to a pure acceleration limit (a velocity ramp with a stepped feed-forward).
    """
    ex, ey = vdx - vel_shaped[i, 0], vdy - vel_shaped[i, 1]
    en = math.sqrt(ex * ex + ey * ey)
    if jerk <= 0.0:
        step = acc_max * dt
        if en > step:
            ex *= step / en
            ey *= step / en
        vel_shaped[i, 0] += ex
        vel_shaped[i, 1] += ey
        acc_shaped[i, 0], acc_shaped[i, 1] = ex / dt, ey / dt
        return
    atx, aty = 0.0, 0.0
    if en > 1e-12:
        s = _sqrt_controller(en, jerk / acc_max, jerk) / en
        atx, aty = ex * s, ey * s
    an = math.sqrt(atx * atx + aty * aty)
    if an > acc_max:
        atx *= acc_max / an
        aty *= acc_max / an
    dx, dy = atx - acc_shaped[i, 0], aty - acc_shaped[i, 1]
    dn = math.sqrt(dx * dx + dy * dy)
    step = jerk * dt
    if dn > step:
        dx *= step / dn
        dy *= step / dn
    acc_shaped[i, 0] += dx
    acc_shaped[i, 1] += dy
    vel_shaped[i, 0] += acc_shaped[i, 0] * dt
    vel_shaped[i, 1] += acc_shaped[i, 1] * dt


@njit(cache=True)
def _shape_z(i: int, vdz: float, acc_max: float, jerk: float, dt: float, vel_shaped: np.ndarray,
             acc_shaped: np.ndarray) -> None:
    """The vertical counterpart of `_shape_xy`."""
    e = vdz - vel_shaped[i, 2]
    if jerk <= 0.0:
        dz = min(max(e, -acc_max * dt), acc_max * dt)
        vel_shaped[i, 2] += dz
        acc_shaped[i, 2] = dz / dt
        return
    at = min(max(_sqrt_controller(e, jerk / acc_max, jerk), -acc_max), acc_max)
    acc_shaped[i, 2] += min(max(at - acc_shaped[i, 2], -jerk * dt), jerk * dt)
    vel_shaped[i, 2] += acc_shaped[i, 2] * dt


@njit(cache=True)
def cascade_step(dt: float, pos: np.ndarray, vel: np.ndarray, rot: np.ndarray, gyro: np.ndarray,
                 motor_state: np.ndarray, xy_mode: np.ndarray, z_mode: np.ndarray, yaw_mode: np.ndarray,
                 pos_t: np.ndarray, vel_t: np.ndarray, acc_t: np.ndarray, yaw_t: np.ndarray, yaw_rate_t: np.ndarray,
                 speed_xy: np.ndarray, speed_up: np.ndarray, speed_dn: np.ndarray, gains: np.ndarray,
                 mass: np.ndarray, inertia: np.ndarray, kf: np.ndarray, max_rpm: np.ndarray, mixer_inv: np.ndarray,
                 rotor_max_n: np.ndarray, vel_shaped: np.ndarray, acc_shaped: np.ndarray, vel_i: np.ndarray,
                 vel_err_prev: np.ndarray,
                 rate_i: np.ndarray, gyro_prev: np.ndarray, yaw_cmd: np.ndarray, saturated: np.ndarray,
                 thrust_ratio: np.ndarray, att_target: np.ndarray, acc_cmd: np.ndarray, motor_out: np.ndarray) -> None:
    n = pos.shape[0]
    g = GRAVITY_M_S2
    # scratch, written in full for each vehicle before it is read: allocated once, not per vehicle
    a, rate_cmd, alpha = np.empty(3), np.empty(3), np.empty(3)
    rd, m = np.empty((3, 3)), np.empty((3, 3))
    for i in range(n):
        gi = gains[i]
        yaw_now = math.atan2(rot[i, 1, 0], rot[i, 0, 0])
        if motor_state[i] != 2:
            level = gi[31] if motor_state[i] == 1 else 0.0
            for k in range(4):
                motor_out[i, k] = level
            for r in range(3):
                vel_shaped[i, r] = 0.0
                acc_shaped[i, r] = 0.0
                vel_i[i, r] = 0.0
                vel_err_prev[i, r] = 0.0
                rate_i[i, r] = 0.0
                gyro_prev[i, r] = gyro[i, r]
                acc_cmd[i, r] = 0.0
            yaw_cmd[i] = yaw_now
            saturated[i] = False
            thrust_ratio[i] = 0.0
            continue
        # ---- velocity demand from position / velocity targets -------------------------------
        acc_xy_max = gi[28]
        acc_z_max = gi[29]
        vdx, vdy, vdz = 0.0, 0.0, 0.0
        if xy_mode[i] == 0:
            ex, ey = pos_t[i, 0] - pos[i, 0], pos_t[i, 1] - pos[i, 1]
            d = math.sqrt(ex * ex + ey * ey)
            if d > 1e-9:
                s = _sqrt_controller(d, gi[19], acc_xy_max) / d
                vdx, vdy = ex * s, ey * s
            vdx += vel_t[i, 0]
            vdy += vel_t[i, 1]
        elif xy_mode[i] == 1:
            vdx, vdy = vel_t[i, 0], vel_t[i, 1]
        sp = math.sqrt(vdx * vdx + vdy * vdy)
        if sp > speed_xy[i] > 0:
            vdx *= speed_xy[i] / sp
            vdy *= speed_xy[i] / sp
        if z_mode[i] == 0:
            vdz = _sqrt_controller(pos_t[i, 2] - pos[i, 2], gi[24], acc_z_max) + vel_t[i, 2]
        elif z_mode[i] == 1:
            vdz = vel_t[i, 2]
        vdz = min(max(vdz, -speed_dn[i]), speed_up[i])
        # ---- shape: move the velocity command toward the demand within the accel limits -----
        # A velocity target (a step) is also jerk-limited (ArduPilot's shape_vel_accel): the
        # acceleration feed-forward ramps instead of stepping, so the attitude loop can follow it and
        # the velocity does not overshoot. A position target already gives a continuous demand through
        # the sqrt controller; extra shaping lag inside the position loop would make it overshoot.
        if xy_mode[i] != 2:
            _shape_xy(i, vdx, vdy, acc_xy_max, gi[32] if xy_mode[i] == 1 else 0.0, dt, vel_shaped, acc_shaped)
        else:
            vel_shaped[i, 0], vel_shaped[i, 1] = vel[i, 0], vel[i, 1]
            acc_shaped[i, 0], acc_shaped[i, 1] = acc_t[i, 0], acc_t[i, 1]
        if z_mode[i] != 2:
            _shape_z(i, vdz, acc_z_max, gi[33] if z_mode[i] == 1 else 0.0, dt, vel_shaped, acc_shaped)
        else:
            vel_shaped[i, 2] = vel[i, 2]
            acc_shaped[i, 2] = acc_t[i, 2]
        # ---- velocity PID -> acceleration command (world ENU) -----------------------------------
        freeze = saturated[i]
        for r in range(3):
            kp = gi[20] if r < 2 else gi[25]
            ki = gi[21] if r < 2 else gi[26]
            kd = gi[22] if r < 2 else 0.0
            imax = gi[23] if r < 2 else gi[27]
            e = vel_shaped[i, r] - vel[i, r]
            mode = xy_mode[i] if r < 2 else z_mode[i]
            if mode == 2:
                a[r] = acc_t[i, r]
                vel_i[i, r] = 0.0
            else:
                if not freeze:
                    vel_i[i, r] = min(max(vel_i[i, r] + ki * e * dt, -imax), imax)
                a[r] = kp * e + vel_i[i, r] + kd * (e - vel_err_prev[i, r]) / dt
                a[r] += acc_shaped[i, r] + acc_t[i, r]       # the shaped acceleration feed-forward
                if r < 2:
                    a[r] += gi[34] * vel_shaped[i, r]     # velocity feed-forward (rotor drag)
            vel_err_prev[i, r] = e
        tilt_max = gi[18]
        a_h_max = g * math.tan(tilt_max)
        ah = math.sqrt(a[0] * a[0] + a[1] * a[1])
        if ah > a_h_max:
            a[0] *= a_h_max / ah
            a[1] *= a_h_max / ah
        a[2] = min(max(a[2], -0.8 * g), 2.0 * g)
        for r in range(3):
            acc_cmd[i, r] = a[r]
        # ---- thrust vector and attitude target ------------------------------------------------
        fx, fy, fz = mass[i] * a[0], mass[i] * a[1], mass[i] * (a[2] + g)
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        b3x, b3y, b3z = fx / fn, fy / fn, fz / fn
        # yaw reference slews toward the target within the yaw rate limit
        ymax = gi[17]
        if yaw_mode[i] == 1:
            yaw_cmd[i] = _wrap(yaw_cmd[i] + min(max(yaw_rate_t[i], -ymax), ymax) * dt)
        else:
            dyaw = _wrap(yaw_t[i] - yaw_cmd[i])
            yaw_cmd[i] = _wrap(yaw_cmd[i] + min(max(dyaw, -ymax * dt), ymax * dt))
        c1x, c1y = math.cos(yaw_cmd[i]), math.sin(yaw_cmd[i])
        # b2 = normalize(b3 x c1), b1 = b2 x b3
        b2x, b2y, b2z = -b3z * c1y, b3z * c1x, b3x * c1y - b3y * c1x
        b2n = math.sqrt(b2x * b2x + b2y * b2y + b2z * b2z)
        b2x, b2y, b2z = b2x / b2n, b2y / b2n, b2z / b2n
        b1x, b1y, b1z = b2y * b3z - b2z * b3y, b2z * b3x - b2x * b3z, b2x * b3y - b2y * b3x
        rd[0, 0], rd[1, 0], rd[2, 0] = b1x, b1y, b1z
        rd[0, 1], rd[1, 1], rd[2, 1] = b2x, b2y, b2z
        rd[0, 2], rd[1, 2], rd[2, 2] = b3x, b3y, b3z
        att_target[i, 0] = math.atan2(rd[2, 1], rd[2, 2])
        att_target[i, 1] = -math.asin(min(max(rd[2, 0], -1.0), 1.0))
        att_target[i, 2] = yaw_cmd[i]
        thrust = fx * rot[i, 0, 2] + fy * rot[i, 1, 2] + fz * rot[i, 2, 2]
        thrust = max(thrust, 0.0)
        # ---- attitude error e_R = 0.5 vee(Rd^T R - R^T Rd), in the body frame -----------------
        for r in range(3):
            for c in range(3):
                s1 = 0.0
                for k in range(3):
                    s1 += rd[k, r] * rot[i, k, c] - rot[i, k, r] * rd[k, c]
                m[r, c] = s1
        e_r = (0.5 * m[2, 1], 0.5 * m[0, 2], 0.5 * m[1, 0])
        for r in range(3):
            rc = -gi[12 + r] * e_r[r]
            if r == 2 and yaw_mode[i] == 1:
                rc += min(max(yaw_rate_t[i], -ymax), ymax)
            rate_cmd[r] = min(max(rc, -gi[15 + r]), gi[15 + r])
        # ---- rate PID -> torque ----------------------------------------------------------------
        for r in range(3):
            e = rate_cmd[r] - gyro[i, r]
            if not freeze:
                rate_i[i, r] = min(max(rate_i[i, r] + gi[3 + r] * e * dt, -gi[9 + r]), gi[9 + r])
            alpha[r] = gi[r] * e + rate_i[i, r] - gi[6 + r] * (gyro[i, r] - gyro_prev[i, r]) / dt
            gyro_prev[i, r] = gyro[i, r]
        jx, jy, jz = inertia[i, 0] * gyro[i, 0], inertia[i, 1] * gyro[i, 1], inertia[i, 2] * gyro[i, 2]
        tau0 = inertia[i, 0] * alpha[0] + gyro[i, 1] * jz - gyro[i, 2] * jy
        tau1 = inertia[i, 1] * alpha[1] + gyro[i, 2] * jx - gyro[i, 0] * jz
        tau2 = inertia[i, 2] * alpha[2] + gyro[i, 0] * jy - gyro[i, 1] * jx
        # ---- mixer: rotor thrusts, giving up yaw first when saturated -----------------------------
        sat = False
        for attempt in range(2):
            tz = tau2 if attempt == 0 else 0.0
            sat = False
            for k in range(4):
                tk = (mixer_inv[i, k, 0] * thrust + mixer_inv[i, k, 1] * tau0 + mixer_inv[i, k, 2] * tau1
                      + mixer_inv[i, k, 3] * tz)
                if tk < 0.0 or tk > rotor_max_n[i]:
                    sat = True
                tk = min(max(tk, 0.0), rotor_max_n[i])
                out = math.sqrt(tk / kf[i]) / max_rpm[i]
                motor_out[i, k] = min(max(out, gi[30]), 1.0)
            if not sat:
                break
        saturated[i] = sat or ah > a_h_max
        thrust_ratio[i] = thrust / (mass[i] * g)
