"""Parameter table: validation with reasons, aliases, .parm save/load, and gains following parameter changes."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from autopilot.control import G_VELXY_P, gains_from_params
from autopilot.params import PARAM_DEFS, ParamError, ParamTable
from sitl.vehicle_model import load_vehicle_model
from sitl_runner.swarm import SimSwarm, default_params


@pytest.mark.parametrize(("name", "value", "reason"), [
    ("NOT_A_PARAM", 1.0, "unknown parameter"),
    ("ATC_RAT_RLL_P", float("nan"), "not finite"),
    ("ATC_RAT_RLL_P", float("inf"), "not finite"),
    ("ATC_RAT_RLL_P", "abc", "not a number"),
    ("ATC_RAT_RLL_P", None, "not a number"),
    ("ATC_RAT_RLL_P", 501.0, "out of range 0..500"),
    ("GUID_TIMEOUT", 0.0, "out of range"),
    ("WPNAV_SPEED", -1.0, "out of range"),
    ("FRAME_CLASS", 2, "read-only"),
    ("STAT_FLTTIME", 10, "read-only"),
])
def test_bad_values_refused_with_reason(name: str, value, reason: str) -> None:
    t = ParamTable()
    before = dict(t.values)
    with pytest.raises(ParamError) as info:
        t.set(name, value)
    assert reason in str(info.value)
    assert name.upper() in str(info.value)
    assert t.values == before and t.version == 0           # nothing changed


def test_set_get_aliases_integers_version() -> None:
    t = ParamTable()
    assert t["WPNAV_SPEED"] == 500.0
    assert t.set("wpnav_speed", 250) == 250.0              # names are case-insensitive
    assert t.get("WPNAV_SPEED") == 250.0 and t.version == 1
    t.set("WPNAV_SPEED", 250)
    assert t.version == 1                                   # unchanged value: no new version
    t.set("SYSID_THISMAV", 7)
    assert t["MAV_SYSID"] == 7.0 and t["SYSID_THISMAV"] == 7.0
    assert t.set("DISARM_DELAY", 4.6) == 5.0                # integer parameters round
    assert t.set("FRAME_CLASS", 2, force=True) == 2.0       # force writes read-only ones
    assert t.definition("sysid_mygcs").name == "MAV_GCS_SYSID"
    assert len(t.names()) == len(PARAM_DEFS) == len(set(t.names()))
    for d in PARAM_DEFS:
        assert d.lo <= d.default <= d.hi, d.name


def test_overrides_and_model_defaults() -> None:
    with pytest.raises(ParamError, match="unknown parameter"):
        ParamTable({"NO_SUCH": 1})
    cf = default_params(load_vehicle_model("crazyflie2x"), sysid=3)
    assert cf["WPNAV_ACCEL"] == 200.0 and cf["MAV_SYSID"] == 3.0
    x500 = default_params(load_vehicle_model("quad_x500"), sysid=1)
    assert x500["WPNAV_ACCEL"] == ParamTable()["WPNAV_ACCEL"]


def test_save_load_round_trip(tmp_path: Path) -> None:
    a = ParamTable()
    a.set("ATC_RAT_RLL_P", 12.345678)
    a.set("GUID_TIMEOUT", 1.25)
    a.set("FENCE_ENABLE", 1)
    a.set("STAT_FLTTIME", 1234, force=True)
    path = tmp_path / "vehicle.parm"
    a.save(path)
    text = path.read_text()
    assert "ATC_RAT_RLL_P,12.345678\n" in text
    b = ParamTable()
    assert b.load(path) == len(PARAM_DEFS)
    assert b.values == a.values
    # save -> load -> save is a fixed point
    path2 = tmp_path / "again.parm"
    b.save(path2)
    assert path2.read_text() == text


def test_load_accepts_comments_spaces_and_aliases(tmp_path: Path) -> None:
    path = tmp_path / "x.parm"
    path.write_text("# MAVProxy style\n\nWPNAV_SPEED 300   # cm/s\nSYSID_THISMAV,4\n  GUID_TIMEOUT , 2.5\n")
    t = ParamTable()
    assert t.load(path) == 3
    assert (t["WPNAV_SPEED"], t["MAV_SYSID"], t["GUID_TIMEOUT"]) == (300.0, 4.0, 2.5)


@pytest.mark.parametrize(("content", "reason"), [
    ("WPNAV_SPEED,300\nJUST_A_NAME\n", ":2: expected 'NAME,VALUE'"),
    ("WPNAV_SPEED,300,7\n", ":1: expected 'NAME,VALUE'"),
    ("WPNAV_SPEED,300\nNO_SUCH_PARAM,1\n", "entry 2: NO_SUCH_PARAM: unknown parameter"),
    ("WPNAV_SPEED,fast\n", "entry 1: WPNAV_SPEED: value 'fast' is not a number"),
    ("WPNAV_SPEED,nan\n", "not finite"),
    ("WPNAV_SPEED,300\nATC_RAT_RLL_P,9999\n", "ATC_RAT_RLL_P: 9999 out of range"),
])
def test_bad_parm_files_refused_all_or_nothing(tmp_path: Path, content: str, reason: str) -> None:
    path = tmp_path / "bad.parm"
    path.write_text(content)
    t = ParamTable()
    with pytest.raises(ParamError) as info:
        t.load(path)
    assert reason in str(info.value)
    assert str(path) in str(info.value)
    assert t["WPNAV_SPEED"] == 500.0 and t.version == 0     # the good first line was not applied either


def test_missing_parm_file(tmp_path: Path) -> None:
    with pytest.raises(ParamError, match="file not found"):
        ParamTable().load(tmp_path / "nope.parm")


def test_gains_follow_params_in_flight_controller() -> None:
    t = ParamTable()
    g = gains_from_params(t)
    assert g[G_VELXY_P] == t["PSC_VELXY_P"]
    assert all(math.isfinite(x) for x in g)
    with SimSwarm(1) as s:
        s.params[0].set("PSC_VELXY_P", 4.5)
        s.run_for(0.1)                       # the next mode tick refreshes the gain row
        assert s.fc.gains[0, G_VELXY_P] == 4.5
