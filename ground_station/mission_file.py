"""The YAML mission format run by `swarm fly`: validated completely before anything is sent.

    name: square-demo
    vehicles: 3                 # swarm sim layout (udp_base + 10 i), or `urls: {1: "udpin:..."}`
    on_failure: abort_all       # or land_that_one
    steps:
      - wait_ready: {timeout: 30}
      - arm: {}
      - takeoff: {alt: 2.0}
      - goto: {formation: line, spacing: 1.5, center: [0, 0, 2]}
      - velocity: {vel: [0.5, 0, 0], duration: 4}
      - hold: {seconds: 2}
      - auto_mission: {file: square.waypoints, vehicles: [1]}
      - fault: {at: 5, sysid: 2, param: SIM_ENGINE_FAIL, value: 1}   # 5 sim s after this step starts
      - land: {}

A `fault` step sets one parameter (an ArduPilot SITL fault, SIM_*) on one vehicle `at` sim seconds after the step
starts, without waiting for it: the steps after it run meanwhile (docs/missions.md, "Faults").
Every step accepts `vehicles: [sysid, ...]` (default all) and `timeout` (sim seconds).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from frames.safe_input import did_you_mean, load_yaml_mapping, short_repr
from frames.safe_input import yaml_error_text as yaml_error_text  # re-exported (was defined here)
from ground_station.assignment import assign_slots
from ground_station.missions import MissionFileError, WireItem, load_wpl
from ground_station.policy_step import (
    ScenarioLoader,
    StepError,
    check_follow,
    check_goals,
    resolve_scenario,
)

FORMATIONS = ("line", "column", "circle", "grid")
PARAM_ID = re.compile(r"[A-Za-z0-9_]{1,16}")      # a MAVLink param_id
FAILURE_POLICIES = ("abort_all", "land_that_one")
# step type -> {option: (kind, required)}; kinds: number, vec3, int_list, str, formation, mapping, any
STEP_OPTIONS: dict[str, dict[str, tuple[str, bool]]] = {
    "wait_ready": {},
    "arm": {"force": ("bool", False)},
    "disarm": {"force": ("bool", False)},
    "set_mode": {"mode": ("str", True)},
    "takeoff": {"alt": ("number", True)},
    "goto": {"formation": ("formation", False), "spacing": ("number", False), "center": ("vec3", False),
             "positions": ("positions", False), "tolerance": ("number", False)},
    "velocity": {"vel": ("vec3", True), "duration": ("number", True), "rate_hz": ("number", False)},
    "hold": {"seconds": ("number", True)},
    "auto_mission": {"file": ("str", True)},
    "set_param": {"name": ("str", True), "value": ("number", True)},
    "fault": {"at": ("number", True), "sysid": ("sysid", True), "param": ("param_name", True),
              "value": ("number", True)},
    "land": {},
    "rtl": {},
    "run_policy": {"task": ("str", True), "checkpoint": ("str", True), "goals": ("any", False),
                   "follow": ("any", False), "scenario": ("str", False), "duration": ("number", False),
                   "until_success": ("bool", False), "seed": ("number", False),
                   "max_speed": ("number", False)},
}
NO_MAP_SCENARIOS = ("random",)      # task option values that name no scenario file (swarm_goto's training mix)
COMMON_OPTIONS = {"vehicles": ("int_list", False), "timeout": ("number", False)}
MAX_REPORTED_ERRORS = 20      # a mission file's errors are all reported, up to this many
DEFAULT_TIMEOUT_S = {"wait_ready": 60, "takeoff": 60, "goto": 90, "land": 120, "rtl": 180, "auto_mission": 600,
                     "run_policy": 300}


@dataclass
class Step:
    kind: str
    options: dict[str, Any]
    vehicles: list[int] | None
    timeout_s: float
    index: int
    line: int
    wpl: list[WireItem] | None = None
    policy: Any = None                               # run_policy: the loaded `Policy`
    obstacles: list[dict[str, Any]] | None = None    # run_policy: the scenario's obstacles (scene dicts)
    scenario: str | None = None                      # run_policy: which scenario they came from

    def where(self) -> str:
        return f"step {self.index + 1} ({self.kind}, line {self.line})"


@dataclass
class MissionFile:
    path: Path
    name: str
    urls: dict[int, str]
    on_failure: str
    steps: list[Step] = field(default_factory=list)
    scenario: str | None = None
    log: str | None = None
    obstacles: list[dict[str, Any]] = field(default_factory=list)    # the mission scenario's (scene dicts)


def _fail(path: Path, where: str, reason: str) -> MissionFileError:
    return MissionFileError(f"{path}: {where}: {reason}")


def _check_value(path: Path, where: str, name: str, kind: str, value: Any) -> Any:
    def bad(expect: str) -> MissionFileError:
        hint = did_you_mean(value, FORMATIONS) if kind == "formation" else ""
        return _fail(path, where, f"{name}: must be {expect}, got {short_repr(value)}{hint}")
    if kind == "number":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise bad("a finite number")
        return float(value)
    if kind == "bool":
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    if kind == "str":
        if not isinstance(value, str) or not value:
            raise bad("a non-empty string")
        return value
    if kind == "vec3":
        if not isinstance(value, list) or len(value) != 3 or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value):
            raise bad("a list of 3 finite numbers")
        return [float(v) for v in value]
    if kind == "int_list":
        if not isinstance(value, list) or not value or not all(isinstance(v, int) and 1 <= v <= 255 for v in value):
            raise bad("a non-empty list of sysids (1..255)")
        return value
    if kind == "sysid":
        if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 255:
            raise bad("a sysid (an integer 1..255)")
        return value
    if kind == "param_name":
        if not isinstance(value, str) or not PARAM_ID.fullmatch(value):
            raise bad("a parameter name (1-16 of A-Z, 0-9, _)")
        return value.upper()
    if kind == "formation":
        if value not in FORMATIONS:
            raise bad(f"one of {', '.join(FORMATIONS)}")
        return value
    if kind == "positions":
        if not isinstance(value, dict) or not value:
            raise bad("a mapping of sysid: [x, y, z]")
        out = {}
        for k, v in value.items():
            if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= 255:
                raise _fail(path, where, f"{name}: key {short_repr(k)} is not a sysid (1..255)")
            out[k] = _check_value(path, where, f"{name}.{k}", "vec3", v)
        return out
    return value


def _check_sysids(path: Path, where: str, name: str, given: dict[int, Any], vehicles: list[int] | None,
                  urls: dict[int, str]) -> None:
    """Every sysid a step gives a position or goal for must be one the step flies (else it would be ignored)."""
    for sysid in given:
        if sysid not in urls:
            raise _fail(path, where, f"{name}: sysid {sysid} is not one of the mission's {sorted(urls)}")
        if vehicles is not None and sysid not in vehicles:
            raise _fail(path, where, f"{name}: sysid {sysid} is not one of the step's vehicles {sorted(vehicles)}")


def _step_lines(root: yaml.Node | None) -> list[int]:
    """1-based line numbers of each entry of the top-level `steps` list."""
    if not isinstance(root, yaml.MappingNode):
        return []
    for key, value in root.value:
        if key.value == "steps" and isinstance(value, yaml.SequenceNode):
            return [item.start_mark.line + 1 for item in value.value]
    return []


class _Errors:
    """The errors of one mission file, collected so that all of them (up to `MAX_REPORTED_ERRORS`) are reported
    at once: the first on the message's first line, each further one on a line of its own."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.items: list[str] = []

    def add(self, where: str, reason: str) -> None:
        self.items.append(str(_fail(self.path, where, reason)))

    def add_error(self, exc: MissionFileError) -> None:
        self.items.append(str(exc))

    @property
    def full(self) -> bool:
        return len(self.items) > MAX_REPORTED_ERRORS

    def raise_if_any(self) -> None:
        if not self.items:
            return
        shown = self.items[:MAX_REPORTED_ERRORS]
        lines = [shown[0]] + [f"  {line}" for line in shown[1:]]
        if len(self.items) > MAX_REPORTED_ERRORS:
            lines.append(f"  (stopped after {MAX_REPORTED_ERRORS} errors)")
        elif len(shown) > 1:
            lines.append(f"  ({len(shown)} errors)")
        exc = MissionFileError("\n".join(lines))
        exc.errors = shown        # type: ignore[attr-defined]
        raise exc


