"""`SimSwarm`: a World and its FlightController stepped together in lockstep, in-process."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from autopilot.airframe import Airframe
from autopilot.battery import Battery
from autopilot.flight_controller import FlightController
from autopilot.params import ParamTable
from sitl.physics import Effects
from sitl.scenario import Scenario
from sitl.sensors import SensorSpec
from sitl.vehicle_model import ROTOR_SPIN, VehicleModel
from sitl.world import World
from sitl_runner.adsb import AdsbBroadcast


def airframe_from_model(model: VehicleModel) -> Airframe:
    """What the autopilot is told about the airframe: the model's nominal constants."""
    xy = tuple((float(x), float(y)) for x, y in model.rotor_positions_m[:, :2])
    return Airframe(model.mass_kg, model.inertia_kg_m2, model.kf_n_per_rpm2, model.km_nm_per_rpm2, model.max_rpm,
                    xy, tuple(float(s) for s in ROTOR_SPIN))  # type: ignore[arg-type]


# What `swarm sim` turns on over the parameter defaults (SwarmServer._initial_params, before saved or given parameters,
# which win; the in-process training and eval envs keep the defaults: avoidance off): the onboard avoidance with a
# margin centre to centre (Crazyflie hulls touch at 0.13 m). At 0.15 m it stops a blind head-on pair 0.29 m apart and
# changes no tick of guarded swarm_goto flights (N 8 and 16; docs/avoidance.md, bench/avoid_triggers.py).
SWARM_SIM_PARAMS: dict[str, float] = {"AVOID_ENABLE": 1, "AVOID_MARGIN": 0.15}


def swarm_sim_params(table: ParamTable) -> ParamTable:
    """`table` with SWARM_SIM_PARAMS set (before saved or given parameters, which win)."""
    for name, value in SWARM_SIM_PARAMS.items():
        table.set(name, value)
    return table


def default_params(model: VehicleModel, sysid: int) -> ParamTable:
    table = ParamTable(model.autopilot_defaults)
    table.set("MAV_SYSID", sysid)
    return table


class SimSwarm:
    """N simulated quadrotors with their autopilots; `step()` advances one physics tick."""

    def __init__(self, n_vehicles: int = 1, scenario: Scenario | str | Path = "empty",
                 model: VehicleModel | str | Path = "crazyflie2x",
                 seed: int = 0, physics_hz: float = 240.0, effects: Effects | None = None,
                 sensor_preset: str | SensorSpec | None = None, params: list[ParamTable] | None = None,
                 sysid_base: int = 1, mode_hz: float = 50.0, gui: bool = False) -> None:
        self.world = World(n_vehicles, scenario, model, seed, physics_hz, effects, sensor_preset, gui)
        self.n = n_vehicles
        models = self.world.models
        self.params = params or [default_params(models[i], sysid_base + i) for i in range(self.n)]
        batteries = [Battery(m.battery.cells, m.battery.capacity_mah, m.battery.hover_current_a) for m in models]
        self.fc = FlightController([airframe_from_model(m) for m in models], self.params, batteries,
                                   loop_hz=physics_hz, mode_hz=mode_hz)
        self.vehicles = self.fc.vehicles
        self.fc.avoid.range_max_m[:] = self.world.range_max     # what the range finders read when nothing is there
        self.adsb = AdsbBroadcast(self.params, self.fc.avoid)  # the vehicles hear each other (when AVOID_ENABLE)
        self._sync_estimates()

    def _sync_estimates(self) -> None:
        s = self.world.sensor_sample
        for i, v in enumerate(self.vehicles):
            v.pos, v.vel, v.has_position = s.pos_m[i].copy(), s.vel_m_s[i].copy(), True

    @property
    def time_s(self) -> float:
        return self.world.time_s

    def warm(self) -> None:
        """Load the flight controller's and the rotors' compiled kernels now rather than at the first tick (about
        25 ms, a few missed deadlines at 1x); the state does not change."""
        self.fc.warm(self.world.sensor_sample)
        self.world.warm()

    def step(self) -> None:
        s = self.world.sensor_sample
        self.adsb.update(s.time_s, s.pos_m, s.vel_m_s)
        cmd = self.fc.update(s)
        self.world.step(cmd)

    def run_for(self, seconds: float, until=None) -> bool:
        """Step for `seconds` of sim time, or until `until()` is true (checked at 50 Hz). True if it was."""
        ticks = int(round(seconds * self.world.physics_hz))
        every = max(1, int(self.world.physics_hz // 50))
        for k in range(ticks):
            self.step()
            if until is not None and k % every == 0 and until():
                return True
        return until() if until is not None else False

    def positions(self) -> np.ndarray:
        return self.world.state.pos_m.copy()

    def close(self) -> None:
        self.world.close()

    def __enter__(self) -> SimSwarm:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
