"""Vehicle-model and scenario files: shipped ones load; every bad one is refused with file, field and reason."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from sitl.scenario import available_scenarios, load_scenario
from sitl.validation import ConfigError
from sitl.vehicle_model import MODELS_DIR, available_models, load_vehicle_model


def model_data(name: str = "crazyflie2x") -> dict[str, Any]:
    data = yaml.safe_load((MODELS_DIR / f"{name}.yaml").read_text())
    data["urdf"] = str(MODELS_DIR / data["urdf"])     # absolute, so the copy can live in tmp_path
    return data


def write(tmp_path: Path, data: Any, name: str = "file.yaml") -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


def expect_error(loader, path: Path, field: str, reason_part: str) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        loader(path)
    err = info.value
    assert err.path == str(path)
    assert err.field == field
    assert reason_part in err.reason
    assert str(path) in str(err) and field in str(err)    # the message names both
    return err


# ---- shipped files ----------------------------------------------------------------------------
def test_shipped_models_and_scenarios_load() -> None:
    assert {"crazyflie2x", "quad_x500"} <= set(available_models())
    cf = load_vehicle_model("crazyflie2x")
    assert cf.mass_kg == 0.027
    assert cf.hover_rpm == pytest.approx(14_470, rel=0.01)       # Foerster 2015
    assert cf.max_thrust_n / cf.weight_n == pytest.approx(2.25, rel=0.01)
    x500 = load_vehicle_model("quad_x500")
    assert x500.max_thrust_n > x500.weight_n
    assert {"empty", "room", "obstacle_course"} <= set(available_scenarios())
    for name in available_scenarios():
        s = load_scenario(name)
        assert s.name and s.source.endswith(f"{name}.yaml")
    room = load_scenario("room")
    assert len(room.obstacles) == 9 and room.sensor_preset == "realistic"


def test_unknown_shipped_names() -> None:
    with pytest.raises(ConfigError, match="no such vehicle model"):
        load_vehicle_model("concorde")
    with pytest.raises(ConfigError, match="no such scenario"):
        load_scenario("moon")


# ---- vehicle models ---------------------------------------------------------------------------
def _without(data: dict, key: str) -> dict:
    return {k: v for k, v in data.items() if k != key}


MODEL_CASES = [
    ("missing field", lambda d: _without(d, "mass_kg"), "mass_kg", "required field is missing"),
    ("wrong type", lambda d: {**d, "mass_kg": "heavy"}, "mass_kg", "must be a number"),
    ("bool is not a number", lambda d: {**d, "kf_n_per_rpm2": True}, "kf_n_per_rpm2", "must be a number"),
    ("negative mass", lambda d: {**d, "mass_kg": -0.027}, "mass_kg", "must be > 0"),
    ("unknown field", lambda d: {**d, "colour": "red"}, "colour", "unknown field"),
    ("inertia wrong length", lambda d: {**d, "inertia_kg_m2": [1e-5, 1e-5]}, "inertia_kg_m2", "list of 3"),
    ("inertia non-positive", lambda d: {**d, "inertia_kg_m2": [1e-5, 0.0, 1e-5]}, "inertia_kg_m2", "> 0"),
    ("missing URDF", lambda d: {**d, "urdf": "/nonexistent/cf.urdf"}, "urdf", "URDF file not found"),
    ("battery sub-field", lambda d: {**d, "battery": {"cells": 1, "capacity_mah": 250}},
     "battery.hover_current_a", "required field is missing"),
    ("battery not a mapping", lambda d: {**d, "battery": 3}, "battery", "must be a mapping"),
    ("motor lag out of range", lambda d: {**d, "motor_time_constant_s": 2.0}, "motor_time_constant_s", "<= 1"),
    ("too weak to fly", lambda d: {**d, "max_rpm": 9000}, "max_rpm", "does not exceed the weight"),
    ("bad autopilot default", lambda d: {**d, "autopilot_defaults": {"WPNAV_SPEED": "fast"}},
     "autopilot_defaults.WPNAV_SPEED", "finite number"),
    ("infinite value", lambda d: {**d, "drag_coeff_xy": float("inf")}, "drag_coeff_xy", "finite"),
]


@pytest.mark.parametrize(("case", "edit", "field", "reason"), MODEL_CASES, ids=[c[0] for c in MODEL_CASES])
def test_bad_model_files(tmp_path: Path, case: str, edit, field: str, reason: str) -> None:
    path = write(tmp_path, edit(model_data()))
    expect_error(load_vehicle_model, path, field, reason)


def test_model_file_level_errors(tmp_path: Path) -> None:
    expect_error(load_vehicle_model, write(tmp_path, "name: [unclosed\nmass_kg: 1\n"), "<file>", "not valid YAML")
    expect_error(load_vehicle_model, write(tmp_path, "- just\n- a list\n", "list.yaml"), "<file>", "mapping")
    expect_error(load_vehicle_model, tmp_path / "absent.yaml", "<file>", "file not found")


def test_good_model_copy_loads(tmp_path: Path) -> None:
    data = model_data()
    data["mass_kg"] = 0.030
    model = load_vehicle_model(write(tmp_path, data))
    assert model.mass_kg == 0.030 and model.autopilot_defaults["WPNAV_SPEED"] == 100.0


# ---- scenarios --------------------------------------------------------------------------------
BASE_SCENARIO = {"name": "t", "arena": {"min": [-5, -5, 0], "max": [5, 5, 3]},
                 "obstacles": [{"type": "box", "pos": [1, 1, 1], "size": [1, 1, 2]}],
                 "start": {"poses": [[0, 0, 0, 90]]}, "wind": {"steady_m_s": [1, 0, 0]}, "sensor_preset": "ideal"}

SCENARIO_CASES = [
    ("bad obstacle type", lambda d: {**d, "obstacles": [{"type": "cone", "pos": [0, 0, 0]}]},
     "obstacles[0].type", "must be one of box, cylinder, sphere"),
    ("obstacle unknown field", lambda d: {**d, "obstacles": [{"type": "sphere", "pos": [0, 0, 1], "radius": 1,
                                                              "colour": "red"}]}, "obstacles[0].colour", "unknown"),
    ("obstacle missing pos", lambda d: {**d, "obstacles": [{"type": "box", "size": [1, 1, 1]}]},
     "obstacles[0].pos", "required field is missing"),
    ("box negative size", lambda d: {**d, "obstacles": [{"type": "box", "pos": [0, 0, 0], "size": [1, -1, 1]}]},
     "obstacles[0].size", "> 0"),
    ("cylinder zero radius", lambda d: {**d, "obstacles": [{"type": "cylinder", "pos": [0, 0, 0], "radius": 0,
                                                            "height": 1}]}, "obstacles[0].radius", "> 0"),
    ("obstacles not a list", lambda d: {**d, "obstacles": {"type": "box"}}, "obstacles", "must be a list"),
    ("arena min >= max", lambda d: {**d, "arena": {"min": [-5, -5, 3], "max": [5, 5, 3]}}, "arena.max",
     "must exceed arena.min"),
    ("arena wrong length", lambda d: {**d, "arena": {"min": [-5, -5], "max": [5, 5, 3]}}, "arena.min", "list of 3"),
    ("bad sensor preset", lambda d: {**d, "sensor_preset": "perfect"}, "sensor_preset", "must be one of"),
    ("unknown top-level field", lambda d: {**d, "gravity": 9.8}, "gravity", "unknown field"),
    ("start pose wrong length", lambda d: {**d, "start": {"poses": [[0, 0, 0]]}}, "start.poses[0].pose", "list of 4"),
    ("negative gusts", lambda d: {**d, "wind": {"gust_std_m_s": -1}}, "wind.gust_std_m_s", ">= 0"),
    ("wind unknown field", lambda d: {**d, "wind": {"speed": 3}}, "wind.speed", "unknown field"),
    ("home latitude out of range", lambda d: {**d, "home": {"lat": 91}}, "home.lat", "<= 90"),
    ("wrong type", lambda d: {**d, "start": {"spacing_m": "wide"}}, "start.spacing_m", "must be a number"),
]


@pytest.mark.parametrize(("case", "edit", "field", "reason"), SCENARIO_CASES, ids=[c[0] for c in SCENARIO_CASES])
def test_bad_scenario_files(tmp_path: Path, case: str, edit, field: str, reason: str) -> None:
    expect_error(load_scenario, write(tmp_path, edit(dict(BASE_SCENARIO))), field, reason)


def test_scenario_file_level_errors(tmp_path: Path) -> None:
    expect_error(load_scenario, write(tmp_path, "obstacles: [\n"), "<file>", "not valid YAML")
    expect_error(load_scenario, write(tmp_path, "42\n", "num.yaml"), "<file>", "mapping")
    expect_error(load_scenario, tmp_path / "absent.yaml", "<file>", "file not found")


def test_good_scenario_loads_with_values(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, BASE_SCENARIO))
    assert s.arena_min_m == (-5.0, -5.0, 0.0) and s.arena_max_m == (5.0, 5.0, 3.0)
    assert s.obstacles[0].kind == "box" and s.obstacles[0].size_m == (1.0, 1.0, 2.0)
    assert s.start_pose(0, 2)[3] == pytest.approx(1.5707963, abs=1e-6)      # yaw given in degrees
    assert s.start_pose(1, 2) == (0.5, 0.0, 0.0, 0.0)                       # grid for unlisted vehicles
    assert s.wind.steady_m_s == (1.0, 0.0, 0.0)
