"""A user's mistake on our side gets one clear line naming the file, step or vehicle, and exit code 2, never a
traceback: a file that is not a checkpoint, files that are not UTF-8 (mission, WPL, scenario, vehicle model,
.parm), a --param-dir that cannot be written, and mission files whose `goto` positions name vehicles the
step does not fly (refused before anything is sent). And a `hold` step whose vehicle loses its link fails
that vehicle alone, under its own name."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from conftest import REPO
from udp_relay import UdpRelay

from ground_station.mission_file import load_mission_file
from ground_station.missions import MissionFileError
from swarm_cli.main import main as swarm_main

NOT_UTF8 = b"# \xff\xfe not UTF-8\n"


def run_swarm(capsys: pytest.CaptureFixture, *args: str) -> tuple[int, str, str]:
    """`swarm ARGS` in this process; signal handlers (installed by `swarm sim`) restored afterwards."""
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        code = swarm_main(list(args))
    finally:
        for sig, h in handlers.items():
            signal.signal(sig, h)
    out = capsys.readouterr()
    return code, out.out, out.err


def assert_one_line_error(err: str, *needles: str) -> None:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ": error: " in ln]
    assert len(errors) == 1, err
    assert "Traceback" not in err, err
    for needle in needles:
        assert needle in errors[0], (needle, err)


# ---- checkpoints ------------------------------------------------------------------------------------
BAD_CHECKPOINTS: dict[str, Callable[[Path], None]] = {
    "text": lambda p: p.write_text("this is not a checkpoint\n"),
    "random bytes": lambda p: p.write_bytes(bytes(range(256)) * 4),
    "broken zip": lambda p: p.write_bytes(b"PK\x03\x04" + b"\x00" * 60),
    "empty": lambda p: p.write_bytes(b""),
}


@pytest.mark.parametrize("kind", list(BAD_CHECKPOINTS))
def test_train_resume_from_a_file_that_is_not_a_checkpoint(capsys, tmp_path: Path, kind: str) -> None:
    """Used to print torch's UnpicklingError (or KeyError, RuntimeError) traceback."""
    ckpt = tmp_path / "notacheckpoint.pt"
    BAD_CHECKPOINTS[kind](ckpt)
    code, _out, err = run_swarm(capsys, "train", "swap", "--resume", str(ckpt), "--steps", "10", "--quiet",
                                "--out", str(tmp_path / "run"))
    assert code == 2
    assert_one_line_error(err, str(ckpt), "not a readable checkpoint")


def test_train_resume_from_a_missing_file(capsys, tmp_path: Path) -> None:
    ckpt = tmp_path / "nowhere.pt"
    code, _out, err = run_swarm(capsys, "train", "swap", "--resume", str(ckpt), "--steps", "10", "--quiet",
                                "--out", str(tmp_path / "run"))
    assert code == 2
    assert_one_line_error(err, str(ckpt), "checkpoint file not found")


def test_eval_of_a_file_that_is_not_a_checkpoint_is_one_line(capsys, tmp_path: Path) -> None:
    """`swarm eval` already refused it, but with torch's paragraph-long message on several lines."""
    ckpt = tmp_path / "random.pt"
    BAD_CHECKPOINTS["random bytes"](ckpt)
    code, _out, err = run_swarm(capsys, "eval", "swap", "--checkpoint", str(ckpt), "--episodes", "1")
    assert code == 2
    assert_one_line_error(err, str(ckpt), "not a readable checkpoint (UnpicklingError: Weights only load failed.)")


# ---- files that are not UTF-8 ---------------------------------------------------------------------------
def test_mission_file_not_utf8_names_the_file(capsys, tmp_path: Path) -> None:
    mission = tmp_path / "mission.yaml"
    mission.write_bytes(b"name: x\nsteps:\n  - arm: {}\n" + NOT_UTF8)
    with pytest.raises(MissionFileError, match=r"mission\.yaml:4: not UTF-8 text \(byte 0xff\)"):
        load_mission_file(mission)
    code, _out, err = run_swarm(capsys, "fly", str(mission), "--log", str(tmp_path / "x.mcap"))
    assert code == 2
    assert_one_line_error(err, f"{mission}:4: not UTF-8")
    assert not (tmp_path / "x.mcap").exists()


