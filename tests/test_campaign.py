"""`swarm campaign`: the campaign file refused before anything runs, rows and their ids, a real campaign on local
Ray (2 vehicles, 4 runs: sims, ground stations, MCAP logs), resuming, a kept log for a missed expectation, and the
HTML report rendered by headless Chromium and checked in its pixels."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ground_station.campaign import CampaignError, load_campaign
from ground_station.campaign.bundle import build_bundle, check_missions
from ground_station.campaign.execute import run_campaign
from ground_station.campaign.spec import fault_step_available
from ground_station.campaign.store import RECORDS, Store
from swarm_cli.fly_cmd import scenario_obstacles

REPO = Path(__file__).resolve().parents[1]
MATRIX_BOTTOM_PX = 440     # the report's header, totals and 2-line matrix end above this at 1000 px wide (the plots
# start below it)

MISSION = """name: hover
vehicles: 2
steps:
  - wait_ready: {timeout: 30}
  - arm: {}
  - takeoff: {alt: 1.0}
  - hold: {seconds: 6}
  - land: {}
"""
# seed 1's clean row expects a CRASH it will not have: the mismatch whose log must be kept
CAMPAIGN = """name: test-campaign
missions: [hover.yaml]
vehicles: [2]
seeds: [0, 1]
faults:
  - none
  - {name: drain, param: SIM_BATT_DRAIN, value: 100, sysid: 1, after_step: 3, expect: {mode: RTL, within_s: 10}}
rules:
  - {when: {seed: 1, fault: none}, expect: CRASH}