def load_mission_file(path: str | Path, scenario_loader: ScenarioLoader | None = None) -> MissionFile:
    """Parse and validate a mission YAML file (and every WPL file, checkpoint and scenario it names) before
    anything flies. `scenario_loader` reads a scenario's obstacles (`swarm fly` passes one built on sitl.scenario);
    without one, a scenario a step needs is refused. Every error is reported (up to `MAX_REPORTED_ERRORS`), each
    naming the file, the field or step and the reason, with a "did you mean" for a misspelt name."""
    path = Path(path)
    data, root = load_yaml_mapping(path, MissionFileError)
    errors = _Errors(path)
    allowed = {"name", "vehicles", "urls", "udp_base", "on_failure", "steps", "scenario", "log"}
    for key in data:
        if key not in allowed:
            errors.add(key if isinstance(key, str) else short_repr(key),
                       f"unknown field{did_you_mean(key, allowed)} (allowed: {', '.join(sorted(allowed))})")
    urls: dict[int, str] | None        # None: the vehicles are in error, so no sysid can be checked against them
    try:
        urls = _mission_urls(path, data)
    except MissionFileError as exc:
        errors.add_error(exc)
        urls = None
    scenario = data.get("scenario")
    if scenario is not None and (not isinstance(scenario, str) or not scenario):
        errors.add("scenario", f"must be a scenario name or YAML file, got {short_repr(scenario)}")
        scenario = None
    on_failure = data.get("on_failure", "abort_all")
    if on_failure not in FAILURE_POLICIES:
        errors.add("on_failure", f"must be one of {', '.join(FAILURE_POLICIES)}, got {short_repr(on_failure)}"
                   f"{did_you_mean(on_failure, FAILURE_POLICIES)}")
        on_failure = "abort_all"
    scene: list[dict[str, Any]] = []
    if scenario is not None and scenario_loader is not None:
        scenario = resolve_scenario(scenario, path.parent)
        try:
            scene = scenario_loader(scenario)
        except ValueError as exc:
            errors.add("scenario", str(exc))
    log = data.get("log")
    if log is not None and (not isinstance(log, str) or not log):
        errors.add("log", f"must be a file name, got {short_repr(log)}")
        log = None
    raw_steps = data.get("steps")
    if not isinstance(raw_steps, list) or not raw_steps:
        errors.add("steps", "must be a non-empty list")
        raw_steps = []
    lines = _step_lines(root)
    name = data.get("name", path.stem)
    mission = MissionFile(path, name if isinstance(name, str) else short_repr(name), urls or {}, on_failure,
                          scenario=scenario, log=log, obstacles=scene)
    for i, raw in enumerate(raw_steps):
        if errors.full:
            break
        line = lines[i] if i < len(lines) else 0
        try:
            step = _load_step(path, i, line, raw, urls, mission.scenario, scenario_loader, errors)
        except MissionFileError as exc:
            errors.add_error(exc)
            continue
        if step is not None:
            mission.steps.append(step)
    errors.raise_if_any()
    return mission


