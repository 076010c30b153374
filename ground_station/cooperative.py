"""A whole cooperative flight over MAVLink: take off, form the task's start layout, run the planner,
land. Used by `swarm demo`, the parity benchmark and the end-to-end tests."""

from __future__ import annotations

import logging

import numpy as np

from ground_station.mission_file import assign_targets
from ground_station.planner import Planner, PlannerResult, SafetyConfig
from ground_station.station import GroundStation
from ground_station.vehicle import Vehicle
from rl_agents.runtime.policy import Policy
from rl_agents.runtime.tasks import start_layout

log = logging.getLogger("swarm.cooperative")


def swap_layout(policy: Policy, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Starts and goals of the policy's task for n vehicles (swap: the start ring and the opposite points), laid
    out by the task itself (`Task.start_layout`), as the training env lays out an episode."""
    layout = start_layout(policy.meta, n, seed)
    return layout.starts, layout.goals


TRANSIT_TASKS = ("swarm_goto",)      # policies that fly any vehicles to any goals: they also fly the transit


def form_layout(gs: GroundStation, policy: Policy, starts: np.ndarray, timeout_sim_s: float = 60.0) -> None:
    """Fly every vehicle from where it is to its start (`starts`, one row per vehicle of gs.vehicles), then hold it
    there with a position setpoint. With a policy that flies any vehicles to any goals, the transit is that
    policy's flight behind the planner's safety guard: straight-line position setpoints flown all at once
    crossed close enough to collide (16 vehicles, `bench/planner_parity.py` episode 5019: two vehicles touched at
    0.8 m/s on the way to their starts). Other policies (the ring swap at its trained size) keep the direct
    setpoints."""
    if policy.task in TRANSIT_TASKS:
        gs.event("cooperative/transit", {"starts": starts.tolist()}, level="info")
        transit = Planner(gs, gs.vehicles, policy, starts, safety=SafetyConfig()).run(duration_sim_s=timeout_sim_s)
        if not transit.success:
            log.warning("transit to the start layout: %s; finishing it with position setpoints", transit.reason)
    gs.each(lambda v: v.goto(starts[gs.vehicles.index(v)], tolerance_m=0.15, timeout_sim_s=timeout_sim_s))


def fly_swap(gs: GroundStation, policy: Policy, seed: int = 0, timeout_sim_s: float = 60.0,
             on_failure: str = "continue", planner_hook=None) -> tuple[PlannerResult, bool]:
    """Arm, take off, place every vehicle on the start ring, swap with the planner, land.
    Returns the planner result and whether every surviving vehicle landed and disarmed."""
    n = len(gs.vehicles)
    gs.wait_ready(timeout_sim_s=60)
    starts, goals = swap_layout(policy, n, seed)
    gs.each(lambda v: v.set_mode("GUIDED"))
    # arm and take off per vehicle, with no barrier between: a vehicle left armed on the ground while
    # the others' lost ACKs are retried would disarm itself after DISARM_DELAY (as ArduCopter does)
    def arm_and_take_off(v: Vehicle) -> None:
        v.arm()
        v.takeoff(float(starts[0, 2]))

    gs.each(arm_and_take_off)
    order = assign_targets([v.state.pos_enu_m.tolist() for v in gs.vehicles], starts.tolist())
    starts, goals = starts[order], goals[order]
    gs.add_scene([], goals.tolist())
    form_layout(gs, policy, starts)
    gs.event("cooperative/start", {"task": policy.task, "starts": starts.tolist(), "goals": goals.tolist()},
             level="info")
    planner = Planner(gs, gs.vehicles, policy, goals, safety=SafetyConfig(), on_failure=on_failure)
    if planner_hook is not None:
        planner_hook(planner)
    result = planner.run(duration_sim_s=timeout_sim_s)
    survivors = [v for v in gs.vehicles if v.sysid not in result.failed]
    gs.each(lambda v: v.land(timeout_sim_s=60), survivors)
    return result, all(not v.state.armed for v in survivors)
