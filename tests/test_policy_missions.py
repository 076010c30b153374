"""`swarm fly` run_policy steps with the general swarm_goto policy, over real MAVLink against `swarm sim`: goals per
vehicle, goals in a formation, followers of a leader that flies a path; and every malformed form refused before
anything is sent, naming the file and the step.

The sims run at 2x: the ground station decodes every link in one Python process, and on a loaded 2-core machine
(load average 8) its view of a vehicle fell over a second of sim time behind at 4x, enough for a policy to fly a
vehicle into the floor before the planner saw it go."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from flight_checks import fly_exit_ok
from mcap.reader import make_reader
from mcap_events import events

from ground_station.assignment import assign_slots, min_cost_assignment
from ground_station.flightlog import info
from ground_station.goals import LeaderPath
from ground_station.mission_file import load_mission_file
from ground_station.missions import MissionFileError
from ground_station.policy_step import follow_offsets, formation_goals
from swarm_cli.fly_cmd import scenario_obstacles
from swarm_cli.main import main as swarm_main

REPO = Path(__file__).resolve().parents[1]
# the swarm_goto policy these tests fly: the shipped one
CHECKPOINT = REPO / "rl_agents" / "policies" / "swarm_goto.pt"


def _events(log: Path, topic: str) -> list[dict]:
    return events(log, topic)


def _last_poses(log: Path, sysids: list[int]) -> dict[int, np.ndarray]:
    out = {}
    with open(log, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(topics=[f"/vehicle{s}/pose" for s in sysids]):
            p = json.loads(m.data)["pose"]["position"]
            out[int(ch.topic.split("/")[1][len("vehicle"):])] = np.array([p["x"], p["y"], p["z"]])
    return out


def _urls(urls: dict[int, str]) -> str:
    return "{" + ", ".join(f'{k}: "{v}"' for k, v in urls.items()) + "}"


def _flow(goals: dict[int, list[float]]) -> str:
    return "{" + ", ".join(f"{k}: [{', '.join(f'{c:.3f}' for c in g)}]" for k, g in goals.items()) + "}"


def random_goals(n: int, seed: int, spacing_m: float = 0.8, half_m: float = 2.5) -> dict[int, list[float]]:
    """n goals drawn from `seed` in a 2 half_m square, 1-2 m up, pairwise >= spacing_m apart (sysids 1..n)."""
    rng = np.random.default_rng(seed)
    pts: list[np.ndarray] = []
    while len(pts) < n:
        q = rng.uniform([-half_m, -half_m, 1.0], [half_m, half_m, 2.0])
        if all(np.linalg.norm(q - p) >= spacing_m for p in pts):
            pts.append(q)
    return {i + 1: p.tolist() for i, p in enumerate(pts)}


def _mission(tmp_path: Path, urls: str, run_policy: str, name: str = "policy-test", alt: float = 1.5) -> Path:
    path = tmp_path / f"{name}.yaml"
    path.write_text(f"""name: {name}
urls: {urls}
steps:
  - wait_ready: {{timeout: 30}}
  - arm: {{}}
  - takeoff: {{alt: {alt}}}
  - run_policy: {run_policy}
  - land: {{}}