def _mission_urls(path: Path, data: dict[Any, Any]) -> dict[int, str]:
    """The sysid -> MAVLink URL map of a mission's `urls`, or of its `vehicles` and `udp_base`."""
    if "urls" in data:
        raw = data["urls"]
        if not isinstance(raw, dict) or not raw:
            raise _fail(path, "urls", "must be a mapping of sysid: URL")
        urls = {}
        for k, v in raw.items():
            if (isinstance(k, bool) or not isinstance(k, int) or not isinstance(v, str)
                    or v.split(":")[0] not in ("udpin", "udpout", "tcp")):
                raise _fail(path, f"urls.{short_repr(k)}", f"must map a sysid to udpin:/udpout:/tcp: URL, "
                            f"got {short_repr(v)}")
            urls[k] = v
        return urls
    n = data.get("vehicles", 1)
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 128:  # one `swarm sim` (sitl MAX_VEHICLES)
        raise _fail(path, "vehicles", f"must be an integer 1..128, got {short_repr(n)}")
    base = data.get("udp_base", 14550)
    if isinstance(base, bool) or not isinstance(base, int) or not 1024 <= base <= 65000:
        raise _fail(path, "udp_base", f"must be a port number, got {short_repr(base)}")
    return {i + 1: f"udpin:127.0.0.1:{base + 10 * i}" for i in range(n)}


