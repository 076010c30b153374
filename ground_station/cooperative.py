"""A whole cooperative flight over MAVLink: take off, form the task's start layout, run the planner,
land. Used by `swarm demo`, the parity benchmark and the end-to-end tests."""

from __future__ import annotations

import numpy as np

from ground_station.mission_file import assign_targets
from ground_station.planner import Planner, PlannerResult, SafetyConfig
from ground_station.station import GroundStation
from rl_agents.runtime.policy import Policy
from rl_agents.runtime.tasks import start_layout


def swap_layout(policy: Policy, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Starts and goals of the policy's task for n vehicles (swap: the start ring and the opposite points), laid
    out by the task itself (`Task.start_layout`), as the training env lays out an episode."""
    layout = start_layout(policy.meta, n, seed)
    return layout.starts, layout.goals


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
    gs.each(lambda v: (v.arm(), v.takeoff(float(starts[0, 2]))))
    order = assign_targets([v.state.pos_enu_m.tolist() for v in gs.vehicles], starts.tolist())
    starts, goals = starts[order], goals[order]
    gs.add_scene([], goals.tolist())
    gs.each(lambda v: v.goto(starts[gs.vehicles.index(v)], tolerance_m=0.15, timeout_sim_s=60))
    gs.event("cooperative/start", {"task": policy.task, "starts": starts.tolist(), "goals": goals.tolist()},
             level="info")
    planner = Planner(gs, gs.vehicles, policy, goals, safety=SafetyConfig(), on_failure=on_failure)
    if planner_hook is not None:
        planner_hook(planner)
    result = planner.run(duration_sim_s=timeout_sim_s)
    survivors = [v for v in gs.vehicles if v.sysid not in result.failed]
    gs.each(lambda v: v.land(timeout_sim_s=60), survivors)
    return result, all(not v.state.armed for v in survivors)
