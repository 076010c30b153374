"""The campaign file: validated completely (file, field, reason, "did you mean") before any run starts, and
expanded into rows in a deterministic order, each with a stable id (a hash of the values that make the run).

    name: smoke
    missions: [../missions/formation.yaml]     # relative to this file
    vehicles: [2, 3]                           # swarm sizes (default: each mission's own)
    scenarios: [empty]                         # default: each mission's own, else empty
    seeds: [0, 1]
    wind: [0, 2]                               # m/s, SIM_WIND_SPD (SIM_WIND_DIR from wind_dir)
    faults:
      - none
      - {name: drain, param: SIM_BATT_DRAIN, value: 80, sysid: 1, after_step: 3,
         expect: {mode: RTL, within_s: 30}}
      - {name: motor, param: SIM_ENGINE_MUL, value: 0, sysid: 1, at: [4, 8], expect: CRASH}
    expect: SUCCESS                            # rows whose fault names no expectation
    rules:                                     # first match wins, over the fault's and the default
      - {when: {wind: 2, vehicles: 3}, expect: SUCCESS}
    speedup: 5                                 # sim seconds per wall second of each run (0: as fast as it goes)
    timeout_s: 120                             # sim seconds a run may take
    retries: 2                                 # Ray: re-runs of a row whose worker or node died
    params: {FS_GCS_ENABLE: 1}                 # start-up parameters of every vehicle
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeGuard

import yaml

from frames.safe_input import did_you_mean, load_yaml_mapping, parse_yaml, short_repr

OUTCOMES = ("SUCCESS", "DEGRADED", "FAILED", "CRASH", "TIMEOUT", "ERROR", "LOST")
EXPECT_OUTCOMES = ("SUCCESS", "DEGRADED", "FAILED", "CRASH", "TIMEOUT")
FIELDS = {"name", "missions", "vehicles", "scenarios", "seeds", "wind", "wind_dir", "faults", "expect", "rules",
          "speedup", "timeout_s", "retries", "params"}
FAULT_FIELDS = {"name", "param", "value", "sysid", "at", "after_step", "expect"}
EXPECT_FIELDS = {"mode", "within_s", "sysid"}
RULE_FIELDS = {"when", "expect"}
WHEN_FIELDS = {"mission", "vehicles", "scenario", "seed", "wind", "fault"}
MAX_ROWS = 100_000
WIND_PARAM, WIND_DIR_PARAM = "SIM_WIND_SPD", "SIM_WIND_DIR"


class CampaignError(ValueError):
    """A campaign file that cannot be run: names the file, the field and the reason (one line)."""

    user_error = True


@dataclass(frozen=True)
class Expectation:
    """What a row must do: an outcome (SUCCESS, CRASH, ...), or a failsafe: `mode` entered within `within_s` sim
    seconds of the fault (by the fault's vehicle, or `sysid`)."""

    outcome: str | None = None
    mode: str | None = None
    within_s: float | None = None
    sysid: int | None = None

    def as_value(self) -> Any:
        if self.outcome is not None:
            return self.outcome
        out: dict[str, Any] = {"mode": self.mode, "within_s": self.within_s}
        if self.sysid is not None:
            out["sysid"] = self.sysid
        return out

    def text(self) -> str:
        if self.outcome is not None:
            return self.outcome
        who = f" (sysid {self.sysid})" if self.sysid is not None else ""
        return f"{self.mode} within {self.within_s:g} s{who}"


@dataclass(frozen=True)
class Fault:
    """A parameter set on one vehicle during the flight: at sim time `at` (the mission's `fault` step) or right
    after step `after_step` (1-based, a `set_param` step). `at_range` is drawn per row (seeded) into `at`."""

    name: str
    param: str | None = None
    value: float | None = None
    sysid: int = 1
    at: float | None = None
    at_range: tuple[float, float] | None = None
    after_step: int | None = None
    expect: Expectation | None = None

    @property
    def none(self) -> bool:
        return self.param is None

    def as_value(self, at: float | None = None) -> dict[str, Any] | None:
        if self.none:
            return None
        out: dict[str, Any] = {"name": self.name, "param": self.param, "value": self.value, "sysid": self.sysid}
        if self.after_step is not None:
            out["after_step"] = self.after_step
        else:
            out["at"] = at if at is not None else self.at
        return out


@dataclass(frozen=True)
class Row:
    """One run of the matrix. `values` is what the id hashes (and what the CSV shows)."""

    id: str
    index: int
    mission: str                   # as the campaign file names it
    mission_path: Path
    vehicles: int
    scenario: str                  # as written (in the campaign, or the mission's own)
    scenario_ref: str              # a shipped name, or that YAML file's absolute path
    seed: int
    wind: float
    fault: Fault
    fault_at: float | None         # the fault's sim time (drawn for an `at: [lo, hi]` range)
    expect: Expectation
    values: dict[str, Any]


@dataclass
class Campaign:
    path: Path
    name: str
    missions: list[str]
    vehicles: list[int] | None
    scenarios: list[str] | None
    seeds: list[int]
    wind: list[float]
    wind_dir: float
    faults: list[Fault]
    expect: Expectation
    rules: list[tuple[dict[str, Any], Expectation]]
    speedup: float
    timeout_s: float
    retries: int
    params: dict[str, float]
    rows: list[Row] = field(default_factory=list)


class _Errors:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.items: list[str] = []

    def add(self, where: str, reason: str) -> None:
        self.items.append(f"{self.path}: {where}: {reason}")

    def raise_if_any(self) -> None:
        if self.items:
            shown = self.items[:20]
            text = "\n".join([shown[0]] + [f"  {s}" for s in shown[1:]])
            if len(self.items) > 1:
                text += f"\n  ({len(self.items)} errors)"
            raise CampaignError(text)


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _int(v: Any) -> TypeGuard[int]:
    return isinstance(v, int) and not isinstance(v, bool)


def _list(errors: _Errors, data: dict, key: str, check: Any, expect: str, default: list | None) -> list | None:
    """A list-valued axis (a single value is taken as a list of one); each item checked, duplicates refused."""
    if key not in data:
        return default
    raw = data[key]
    items = raw if isinstance(raw, list) else [raw]
    if not items:
        errors.add(key, "must not be empty (leave the field out for the default)")
        return default
    out = []
    for i, v in enumerate(items):
        if not check(v):
            errors.add(f"{key}[{i}]", f"must be {expect}, got {short_repr(v)}")
        elif v in out:
            errors.add(f"{key}[{i}]", f"{short_repr(v)} appears twice (each row would run twice)")
        else:
            out.append(v)
    return out


def known_params() -> set[str]:
    """Every parameter name the autopilot knows (and its aliases). Imported here only: the campaign checks a
    fault's parameter before any run starts, the ground station otherwise never reads the autopilot."""
    from autopilot.params import ALIASES, DEFS_BY_NAME
    return set(DEFS_BY_NAME) | set(ALIASES)


def known_modes() -> tuple[str, ...]:
    return ("STABILIZE", "ACRO", "ALT_HOLD", "AUTO", "GUIDED", "LOITER", "RTL", "CIRCLE", "LAND", "DRIFT", "SPORT",
            "FLIP", "AUTOTUNE", "POSHOLD", "BRAKE", "THROW", "SMART_RTL")


def _expectation(errors: _Errors, where: str, raw: Any) -> Expectation | None:
    if isinstance(raw, str):
        if raw.upper() not in EXPECT_OUTCOMES:
            errors.add(where, f"must be one of {', '.join(EXPECT_OUTCOMES)} or {{mode: M, within_s: S}}, got "
                       f"{short_repr(raw)}{did_you_mean(raw.upper(), EXPECT_OUTCOMES)}")
            return None
        return Expectation(outcome=raw.upper())
    if not isinstance(raw, dict):
        errors.add(where, f"must be an outcome ({', '.join(EXPECT_OUTCOMES)}) or {{mode: M, within_s: S}}, got "
                   f"{short_repr(raw)}")
        return None
    bad = False
    for k in raw:
        if k not in EXPECT_FIELDS:
            errors.add(f"{where}.{short_repr(k) if not isinstance(k, str) else k}",
                       f"unknown field{did_you_mean(k, EXPECT_FIELDS)} (allowed: {', '.join(sorted(EXPECT_FIELDS))})")
            bad = True
    mode = raw.get("mode")
    modes = known_modes()
    if not isinstance(mode, str) or mode.upper() not in modes:
        errors.add(f"{where}.mode", f"must be a flight mode ({', '.join(modes)}), got {short_repr(mode)}"
                   f"{did_you_mean(mode.upper() if isinstance(mode, str) else mode, modes)}")
        bad = True
    within: Any = raw.get("within_s")
    if not _number(within) or within <= 0:
        errors.add(f"{where}.within_s", f"must be a number of sim seconds > 0, got {short_repr(within)}")
        bad = True
    sysid = raw.get("sysid")
    if sysid is not None and not (_int(sysid) and 1 <= sysid <= 255):
        errors.add(f"{where}.sysid", f"must be a sysid 1..255, got {short_repr(sysid)}")
        bad = True
    if bad:
        return None
    return Expectation(mode=str(mode).upper(), within_s=float(within), sysid=sysid)


def _fault(errors: _Errors, where: str, raw: Any, params: set[str], default_at_ok: bool) -> Fault | None:
    if raw is None or raw == "none":
        return Fault(name="none")
    if not isinstance(raw, dict):
        errors.add(where, f"must be `none` or a mapping {{name, param, value, sysid, at | after_step}}, got "
                   f"{short_repr(raw)}")
        return None
    n0 = len(errors.items)
    for k in raw:
        if k not in FAULT_FIELDS:
            errors.add(f"{where}.{k if isinstance(k, str) else short_repr(k)}",
                       f"unknown field{did_you_mean(k, FAULT_FIELDS)} (allowed: {', '.join(sorted(FAULT_FIELDS))})")
    param: Any = raw.get("param")
    if not isinstance(param, str) or not param:
        errors.add(f"{where}.param", f"must be a parameter name, got {short_repr(param)}")
    elif param.upper() not in params:
        errors.add(f"{where}.param", f"unknown parameter {param!r}{did_you_mean(param.upper(), params)}")
    value: Any = raw.get("value")
    if not _number(value):
        errors.add(f"{where}.value", f"must be a finite number, got {short_repr(value)}")
    name = raw.get("name", f"{param}={value}")
    if not isinstance(name, str) or not name or name == "none":
        errors.add(f"{where}.name", f"must be a non-empty name other than 'none', got {short_repr(name)}")
    sysid = raw.get("sysid", 1)
    if not (_int(sysid) and 1 <= sysid <= 255):
        errors.add(f"{where}.sysid", f"must be a sysid 1..255, got {short_repr(sysid)}")
    at, at_range, after = raw.get("at"), None, raw.get("after_step")
    if (at is None) == (after is None):
        errors.add(where, "give `at` (sim seconds, or [lo, hi] drawn per row) or `after_step` (1-based step), "
                   "one of the two")
    elif at is not None:
        if isinstance(at, list):
            if len(at) != 2 or not all(_number(v) and v >= 0 for v in at) or at[0] > at[1]:
                errors.add(f"{where}.at", f"must be sim seconds >= 0 or [lo, hi] with lo <= hi, got {short_repr(at)}")
            else:
                at_range, at = (float(at[0]), float(at[1])), None
        elif not _number(at) or at < 0:
            errors.add(f"{where}.at", f"must be sim seconds >= 0 or [lo, hi], got {short_repr(at)}")
        if not default_at_ok:
            errors.add(f"{where}.at", "this version's mission format has no `fault` step (issue 32, item 1) to apply "
                       "a fault at a sim time; use after_step: N (a set_param step after step N)")
    elif not (_int(after) and after >= 1):
        errors.add(f"{where}.after_step", f"must be a step number >= 1, got {short_repr(after)}")
    expect = None
    if "expect" in raw:
        expect = _expectation(errors, f"{where}.expect", raw["expect"])
    if len(errors.items) > n0:
        return None
    return Fault(name=name, param=param.upper(), value=float(value), sysid=sysid,
                 at=float(at) if at is not None else None, at_range=at_range,
                 after_step=after, expect=expect)


def fault_step_available() -> bool:
    """Whether the mission format has the `fault` step (issue 32 item 1: `{fault: {at, sysid, param, value}}`)."""
    from ground_station.mission_file import STEP_OPTIONS
    return "fault" in STEP_OPTIONS


def row_id(values: dict[str, Any]) -> str:
    """12 hex digits of the SHA-256 of the row's values as canonical JSON: the same values, the same id."""
    text = json.dumps(values, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def load_campaign(path: str | Path) -> Campaign:
    """Read and validate a campaign file (safe YAML loader) and expand its rows. CampaignError lists every
    problem, each naming the file, the field and the reason. Missions are checked separately (`bundle`)."""
    path = Path(path)
    data, _ = load_yaml_mapping(path, CampaignError, "name, missions, seeds, faults, ...")
    errors = _Errors(path)
    for key in data:
        if key not in FIELDS:
            errors.add(key if isinstance(key, str) else short_repr(key),
                       f"unknown field{did_you_mean(key, FIELDS)} (allowed: {', '.join(sorted(FIELDS))})")
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name:
        errors.add("name", f"must be a non-empty string, got {short_repr(name)}")
        name = path.stem
    missions = _list(errors, data, "missions", lambda v: isinstance(v, str) and bool(v), "a mission file name", [])
    if "missions" not in data:
        errors.add("missions", "required: a list of mission files (relative to the campaign file)")
    for i, m in enumerate(missions or []):
        if not (path.parent / m).is_file():
            errors.add(f"missions[{i}]", f"file not found: {path.parent / m}")
    vehicles = _list(errors, data, "vehicles", lambda v: _int(v) and 1 <= v <= 128, "a swarm size 1..128", None)
    scenarios = _list(errors, data, "scenarios", lambda v: isinstance(v, str) and bool(v), "a scenario name", None)
    seeds = _list(errors, data, "seeds", lambda v: _int(v) and 0 <= v < 2**31, "a seed 0..2^31-1", [0])
    wind = _list(errors, data, "wind", lambda v: _number(v) and 0 <= v <= 30, "a wind speed 0..30 m/s", [0])
    wind_dir = data.get("wind_dir", 0)
    if not _number(wind_dir) or not 0 <= wind_dir <= 360:
        errors.add("wind_dir", f"must be degrees 0..360, got {short_repr(wind_dir)}")
        wind_dir = 0
    params_known = known_params()
    if any(w for w in wind or []) and WIND_PARAM not in params_known:
        errors.add("wind", f"needs the {WIND_PARAM} parameter (issue 32, item 1), which this version's autopilot "
                   "does not have; use wind: [0]")
    at_ok = fault_step_available()
    raw_faults = data.get("faults", ["none"])
    faults: list[Fault] = []
    if not isinstance(raw_faults, list) or not raw_faults:
        errors.add("faults", f"must be a non-empty list (`none` or fault mappings), got {short_repr(raw_faults)}")
        raw_faults = []
    for i, raw in enumerate(raw_faults):
        f = _fault(errors, f"faults[{i}]", raw, params_known, at_ok)
        if f is None:
            continue
        if any(g.name == f.name for g in faults):
            errors.add(f"faults[{i}].name", f"{f.name!r} appears twice (fault names label rows and must differ)")
            continue
        faults.append(f)
    expect = _expectation(errors, "expect", data.get("expect", "SUCCESS")) or Expectation(outcome="SUCCESS")
    rules: list[tuple[dict[str, Any], Expectation]] = []
    raw_rules = data.get("rules", [])
    if not isinstance(raw_rules, list):
        errors.add("rules", f"must be a list of {{when: {{...}}, expect: ...}}, got {short_repr(raw_rules)}")
        raw_rules = []
    for i, raw in enumerate(raw_rules):
        where = f"rules[{i}]"
        if not isinstance(raw, dict) or "when" not in raw or "expect" not in raw:
            errors.add(where, f"must be a mapping {{when: {{...}}, expect: ...}}, got {short_repr(raw)}")
            continue
        for k in raw:
            if k not in RULE_FIELDS:
                errors.add(f"{where}.{k}", f"unknown field{did_you_mean(k, RULE_FIELDS)} (allowed: when, expect)")
        when = raw["when"]
        if not isinstance(when, dict) or not when:
            errors.add(f"{where}.when", f"must be a non-empty mapping of {', '.join(sorted(WHEN_FIELDS))}")
            continue
        for k in when:
            if k not in WHEN_FIELDS:
                errors.add(f"{where}.when.{k}", f"unknown field{did_you_mean(k, WHEN_FIELDS)} (allowed: "
                           f"{', '.join(sorted(WHEN_FIELDS))})")
        e = _expectation(errors, f"{where}.expect", raw["expect"])
        if e is not None:
            rules.append((dict(when), e))
    speedup = data.get("speedup", 5.0)
    if not _number(speedup) or not 0 <= speedup <= 1000:
        errors.add("speedup", f"must be 0..1000 (0: as fast as it goes), got {short_repr(speedup)}")
        speedup = 5.0
    timeout_s = data.get("timeout_s", 300.0)
    if not _number(timeout_s) or not 0 < timeout_s <= 86400:
        errors.add("timeout_s", f"must be sim seconds in (0, 86400], got {short_repr(timeout_s)}")
        timeout_s = 300.0
    retries = data.get("retries", 2)
    if not _int(retries) or not 0 <= retries <= 20:
        errors.add("retries", f"must be an integer 0..20, got {short_repr(retries)}")
        retries = 2
    params: dict[str, float] = {}
    raw_params = data.get("params", {})
    if not isinstance(raw_params, dict):
        errors.add("params", f"must be a mapping NAME: value, got {short_repr(raw_params)}")
        raw_params = {}
    for k, v in raw_params.items():
        if not isinstance(k, str) or k.upper() not in params_known:
            errors.add(f"params.{k}", f"unknown parameter{did_you_mean(str(k).upper(), params_known)}")
        elif not _number(v):
            errors.add(f"params.{k}", f"must be a finite number, got {short_repr(v)}")
        else:
            params[k.upper()] = float(v)
    errors.raise_if_any()
    camp = Campaign(path, name, missions or [], vehicles, scenarios, seeds or [0], [float(w) for w in wind or [0]],
                    float(wind_dir), faults, expect, rules, float(speedup), float(timeout_s), retries, params)
    camp.rows = expand(camp, errors)
    errors.raise_if_any()
    return camp


def _mission_defaults(path: Path) -> tuple[int, str]:
    """A mission's own swarm size and scenario (read with the safe loader; the mission is checked fully later)."""
    try:
        data, _ = parse_yaml(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError, OSError):
        return 1, "empty"            # bundle.check_missions reports the mission's own error
    if not isinstance(data, dict):
        return 1, "empty"
    n: Any = data.get("vehicles")
    if "urls" in data and isinstance(data["urls"], dict):
        n = len(data["urls"])
    scen = data.get("scenario")
    return (n if _int(n) and n >= 1 else 1), (scen if isinstance(scen, str) and scen else "empty")


def _matches(when: dict[str, Any], values: dict[str, Any]) -> bool:
    for k, want in when.items():
        have = values["fault"]["name"] if k == "fault" and values["fault"] else ("none" if k == "fault" else
                                                                                    values[k])
        if isinstance(want, list):
            if have not in want:
                return False
        elif have != want:
            return False
    return True


def expand(camp: Campaign, errors: _Errors | None = None) -> list[Row]:
    """Every row, in the order missions x vehicles x scenarios x seeds x wind x faults (the file's orders)."""
    rows: list[Row] = []
    for m in camp.missions:
        mpath = (camp.path.parent / m).resolve()
        own_n, own_scen = _mission_defaults(mpath)
        for n, scen, seed, wind, fault in itertools.product(camp.vehicles or [own_n], camp.scenarios or [own_scen],
                                                            camp.seeds, camp.wind, camp.faults):
            if not fault.none and fault.sysid > n and errors is not None:
                errors.add(f"faults ({fault.name})", f"sysid {fault.sysid} does not exist in {m} with {n} vehicles")
                continue
            base = {"mission": m, "vehicles": n, "scenario": scen, "seed": seed, "wind": wind}
            at = fault.at
            if fault.at_range is not None:
                # drawn from the row's own values: the same file gives the same time, whatever the row order
                rng = random.Random(row_id({**base, "fault": fault.name, "draw": "at"}))
                at = round(rng.uniform(*fault.at_range), 3)
            values = {**base, "wind_dir": camp.wind_dir if wind else 0.0, "fault": fault.as_value(at),
                      "speedup": camp.speedup, "timeout_s": camp.timeout_s, "params": dict(sorted(camp.params.items()))}
            expect = fault.expect or camp.expect
            for when, e in camp.rules:
                if _matches(when, values):
                    expect = e
                    break
            ref = scen
            if Path(scen).suffix in (".yaml", ".yml"):
                ref = str(((camp.path.parent if camp.scenarios else mpath.parent) / scen).resolve())
            rows.append(Row(row_id(values), len(rows), m, mpath, n, scen, ref, seed, wind, fault, at, expect,
                            values))
            if len(rows) > MAX_ROWS and errors is not None:
                errors.add("(matrix)", f"more than {MAX_ROWS} rows")
                return rows
    return rows


def row_label(row: Row) -> str:
    fault = row.fault.name
    return f"{Path(row.mission).stem} n={row.vehicles} {row.scenario} seed={row.seed} wind={row.wind:g} {fault}"