def _load_step(path: Path, i: int, line: int, raw: Any, urls: dict[int, str] | None, mission_scenario: str | None,
               scenario_loader: ScenarioLoader | None, errors: _Errors) -> Step | None:
    """Step `i` of a mission, checked: each bad option is added to `errors` (and None returned); a step that
    cannot be read at all, or fails a check that needs all its options, raises MissionFileError."""
    where = f"step {i + 1} (line {line})"
    if isinstance(raw, str):
        raw = {raw: {}}
    if not isinstance(raw, dict) or len(raw) != 1:
        raise _fail(path, where, "must be a mapping with exactly one step type, e.g. `- takeoff: {alt: 2}`")
    kind, opts = next(iter(raw.items()))
    if kind not in STEP_OPTIONS:
        raise _fail(path, where, f"unknown step {short_repr(kind)}{did_you_mean(kind, STEP_OPTIONS)} "
                    f"(valid: {', '.join(STEP_OPTIONS)})")
    where = f"step {i + 1} ({kind}, line {line})"
    opts = opts or {}
    if not isinstance(opts, dict):
        raise _fail(path, where, f"options must be a mapping, got {short_repr(opts)}")
    spec = {**STEP_OPTIONS[kind], **COMMON_OPTIONS}
    checked: dict[str, Any] = {}
    before = len(errors.items)
    for name, value in opts.items():
        if name not in spec:
            shown = name if isinstance(name, str) else short_repr(name)
            errors.add(where, f"{shown}: unknown option{did_you_mean(name, spec)} (valid: {', '.join(spec)})")
            continue
        try:
            checked[name] = _check_value(path, where, name, spec[name][0], value)
        except MissionFileError as exc:
            errors.add_error(exc)
    for name, (_, required) in spec.items():
        if required and name not in checked and name not in opts:
            errors.add(where, f"{name}: required option is missing")
    if len(errors.items) > before:
        return None
    vehicles = checked.pop("vehicles", None)
    for sysid in vehicles or []:
        if urls is not None and sysid not in urls:
            raise _fail(path, where, f"vehicles: sysid {sysid} is not one of the mission's {sorted(urls)}")
    step = Step(kind, checked, vehicles, checked.pop("timeout", DEFAULT_TIMEOUT_S.get(kind, 30.0)), i, line)
    if kind == "takeoff" and not 0 < checked["alt"] <= 100:
        raise _fail(path, where, f"alt: must be in (0, 100] m, got {checked['alt']}")
    if kind == "goto" and checked.get("spacing", 1.0) <= 0:
        raise _fail(path, where, f"spacing: must be > 0, got {checked['spacing']:g}")
    if kind == "goto" and "formation" not in checked and "positions" not in checked:
        raise _fail(path, where, "needs `formation` or `positions`")
    if kind == "goto" and "positions" in checked and urls is not None:
        _check_sysids(path, where, "positions", checked["positions"], vehicles, urls)
        missing = sorted(set(vehicles or ()) - set(checked["positions"]))
        if missing:
            raise _fail(path, where, f"positions: no position for vehicles {missing}")
    if kind == "fault":
        if checked["at"] < 0:
            raise _fail(path, where, f"at: must be >= 0 sim seconds after the step starts, got {checked['at']:g}")
        if vehicles is not None:
            raise _fail(path, where, "vehicles: not an option of fault (it names its one vehicle with `sysid`)")
        if urls is not None and checked["sysid"] not in urls:
            raise _fail(path, where, f"sysid: {checked['sysid']} is not one of the mission's {sorted(urls)}")
    if kind in ("velocity", "hold") and checked.get("duration", checked.get("seconds", 1)) <= 0:
        raise _fail(path, where, "duration must be > 0")
    if kind == "run_policy" and urls is not None:
        _check_run_policy(path, where, step, urls, mission_scenario, scenario_loader)
    if kind == "auto_mission":
        wpl_path = (path.parent / checked["file"]) if not Path(checked["file"]).is_absolute() else \
            Path(checked["file"])
        try:
            step.wpl = load_wpl(wpl_path)
        except MissionFileError as exc:
            raise _fail(path, where, f"file: {exc}") from None
    return step


