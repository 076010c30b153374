"""The safety guard and the obstacle geometry as they were written in NumPy, vectorised over the batch, before
the compiled kernels (`rl_agents.runtime.guard_kernel`, `obstacle_kernel`) replaced them: the oracle the kernels
are compared with, bit for bit (tests/test_safety_guard.py). Not used by the product."""

from __future__ import annotations

import numpy as np

from rl_agents.runtime.observations import OBSTACLE_BOX, OBSTACLE_CYLINDER
from rl_agents.runtime.safety import GuardConfig, GuardResult


def nearest_numpy(pos: np.ndarray, obstacles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest surface point of every obstacle to every position.

    pos (..., A, 3), obstacles (..., M, 7) -> points (..., A, M, 3), distances (..., A, M) (0 inside).
    """
    p = pos[..., :, None, :]                               # (..., A, 1, 3)
    o = obstacles[..., None, :, :]                         # (..., 1, M, 7)
    kind, c = o[..., 0], o[..., 1:4]
    a, b, h = o[..., 4], o[..., 5], o[..., 6]
    # box: clamp into the box
    half = np.stack([a, b, h], axis=-1)
    box = np.clip(p, c - half, c + half)
    # vertical cylinder: radial clamp in xy, height clamp in z
    dxy = p[..., :2] - c[..., :2]
    rxy = np.linalg.norm(dxy, axis=-1, keepdims=True)
    scale = np.where(rxy > a[..., None], a[..., None] / np.maximum(rxy, 1e-12), 1.0)
    cyl = np.concatenate([c[..., :2] + dxy * scale, np.clip(p[..., 2:], c[..., 2:] - h[..., None],
                                                               c[..., 2:] + h[..., None])], axis=-1)
    # sphere: project onto the surface when outside
    d = p - c
    r = np.linalg.norm(d, axis=-1, keepdims=True)
    sph = np.where(r > a[..., None], c + d * (a[..., None] / np.maximum(r, 1e-12)), p)
    k = kind[..., None]
    points = np.where(k == OBSTACLE_BOX, box, np.where(k == OBSTACLE_CYLINDER, cyl, sph))
    points = np.broadcast_to(points, np.broadcast_shapes(points.shape, p.shape))
    dist = np.linalg.norm(points - p, axis=-1)
    return points, dist


def guard_numpy(cmd: np.ndarray, pos: np.ndarray, vel: np.ndarray, alive: np.ndarray, *, max_speed_m_s: float,
                     max_climb_m_s: float, latency_s: float, age_s: np.ndarray | None = None,
                     obstacles: np.ndarray | None = None, arena: tuple[np.ndarray, np.ndarray] | None = None,
                     config: GuardConfig | None = None) -> GuardResult:
    """Guard the commands `cmd` (E, A, 3) of the first A of V vehicles.

    pos, vel (E, V, 3) ENU m, m/s; alive (E, V); vehicles A.. are seen but not flown (they do not give way).
    latency_s: command to vehicle (one policy period in process; telemetry + a planner tick over MAVLink);
    age_s (E, V): how old each position is (0 in process). obstacles (E, M, 7) `obstacle_array` rows; arena:
    (lo, hi) of shape (3,) or (E, 3).
    """
    c = config or GuardConfig()
    cmd = np.asarray(cmd, dtype=float)
    e_n, a_n, _ = cmd.shape
    v_n = pos.shape[1]
    out = cmd.copy()
    sep = np.zeros((e_n, a_n), dtype=bool)
    obs_hit = np.zeros_like(sep)
    fence = np.zeros_like(sep)
    age = np.zeros((e_n, v_n)) if age_s is None else np.maximum(np.asarray(age_s, dtype=float), 0.0)
    p_i, v_i = pos[:, :a_n], vel[:, :a_n]
    live_i = alive[:, :a_n]
    pairs = _vehicle_constraints(pos, vel, alive, a_n, age, latency_s, c)
    walls = _obstacle_constraints(p_i, v_i, live_i, age[:, :a_n], obstacles, latency_s, c)
    # each constraint bounds the speed toward something along u (a vehicle, an obstacle surface); three passes, since
    # keeping clear of one can close on another (a vehicle sliding round a pillar into its neighbour, a crowd)
    for sweep in range(3):
        for j, near, u, allowed in pairs:
            closing = np.einsum("eak,eak->ea", out, u)
            fix = near & (closing > allowed)
            out = np.where(fix[..., None], out - (closing - allowed)[..., None] * u, out)
            sep |= fix
            if j >= a_n and sweep == 0:
                moved = _off_the_path(out, pos[:, :a_n] - pos[:, j:j + 1], vel[:, j:j + 1], max_speed_m_s)
                trig = near & (allowed < 0)
                sep |= trig & ~np.all(moved == out, axis=-1)
                out = np.where(trig[..., None], moved, out)
        for ok, u, allowed in walls:
            closing = np.einsum("eak,eak->ea", out, u)
            fix = ok & (closing > allowed)
            cut = np.where(fix, closing - allowed, 0.0)
            out = out - cut[..., None] * u
            if sweep == 0 and c.slide_around:
                # only once it has braked: sideways speed asked while still braking toward the surface takes the
                # acceleration the braking needs (a vehicle at 1 m/s, told to turn, touched a pillar)
                braked = np.einsum("eak,eak->ea", v_i, u) <= c.slide_below_m_s
                out = out + (cut * braked)[..., None] * _round_the_side(out, v_i, u)
            obs_hit |= fix
    h = np.linalg.norm(out[..., :2], axis=-1)
    out[..., :2] *= np.where(h > max_speed_m_s, max_speed_m_s / np.maximum(h, 1e-12), 1.0)[..., None]
    out[..., 2] = np.clip(out[..., 2], -max_climb_m_s, max_climb_m_s)
    if arena is not None:
        lo = np.asarray(arena[0], dtype=float) + c.fence_margin_m
        hi = np.asarray(arena[1], dtype=float) - c.fence_margin_m
        lo, hi = (np.broadcast_to(b.reshape((-1, 1, 3)) if b.ndim == 2 else b, (e_n, a_n, 3)) for b in (lo, hi))
        delay = (latency_s + age[:, :a_n] + c.response_s)[..., None]
        brake = np.array([c.brake_accel_m_s2, c.brake_accel_m_s2, c.climb_brake_m_s2])
        up = _approach(hi - p_i, delay, brake)
        down = _approach(p_i - lo, delay, brake)
        # beyond the margin: back in at the ease speed (a crowd's downwash sank vehicles held at vz = 0)
        limited = np.clip(out, np.where(p_i < lo, c.ease_m_s, -down), np.where(p_i > hi, -c.ease_m_s, up))
        moved = (limited != out) & live_i[..., None]
        out = np.where(moved, limited, out)
        fence = moved.any(-1)
    return GuardResult(out, sep, obs_hit, fence)


Constraint = tuple[np.ndarray, np.ndarray, np.ndarray]


def _vehicle_constraints(pos: np.ndarray, vel: np.ndarray, alive: np.ndarray, a_n: int, age: np.ndarray,
                         latency_s: float, c: GuardConfig) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """(j, applies (E, A), unit vector i -> j (E, A, 3), allowed closing speed (E, A)) for every other vehicle j
    within the guard distance + 1 m of some flown vehicle i, or on a collision course with it. Nearer than the
    guard distance, or on a collision course (it must start braking now): ease apart. Otherwise the closing
    command is limited to what stops at the guard distance: half of the pair's when both are flown, and less the
    other's own closing speed when it is not."""
    out = []
    p_i, v_i = pos[:, :a_n], vel[:, :a_n]
    idx = np.arange(a_n)
    for j in range(pos.shape[1]):
        rel = pos[:, j:j + 1] - p_i                                   # (E, A, 3): j - i
        d = np.linalg.norm(rel, axis=-1)
        ok = alive[:, :a_n] & alive[:, j:j + 1] & (idx != j)[None] & (d > 1e-6)
        if not ok.any():
            continue
        w = vel[:, j:j + 1] - v_i                                     # j's velocity relative to i
        w2 = np.einsum("eak,eak->ea", w, w)
        moving = w2 > 1e-6
        t_cpa = np.where(moving, -np.einsum("eak,eak->ea", rel, w) / np.where(moving, w2, 1.0), 0.0)
        miss = np.linalg.norm(rel + w * t_cpa[..., None], axis=-1)
        speed = np.sqrt(w2)
        delay = latency_s + np.maximum(age[:, :a_n], age[:, j:j + 1]) + c.response_s
        braking = w2 / ((4.0 if j < a_n else 2.0) * c.brake_accel_m_s2)
        course = moving & (t_cpa > 0) & (miss < c.guard_distance_m) & (
            t_cpa * speed < speed * delay + braking + c.guard_distance_m)
        trig = ok & ((d < c.guard_distance_m) | course)
        near = ok & ((d < c.guard_distance_m + 1.0) | trig)     # a fast collision course starts farther out
        if near.any():
            u = rel / np.where(d > 1e-6, d, 1.0)[..., None]
            # the pair's closing commands <= what stops at the guard distance (each flown one takes half)
            gap = d - c.guard_distance_m
            if j < a_n:
                allowed = 0.5 * _approach(gap, delay, 2.0 * c.brake_accel_m_s2)
            else:
                allowed = _approach(gap, delay, c.brake_accel_m_s2) - np.einsum("eak,eak->ea", vel[:, j:j + 1], -u)
            allowed = np.where(trig, -c.ease_m_s, allowed)
            out.append((j, near, u, allowed))
    return out


def _obstacle_constraints(p_i: np.ndarray, v_i: np.ndarray, live_i: np.ndarray, age_i: np.ndarray,
                          obstacles: np.ndarray | None, latency_s: float, c: GuardConfig) -> list[Constraint]:
    """(applies (E, A), unit vector to the surface (E, A, 3), allowed speed toward it (E, A)) per obstacle."""
    if obstacles is None or obstacles.shape[-2] == 0:
        return []
    rows = np.broadcast_to(obstacles, (p_i.shape[0],) + obstacles.shape[-2:])
    points, dist = nearest_numpy(p_i, rows)                # (E, A, M, 3), (E, A, M)
    delay = latency_s + age_i + c.response_s
    out = []
    for m in range(rows.shape[1]):
        d = dist[:, :, m]
        ok = live_i & (d > 1e-6)
        u = (points[:, :, m] - p_i) / np.where(ok, d, 1.0)[..., None]
        allowed = np.where(d < c.obstacle_guard_m, -c.ease_m_s,
                           _approach(d - c.obstacle_guard_m, delay, c.brake_accel_m_s2))
        out.append((ok, u, allowed))
    return out


def _round_the_side(cmd: np.ndarray, vel: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Unit horizontal tangent of a surface with normal `u` (toward it), on the side the vehicle already moves to
    (by more than 5 cm/s), else the side `cmd` leans to, else left seen from above; zero where the surface is
    above or below."""
    h = np.linalg.norm(u[..., :2], axis=-1)
    flat = h > 0.3
    left = np.stack([-u[..., 1], u[..., 0], np.zeros_like(h)], axis=-1) / np.where(flat, h, 1.0)[..., None]
    moving = np.einsum("eak,eak->ea", vel, left)
    lean = np.where(np.abs(moving) > 0.05, moving, np.einsum("eak,eak->ea", cmd, left))
    side = np.where(lean < -0.05, -1.0, 1.0) * flat
    return left * side[..., None]


def _approach(gap_m: np.ndarray, delay_s: np.ndarray | float, brake_m_s2: np.ndarray | float) -> np.ndarray:
    """The fastest speed toward a surface `gap_m` away that still stops short of it: travelling `delay_s` at that
    speed, then braking at `brake_m_s2` (0 at or inside the surface)."""
    gap = np.maximum(gap_m, 0.0)
    return brake_m_s2 * (np.sqrt(delay_s * delay_s + 2.0 * gap / brake_m_s2) - delay_s)


def _off_the_path(out: np.ndarray, away: np.ndarray, other_vel: np.ndarray, max_speed_m_s: float) -> np.ndarray:
    """Move sideways off the path of a vehicle that will not give way (horizontal velocity >= 0.2 m/s), at full
    speed, on the side the flown vehicle already is (a follower on a leader's track that only eased apart at
    0.3 m/s came within 0.19 m)."""
    v = np.broadcast_to(other_vel, out.shape).copy()
    v[..., 2] = 0.0
    speed = np.linalg.norm(v, axis=-1)
    side = away.copy()
    side[..., 2] = 0.0
    along_v = np.einsum("eak,eak->ea", side, v) / np.maximum(speed * speed, 1e-12)
    side = side - along_v[..., None] * v
    norm = np.linalg.norm(side, axis=-1)
    perp = np.stack([-v[..., 1], v[..., 0], np.zeros_like(speed)], axis=-1) / np.maximum(speed, 1e-12)[..., None]
    side = np.where((norm > 1e-3)[..., None], side / np.maximum(norm, 1e-12)[..., None], perp)
    along = np.einsum("eak,eak->ea", out, side)
    push = (speed >= 0.2) & (along < max_speed_m_s)
    return np.where(push[..., None], out + (max_speed_m_s - along)[..., None] * side, out)