""")
    return path


# ---- flown over MAVLink ------------------------------------------------------------------------------------------
def test_six_vehicles_fly_random_goals_to_success_with_no_collisions(sim_process, tmp_path: Path) -> None:
    sim = sim_process(6, speedup=2)
    goals = random_goals(6, seed=11)
    d = np.linalg.norm(np.array(list(goals.values()))[:, None] - np.array(list(goals.values()))[None], axis=-1)
    assert d[np.triu_indices(6, 1)].min() >= 0.8
    mission = _mission(tmp_path, _urls(sim.urls("udp")),
                       f"{{task: swarm_goto, checkpoint: {CHECKPOINT}, goals: {_flow(goals)}, timeout: 60}}")
    log = tmp_path / "random.mcap"
    code = swarm_main(["fly", str(mission), "--log", str(log)])
    result = _events(log, "/planner/result")[-1]
    fly_exit_ok(code, result)
    assert result["min_separation_m"] >= 0.25
    summary = info(log)
    assert summary["collisions"] == 0
    assert _events(log, "/mission/result")[-1]["success"]
    start = _events(log, "/planner/start")[-1]
    assert np.allclose(start["goals"], [goals[s] for s in start["vehicles"]], atol=1e-3)   # written to 1 mm
    setpoints = _events(log, "/planner/setpoint")
    assert {s["sysid"] for s in setpoints} == set(goals)


def test_formation_goals_are_flown_to_their_assigned_slots(sim_process, tmp_path: Path) -> None:
    sim = sim_process(4, speedup=2)
    mission = _mission(tmp_path, _urls(sim.urls("udp")),
                       f"{{task: swarm_goto, checkpoint: {CHECKPOINT}, "
                       "goals: {formation: circle, spacing: 1.6, center: [0.5, 0.0, 1.5]}, timeout: 60}")
    log = tmp_path / "formation.mcap"
    code = swarm_main(["fly", str(mission), "--log", str(log)])
    result = _events(log, "/planner/result")[-1]
    fly_exit_ok(code, result)
    start = _events(log, "/planner/start")[-1]
    slots = np.array(start["goals"])
    r = 1.6 * 4 / (2 * np.pi)                                   # the circle of formation_positions
    assert np.allclose(np.linalg.norm(slots[:, :2] - [0.5, 0.0], axis=1), r, atol=1e-6)
    assert np.allclose(slots[:, 2], 1.5)
    assert len({tuple(s.round(3)) for s in slots}) == 4          # every vehicle has its own slot
    # flown there: the planner's success rule held (within the goal radius for the hold time); the log shows
    # each vehicle near its own slot when the planner finished
    assert info(log)["collisions"] == 0


def test_vehicles_the_step_does_not_fly_are_neighbours(sim_process, tmp_path: Path) -> None:
    """Vehicle 1 hovers between vehicles 2 and 3 and their goals: the policy sees it and flies round it."""
    sim = sim_process(3, speedup=2)
    path = tmp_path / "around.yaml"
    path.write_text(f"""name: around
urls: {_urls(sim.urls("udp"))}
steps:
  - wait_ready: {{timeout: 30}}
  - arm: {{}}
  - takeoff: {{alt: 1.5}}
  - goto: {{positions: {{1: [0.0, 0.0, 1.5], 2: [-2.0, 0.3, 1.5], 3: [-2.0, -0.8, 1.5]}}, tolerance: 0.15}}
  - run_policy: {{task: swarm_goto, checkpoint: {CHECKPOINT}, vehicles: [2, 3], timeout: 60,
                 goals: {{2: [2.0, 0.3, 1.5], 3: [2.0, -0.8, 1.5]}}}}
  - land: {{}}