def _check_run_policy(path: Path, where: str, step: Step, urls: dict[int, str], mission_scenario: str | None,
                      scenario_loader: ScenarioLoader | None) -> None:
    """A run_policy step: its checkpoint loads for its task, its goals or follow form names exactly the step's
    vehicles, its scenario loads. Fills in the step's policy, obstacles and (a leader's mission) WPL items."""
    from rl_agents.runtime.policy import PolicyError, load_policy
    opts = step.options
    ckpt = Path(opts["checkpoint"])
    ckpt = ckpt if ckpt.is_absolute() else path.parent / ckpt
    if not ckpt.is_file():
        raise _fail(path, where, f"checkpoint: file not found: {ckpt}")
    opts["checkpoint"] = str(ckpt)
    try:
        step.policy = load_policy(ckpt, task=opts["task"])
    except PolicyError as exc:
        raise _fail(path, where, f"checkpoint: {exc}") from None
    meta = step.policy.meta
    step_vehicles = list(step.vehicles or urls)
    try:
        if "goals" in opts and "follow" in opts:
            raise StepError("give `goals` or `follow`, not both")
        if "follow" in opts:
            opts["follow"], step.wpl = check_follow(opts["follow"], step_vehicles, list(urls),
                                                    meta.min_separation_m, meta.max_speed_m_s, path.parent)
        else:
            opts["goals"] = check_goals(opts.get("goals", "swap"), step_vehicles, list(urls), meta.min_separation_m)
    except StepError as exc:
        raise _fail(path, where, str(exc)) from None
    name = opts.get("scenario") or mission_scenario or meta.task_options.get("scenario")
    if name in NO_MAP_SCENARIOS:          # a policy trained on random obstacle maps has no map of its own
        name = None
    if name:
        if scenario_loader is None:
            raise _fail(path, where, f"scenario {name!r}: no scenario loader was given to read its obstacles "
                        "(swarm fly passes one)")
        step.scenario = resolve_scenario(str(name), path.parent)
        try:
            step.obstacles = scenario_loader(step.scenario)
        except ValueError as exc:
            raise _fail(path, where, f"scenario: {exc}") from None


def formation_positions(kind: str, n: int, spacing_m: float, center: list[float]) -> list[list[float]]:
    """Target ENU positions of n vehicles in a formation around `center`."""
    cx, cy, cz = center
    if kind == "line":         # along y (north), facing east
        return [[cx, cy + (i - (n - 1) / 2) * spacing_m, cz] for i in range(n)]
    if kind == "column":
        return [[cx + (i - (n - 1) / 2) * spacing_m, cy, cz] for i in range(n)]
    if kind == "circle":
        r = spacing_m * n / (2 * math.pi) if n > 1 else 0.0
        r = max(r, spacing_m / 2 if n > 1 else 0.0)
        return [[cx + r * math.cos(2 * math.pi * i / n), cy + r * math.sin(2 * math.pi * i / n), cz]
                for i in range(n)]
    out: list[list[float]] = []
    sizes = grid_row_sizes(n)
    for row, size in enumerate(sizes):          # rows along x, spaced along y; each row centred on `center`
        y = cy + (row - (len(sizes) - 1) / 2) * spacing_m
        out.extend([cx + (col - (size - 1) / 2) * spacing_m, y, cz] for col in range(size))
    return out


def grid_row_sizes(n: int) -> list[int]:
    """How many vehicles each row of an n-vehicle `grid` holds: ceil(sqrt(n)) rows' worth at most per row, in as
    few rows as that needs, shared out as evenly as possible (sizes differ by at most one). The longer rows are
    placed symmetrically about the middle row where the counts allow it, so the grid's centroid is `center`
    (10 vehicles: 3 + 4 + 3; 8: 3 + 2 + 3; 12: 4 + 4 + 4)."""
    if n <= 0:
        return []
    cols = math.ceil(math.sqrt(n))
    rows = math.ceil(n / cols)
    base, extra = divmod(n, rows)
    middle = (rows - 1) / 2
    order = sorted(range(rows), key=lambda r: (abs(r - middle), r))     # rows from the middle outwards
    if rows % 2 == 1 and extra % 2 == 0:
        order = order[1:]                       # an even count of longer rows: pairs about the middle row
    longer = set(order[:extra])
    return [base + (r in longer) for r in range(rows)]


def assign_targets(starts: list[list[float]], targets: list[list[float]]) -> list[int]:
    """For each start, the index of its target, minimising the total distance (so straight paths do not
    cross in the plane): the Hungarian method (`ground_station.assignment`)."""
    return assign_slots(starts, targets)
