"""`PackedSim`: E independent episodes ("slots") of V vehicles each, packed into one `SimSwarm`.

Training steps many small episodes; one PyBullet world per episode would pay the per-tick Python
overhead (stepSimulation, FlightController dispatch, sensor update) once per episode. Here the slots sit
`slot_spacing_m` apart on a grid in one world, so that overhead is shared: 32 hovering Crazyflies cost
about 7 us per vehicle-tick against 26 us for one alone. Slots cannot interact: downwash reaches 10 m, range
finders 4 m, and nothing crosses the spacing.

Hover reset (the documented choice): vehicles are teleported to their start pose, hovering, rotors at the
true hover rpm, autopilot armed in GUIDED and in the air, cascade integrators cleared. No arm/takeoff
sequence runs, so an episode starts at its first policy step. Dead agents are parked 40 m up over their
slot, holding position, out of everyone's way, until the slot resets; their cascade flies on, their mode
logic is suspended (`FlightController.suspend_mode_logic`: nothing there for it to decide).

The autopilot is driven through its public GUIDED command interface (`FlightController.command_velocity` /
`command_acceleration`, the same code MAVLink setpoints go through, GUID_TIMEOUT and setpoint limits
included): velocity level = velocity setpoints (with an altitude hold for fixed-altitude tasks); attitude
level = acceleration setpoints derived from the commanded roll, pitch and collective thrust, with a yaw rate,
so the cascade's attitude and rate loops and mixer fly them with the velocity PID bypassed; motor level =
motor commands straight into `World.step` (no autopilot, as PyFlyt's motor mode).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from frames import euler_to_quat, quat_to_matrix, yaw_from_matrix
from rl_agents.errors import OptionError
from sitl.physics import Effects
from sitl.scenario import Obstacle, Scenario, Wind
from sitl.vehicle_model import GRAVITY_M_S2, VehicleModel, load_vehicle_model
from sitl_runner.swarm import SimSwarm, default_params

ACTION_LEVELS = ("velocity", "attitude", "motor")
PARK_ALT_M = 40.0


@dataclass(frozen=True)
class SimConfig:
    """How to build a PackedSim. Speeds are the velocity-level limits the autopilot enforces."""

    n_slots: int = 1
    n_agents: int = 1
    n_npcs: int = 0                          # scripted vehicles per slot (e.g. a leader), after the agents
    physics_hz: float = 240.0
    policy_hz: float = 10.0
    level: str = "velocity"
    model: str = "crazyflie2x"
    sensor_preset: str = "ideal"
    effects: Effects = field(default_factory=Effects)
    obstacles: tuple[Obstacle, ...] = ()     # per slot, in slot-local coordinates
    slot_spacing_m: float = 60.0
    max_speed_m_s: float = 1.0
    max_climb_m_s: float = 1.0
    max_tilt_rad: float = math.radians(30.0)
    max_yaw_rate_rad_s: float = math.radians(90.0)
    max_thrust_ratio: float = 2.0            # attitude level: action +1 = this thrust / weight
    seed: int = 0
    range_finders: bool = True               # False: no ray casts, readings at max range (tasks that never
    #                                          read them: 13 % of a `goto` step)

    def __post_init__(self) -> None:
        if self.level not in ACTION_LEVELS:
            raise OptionError(f"action level must be one of {', '.join(ACTION_LEVELS)}, got {self.level!r}")
        ratio = self.physics_hz / self.policy_hz
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise OptionError(f"physics_hz / policy_hz must be a whole number, got {self.physics_hz:g} / "
                             f"{self.policy_hz:g}; valid policy rates divide {self.physics_hz:g}")

    @property
    def ticks_per_step(self) -> int:
        return int(round(self.physics_hz / self.policy_hz))


class PackedSim:
    """Slots of vehicles in one SimSwarm. Arrays are (E, V, ...) in slot-local ENU coordinates."""

    def __init__(self, config: SimConfig) -> None:
        self.cfg = c = config
        self.E, self.A, self.V = c.n_slots, c.n_agents, c.n_agents + c.n_npcs
        self.N = self.E * self.V
        cols = math.ceil(math.sqrt(self.E))
        self.offsets = np.array([[(e % cols) * c.slot_spacing_m, (e // cols) * c.slot_spacing_m, 0.0]
                                 for e in range(self.E)])
        self.M = len(c.obstacles)
        obstacles = tuple(_shifted(o, self.offsets[e]) for e in range(self.E) for o in c.obstacles)
        span = c.slot_spacing_m * cols
        scenario = Scenario(name="rl_packed", arena_min_m=(-span, -span, 0.0), arena_max_m=(2 * span, 2 * span, 60.0),
                            obstacles=obstacles, wind=Wind(), sensor_preset=c.sensor_preset)
        self.model = load_vehicle_model(c.model)
        params = [self._params(k) for k in range(self.N)]
        self.swarm = SimSwarm(self.N, scenario, self.model, c.seed, c.physics_hz, c.effects, c.sensor_preset,
                              params=params, mode_hz=c.policy_hz)
        self.world, self.fc = self.swarm.world, self.swarm.fc
        self.world.range_finders = c.range_finders
        self.rng = np.random.default_rng([c.seed, 7])
        self.motor_noise = np.zeros(self.E)           # 1-sigma multiplicative noise on motor commands, per slot
        self.active = np.zeros(self.N, dtype=bool)    # flying in its slot (not parked)
        self.min_sep = np.full(self.E, np.inf)        # closest approach of two active vehicles since reset_min_sep
        self.motor_cmd = np.zeros((self.N, 4))
        self.hover_frac = np.full(self.N, self.model.hover_rpm / self.model.max_rpm)
        self.alt_hold = np.full(self.N, np.nan)       # z POS target for fixed-altitude tasks (NaN: z VEL)
        self.refused = np.zeros(self.N, dtype=np.int64)  # setpoints the autopilot refused, per vehicle
        self._rows = np.arange(self.N).reshape(self.E, self.V)

    def _params(self, k: int):
        c = self.cfg
        t = default_params(self.model, 1 + k % 250)
        t.set("WPNAV_SPEED", min(max(c.max_speed_m_s * 100, 20), 2000))
        t.set("WPNAV_SPEED_UP", min(max(c.max_climb_m_s * 100, 10), 1000))
        t.set("WPNAV_SPEED_DN", min(max(c.max_climb_m_s * 100, 10), 500))
        t.set("SIM_BATT_DRAIN", 0.0)
        t.set("GUID_TIMEOUT", 5.0)
        t.set("DISARM_DELAY", 0)
        if c.level == "attitude":
            t.set("ANGLE_MAX", 8000)     # the env clamps tilt itself; keep the kernel's clamp out of the way
        return t

    # ---- layout --------------------------------------------------------------------------------
    def rows(self, slots: np.ndarray | list[int] | int) -> np.ndarray:
        return self._rows[np.atleast_1d(slots)].reshape(-1)

    def obstacle_bodies(self, slot: int) -> list[int]:
        return self.world.obstacle_bodies[slot * self.M:(slot + 1) * self.M]

    # ---- resets ----------------------------------------------------------------------------------
    def place(self, slot: int, pos: np.ndarray, yaw: np.ndarray | None = None, vel: np.ndarray | None = None,
              rpy: np.ndarray | None = None, refresh: bool = True) -> None:
        """Teleport every vehicle of `slot` to local `pos` (V, 3), hovering; autopilots armed, GUIDED, in air.

        With refresh=False the caller must call `refresh()` before the next `run()` (batching several slots).
        """
        w = self.world
        rows = self.rows(slot)
        pos_w = np.asarray(pos, dtype=float) + self.offsets[slot]
        yaw = np.zeros(self.V) if yaw is None else np.asarray(yaw, dtype=float)
        vel = np.zeros((self.V, 3)) if vel is None else np.asarray(vel, dtype=float)
        rpy = np.stack([np.zeros(self.V), np.zeros(self.V), yaw], axis=1) if rpy is None else np.asarray(rpy)
        quats = euler_to_quat(rpy[:, 0], rpy[:, 1], rpy[:, 2])
        for k, i in enumerate(rows):
            w.teleport(i, pos_w[k], quats[k], vel[k])
            self.hover_frac[i] = w.models[i].hover_rpm / w.models[i].max_rpm
        if refresh:
            self.refresh()
        self.fc.reset_rows(rows, vel, rpy[:, 2])
        self.motor_cmd[rows] = self.hover_frac[rows, None]
        for k, i in enumerate(rows):
            self.swarm.vehicles[i].start_in_air(pos_w[k], vel[k], float(rpy[k, 2]), w.time_s)
        self.fc.suspend_mode_logic(rows, False)
        self.active[rows] = True
        self.alt_hold[rows] = np.nan
        self.min_sep[slot] = np.inf

    def refresh(self) -> None:
        """After teleports: re-read the true state and take a fresh sensor sample (no stale position fix)."""
        self.world.refresh_state()

    def reseed(self, seed: int) -> None:
        """Restart the world's clock, sensor noise, wind gusts and motor noise from `seed` (slots must be placed
        again afterwards). Single-episode envs call this on every seeded reset, so a seed fixes the episode."""
        w = self.world
        steady, gust = w.wind.steady.copy(), w.wind.gust_std
        w.reset(seed, poses=np.array([[k * 3.0, 0.0, 50.0, 0.0] for k in range(self.N)]))
        self.set_wind(steady, gust)
        self.fc.restart_clock()
        self.rng = np.random.default_rng([seed, 7])

    def _park_spot(self, slot: int, agent: int) -> np.ndarray:
        return self.offsets[slot] + np.array([2.0 * agent - self.V, -5.0, PARK_ALT_M])

    def park(self, slot: int, agents: np.ndarray, refresh: bool = True) -> None:
        """Take dead agents out of the slot: teleport them 40 m up over it and hold position there."""
        agents = np.atleast_1d(agents)
        if agents.size == 0:
            return
        w = self.world
        rows = self.rows(slot)[agents]
        for k, i in zip(agents, rows, strict=True):
            spot = self._park_spot(slot, int(k))
            w.teleport(i, spot, np.array([0.0, 0.0, 0.0, 1.0]))
        if refresh:
            self.refresh()
        self.fc.reset_rows(rows, np.zeros((rows.size, 3)), np.zeros(rows.size))
        for k, i in zip(agents, rows, strict=True):
            spot = self._park_spot(slot, int(k))
            self.swarm.vehicles[i].start_in_air(spot, np.zeros(3), 0.0, w.time_s)
            self.swarm.vehicles[i].guided_position(spot, yaw=0.0)
            self.motor_cmd[i] = self.hover_frac[i]
        self.fc.suspend_mode_logic(rows)       # nothing for its modes to decide up there until the slot resets
        self.active[rows] = False

    def set_obstacles(self, slot: int, centres: np.ndarray) -> None:
        """Move the slot's obstacles to local centres (M, 3); shapes stay as built."""
        for k, c in enumerate(np.asarray(centres) + self.offsets[slot]):
            self.world.move_obstacle(slot * self.M + k, c)

    def set_models(self, slot: int, models: list[VehicleModel]) -> None:
        """Per-vehicle physical constants of one slot (domain randomisation); the autopilot keeps the nominal ones."""
        all_models = list(self.world.models)
        for k, i in enumerate(self.rows(slot)):
            all_models[i] = models[k]
        self.world.set_vehicle_models(all_models)

    def set_wind(self, steady_m_s: np.ndarray, gust_std_m_s: float | None = None) -> None:
        """Wind of the whole world (every slot shares it): steady vector and OU gust strength."""
        self.world.wind.steady = np.asarray(steady_m_s, dtype=float).copy()
        if gust_std_m_s is not None:
            self.world.wind.gust_std = float(gust_std_m_s)
        self.world.wind_m_s = self.world.wind.steady + self.world.wind.gust

    # ---- commands ------------------------------------------------------------------------------------
    def command_velocity(self, vel: np.ndarray, yaw: np.ndarray | None = None) -> None:
        """Velocity setpoints (E, V, 3) ENU for active vehicles; rows with `alt_hold` set hold that altitude."""
        rows = np.flatnonzero(self.active)
        v = np.asarray(vel, dtype=float).reshape(self.N, 3)[rows]
        heading = None if yaw is None else np.asarray(yaw, dtype=float).reshape(self.N)[rows]
        self._check(self.fc.command_velocity(rows, v, yaw_rad=heading, hold_alt_m=self.alt_hold[rows]), rows)

    def command_attitude(self, roll: np.ndarray, pitch: np.ndarray, yaw_rate: np.ndarray,
                         thrust_ratio: np.ndarray) -> None:
        """Roll, pitch (rad, about the current heading), yaw rate (rad/s) and thrust / weight, each (E, V)."""
        rows = np.flatnonzero(self.active)
        rot = self.world.state.rot[rows]
        yaw = yaw_from_matrix(rot)
        phi, th = roll.reshape(self.N)[rows], pitch.reshape(self.N)[rows]
        cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(th), np.sin(th), np.cos(phi), np.sin(phi)
        b3 = np.stack([cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr], axis=1)
        acc = thrust_ratio.reshape(self.N)[rows, None] * GRAVITY_M_S2 * b3
        acc[:, 2] -= GRAVITY_M_S2
        self._check(self.fc.command_acceleration(rows, acc, yaw_rate_rad_s=yaw_rate.reshape(self.N)[rows]), rows)

    def _check(self, refusals: list[str], rows: np.ndarray) -> None:
        """Count setpoints the autopilot refused (a vehicle it disarmed or landed, a NaN action): those
        vehicles do what the autopilot does over MAVLink, not what the env asked."""
        for r, why in zip(rows, refusals, strict=True):
            if why:
                self.refused[int(r)] += 1

    def command_motors(self, cmd: np.ndarray) -> None:
        """Motor commands (E, V, 4) in [0, 1] of max rpm, held until the next command."""
        rows = np.flatnonzero(self.active)
        self.motor_cmd[rows] = np.clip(np.asarray(cmd, dtype=float).reshape(self.N, 4)[rows], 0.0, 1.0)

    # ---- stepping ------------------------------------------------------------------------------------
    def run(self, ticks: int | None = None) -> list:
        """Advance `ticks` physics ticks (default one policy step); returns the collision events."""
        ticks = self.cfg.ticks_per_step if ticks is None else ticks
        w, fc = self.world, self.fc
        direct = self.cfg.level == "motor"
        noise = np.repeat(self.motor_noise, self.V)[:, None]
        noisy = bool(np.any(noise > 0))
        active = self.active
        for _ in range(ticks):
            cmd = self.motor_cmd if direct else fc.update(w.sensor_sample)
            if noisy:
                cmd = cmd * (1.0 + noise * self.rng.standard_normal((self.N, 4)))
            w.step(cmd)
            _min_sep_update(w.state.pos_m, self.V, active, self.min_sep)
        return w.pop_events()

    # ---- state ----------------------------------------------------------------------------------------
    def _local(self, x: np.ndarray) -> np.ndarray:
        return x.reshape(self.E, self.V, 3) - self.offsets[:, None, :]

    def true_pos(self) -> np.ndarray:
        return self._local(self.world.state.pos_m)

    def true_vel(self) -> np.ndarray:
        return self.world.state.vel_m_s.reshape(self.E, self.V, 3).copy()

    def true_rot(self) -> np.ndarray:
        return self.world.state.rot.reshape(self.E, self.V, 3, 3)

    def true_rates(self) -> np.ndarray:
        return self.world.state.ang_vel_body_rad_s.reshape(self.E, self.V, 3).copy()

    def est_pos(self) -> np.ndarray:
        """What the vehicle's estimator reports (sensor preset noise, bias and rate): local ENU."""
        return self._local(self.world.sensor_sample.pos_m)

    def est_vel(self) -> np.ndarray:
        return self.world.sensor_sample.vel_m_s.reshape(self.E, self.V, 3).copy()

    def est_rot(self) -> np.ndarray:
        return quat_to_matrix(self.world.sensor_sample.att_quat).reshape(self.E, self.V, 3, 3)

    def est_rates(self) -> np.ndarray:
        return self.world.sensor_sample.gyro_rad_s.reshape(self.E, self.V, 3)

    def ranges(self) -> np.ndarray:
        """(E, V, 6) range-finder readings: front, back, left, right, up, down (body frame)."""
        return self.world.sensor_sample.ranges_m.reshape(self.E, self.V, 6)

    def close(self) -> None:
        self.swarm.close()


def _shifted(o: Obstacle, offset: np.ndarray) -> Obstacle:
    return Obstacle(o.kind, tuple(float(a + b) for a, b in zip(o.pos_m, offset, strict=True)),  # type: ignore[arg-type]
                    o.size_m, o.radius_m, o.height_m)


@njit(cache=True)
def _min_sep_update(pos: np.ndarray, v: int, active: np.ndarray, out: np.ndarray) -> None:
    """out[e] = min(out[e], closest distance between two active vehicles of slot e)."""
    for e in range(out.shape[0]):
        base = e * v
        best = out[e]
        for a in range(v):
            i = base + a
            if not active[i]:
                continue
            for b in range(a + 1, v):
                j = base + b
                if not active[j]:
                    continue
                dx, dy, dz = pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2]
                d = math.sqrt(dx * dx + dy * dy + dz * dz)
                if d < best:
                    best = d
        out[e] = best