""")
    log = tmp_path / "around.mcap"
    code = swarm_main(["fly", str(path), "--log", str(log)])
    result = _events(log, "/planner/result")[-1]
    fly_exit_ok(code, result)
    start = _events(log, "/planner/start")[-1]
    assert start["vehicles"] == [2, 3] and start["others"] == [1]
    assert result["min_separation_m"] >= 0.25           # counted against vehicle 1 too
    assert {s["sysid"] for s in _events(log, "/planner/setpoint")} == {2, 3}
    assert info(log)["collisions"] == 0


def test_followers_track_a_leader_flying_a_path(sim_process, tmp_path: Path) -> None:
    sim = sim_process(3, speedup=2)
    path = [[2.0, 0.0, 1.5], [2.0, 2.0, 1.5]]
    mission = _mission(tmp_path, _urls(sim.urls("udp")),
                       f"{{task: swarm_goto, checkpoint: {CHECKPOINT}, timeout: 90, "
                       f"follow: {{leader: 1, offsets: {{2: [-1.0, 0.8, 0.0], 3: [-1.0, -0.8, 0.0]}}, "
                       f"path: {path}, speed: 0.4}}}}")
    log = tmp_path / "follow.mcap"
    code = swarm_main(["fly", str(mission), "--log", str(log)])
    result = _events(log, "/planner/result")[-1]
    fly_exit_ok(code, result)
    start = _events(log, "/planner/start")[-1]
    assert start["vehicles"] == [2, 3] and start["others"] == [1] and start["moving_goals"]
    goal_events = _events(log, "/planner/goals")
    assert len(goal_events) >= 4
    speeds = [np.linalg.norm(np.array(g["goal_vel"])[0]) for g in goal_events]
    assert max(speeds) > 0.25                     # the leader's velocity reached the policy as goal_vel
    for g in goal_events:                          # each follower's goal is the leader + its own offset
        rel = np.array(g["goals"][1]) - np.array(g["goals"][0])
        assert np.allclose(rel, [0.0, -1.6, 0.0], atol=1e-6)
    # at the end the leader is at the path's end and each follower at its offset from it (success held them
    # within the goal radius; the landing comes after, so look at the planner's last goals)
    final = np.array(goal_events[-1]["goals"])
    assert np.linalg.norm(final[0] - (np.array(path[-1]) + [-1.0, 0.8, 0.0])) < 0.35
    assert info(log)["collisions"] == 0


def test_followers_stop_when_their_leader_is_lost(sim_process, tmp_path: Path) -> None:
    """The leader's link is cut (SIM_LINK_DROP 100) while the followers fly after it: the planner ends the flight
    once the leader is lost (ArduCopter's FOLLOW gives up on a target it no longer hears), not at its timeout."""
    sim = sim_process(2, speedup=4)
    path = tmp_path / "lost-leader.yaml"
    path.write_text(f"""name: lost-leader
urls: {_urls(sim.urls("udp"))}
on_failure: land_that_one
steps:
  - wait_ready: {{timeout: 30}}
  - arm: {{}}
  - takeoff: {{alt: 1.5}}
  - fault: {{at: 3.0, sysid: 1, param: SIM_LINK_DROP, value: 100}}
  - run_policy: {{task: swarm_goto, checkpoint: {CHECKPOINT}, timeout: 90,
                  follow: {{leader: 1, offsets: {{2: [-1.0, 0.0, 0.0]}}, path: [[8.0, 0.0, 1.5]], speed: 0.3}}}}
""")
    log = tmp_path / "lost-leader.mcap"
    code = swarm_main(["fly", str(path), "--log", str(log)])
    result = _events(log, "/planner/result")[-1]
    assert code != 0 and result["status"] == "FAILED", (code, result)
    assert result["reason"].startswith("the leader is lost: vehicle 1"), result["reason"]
    failures = [e for e in _events(log, "/planner/failure") if e["sysid"] == 1]
    assert failures and failures[-1]["reason"] == result["reason"]
    start = _events(log, "/planner/start")[-1]
    assert start["others"] == [1] and result["ticks"] < 10 * 30      # ended within 30 s of sim, not at 90 s


def test_followers_track_a_leader_flying_its_own_auto_mission(sim_process, tmp_path: Path) -> None:
    sim = sim_process(3, speedup=2)
    lat0, lon0 = 47.397742, 8.545594                  # the empty scenario's home
    m_per_deg_lat, m_per_deg_lon = 111_320.0, 111_320.0 * np.cos(np.radians(lat0))
    # the leader, vehicle 2, starts at (0.5, -0.5) of the 2 x 2 start grid, east of its followers; two waypoints
    # east, then north (with vehicle 1 leading east from (-0.5, -0.5), its path ran through vehicle 2's start 1 m
    # ahead, leaving vehicle 2 no time to get out of the way from a standing start)
    points = [(2.5, -0.5), (2.5, 1.0)]
    rows = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{lat0:.7f}\t{lon0:.7f}\t488.0\t1"]
    for i, (x, y) in enumerate(points, start=1):
        rows.append(f"{i}\t0\t3\t16\t0\t0.2\t0\t0\t{lat0 + y / m_per_deg_lat:.7f}\t{lon0 + x / m_per_deg_lon:.7f}"
                    f"\t1.5\t1")
    (tmp_path / "leader.waypoints").write_text("\n".join(rows) + "\n")
    mission = _mission(tmp_path, _urls(sim.urls("udp")),
                       f"{{task: swarm_goto, checkpoint: {CHECKPOINT}, timeout: 90, "
                       "follow: {leader: 2, offset: [-1.2, 0.0, 0.0], formation: line, spacing: 1.2, "
                       "mission: leader.waypoints}}")
    log = tmp_path / "follow-auto.mcap"
    code = swarm_main(["fly", str(mission), "--log", str(log)])
    result = _events(log, "/planner/result")[-1]
    fly_exit_ok(code, result)
    assert _events(log, "/mission/upload")[-1] == {"sysid": 2, "items": 3}
    goal_events = _events(log, "/planner/goals")
    final = np.array(goal_events[-1]["goals"])
    offsets = sorted((final - (final.mean(axis=0) - [-1.2, 0.0, 0.0]))[:, 1].round(2).tolist())
    assert offsets == [-0.6, 0.6]                     # two followers in a line 1.2 m apart, centred on the offset
    assert max(np.linalg.norm(np.array(g["goal_vel"])[0]) for g in goal_events) > 0.2
    assert info(log)["collisions"] == 0


def test_offsets_in_the_travel_frame_turn_with_the_leader(sim_process, tmp_path: Path) -> None:
    sim = sim_process(2, speedup=2)
    path = [[2.5, 0.0, 1.5], [2.5, 2.5, 1.5]]           # east, then north
    mission = _mission(tmp_path, _urls(sim.urls("udp")),
                       f"{{task: swarm_goto, checkpoint: {CHECKPOINT}, timeout: 90, "
                       f"follow: {{leader: 1, offset: [-1.2, 0.0, 0.0], offset_frame: travel, path: {path}, "
                       "speed: 0.5}}")
    log = tmp_path / "travel.mcap"
    code = swarm_main(["fly", str(mission), "--log", str(log)])
    result = _events(log, "/planner/result")[-1]
    fly_exit_ok(code, result)
    rel = [np.array(g["goals"][0]) - np.array(g["leader_pos"]) for g in _events(log, "/planner/goals")]
    assert np.allclose(rel[0], [-1.2, 0.0, 0.0], atol=0.05)      # behind a leader heading east ...
    assert np.allclose(rel[-1], [0.0, -1.2, 0.0], atol=0.05)     # ... and behind it once it heads north
    assert all(abs(np.linalg.norm(r) - 1.2) < 3e-3 for r in rel)          # turned, never stretched (logged to 1 mm)
    assert info(log)["collisions"] == 0


# ---- refused before anything is sent -----------------------------------------------------------------------------
BAD_STEPS = [
    ("goals: {1: [0, 0, 1], 2: [1, 0, 1], 3: [2, 0, 1], 7: [3, 0, 1]}",
     r"goals: sysid 7 is not one of the mission's \[1, 2, 3\]"),
    ("goals: {1: [0, 0, 1], 2: [1, 0, 1]}", r"goals: no goal for vehicles \[3\]"),
    ("goals: {1: [0, 0, 1], 2: [1, 0, 1], 3: [2, 0, 1]}, vehicles: [1, 2]",
     r"goals: sysid 3 is not one of the step's vehicles \[1, 2\]"),
    ("goals: {formation: star, spacing: 1}", r"goals.formation: must be one of line, column, circle, grid, got 'star'"),
    ("goals: {formation: circle, spacing: 0}", r"goals.spacing: must be > 0, got 0"),
    ("goals: {formation: grid, spacing: -1.5, center: [0, 0, 1]}", r"goals.spacing: must be > 0, got -1.5"),
    ("goals: {formation: line, spacing: 0.1}", r"goals.spacing: 0.1 m is closer than the policy's minimum separation"),
    ("goals: {shape: circle}", r"goals: unknown key 'shape'"),
    ("follow: {leader: 5, path: [[1, 0, 1]]}", r"follow.leader: sysid 5 is not one of the mission's \[1, 2, 3\]"),
    ("follow: {leader: 1, path: [[1, 0, 1]]}, vehicles: [2, 3]",
     r"follow.leader: sysid 1 is not one of the step's vehicles \[2, 3\]"),
    ("follow: {leader: 1, offsets: {2: [-1, 0, 0], 9: [-1, 1, 0]}, path: [[1, 0, 1]]}",
     r"follow.offsets: sysid 9 is not one of the mission's \[1, 2, 3\]"),
    ("follow: {leader: 1, offsets: {2: [-1, 0, 0]}, path: [[1, 0, 1]]}", r"follow.offsets: no goal for vehicles \[3\]"),
    ("follow: {leader: 1, offsets: {1: [0, 0, 0], 2: [-1, 0, 0], 3: [-1, 1, 0]}, path: [[1, 0, 1]]}",
     r"follow.offsets: sysid 1 is the leader"),
    ("follow: {leader: 1, formation: hexagon, path: [[1, 0, 1]]}", r"follow.formation: must be one of"),
    ("follow: {leader: 1, spacing: 0, path: [[1, 0, 1]]}", r"follow.spacing: must be > 0, got 0"),
    ("follow: {leader: 1, offset: [-1, 0, 0]}", r"follow: give the leader's `path`"),
    ("follow: {leader: 1, path: [[1, 0, 1]], speed: 9}", r"follow.speed: must be in \(0, "),
    ("follow: {leader: 1, path: []}", r"follow.path: must be a non-empty list"),
    ("follow: {leader: 1, path: [[1, 0, 1]], offset_frame: body}",
     r"follow.offset_frame: must be one of world, travel"),
    ("follow: {leader: 1, mission: nowhere.waypoints}", r"follow.mission: .*nowhere.waypoints: file not found"),
    ("follow: {leader: 1, path: [[1, 0, 1]]}, goals: {1: [0, 0, 1], 2: [1, 0, 1], 3: [2, 0, 1]}",
     r"give `goals` or `follow`, not both"),
    ("goals: {formation: circle}, scenario: moon", r"scenario: .*moon.*no such scenario"),
]


@pytest.mark.parametrize(("options", "message"), BAD_STEPS, ids=[m.split(":")[0] + str(i)
                                                                 for i, (_, m) in enumerate(BAD_STEPS)])
def test_bad_run_policy_step_is_refused_naming_the_step(tmp_path: Path, options: str, message: str,
                                                        capsys) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(f"vehicles: 3\nsteps:\n  - takeoff: {{alt: 1.5}}\n"
                    f"  - run_policy: {{task: swarm_goto, checkpoint: {CHECKPOINT}, {options}}}\n")
    with pytest.raises(MissionFileError, match=rf"{path}: step 2 \(run_policy, line 4\): {message}"):
        load_mission_file(path, scenario_obstacles)
    assert swarm_main(["fly", str(path), "--log", str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err
    assert "step 2 (run_policy, line 4)" in err and "Traceback" not in err
    assert not (tmp_path / "x.mcap").exists()                   # refused before any link was opened


def test_checkpoint_of_another_task_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "wrong.yaml"
    path.write_text(f"vehicles: 2\nsteps:\n  - run_policy: {{task: swap, checkpoint: {CHECKPOINT}}}\n")
    with pytest.raises(MissionFileError, match=r"step 1 \(run_policy, line 3\): checkpoint: .*trained for task "
                                               r"'swarm_goto', asked to fly 'swap'"):
        load_mission_file(path, scenario_obstacles)


def test_step_scenario_beats_the_mission_scenario_and_the_policy_default(tmp_path: Path) -> None:
    path = tmp_path / "scen.yaml"
    path.write_text(f"vehicles: 2\nscenario: room\nsteps:\n"
                    f"  - run_policy: {{task: swarm_goto, checkpoint: {CHECKPOINT}, goals: {{formation: line}},"
                    f" scenario: obstacle_course}}\n"
                    f"  - run_policy: {{task: swarm_goto, checkpoint: {CHECKPOINT}, goals: {{formation: line}}}}\n")
    m = load_mission_file(path, scenario_obstacles)
    assert m.steps[0].scenario == "obstacle_course" and len(m.steps[0].obstacles) == 8
    assert m.steps[1].scenario == "room" and len(m.steps[1].obstacles) == 9
    assert m.obstacles == m.steps[1].obstacles
    path.write_text(f"vehicles: 2\nsteps:\n  - run_policy: {{task: swarm_goto, checkpoint: {CHECKPOINT}, "
                    f"goals: {{formation: line}}, scenario: room}}\n")
    with pytest.raises(MissionFileError, match=r"step 1 \(run_policy, line 3\): scenario 'room': no scenario loader"):
        load_mission_file(path)                       # a library caller that gave no loader


# ---- the forms, without a sim ------------------------------------------------------------------------------------
def test_hungarian_assignment_is_the_least_total_distance() -> None:
    rng = np.random.default_rng(0)
    for n in range(1, 8):
        for _ in range(20):
            cost = rng.random((n, n)) * 10
            got = min_cost_assignment(cost)
            best = min(sum(cost[i, p[i]] for i in range(n)) for p in itertools.permutations(range(n)))
            assert sorted(got) == list(range(n))
            assert sum(cost[i, got[i]] for i in range(n)) == pytest.approx(best)
    starts = np.array([[0.0, 0, 0], [10.0, 0, 0], [20.0, 0, 0]])
    assert assign_slots(starts, starts[::-1] + [0, 1, 0]) == [2, 1, 0]


def test_formation_goals_take_the_nearest_slots() -> None:
    starts = np.array([[3.0, 0.1, 1.0], [-3.0, 0.0, 1.0], [0.0, -3.0, 1.0], [0.0, 3.2, 1.0]])
    goals = formation_goals({"formation": "circle", "spacing": 2.0, "center": [0.0, 0.0, 2.0]}, starts)
    assert np.allclose(np.linalg.norm(goals[:, :2], axis=1), 8.0 / (2 * np.pi))
    # each vehicle goes to the slot on its own side
    assert np.all(np.sign(goals[:, :2].round(6)) == np.sign(starts[:, :2].round(0)))


def test_follow_offsets_spread_followers_around_the_offset() -> None:
    spec = {"formation": "line", "spacing": 1.0, "offset": [-2.0, 0.0, 0.0]}
    leader = np.array([5.0, 5.0, 1.5])
    starts = leader + np.array([[-2.0, 1.2, 0.0], [-2.0, -0.9, 0.0], [-2.1, 0.1, 0.0]])
    offs = follow_offsets(spec, [2, 3, 4], starts, leader)
    assert np.allclose(offs[:, 0], -2.0) and np.allclose(sorted(offs[:, 1]), [-1.0, 0.0, 1.0])
    assert offs[0, 1] == 1.0 and offs[1, 1] == -1.0 and offs[2, 1] == 0.0
    given = follow_offsets({"offsets": {2: [1, 0, 0], 3: [0, 1, 0]}}, [3, 2], starts[:2], leader)
    assert given.tolist() == [[0, 1, 0], [1, 0, 0]]


def test_fence_limits_the_speed_toward_it_to_what_stops_short_of_it() -> None:
    """The planner's geofence (floor 0.3 m, and the guard's 0.1 m more above floors) goes through the shared safety
    guard: far above it a descent is untouched, near it the descent is slowed to what stops at the floor after
    the guard's delay (a policy period + its jitter allowance) + response, below it the vehicle climbs back."""
    from types import SimpleNamespace

    from ground_station.planner import Planner
    from rl_agents.policy import load_policy
    from rl_agents.runtime.safety import approach_speed

    policy = load_policy(CHECKPOINT)
    planner = Planner(None, [SimpleNamespace(sysid=1)], policy, np.zeros((1, 3)))   # type: ignore[arg-type]
    planner.gs = SimpleNamespace(event=lambda *a, **k: None)
    s = planner.safety
    down = np.array([[0.0, 0.0, -0.8]])
    flying = np.ones(1, dtype=bool)

    def at(z: float) -> float:
        planner._pos_all = np.array([[0.0, 0.0, z]])
        return float(planner.safe_velocities(down, flying)[0, 2])
    assert at(2.0) == -0.8
    floor_m = s.fence_lo_m[2] + s.guard.fence_margin_m + s.guard.floor_extra_m
    delay_s = 1.0 / policy.policy_hz + s.guard_jitter_s + s.guard.response_s     # one period + jitter, + response
    assert at(0.7) == pytest.approx(-float(approach_speed(np.array(0.7 - floor_m), delay_s,
                                                          s.guard.climb_brake_m_s2)))
    assert at(0.25) == pytest.approx(s.guard.ease_m_s)
    assert planner.overrides["fence"] == 2


def test_a_vehicle_whose_late_positions_keep_arriving_is_held_not_lost() -> None:
    """The ground station can fall behind one vehicle's telemetry (one Python process decodes every link): its
    positions lag the swarm's clock by more than lost_after_s while still arriving. That vehicle holds (stale);
    it is lost only when no position has arrived for lost_after_wall_s as well."""
    import time
    from types import SimpleNamespace

    from ground_station.planner import Planner
    from rl_agents.policy import load_policy

    def vehicle(sysid: int, position_sim_s: float, position_wall_s: float) -> SimpleNamespace:
        state = SimpleNamespace(sim_time_s=position_sim_s, position_sim_s=position_sim_s,
                                position_wall_s=position_wall_s, armed=True, mode="GUIDED")
        return SimpleNamespace(sysid=sysid, state=state, check_alive=lambda: None,
                               link=SimpleNamespace(url=f"udpin:127.0.0.1:{14550 + sysid}"))
    now = time.monotonic()
    ahead, behind = vehicle(1, 20.0, now), vehicle(2, 16.5, now - 0.1)      # 3.5 s of sim behind, 0.1 s wall
    planner = Planner(None, [ahead, behind], load_policy(CHECKPOINT), np.zeros((2, 3)))   # type: ignore[arg-type]
    planner.gs = SimpleNamespace(event=lambda *a, **k: None)
    planner._check_links()
    assert planner.failed == {}
    behind.state.position_wall_s = now - 1.5                                  # and nothing for 1.5 s wall
    planner._check_links()
    assert list(planner.failed) == [2] and "no position for 3.5 s" in planner.failed[2]


def test_leader_path_moves_at_its_speed_and_stops_at_the_end() -> None:
    path = LeaderPath([0.0, 0.0, 1.0], [[2.0, 0.0, 1.0], [2.0, 2.0, 1.0]], speed_m_s=0.5)
    assert path.length_m == pytest.approx(4.0) and path.duration_s == pytest.approx(8.0)
    p, v = path.at(2.0)
    assert np.allclose(p, [1.0, 0.0, 1.0]) and np.allclose(v, [0.5, 0.0, 0.0])
    p, v = path.at(6.0)
    assert np.allclose(p, [2.0, 1.0, 1.0]) and np.allclose(v, [0.0, 0.5, 0.0])
    p, v = path.at(20.0)
    assert np.allclose(p, [2.0, 2.0, 1.0]) and np.allclose(v, 0.0)


def test_a_vehicle_on_a_leaders_path_moves_off_it() -> None:
    """A vehicle the planner does not fly (a leader on its own mission) does not give way: the separation guard
    moves the follower sideways off its path at full speed, not only stops it closing."""
    from types import SimpleNamespace

    from ground_station.planner import Planner
    from rl_agents.policy import load_policy

    def vehicle(sysid: int) -> SimpleNamespace:
        return SimpleNamespace(sysid=sysid, state=SimpleNamespace(sim_time_s=10.0, position_sim_s=10.0))

    policy = load_policy(CHECKPOINT)
    follower, leader = vehicle(1), vehicle(2)
    planner = Planner(None, [follower], policy, np.zeros((1, 3)), others=[leader])   # type: ignore[arg-type]
    planner.gs = SimpleNamespace(event=lambda *a, **k: None)
    pos = np.array([[0.0, 0.1, 1.5]])                  # 0.1 m left of the leader's track, 1 m ahead of it
    planner._pos_all = np.array([pos[0], [-1.0, 0.0, 1.5]])
    planner._vel_all = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    planner._alive_all = np.ones(2, dtype=bool)
    planner._age_all = np.zeros(2)
    out = planner.safe_velocities(np.array([[-0.5, 0.0, 0.0]]), np.ones(1, dtype=bool))[0]
    assert out[0] >= 0.0                               # no longer closing on the leader
    assert out[1] > 0.5                                # off the track, on the side it already is
    assert planner.overrides["separation"] == 1