speedup: 8
timeout_s: 60
"""


def _write(d: Path, campaign: str = CAMPAIGN) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    (d / "hover.yaml").write_text(MISSION)
    (d / "camp.yaml").write_text(campaign)
    return d / "camp.yaml"


def _swarm(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarm_cli.main", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, "RAY_DEDUP_LOGS": "0"})


# ---- the file ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("edit, field, reason", [
    (("seeds: [0, 1]", "sedes: [0, 1]"), "sedes", "did you mean 'seeds'"),
    (("param: SIM_BATT_DRAIN", "param: SIM_BATT_DRIAN"), "faults[1].param", "did you mean 'SIM_BATT_DRAIN'"),
    (("mode: RTL", "mode: RTLL"), "faults[1].expect.mode", "did you mean 'RTL'"),
    (("expect: CRASH", "expect: CRASHED"), "rules[0].expect", "did you mean 'CRASH'"),
    (("seeds: [0, 1]", "seeds: [0, 0]"), "seeds[1]", "appears twice"),
    (("after_step: 3", "after_step: 9"), "faults (drain)", "after_step 9, but hover.yaml has 5 steps"),
    (("hover.yaml]", "hovr.yaml]"), "missions[0]", "file not found"),
    (("timeout_s: 60", "timeout_s: -1"), "timeout_s", "must be sim seconds"),
])
def test_bad_campaign_file_is_refused_naming_the_field(tmp_path: Path, edit: tuple[str, str], field: str,
                                                       reason: str) -> None:
    path = _write(tmp_path, CAMPAIGN.replace(*edit))
    with pytest.raises(CampaignError) as err:
        camp = load_campaign(path)
        check_missions(camp, fault_step_available(), scenario_obstacles)
    text = str(err.value)
    assert text.startswith(f"{path}: {field}"), text
    assert reason in text, text


def test_cli_refuses_a_bad_file_in_one_line_before_any_run(tmp_path: Path) -> None:
    path = _write(tmp_path, CAMPAIGN.replace("speedup: 8", "sped_up: 8"))
    res = _swarm("campaign", str(path), "--out", str(tmp_path / "out"), timeout=120)
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip() == (f"swarm campaign: error: {path}: sped_up: unknown field (did you mean "
                                  "'speedup'?) (allowed: expect, faults, missions, name, params, retries, rules, "
                                  "scenarios, seeds, speedup, timeout_s, vehicles, wind, wind_dir)"), res.stderr
    assert not (tmp_path / "out").exists()


def test_rows_are_expanded_in_order_with_stable_ids(tmp_path: Path) -> None:
    camp = load_campaign(_write(tmp_path))
    assert [(r.seed, r.fault.name) for r in camp.rows] == [(0, "none"), (0, "drain"), (1, "none"), (1, "drain")]
    assert [r.expect.text() for r in camp.rows] == ["SUCCESS", "RTL within 10 s", "CRASH", "RTL within 10 s"]
    assert len({r.id for r in camp.rows}) == 4
    # the same values give the same ids whatever the order in the file; another value, another id
    swapped = load_campaign(_write(tmp_path / "b", CAMPAIGN.replace("seeds: [0, 1]", "seeds: [1, 0]")))
    assert {r.id for r in swapped.rows} == {r.id for r in camp.rows}
    other = load_campaign(_write(tmp_path / "c", CAMPAIGN.replace("value: 100", "value: 90")))
    assert len({r.id for r in other.rows} & {r.id for r in camp.rows}) == 2      # only the clean rows are the same
    # the fault as a set_param step on its vehicle after step 3 (takeoff), the swarm size from the campaign
    text = build_bundle(camp.rows[1], camp, False).mission_text
    assert "- set_param:\n    name: SIM_BATT_DRAIN\n    value: 100.0\n    vehicles:\n    - 1\n- hold:" in text, text


@pytest.mark.skipif(not fault_step_available(), reason="the mission format has no `fault` step yet")
def test_fault_at_a_drawn_sim_time_is_a_fault_step(tmp_path: Path) -> None:
    camp = load_campaign(_write(tmp_path, CAMPAIGN.replace("after_step: 3", "at: [2, 5]")))
    a = [r.fault_at for r in camp.rows if not r.fault.none]
    assert all(2 <= t <= 5 for t in a) and a[0] != a[1]                  # one draw per row ...
    again = load_campaign(_write(tmp_path / "b", CAMPAIGN.replace("after_step: 3", "at: [2, 5]")))
    assert [r.fault_at for r in again.rows if not r.fault.none] == a     # ... the same every time
    bundles = check_missions(camp, True, scenario_obstacles)             # `swarm fly`'s loader accepts it
    assert f"- fault:\n    at: {a[0]}\n    sysid: 1\n" in bundles[camp.rows[1].id].mission_text


def test_a_failsafe_answered_before_the_fault_echo_counts_from_the_send(tmp_path: Path) -> None:
    """A critical battery lands the vehicle as the PARAM_SET arrives, before the echo that makes the fault's event
    comes back: the failsafe is judged from when the fault was sent (the event says both times)."""
    from ground_station.campaign.analyse import analyse_log, judge
    from ground_station.flightlog import FlightLogWriter
    path = tmp_path / "run.mcap"
    w = FlightLogWriter(path, {"clock": "sim"})
    for t_s, mode in ((15.0, "GUIDED"), (16.5, "GUIDED"), (16.612, "LAND"), (17.0, "LAND")):
        w.add_state(2, int(t_s * 1e9), {"sysid": 2, "mode": mode, "armed": True})
    w.add_event(int(16.629e9), "mission/fault", {"step": 5, "sysid": 2, "param": "SIM_BATT_VOLTAGE", "value": 3.2,
                                                 "applied": True, "sent_sim_time_s": 16.600, "sim_time_s": 16.629})
    w.add_event(int(17.5e9), "mission/result", {"status": "FAILED", "success": False})
    w.close()
    fault = {"param": "SIM_BATT_VOLTAGE", "sysid": 2, "at": 7.0}
    facts = analyse_log(path, fault)
    assert facts["modes"] and facts["modes"][0]["mode"] == "LAND"
    assert facts["fault_time_s"] < facts["modes"][0]["t_s"]              # the send came before the LAND
    passed, why = judge({"mode": "LAND", "within_s": 10}, "FAILED", facts, fault)
    assert passed, why


def test_store_keeps_one_record_per_row_and_lost_is_not_done(tmp_path: Path) -> None:
    store = Store(tmp_path)
    store.add({"id": "a", "outcome": "LOST"})
    store.add({"id": "b", "outcome": "SUCCESS", "passed": True})
    store.add({"id": "a", "outcome": "FAILED", "passed": False}, b"\x89MCAP0\r\n")
    again = Store(tmp_path)
    assert sorted(again.records) == ["a", "b"] and again.duplicates == 1
    assert again.done("a") and again.done("b") and again.records["a"]["log"] == "logs/a.mcap"
    with open(tmp_path / RECORDS, "a") as f:
        f.write('{"id": "c", "outc')                # a line cut short by a killed driver
    assert not Store(tmp_path).done("c")


# ---- a real campaign -----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def campaign_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, subprocess.CompletedProcess]:
    d = tmp_path_factory.mktemp("campaign")
    path = _write(d)
    res = _swarm("campaign", str(path), "--out", str(d / "out"), "--num-cpus", "2")
    return path, d / "out", res


def test_campaign_on_local_ray_accounts_for_every_row(campaign_run: tuple) -> None:
    path, out, res = campaign_run
    assert res.returncode == 1, res.stdout + res.stderr           # one row missed its expectation (on purpose)
    assert "ray: 2 CPUs, 1 node(s); 4 runs" in res.stdout, res.stdout
    camp = load_campaign(path)
    with open(out / "results.csv") as f:
        rows = {r["id"]: r for r in csv.DictReader(f)}
    assert set(rows) == {r.id for r in camp.rows}
    records = [json.loads(line) for line in (out / RECORDS).read_text().splitlines()]
    assert sorted(r["id"] for r in records) == sorted(rows)      # each row run once
    outcomes = {(int(r["seed"]), r["fault"]): (r["outcome"], r["passed"]) for r in rows.values()}
    assert outcomes == {(0, "none"): ("SUCCESS", "True"), (1, "none"): ("SUCCESS", "False"),
                        (0, "drain"): ("SUCCESS", "True"), (1, "drain"): ("SUCCESS", "True")}, outcomes
    for r in rows.values():
        assert float(r["closest_m"]) > 0.5 and float(r["wall_s"]) > 0 and float(r["sim_s"]) > 10
        assert float(r["time_to_goal_s"]) > 10
        assert r["rerun"].endswith(f"--row {r['id']} --serial --keep-logs")
        if r["fault"] == "drain":    # the battery failsafe of the drained vehicle, in its STATUSTEXT and mode
            assert r["failsafes"].startswith("1: Battery low"), r["failsafes"]
            assert "1: GUIDED->RTL" in r["mode_changes"], r["mode_changes"]
            assert float(r["fault_time_s"]) > 2
    assert "2 rows" not in res.stdout and "4 rows: 4 run, 0 already done; passed 3, failed 1, lost 0" in res.stdout


def test_missed_expectation_keeps_its_log_and_only_its_log(campaign_run: tuple) -> None:
    _, out, _ = campaign_run
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    failed = [r for r in rows if r["passed"] == "False"]
    assert [r["expect"] for r in failed] == ["CRASH"]
    assert failed[0]["log"] == f"logs/{failed[0]['id']}.mcap"
    assert sorted(p.name for p in (out / "logs").iterdir()) == [f"{failed[0]['id']}.mcap"]
    from ground_station.flightlog import info
    assert info(out / failed[0]["log"])["mission_result"]["status"] == "SUCCESS"    # a real, complete log


def test_resume_runs_only_the_rows_not_done(campaign_run: tuple, tmp_path: Path) -> None:
    path, out, _ = campaign_run
    res = _swarm("campaign", str(path), "--out", str(out), timeout=120)             # no --resume: refused
    assert res.returncode == 2 and "pass --resume" in res.stderr, res.stderr
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    lines = (copy / RECORDS).read_text().splitlines()
    dropped = json.loads(lines[-1])["id"]
    (copy / RECORDS).write_text("\n".join(lines[:-1]) + "\n")        # as if the driver died before the last row
    camp = load_campaign(path)
    said: list[str] = []
    summary = run_campaign(camp, check_missions(camp, fault_step_available(), scenario_obstacles), copy, serial=True,
                           progress=said.append)
    assert (summary.skipped, summary.ran) == (3, 1), said
    assert said[0] == "resuming: 3 of 4 rows already done, 1 to run" and f"] {dropped} " in said[1], said
    store = Store(copy)
    assert sorted(store.records) == sorted(r.id for r in camp.rows) and store.duplicates == 0


def test_report_renders_in_headless_chromium(campaign_run: tuple, tmp_path: Path) -> None:
    from PIL import Image

    from ground_station.campaign.report import FAIL, PASS
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("no chromium (apt-get install -y chromium; .ci/run installs it)")
    _, out, _ = campaign_run
    html = (out / "report.html").read_text()
    assert "<script" not in html and "http://" not in html.replace('xmlns="http://www.w3.org/2000/svg"', "")
    shot = tmp_path / "report.png"
    res = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                          f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1000,800",
                          f"--screenshot={shot}", (out / "report.html").as_uri()],
                         capture_output=True, text=True, timeout=120)
    assert shot.exists(), res.stderr[-2000:]
    img = Image.open(shot).convert("RGB")
    assert img.size == (1000, 800)
    colors = img.getcolors(maxcolors=1_000_000)
    assert colors is not None and len(colors) > 50                 # text, tables, plots: not a blank page
    counts = {c: n for n, c in colors}

    def rgb(h: str) -> tuple[int, int, int]:
        return int(h[1:3], 16), int(h[3:5], 16), int(h[5:7], 16)
    assert counts.get(rgb(PASS), 0) > 3 * 600 and counts.get(rgb(FAIL), 0) > 600     # cells and bars
    # the matrix, above the plots: 3 passed rows in green, 1 failed in red, each cell some 58 x 32 px less its label
    top = {c: n for n, c in img.crop((0, 0, 1000, MATRIX_BOTTOM_PX)).getcolors(maxcolors=1_000_000)}
    green, red = top.get(rgb(PASS), 0), top.get(rgb(FAIL), 0)
    assert 3 * 1000 < green < 3 * 2500 and 1000 < red < 2500, (green, red)
