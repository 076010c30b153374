"""One row's mission as it crosses the network: the mission file rewritten for the row (swarm size, scenario, the
fault as a step) and every file it names (WPL files, checkpoints, scenario YAML) as bytes, under `files/`. A
worker node writes the bundle into a fresh directory and flies it: it needs the project installed, not the
driver's files.
"""

from __future__ import annotations

import copy
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from frames.safe_input import parse_yaml

from .spec import Campaign, CampaignError, Row

if TYPE_CHECKING:
    from ground_station.policy_step import ScenarioLoader

MISSION_NAME = "mission.yaml"
PATH_OPTIONS = ("file", "checkpoint")     # step options that name a file (auto_mission, run_policy)


@dataclass
class Bundle:
    mission_text: str
    scenario: str = "empty"                                    # what `swarm sim --scenario` gets (name or path)
    files: dict[str, bytes] = field(default_factory=dict)     # relative path -> content

    def write(self, directory: Path) -> Path:
        """Write the mission and its files into `directory`; returns the mission's path."""
        for rel, data in self.files.items():
            p = directory / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(data)
        mission = directory / MISSION_NAME
        mission.write_text(self.mission_text)
        return mission

    @property
    def nbytes(self) -> int:
        return len(self.mission_text) + sum(len(b) for b in self.files.values())


def _is_scenario_file(name: Any) -> bool:
    return isinstance(name, str) and Path(name).suffix in (".yaml", ".yml")


class _Files:
    def __init__(self, base: Path) -> None:
        self.base = base
        self.files: dict[str, bytes] = {}
        self._names: dict[Path, str] = {}

    def add(self, name: str) -> str:
        """The bundle's relative path for a file the mission names (relative to the mission's directory)."""
        p = Path(name) if Path(name).is_absolute() else self.base / name
        p = p.resolve()
        if p not in self._names:
            rel = f"files/{len(self._names)}_{p.name}"
            try:
                self.files[rel] = p.read_bytes()
            except OSError as exc:
                raise CampaignError(f"{p}: cannot read a file the mission names: {exc.strerror or exc}") from None
            self._names[p] = rel
        return self._names[p]


def build_bundle(row: Row, camp: Campaign, use_fault_step: bool) -> Bundle:
    """The row's mission: the campaign's swarm size and scenario, its log left to the runner, the fault inserted
    (a `fault` step at its sim time, or a `set_param` step after step `after_step`), file paths bundled."""
    data, _ = parse_yaml(row.mission_path.read_text(encoding="utf-8"))
    if not isinstance(data, dict):
        raise CampaignError(f"{row.mission_path}: top level must be a mapping")
    data = copy.deepcopy(data)
    files = _Files(row.mission_path.parent)
    for key in ("urls", "udp_base", "log"):
        data.pop(key, None)
    data["vehicles"] = row.vehicles
    scenario = files.add(row.scenario_ref) if _is_scenario_file(row.scenario_ref) else row.scenario_ref
    if row.scenario != "empty" or "scenario" in data:
        data["scenario"] = scenario
    steps = data.get("steps")
    if isinstance(steps, list):
        for step in steps:
            if not isinstance(step, dict) or len(step) != 1:
                continue
            opts = next(iter(step.values()))
            if not isinstance(opts, dict):
                continue
            for k in PATH_OPTIONS:
                if isinstance(opts.get(k), str):
                    opts[k] = files.add(opts[k])
            if _is_scenario_file(opts.get("scenario")):
                opts["scenario"] = files.add(opts["scenario"])
            follow = opts.get("follow")
            if isinstance(follow, dict) and isinstance(follow.get("mission"), str):
                follow["mission"] = files.add(follow["mission"])
        f = row.fault
        if not f.none:
            if f.after_step is not None:
                if f.after_step > len(steps):
                    raise CampaignError(f"{camp.path}: faults ({f.name}): after_step {f.after_step}, but {row.mission} "
                                        f"has {len(steps)} steps")
                steps.insert(f.after_step, {"set_param": {"name": f.param, "value": f.value, "vehicles": [f.sysid]}})
            elif use_fault_step:
                # `at` sim seconds after the vehicles are ready: right after a leading wait_ready (the step is
                # scheduled on the vehicle's sim time and never waits for the steps after it)
                first = steps[0] if steps else None
                lead = 1 if first == "wait_ready" or (isinstance(first, dict) and "wait_ready" in first) else 0
                steps.insert(lead, {"fault": {"at": row.fault_at, "sysid": f.sysid, "param": f.param,
                                              "value": f.value}})
    return Bundle(yaml.safe_dump(data, sort_keys=False), scenario, files.files)


def check_missions(camp: Campaign, use_fault_step: bool,
                   scenario_loader: ScenarioLoader | None = None) -> dict[str, Bundle]:
    """Every row's bundle, each distinct one validated by `swarm fly`'s own loader (in a scratch directory, as a
    worker would see it), with the scenario reader `swarm fly` gives it (`swarm_cli.fly_cmd.scenario_obstacles`:
    the ground station reads no scenario itself; without one, a mission that needs a scenario is refused).
    CampaignError names the campaign, the mission and the mission's own error."""
    from ground_station.mission_file import load_mission_file
    from ground_station.missions import MissionFileError

    bundles: dict[str, Bundle] = {}
    checked: dict[str, str | None] = {}        # mission text -> error
    for row in camp.rows:
        b = build_bundle(row, camp, use_fault_step)
        bundles[row.id] = b
        if b.mission_text in checked:
            err = checked[b.mission_text]
        else:
            with tempfile.TemporaryDirectory(prefix="campaign-check-") as tmp:
                try:
                    load_mission_file(b.write(Path(tmp)), scenario_loader)
                    err = None
                except MissionFileError as exc:
                    err = str(exc).replace(str(Path(tmp) / MISSION_NAME), "mission").splitlines()[0]
            checked[b.mission_text] = err
        if err is not None:
            raise CampaignError(f"{camp.path}: missions ({row.mission}, {row.vehicles} vehicles, scenario "
                                f"{row.scenario}, fault {row.fault.name}): {err}")
    return bundles
