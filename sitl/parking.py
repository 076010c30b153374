"""Vehicles parked at rest sleep in PyBullet, so its solver skips them until something moves them.

A swarm waiting on the ground costs PyBullet's contact solver about as much again as the same swarm flying (128
Crazyflies: 2.3 against 1.2-1.5 ms a tick), for bodies that do not move. Bullet can leave such bodies out of the
solve ("sleeping"), but its own rule (motion under a threshold for 2 s) would also put a vehicle hovering still
to sleep, and a sleeping body ignores the forces applied to it. So the rule here is ours: a vehicle is parked
once it has been at rest with its motors stopped and no force on it but gravity for `REST_S`; it wakes the tick
its command, rotors or applied force become non-zero (before that force is applied), when it is teleported, and
when a moving body touches it (Bullet wakes a sleeping body on contact). While parked its pose is what it was
when it came to rest: at rest on its contacts, as it would otherwise stay to within PyBullet's micro-jitter
(7e-5 m over 2 s). Off unless asked for (`World.sleep_at_rest`): `swarm sim` asks; the RL environments do not,
so their trajectories are PyBullet's as before."""

from __future__ import annotations

import numpy as np
import pybullet as p
from numba import njit

REST_S = 0.5                 # at rest this long before parking
CHECK_EVERY_TICKS = 24       # rest is looked at every this many ticks (0.1 s at 240 Hz), waking every tick
REST_SPEED_M_S = 1e-3        # at rest: speed and body rate under these,
REST_RATE_RAD_S = 1e-2
QUIET_FORCE_N = 1e-4         # and the applied force and torque (gravity aside) under these (weight: 0.27 N)
QUIET_TORQUE_N_M = 1e-6
QUIET_RPM = 1.0              # and every rotor below this

_SLEEP = p.ACTIVATION_STATE_ENABLE_SLEEPING | p.ACTIVATION_STATE_SLEEP
_WAKE = p.ACTIVATION_STATE_WAKE_UP | p.ACTIVATION_STATE_DISABLE_SLEEPING


class Parking:
    """Which vehicles of a world are parked (asleep in PyBullet), and the rule that parks and wakes them."""

    def __init__(self, cid: int, bodies: list[int], physics_hz: float) -> None:
        self.cid, self.bodies = cid, bodies
        self.rest_checks = max(1, round(REST_S * physics_hz / CHECK_EVERY_TICKS))
        n = len(bodies)
        self.parked = np.zeros(n, dtype=bool)
        self.calm_checks = np.zeros(n, dtype=np.int64)   # consecutive checks found at rest
        self._rows = np.empty(n, dtype=np.int64)         # the kernels' output: vehicles to wake or to park
        self.n_parked = 0

    def warm(self, cmd: np.ndarray, rpm: np.ndarray, force: np.ndarray, torque: np.ndarray, vel_m_s: np.ndarray,
             ang_vel_rad_s: np.ndarray) -> None:
        """Load the rule's compiled kernels (numba's cache) now, on copies: nothing here changes."""
        rows = self._rows.copy()
        _pushed(self.parked.copy(), cmd, rpm, force, torque, rows)
        _count_calm(self.parked.copy(), cmd, rpm, force, torque, vel_m_s, ang_vel_rad_s, self.calm_checks.copy(),
                    self.rest_checks, rows)

    def wake(self, rows: np.ndarray | list[int]) -> None:
        for i in rows:
            if self.parked[i]:
                p.changeDynamics(self.bodies[i], -1, activationState=_WAKE, physicsClientId=self.cid)
                self.parked[i] = False
                self.n_parked -= 1
            self.calm_checks[i] = 0

    def wake_all(self) -> None:
        self.wake(np.flatnonzero(self.parked))
        self.calm_checks[:] = 0

    def before_forces(self, cmd: np.ndarray, rpm: np.ndarray, force: np.ndarray, torque: np.ndarray) -> None:
        """Wake the parked vehicles that are about to be pushed (call before applying this tick's forces)."""
        if self.n_parked:
            k = _pushed(self.parked, cmd, rpm, force, torque, self._rows)
            if k:
                self.wake(self._rows[:k].tolist())

    def after_step(self, tick: int, cmd: np.ndarray, rpm: np.ndarray, force: np.ndarray, torque: np.ndarray,
                   vel_m_s: np.ndarray, ang_vel_rad_s: np.ndarray) -> None:
        """Every CHECK_EVERY_TICKS ticks: count who is at rest, and park those at rest for REST_S."""
        if tick % CHECK_EVERY_TICKS:
            return
        k = _count_calm(self.parked, cmd, rpm, force, torque, vel_m_s, ang_vel_rad_s, self.calm_checks,
                        self.rest_checks, self._rows)
        for i in self._rows[:k].tolist():
            p.changeDynamics(self.bodies[i], -1, activationState=_SLEEP, physicsClientId=self.cid)
            self.parked[i] = True
            self.n_parked += 1
            self.calm_checks[i] = 0


# The rule's checks, compiled: one pass over the vehicles instead of a dozen NumPy calls on (N, 4) arrays
# (2 % of an 8-vehicle `swarm sim` loop, every CHECK_EVERY_TICKS ticks). NaN is never quiet nor at rest.
@njit(cache=True)
def _quiet(i: int, cmd: np.ndarray, rpm: np.ndarray, force: np.ndarray, torque: np.ndarray) -> bool:
    """Vehicle i's command and rotors stopped, and no force or torque on it but gravity."""
    for k in range(cmd.shape[1]):
        if not cmd[i, k] == 0.0:
            return False
    for k in range(rpm.shape[1]):
        if not rpm[i, k] < QUIET_RPM:
            return False
    for r in range(3):
        if not abs(force[i, r]) < QUIET_FORCE_N or not abs(torque[i, r]) < QUIET_TORQUE_N_M:
            return False
    return True


@njit(cache=True)
def _pushed(parked: np.ndarray, cmd: np.ndarray, rpm: np.ndarray, force: np.ndarray, torque: np.ndarray,
            out: np.ndarray) -> int:
    """The parked vehicles not quiet, into out[:k]; returns k."""
    k = 0
    for i in range(parked.shape[0]):
        if parked[i] and not _quiet(i, cmd, rpm, force, torque):
            out[k] = i
            k += 1
    return k


@njit(cache=True)
def _count_calm(parked: np.ndarray, cmd: np.ndarray, rpm: np.ndarray, force: np.ndarray, torque: np.ndarray,
                vel: np.ndarray, ang_vel: np.ndarray, calm_checks: np.ndarray, rest_checks: int,
                out: np.ndarray) -> int:
    """Count one more check at rest for each vehicle quiet, still and not parked (zero for the others); the ones
    at rest for rest_checks checks into out[:k]; returns k."""
    k = 0
    for i in range(parked.shape[0]):
        still = not parked[i] and _quiet(i, cmd, rpm, force, torque)
        for r in range(3):
            if not abs(vel[i, r]) < REST_SPEED_M_S or not abs(ang_vel[i, r]) < REST_RATE_RAD_S:
                still = False
        calm_checks[i] = calm_checks[i] + 1 if still else 0
        if calm_checks[i] >= rest_checks:
            out[k] = i
            k += 1
    return k
