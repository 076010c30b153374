"""Runs a validated `MissionFile` over a `GroundStation`: each step on its vehicles in parallel,
step transitions and the result logged, failures handled as the mission says."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ground_station.goals import FollowLeader
from ground_station.link import LinkError
from ground_station.mission_file import MissionFile, Step, assign_targets, formation_positions
from ground_station.missions import upload_mission
from ground_station.policy_step import follow_offsets, formation_goals, initial_heading, obstacle_rows_input
from ground_station.station import GroundStation, request_streams
from ground_station.vehicle import CommandError, Vehicle

log = logging.getLogger("swarm.fly")
VehicleStep = Callable[[Vehicle, Step, "MissionRunner"], object]   # (a return value is ignored)
FAILURES = (LinkError, CommandError, TimeoutError)
MISSION_STATE_ACTIVE, MISSION_STATE_COMPLETE = 3, 5       # MAVLink MISSION_STATE


@dataclass
class MissionResult:
    name: str
    success: bool
    steps_done: int
    steps_total: int
    failed: dict[int, str] = field(default_factory=dict)
    duration_wall_s: float = 0.0
    notes: list[str] = field(default_factory=list)
    log_incomplete: str | None = None      # why the flight log stopped early (GroundStation.log_incomplete)
    degraded: list[str] = field(default_factory=list)   # steps that met their goal but not their safety margins

    @property
    def status(self) -> str:
        """SUCCESS, DEGRADED (every step done, but a run_policy step was degraded: see `degraded`) or FAILED."""
        return "FAILED" if not self.success else "DEGRADED" if self.degraded else "SUCCESS"

    def summary(self) -> str:
        status = self.status
        lines = [f"mission '{self.name}': {status} ({self.steps_done}/{self.steps_total} steps, "
                 f"{self.duration_wall_s:.1f} s wall)"]
        lines += [f"  vehicle {sysid}: {reason}" for sysid, reason in sorted(self.failed.items())]
        lines += [f"  degraded: {why}" for why in self.degraded]
        lines += [f"  {note}" for note in self.notes]
        if self.log_incomplete:
            lines.append(f"  flight log incomplete: {self.log_incomplete}; `swarm log recover` keeps its "
                         "complete chunks")
        return "\n".join(lines)


class MissionRunner:
    def __init__(self, gs: GroundStation, mission: MissionFile) -> None:
        self.gs, self.mission = gs, mission
        self.active: list[Vehicle] = list(gs.vehicles)
        self.failed: dict[int, str] = {}
        self.degraded: list[str] = []
        self.handlers: dict[str, VehicleStep] = {
            "wait_ready": _wait_ready,
            "arm": lambda v, s, r: v.arm(force=s.options.get("force", False)),
            "disarm": lambda v, s, r: v.disarm(force=s.options.get("force", False)),
            "set_mode": lambda v, s, r: v.set_mode(s.options["mode"]),
            "takeoff": _takeoff,
            "goto": _goto,
            "velocity": _velocity,
            "auto_mission": _auto_mission,
            "set_param": lambda v, s, r: v.set_param(s.options["name"], s.options["value"]),
            "land": lambda v, s, r: v.land(timeout_sim_s=s.timeout_s),
            "rtl": lambda v, s, r: v.rtl(timeout_sim_s=s.timeout_s),
        }
        # swarm-wide steps return the failures of single vehicles; an exception fails every vehicle of the step
        self.swarm_handlers: dict[str, Callable[[Step, MissionRunner], dict[int, str] | None]] = {
            "hold": _hold, "run_policy": _run_policy, "fault": _fault}
        self._lock = threading.Lock()
        self._faults: list[threading.Thread] = []     # `fault` steps waiting for their sim time
        self._faults_cancel = threading.Event()
        self._formations: dict[int, dict[int, list[float]]] = {}

    def targets(self, step: Step) -> list[Vehicle]:
        return [v for v in self.active if step.vehicles is None or v.sysid in step.vehicles]

    def formation_target(self, step: Step, vehicle: Vehicle) -> list[float]:
        """This vehicle's slot in the step's formation, slots assigned once per step by shortest paths."""
        with self._lock:
            if step.index not in self._formations:
                members = self.mission_vehicles(step)
                opts = step.options
                slots = formation_positions(opts["formation"], len(members), opts.get("spacing", 1.5),
                                            opts.get("center", [0.0, 0.0, 2.0]))
                starts = [m.state.pos_enu_m.tolist() if m.state.has_position else slots[k]
                          for k, m in enumerate(members)]
                order = assign_targets(starts, slots)
                self._formations[step.index] = {m.sysid: slots[order[k]] for k, m in enumerate(members)}
            return self._formations[step.index][vehicle.sysid]

    def mission_vehicles(self, step: Step) -> list[Vehicle]:
        """Vehicles a formation is laid out over: the step's (or all the mission's), failed ones included."""
        return [v for v in self.gs.vehicles if step.vehicles is None or v.sysid in step.vehicles]

    def sim_time_s(self) -> float:
        return max((v.state.sim_time_s for v in self.active), default=0.0)

    def run(self) -> MissionResult:
        t0 = time.monotonic()
        done = 0
        for step in self.mission.steps:
            if not self.active:
                break
            self.gs.event("mission/step", {"index": step.index, "kind": step.kind, "line": step.line,
                                           "vehicles": [v.sysid for v in self.targets(step)]}, level="info")
            log.info("%s on %s", step.where(), [v.sysid for v in self.targets(step)])
            failures = self._run_step(step)
            if failures:
                for sysid, reason in failures.items():
                    self.failed[sysid] = f"{step.where()}: {reason}"
                    self.gs.event("mission/failure", {"sysid": sysid, "step": step.index, "reason": reason},
                                  level="error")
                if self.mission.on_failure == "abort_all":
                    self._abort_all()
                    break
                self._land_failed(failures)
            done += 1
        self._end_faults()
        success = not self.failed and done == len(self.mission.steps)
        result = MissionResult(self.mission.name, success, done, len(self.mission.steps), dict(self.failed),
                               time.monotonic() - t0, self._link_notes(), degraded=list(self.degraded))
        success = result.status == "SUCCESS"
        self.gs.event("mission/result", {"name": result.name, "success": success, "status": result.status,
                                         "degraded": result.degraded, "steps_done": done,
                                         "steps_total": result.steps_total,
                                         "failed": {str(k): v for k, v in self.failed.items()}},
                      level="info" if success else "error")
        result.log_incomplete = self.gs.log_incomplete
        return result

    def _end_faults(self) -> None:
        """The mission is over: `fault` steps still waiting are cancelled (and said so in the log)."""
        self._faults_cancel.set()
        for t in self._faults:
            t.join(5.0)

    def _link_notes(self) -> list[str]:
        """Links lost during the mission, unless the failure of that vehicle already says so."""
        notes = []
        for v in self.gs.vehicles:
            link = v.link
            if not link.losses or (link.lost and v.sysid in self.failed):
                continue
            times = "once" if link.losses == 1 else f"{link.losses} times"
            state = f"still lost ({link.lost_reason})" if link.lost else "restored"
            tries = f" after {link.reconnect_attempts} reconnect attempts" if link.reconnect_attempts else ""
            notes.append(f"vehicle {v.sysid}: link lost {times}, {state}{tries}")
        return notes

    def _run_step(self, step: Step) -> dict[int, str]:
        if step.kind in self.swarm_handlers:
            try:
                return self.swarm_handlers[step.kind](step, self) or {}
            except FAILURES as exc:
                return {v.sysid: str(exc) for v in self.targets(step)}
        handler = self.handlers[step.kind]
        failures: dict[int, str] = {}
        lock = threading.Lock()

        def work(v: Vehicle) -> None:
            try:
                handler(v, step, self)
            except FAILURES as exc:
                with lock:
                    failures[v.sysid] = str(exc)
            except Exception as exc:         # a bug of ours: still a failure of this vehicle, not a silent pass
                log.exception("vehicle %d: %s failed", v.sysid, step.where())
                with lock:
                    failures[v.sysid] = f"internal error: {exc.__class__.__name__}: {exc}"
        threads = [threading.Thread(target=work, args=(v,), daemon=True) for v in self.targets(step)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        return failures

    def _land_failed(self, failures: dict[int, str]) -> None:
        for v in [v for v in self.active if v.sysid in failures]:
            self.active.remove(v)
            _try_land(v)

    def _abort_all(self) -> None:
        for v in self.active:
            _try_land(v)
        self.active = []


def _try_land(v: Vehicle) -> None:
    v.stream_velocity(None)
    if v.state.last_message_wall_s == 0.0:     # never heard from: nothing of ours is flying there
        return
    if v.link.lost:             # no ACK can come back: send LAND once and leave the rest to its failsafe
        v.link.mav.command_long_send(v.sysid, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0)
        return
    try:
        v.command(21, retries=1, check=False)    # MAV_CMD_NAV_LAND, best effort
    except FAILURES as exc:
        log.warning("vehicle %d: could not command LAND: %s", v.sysid, exc)


def _takeoff(v: Vehicle, step: Step, runner: MissionRunner) -> None:
    if v.state.mode != "GUIDED":
        v.set_mode("GUIDED")
    v.takeoff(step.options["alt"], timeout_sim_s=step.timeout_s)


def _goto(v: Vehicle, step: Step, runner: MissionRunner) -> None:
    opts = step.options
    if "positions" in opts:
        if v.sysid not in opts["positions"]:
            return
        target = opts["positions"][v.sysid]
    else:
        target = runner.formation_target(step, v)
    runner.gs.event("planner/goto", {"sysid": v.sysid, "target": target})
    v.goto(target, tolerance_m=opts.get("tolerance", 0.25), timeout_sim_s=step.timeout_s)


def _velocity(v: Vehicle, step: Step, runner: MissionRunner) -> None:
    vel = step.options["vel"]
    runner.gs.event("planner/setpoint", {"sysid": v.sysid, "vx": vel[0], "vy": vel[1], "vz": vel[2]})
    v.stream_velocity(vel, step.options.get("rate_hz", 10.0))
    try:
        start = v.state.sim_time_s
        v.wait_until(lambda s: s.sim_time_s - start >= step.options["duration"], step.options["duration"] + 5,
                     "the end of the velocity leg")
    finally:
        v.stream_velocity(None)
        if v.state.has_position:
            v.send_position(v.state.pos_enu_m + np.asarray(v.state.vel_enu_m_s) * 0.3)


def _auto_mission(v: Vehicle, step: Step, runner: MissionRunner) -> None:
    items = step.wpl or []
    upload_mission(v, items)
    runner.gs.event("mission/upload", {"sysid": v.sysid, "items": len(items)})
    last = len(items) - 1
    reached_before = len(v.state.items_reached)
    if v.state.armed and v.state.landed_state in ("ON_GROUND", "UNDEFINED"):
        v.set_mode("AUTO")
        v.command(300, [0, 0])                     # MAV_CMD_MISSION_START
    else:
        v.set_mode("AUTO")

    active = False

    def finished(s) -> bool:
        """Disarmed, the last item's MISSION_ITEM_REACHED (sent once: a lossy link can drop it), or the streamed
        MISSION_CURRENT's mission_state saying COMPLETE after it said ACTIVE (so a state from before this upload
        does not count)."""
        nonlocal active
        active = active or s.mission_state == MISSION_STATE_ACTIVE
        return (not s.armed) or last in s.items_reached[reached_before:] or \
            (active and s.mission_state == MISSION_STATE_COMPLETE)
    v.wait_until(finished, step.timeout_s, f"the end of the {last}-item mission")


def _hold(step: Step, runner: MissionRunner) -> dict[int, str]:
    """Hold for `seconds` of sim time while watching every vehicle's link. A vehicle whose link dies fails
    alone, under its own reason; the others hold on (or the step ends at once if the mission aborts)."""
    holding = runner.targets(step)
    failures: dict[int, str] = {}
    start = runner.sim_time_s()
    seconds = step.options["seconds"]
    while holding and runner.sim_time_s() - start < seconds:
        for v in list(holding):
            try:
                v.check_alive()
            except FAILURES as exc:
                failures[v.sysid] = str(exc)
                holding.remove(v)
        if failures and runner.mission.on_failure == "abort_all":
            break
        time.sleep(0.02)
    return failures


def _fault(step: Step, runner: MissionRunner) -> None:
    """Schedule the fault: `param` = `value` on vehicle `sysid` once its sim time is `at` s past now; returns at once.
    A fault that cannot be set (refused, no echo) fails that vehicle; one still waiting when the mission ends is
    cancelled."""
    opts = step.options
    v = runner.gs.by_sysid[opts["sysid"]]
    due = v.state.sim_time_s + opts["at"]

    def apply() -> None:
        while v.state.sim_time_s < due:
            if runner._faults_cancel.wait(0.005):
                log.warning("%s: cancelled: the mission ended before sim time %.2f s", step.where(), due)
                runner.gs.event("mission/fault", {"step": step.index, "sysid": v.sysid, "param": opts["param"],
                                                  "value": opts["value"], "applied": False}, level="warning")
                return
        sent_s = v.state.sim_time_s     # the vehicle acts on it as it arrives: maybe before the echo comes back
        try:
            v.set_param(opts["param"], opts["value"])
        except FAILURES as exc:
            with runner._lock:
                runner.failed[v.sysid] = f"{step.where()}: fault not applied: {exc}"
            return
        log.info("%s: vehicle %d %s = %g at sim %.2f s", step.where(), v.sysid, opts["param"], opts["value"],
                 v.state.sim_time_s)
        runner.gs.event("mission/fault", {"step": step.index, "sysid": v.sysid, "param": opts["param"],
                                          "value": opts["value"], "applied": True, "sent_sim_time_s": sent_s,
                                          "sim_time_s": v.state.sim_time_s}, level="info")
    thread = threading.Thread(target=apply, name=f"fault-{step.index}", daemon=True)
    runner._faults.append(thread)
    thread.start()


def policy_goals(spec, vehicles: list[Vehicle]) -> np.ndarray:
    """Goals of a run_policy step: a mapping sysid -> [x, y, z]; {formation, spacing, center} (slots assigned by
    least total distance from where the vehicles are); or "swap" (each vehicle to the point opposite it about the
    swarm's centroid, at its own altitude)."""
    pos = np.array([v.state.pos_enu_m for v in vehicles])
    if spec == "swap":
        centre = pos.mean(axis=0)
        goals = 2 * centre - pos
        goals[:, 2] = pos[:, 2]
        return goals
    if "formation" in spec:
        return formation_goals(spec, np.where(np.isfinite(pos), pos, 0.0))
    return np.array([spec[v.sysid] for v in vehicles], dtype=float)


def _wait_ready(v: Vehicle, step: Step, runner: MissionRunner) -> None:
    # the step's timeout is sim seconds, but before the first heartbeat there is no sim clock: wait as many wall
    # seconds for it
    v.wait_heartbeat(max(1.0, step.timeout_s))
    if runner.gs.request_streams:
        request_streams(v)              # the telemetry rates the planner and goto legs rely on
    v.wait_ready(step.timeout_s)


def _run_policy(step: Step, runner: MissionRunner) -> None:
    from ground_station.planner import Planner
    from rl_agents.policy import load_policy
    opts = step.options
    vehicles = runner.targets(step)
    policy = step.policy or load_policy(opts["checkpoint"], task=opts["task"])
    obstacles = step.obstacles or []
    others = [v for v in runner.active if v not in vehicles]        # the mission's other vehicles: neighbours
    goals: np.ndarray | FollowLeader
    if "follow" in opts:
        goals, vehicles, leader = _follow_source(step, runner, vehicles)
        others.append(leader)
        scene_goals = (goals.update(runner.sim_time_s())[0]).tolist()
    else:
        goals = policy_goals(opts.get("goals", "swap"), vehicles)
        scene_goals = goals.tolist()
    runner.gs.add_scene(obstacles, scene_goals)
    runner.gs.event("mission/run_policy", {"step": step.index, "task": policy.task, "scenario": step.scenario or "",
                                           "obstacles": len(obstacles), "vehicles": [v.sysid for v in vehicles],
                                           "others": [v.sysid for v in others],
                                           **({"follow": opts["follow"]} if "follow" in opts else
                                              {"goals": scene_goals})}, level="info")
    on_failure = "land_all" if runner.mission.on_failure == "abort_all" else "continue"
    result = Planner(runner.gs, vehicles, policy, goals, obstacles=obstacle_rows_input(obstacles) or None,
                     on_failure=on_failure, others=others).run(
        duration_sim_s=opts.get("duration", step.timeout_s), until_success=opts.get("until_success", True))
    for sysid, reason in result.failed.items():
        runner.failed[sysid] = f"{step.where()}: {reason}"
    runner.active = [v for v in runner.active if v.sysid not in result.failed]
    if result.status == "DEGRADED":
        runner.degraded.append(f"{step.where()}: {result.reason}")
        log.warning("%s: DEGRADED: %s", step.where(), result.reason)
    elif not result.success and not result.failed:
        raise TimeoutError(f"run_policy: {result.reason} (min separation {result.min_separation_m:.2f} m)")


def _follow_source(step: Step, runner: MissionRunner,
                   vehicles: list[Vehicle]) -> tuple[FollowLeader, list[Vehicle], Vehicle]:
    """The followers' moving goals and the flown vehicles (all the step's but the leader); starts the leader on
    its own mission when it flies one."""
    spec = step.options["follow"]
    leader = runner.gs.by_sysid[spec["leader"]]
    if leader not in runner.active:
        raise CommandError(f"follow: leader {leader.sysid} has failed earlier in the mission")
    followers = [v for v in vehicles if v is not leader]
    starts = np.array([v.state.pos_enu_m for v in followers])
    leader_pos = np.asarray(leader.state.pos_enu_m, dtype=float)
    heading = initial_heading(spec, leader_pos, float(leader.state.rpy_rad[2]))
    offsets = follow_offsets(spec, [v.sysid for v in followers], np.where(np.isfinite(starts), starts, 0.0),
                             leader_pos, heading)
    last_item = None
    if "mission" in spec:
        items = step.wpl or []
        upload_mission(leader, items)
        runner.gs.event("mission/upload", {"sysid": leader.sysid, "items": len(items)})
        last_item = len(items) - 1
    source = FollowLeader(leader, offsets, spec.get("path"), spec.get("speed", 0.5), last_item,
                          frame=spec.get("offset_frame", "world"), heading_rad=heading)
    if "mission" in spec:
        leader.set_mode("AUTO")
    return source, followers, leader
