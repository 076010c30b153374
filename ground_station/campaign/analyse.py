"""What one run's MCAP log says: the mission's result, closest approach, collisions, mode changes, failsafe texts,
the fault's sim time; and the run's outcome judged against its expectation."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

from ground_station.flightlog import FlightLog, LogError, info, texts

_STATE_RE = re.compile(r"^/vehicle(\d+)/state$")
FAILSAFE_RE = re.compile(r"failsafe", re.IGNORECASE)
CRASH_RE = re.compile(r"crash", re.IGNORECASE)
ALARM_LEVELS = ("EMERGENCY", "ALERT", "CRITICAL")     # ArduCopter's failsafes say so at CRITICAL ("Battery low")


def analyse_log(path: Path, fault: dict[str, Any] | None) -> dict[str, Any]:
    """The facts of one flight log (see module doc). `fault` is the row's fault value ({param, sysid, at |
    after_step}) or None; its sim time is `at`, or when the set_param step after `after_step` started."""
    out: dict[str, Any] = {"mission_status": None, "closest_m": None, "closest_pair": None, "collisions": 0,
                           "log_sim_s": None, "time_to_goal_s": None, "fault_time_s": None, "modes": [],
                           "failsafes": [], "crash_texts": []}
    try:
        summary = info(path)
        entries = texts(path)
    except LogError as exc:
        out["log_error"] = str(exc)
        return out
    res = summary.get("mission_result") or {}
    out["mission_status"] = res.get("status")
    out["failed_vehicles"] = {str(k): v for k, v in (res.get("failed") or {}).items()}
    sep = summary.get("separation") or {}
    if sep.get("min_3d_m") is not None and math.isfinite(sep["min_3d_m"]):
        out["closest_m"] = round(float(sep["min_3d_m"]), 4)
        out["closest_pair"] = sep.get("min_3d_pair")
    out["collisions"] = int(summary.get("collisions") or 0)
    out["log_sim_s"] = summary.get("sim_duration_s")
    for e in entries:
        if e["kind"] == "event" and e["topic"] == "/mission/result" and e["sim_s"] is not None:
            if out["mission_status"] == "SUCCESS":
                out["time_to_goal_s"] = round(e["sim_s"], 3)
        elif (e["kind"] == "event" and e["topic"] == "/mission/fault" and out["fault_time_s"] is None
              and '"applied":true' in e["text"]):
            # from when the PARAM_SET was sent: the vehicle can answer it (a critical battery's LAND) before the
            # echo that makes the event comes back
            out["fault_time_s"] = _sent_time(e["text"], e["sim_s"])
        elif (e["kind"] == "event" and e["topic"] == "/mission/step" and fault is not None
              and fault.get("after_step") is not None and out["fault_time_s"] is None
              and f'"index":{fault["after_step"]},' in e["text"] and '"kind":"set_param"' in e["text"]):
            out["fault_time_s"] = e["sim_s"]
        elif e["kind"] == "text" and e["topic"].endswith("/statustext"):
            sysid = int(e["source"].removeprefix("vehicle")) if e["source"].startswith("vehicle") else None
            if FAILSAFE_RE.search(e["text"]) or e["level"] in ALARM_LEVELS:
                out["failsafes"].append({"sysid": sysid, "t_s": e["sim_s"], "text": e["text"]})
            if CRASH_RE.search(e["text"]):
                out["crash_texts"].append({"sysid": sysid, "t_s": e["sim_s"], "text": e["text"]})
    out["modes"] = mode_changes(path, summary.get("start_ns"))
    return out


def mode_changes(path: Path, start_ns: int | None) -> list[dict[str, Any]]:
    """Every change of a vehicle's flight mode, from the ground station's /vehicleN/state records; `t_s` on the
    clock of `texts()` (sim seconds since the log's start), as every time here."""
    last: dict[int, str] = {}
    changes = []
    log = FlightLog(path)
    for m in log.messages(lambda t: bool(_STATE_RE.match(t))):
        d = m.json()
        if not isinstance(d, dict):
            continue
        sysid, mode = d.get("sysid"), d.get("mode")
        t = round((m.log_time_ns - (start_ns or 0)) / 1e9, 3)
        if not isinstance(sysid, int) or not isinstance(mode, str):
            continue
        if last.get(sysid) != mode:
            if sysid in last:
                changes.append({"sysid": sysid, "mode": mode, "t_s": t, "from": last[sysid]})
            last[sysid] = mode
    return changes


def outcome_of(facts: dict[str, Any], timed_out: bool, error: str | None) -> str:
    if error is not None:
        return "ERROR"
    if facts.get("crash_texts") or facts.get("collisions"):
        return "CRASH"
    if timed_out:
        return "TIMEOUT"
    status = facts.get("mission_status")
    if status in ("SUCCESS", "DEGRADED"):
        return str(status)
    return "FAILED"


def _sent_time(text: str, logged_s: float | None) -> float | None:
    """When the fault's PARAM_SET was sent, on the event's clock (`logged_s`, when its echo came): the event says
    both in the vehicle's sim time (`sent_sim_time_s`, `sim_time_s`). Older logs: the event's own time."""
    try:
        d = json.loads(text)
        back = float(d["sim_time_s"]) - float(d["sent_sim_time_s"])
    except (ValueError, TypeError, KeyError, AttributeError):
        return logged_s
    if logged_s is None or not math.isfinite(back) or not 0.0 <= back < 60.0:
        return logged_s
    return round(logged_s - back, 3)


def judge(expect: Any, outcome: str, facts: dict[str, Any], fault: dict[str, Any] | None) -> tuple[bool, str]:
    """(passed, why) of an outcome and the log's facts against the row's expectation (Expectation.as_value())."""
    if isinstance(expect, str):
        return outcome == expect, f"expected {expect}, got {outcome}"
    mode, within = expect["mode"], float(expect["within_s"])
    sysid = expect.get("sysid") or (fault or {}).get("sysid")
    t0 = facts.get("fault_time_s")
    if t0 is None:
        t0 = 0.0 if fault is None else None
    if t0 is None:
        return False, "the fault was never applied (no fault time in the log)"
    for ch in facts.get("modes", []):
        if ch["mode"] == mode and (sysid is None or ch["sysid"] == sysid) and ch["t_s"] is not None \
                and ch["t_s"] >= t0 - 1e-6:
            dt = ch["t_s"] - t0
            if dt <= within:
                return True, f"vehicle {ch['sysid']} entered {mode} {dt:.1f} s after the fault"
            return False, f"vehicle {ch['sysid']} entered {mode} only {dt:.1f} s after the fault (limit {within:g})"
    who = f"vehicle {sysid} never entered" if sysid is not None else "no vehicle entered"
    return False, f"{who} {mode} after the fault (outcome {outcome})"