def test_wpl_file_not_utf8_names_both_files(tmp_path: Path) -> None:
    wpl = tmp_path / "route.waypoints"
    wpl.write_bytes(b"QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47.3977420\t8.5455940\t488.0\t1\n" + NOT_UTF8)
    mission = tmp_path / "mission.yaml"
    mission.write_text("steps:\n  - arm: {}\n  - auto_mission: {file: route.waypoints}\n")
    with pytest.raises(MissionFileError) as info:
        load_mission_file(mission)
    text = str(info.value)
    assert text.startswith(f"{mission}: step 2 (auto_mission, line 3): file: {wpl}:3: not UTF-8 text")
    assert "\n" not in text


@pytest.mark.parametrize("option", ["--scenario", "--frame", "--params"])
def test_sim_data_file_not_utf8_names_the_file(capsys, tmp_path: Path, option: str) -> None:
    """Scenario and vehicle-model YAML and the .parm file: used to print only "'utf-8' codec can't decode..."."""
    path = tmp_path / ("bad.parm" if option == "--params" else "bad.yaml")
    path.write_bytes(b"# a comment\n" + NOT_UTF8)
    code, out, err = run_swarm(capsys, "sim", option, str(path), "--udp-base", "0", "--tcp-base", "0",
                               "--param-dir", "", "--duration", "0.1")
    assert code == 2
    where = f"{path}:2: not UTF-8 text" if option == "--params" else f"{path}: <file>: not UTF-8 text (line 2,"
    assert_one_line_error(err, where, "byte 0xff")
    assert "sysid" not in out                       # refused before any vehicle was served


@pytest.mark.parametrize(("body", "where"), [
    ("steps: [arm\n", "line 2, column 1: expected ',' or ']'"),
    ("a: 1\n b: 2\n", "line 2, column 3: mapping values are not allowed here"),
])
def test_bad_yaml_error_is_one_line_with_its_position(capsys, tmp_path: Path, body: str, where: str) -> None:
    mission = tmp_path / "mission.yaml"
    mission.write_text(body)
    code, _out, err = run_swarm(capsys, "fly", str(mission), "--log", str(tmp_path / "x.mcap"))
    assert code == 2
    assert_one_line_error(err, str(mission), "not valid YAML", where)
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(body)
    code, _out, err = run_swarm(capsys, "sim", "--scenario", str(scenario), "--udp-base", "0", "--tcp-base",
                                "0", "--param-dir", "", "--duration", "0.1")
    assert code == 2
    assert_one_line_error(err, str(scenario), "not valid YAML", where)


# ---- --param-dir at start-up -----------------------------------------------------------------------------
def test_param_dir_under_a_regular_file_is_refused_at_start(capsys, tmp_path: Path) -> None:
    """Used to start, then end with `[Errno 20] Not a directory` at the first save (or at shutdown)."""
    (tmp_path / "state").write_text("a file, not a directory\n")
    pdir = tmp_path / "state" / "params"
    code, out, err = run_swarm(capsys, "sim", "--param-dir", str(pdir), "--udp-base", "0", "--tcp-base",
                               "0", "--duration", "0.1")
    assert code == 2
    assert_one_line_error(err, f"parameter directory {pdir}: cannot write there: Not a directory")
    assert "sysid" not in out                       # the sim never started


def test_param_dir_on_a_full_disk_is_refused_at_start(tmp_path: Path) -> None:
    """RLIMIT_FSIZE 0 (no file may grow: EFBIG, as a full disk refuses writes) in a `swarm sim` subprocess."""
    pdir = tmp_path / "params"
    cmd = [sys.executable, "-m", "swarm_cli.main", "sim", "--param-dir", str(pdir), "--udp-base", "0",
           "--tcp-base", "0", "--duration", "0.5"]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120,
                          preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (0, 0)),
                          env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"})
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert_one_line_error(proc.stderr, f"parameter directory {pdir}: cannot write there: File too large")
    assert "sysid" not in proc.stdout
    assert list(pdir.iterdir()) == []               # the probe file is removed


