"""The safety guard between a policy and the autopilot: velocity commands that would end in a collision, an
obstacle or outside the arena are changed before they are flown.

One function, `guard_velocities` (compiled: `guard_kernel`), used by the training / evaluation env
(`rl_agents.envs.core`, task option ``safety_guard``) and by the planner over MAVLink (`ground_station.planner`),
so a policy flies the same guarded dynamics in process and on the network. It sees only what both have:
positions and velocities of the vehicles, the map's obstacle rows and the arena box, and how old each position
is.

Per flown vehicle, in order:

* **vehicles**: for every other live vehicle within ``guard_distance_m`` + 1 m, the command's closing speed is
  limited to what stops at the guard distance after the delay (latency + the older position's age + the
  vehicles' ``response_s``) and braking at ``brake_accel_m_s2`` (each of a flown pair takes half). Nearer than
  the guard distance, or on a collision course (closest approach at constant velocities nearer than the guard
  distance, and no farther than the pair closes during the delay and braking), it eases apart at ``ease_m_s``
  instead. A vehicle the guard does not fly (a leader on its own mission) will not give way: the flown one also
  moves off its path, sideways at full speed. (The closing limit, added to the collision-course rule, took 32
  vehicles from 85 % to 100 % of 20 episodes: in crowds, pushes from several neighbours closed pairs the
  collision-course rule had not flagged.)
* **obstacles**: toward every obstacle's nearest surface point, the command's speed is limited to what stops
  ``obstacle_guard_m`` short of it after the delay and braking (the rest of the command, along the surface, is
  kept: it slides round); nearer than that, it eases away. Once the vehicle has (nearly) stopped toward it, the
  speed taken off goes sideways round the obstacle instead (on the side the vehicle already moves to): a goal
  straight behind a pillar left vehicles pressed against it until the episode timed out (12 of 14 failures of
  the obstacle course, N = 8). Not while it still brakes: sideways speed asked then takes the acceleration the
  braking needs.
* the **arena**: on each axis, the speed toward the arena box less ``fence_margin_m`` (and ``floor_extra_m`` more
  above the floor) is limited to what stops short of it (the delay, then braking; ``climb_brake_m_s2``
  vertically); beyond the margin, the command is back in at the ease speed.
* vehicles, obstacles and the arena ``passes`` (5) times over: keeping clear of one can close on another (a
  vehicle sliding round a pillar into its neighbour, a crowd pressed against the floor);
* the autopilot's limits: horizontal speed <= max speed, |vz| <= max climb; last, the arena once more.

The arena inside the passes, five passes and the extra 0.1 m above the floor came from 32-vehicle crowds
(2026-12-22): with the arena only last and three passes, vehicles that dived to let others pass met at the
floor, where the arena took out the vertical part of the way apart the passes had found and left pairs closing
at 0.2 m (107 guarded commands closing inside 0.3 m over 100 episodes; 26 with the arena in 5 passes, 0 in
20); a crowd's downwash pushed some on through the floor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rl_agents.runtime.guard_kernel import guard_kernel
from rl_agents.runtime.observations import warm_observation_kernels


@dataclass(frozen=True)
class GuardConfig:
    guard_distance_m: float = 0.35      # the closest the guard lets two vehicle centres come (0.25 m is a failure)
    brake_accel_m_s2: float = 2.0       # the vehicles' horizontal braking (WPNAV_ACCEL)
    response_s: float = 0.3             # a stop command to the vehicle braking: measured, a vehicle at 1 m/s told
    #                                     to stop covers 0.55 m (0.3 s at speed, then 2 m/s^2)
    ease_m_s: float = 0.3               # speed to ease apart (from a vehicle, obstacle or wall) inside its guard
    obstacle_guard_m: float = 0.25      # vehicle centre to obstacle surface
    fence_margin_m: float = 0.15        # stop this far inside the arena box
    climb_brake_m_s2: float = 1.0       # vertical braking toward the floor or ceiling (vehicles sank through a
    #                                     0.35 m floor braking on the horizontal figure, in crowds' downwash)
    slide_around: bool = True           # the speed an obstacle takes off a command goes round it instead (sideways:
    #                                     the side the vehicle moves to, else the command's, else left): a goal
    #                                     straight behind a pillar left the vehicle pressed against it
    slide_below_m_s: float = 0.1        # ... once the vehicle moves toward the obstacle slower than this
    floor_extra_m: float = 0.1          # the floor's margin is this much wider (a crowd's downwash pushes down)
    fence_in_passes: bool = True        # the arena's limits in each pass too, not only last
    passes: int = 5                     # sweeps over the vehicle, obstacle (and arena) limits


@dataclass
class GuardResult:
    vel: np.ndarray         # (..., A, 3) the guarded commands, m/s ENU
    separation: np.ndarray  # (..., A) bool: changed to keep clear of another vehicle
    obstacle: np.ndarray    # (..., A) bool: changed to keep clear of an obstacle
    fence: np.ndarray       # (..., A) bool: changed to stay in the arena


def guard_velocities(cmd: np.ndarray, pos: np.ndarray, vel: np.ndarray, alive: np.ndarray, *, max_speed_m_s: float,
                     max_climb_m_s: float, latency_s: float, age_s: np.ndarray | None = None,
                     obstacles: np.ndarray | None = None, arena: tuple[np.ndarray, np.ndarray] | None = None,
                     config: GuardConfig | None = None) -> GuardResult:
    """Guard the commands `cmd` (E, A, 3) of the first A of V vehicles.

    pos, vel (E, V, 3) ENU m, m/s; alive (E, V); vehicles A.. are seen but not flown (they do not give way).
    latency_s: command to vehicle (one policy period in process; telemetry + a planner tick over MAVLink);
    age_s (E, V): how old each position is (0 in process). obstacles (E, M, 7) `obstacle_array` rows; arena:
    (lo, hi) of shape (3,) or (E, 3). The rules run compiled, per vehicle (`rl_agents.runtime.guard_kernel`).
    """
    c = config or GuardConfig()
    cmd = np.ascontiguousarray(cmd, dtype=float)
    e_n, a_n, _ = cmd.shape
    pos = np.ascontiguousarray(pos, dtype=float)
    vel = np.ascontiguousarray(vel, dtype=float)
    v_n = pos.shape[1]
    alive = np.ascontiguousarray(alive, dtype=bool)
    age = np.zeros((e_n, v_n)) if age_s is None else np.ascontiguousarray(np.maximum(np.asarray(age_s, dtype=float),
                                                                                      0.0))
    rows = np.zeros((e_n, 0, 7)) if obstacles is None else np.ascontiguousarray(
        np.broadcast_to(np.asarray(obstacles, dtype=float), (e_n,) + np.shape(obstacles)[-2:]))
    if arena is None:
        lo = hi = np.zeros((e_n, 3))
    else:
        lo, hi = (np.ascontiguousarray(np.broadcast_to(np.asarray(b, dtype=float), (e_n, 3))) for b in arena)
        lo, hi = lo + c.fence_margin_m, hi - c.fence_margin_m
        lo[:, 2] += c.floor_extra_m
    out = np.empty_like(cmd)
    sep = np.zeros((e_n, a_n), dtype=bool)
    obs_hit = np.zeros_like(sep)
    fence = np.zeros_like(sep)
    guard_kernel(cmd, pos, vel, alive, age, rows, arena is not None, lo, hi, float(max_speed_m_s),
                 float(max_climb_m_s), float(latency_s), c.guard_distance_m, c.brake_accel_m_s2, c.response_s,
                 c.ease_m_s, c.obstacle_guard_m, c.climb_brake_m_s2, c.slide_around, c.slide_below_m_s,
                 c.fence_in_passes, c.passes, out, sep, obs_hit, fence)
    return GuardResult(out, sep, obs_hit, fence)


def warm_guard() -> None:
    """Compile the guard's and the observation features' kernels, or load them from numba's cache, now: on a fresh
    install the first call compiles for about 3 s, which a planner's first tick would spend with the swarm flying
    its last setpoints."""
    guard_velocities(np.zeros((1, 2, 3)), np.array([[[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]]]), np.zeros((1, 2, 3)),
                     np.ones((1, 2), dtype=bool), max_speed_m_s=1.0, max_climb_m_s=1.0, latency_s=0.1,
                     obstacles=np.zeros((1, 1, 7)), arena=(np.full(3, -5.0), np.full(3, 5.0)))
    warm_observation_kernels()                    # the observations' neighbour and obstacle features


def approach_speed(gap_m: np.ndarray, delay_s: np.ndarray | float, brake_m_s2: np.ndarray | float) -> np.ndarray:
    """The fastest speed toward a surface `gap_m` away that still stops short of it: travelling `delay_s` at that
    speed, then braking at `brake_m_s2` (0 at or inside the surface)."""
    gap = np.maximum(gap_m, 0.0)
    return brake_m_s2 * (np.sqrt(delay_s * delay_s + 2.0 * gap / brake_m_s2) - delay_s)