# ---- goto positions for vehicles the step does not fly ------------------------------------------------------
@pytest.mark.parametrize(("step", "message"), [
    ("goto: {positions: {1: [0, 0, 1], 9: [1, 0, 1]}}",
     r"step 2 \(goto, line 5\): positions: sysid 9 is not one of the mission's \[1, 2\]"),
    ("goto: {positions: {1: [0, 0, 1], 2: [1, 0, 1]}, vehicles: [1]}",
     r"step 2 \(goto, line 5\): positions: sysid 2 is not one of the step's vehicles \[1\]"),
    ("goto: {positions: {1: [0, 0, 1]}, vehicles: [1, 2]}",
     r"step 2 \(goto, line 5\): positions: no position for vehicles \[2\]"),
    ("goto: {positions: {one: [0, 0, 1]}}",
     r"step 2 \(goto, line 5\): positions: key 'one' is not a sysid \(1\.\.255\)"),
])
def test_goto_positions_for_vehicles_not_flown_are_refused(capsys, tmp_path: Path, step: str, message: str) -> None:
    """A position for sysid 9 in a mission of vehicles 1 and 2 did nothing, and the mission reported SUCCESS."""
    mission = tmp_path / "mission.yaml"
    mission.write_text(f"vehicles: 2\nsteps:\n  - takeoff: {{alt: 1}}\n\n  - {step}\n")
    with pytest.raises(MissionFileError, match=message):
        load_mission_file(mission)
    code, _out, err = run_swarm(capsys, "fly", str(mission), "--log", str(tmp_path / "x.mcap"))
    assert code == 2
    assert_one_line_error(err, str(mission), "step 2 (goto, line 5)")
    assert not (tmp_path / "x.mcap").exists()       # refused before anything was sent


# ---- a hold step that loses a vehicle ------------------------------------------------------------------
def test_failed_hold_blames_only_the_vehicle_that_failed(sim_process, tmp_path: Path) -> None:
    """Vehicle 2's radio dies during a 2-vehicle hold: only vehicle 2 fails, under its own name (the failure
    of one vehicle used to be recorded for every vehicle of the step); vehicle 1 holds on and lands."""
    from ground_station.mission_runner import MissionRunner
    from ground_station.station import GroundStation

    sim = sim_process(2, speedup=4)
    relay = UdpRelay(("127.0.0.1", sim.ports[1]["udp"]))      # vehicle 2 reaches us only through the relay
    mission = tmp_path / "mission.yaml"
    mission.write_text(f"""
name: hold-loss
urls: {{1: "{sim.udp(0)}", 2: "{relay.url}"}}
on_failure: land_that_one
steps:
  - wait_ready: {{}}
  - arm: {{}}
  - takeoff: {{alt: 1.0}}
  - hold: {{seconds: 20}}
  - land: {{}}
""")
    m = load_mission_file(mission)
    try:
        with GroundStation(m.urls, tmp_path / "hold.mcap") as gs:
            runner = MissionRunner(gs, m)
            hold = runner.swarm_handlers["hold"]

            def hold_then_cut(step, r):
                relay.cut.set()
                return hold(step, r)
            runner.swarm_handlers["hold"] = hold_then_cut
            result = runner.run()
            assert not result.success
            assert list(result.failed) == [2], result.failed
            assert result.failed[2].startswith("step 4 (hold, line 9): vehicle 2 at "), result.failed[2]
            assert "vehicle 1" not in result.failed[2]
            assert result.steps_done == len(m.steps)             # vehicle 1 held on and landed
            assert not gs.vehicles[0].state.armed
    finally:
        relay.close()
