"""The layer rules of docs/architecture.md, checked on what each layer's import really loads, and the type
checker over the layers it covers."""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = ("frames", "sitl", "autopilot", "sitl_runner", "rl_agents", "ground_station", "swarm_cli", "swarm_testing")
HEAVY = ("pybullet", "torch")

# module -> packages (ours or heavy) it may load; anything else of OURS + HEAVY is a layer violation
ALLOWED = {
    "frames": {"frames"},
    "sitl.world": {"sitl", "frames", "pybullet"},
    "autopilot.flight_controller": {"autopilot", "frames"},
    "autopilot.mavlink.endpoint": {"autopilot", "frames"},
    "sitl_runner.server": {"sitl_runner", "sitl", "autopilot", "frames", "pybullet"},
    "sitl_runner.live_feed": {"sitl_runner", "frames"},          # the sim's live view: no ground_station
    "ground_station.flightlog.foxglove_live": {"ground_station"},
    "ground_station.station": {"ground_station", "frames"},
    "ground_station.mission_runner": {"ground_station", "frames"},
    # loaded by every pytest run once the package is installed (its pytest11 entry point): nothing heavy
    "swarm_testing.pytest_plugin": {"swarm_testing"},
    "swarm_testing.sim": {"swarm_testing", "sitl_runner", "sitl", "autopilot", "ground_station", "frames",
                          "pybullet"},
}


def _static_imports(package: str) -> set[str]:
    """Our other packages that any module of `package` imports, read from the source (every import statement,
    at the top or inside a function: a late import hides a layer crossing from `sys.modules`, not from this)."""
    found: set[str] = set()
    for path in (ROOT / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            found |= {n.split(".")[0] for n in names} & set(OURS)
    return found - {package}


def _architecture_table() -> dict[str, set[str]]:
    """docs/architecture.md's "Packages and who imports whom": package -> our packages its imports cell names (in
    backticks; "everything" for all)."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    table = text.split("## Packages and who imports whom", 1)[1].split("\n## ", 1)[0]
    out: dict[str, set[str]] = {}
    for line in table.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and re.fullmatch(r"`\w+`", cells[0]):
            names = set(re.findall(r"`(\w+)`", cells[2])) & set(OURS)
            out[cells[0].strip("`")] = set(OURS) if cells[2] == "everything" else names
    return out


def test_architecture_table_is_the_import_graph() -> None:
    """Every package's imports of our others, read statically, are exactly what docs/architecture.md's table
    says (so the table is true, and a new crossing is either in it or a failure here)."""
    table = _architecture_table()
    assert sorted(table) == sorted(OURS), sorted(table)
    for package in OURS:
        real = _static_imports(package)
        if table[package] == set(OURS):               # "everything" (swarm_cli)
            continue
        assert real == table[package], (f"{package} imports {sorted(real)}; docs/architecture.md says "
                                        f"{sorted(table[package])}")


def _loaded(code: str) -> set[str]:
    probe = f"{code}\nimport json, sys\nprint(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}})))"
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120,
                         check=True).stdout
    return set(json.loads(out.strip().splitlines()[-1])) & set(OURS + HEAVY)


@pytest.mark.parametrize("module", sorted(ALLOWED))
def test_layer_imports(module: str) -> None:
    loaded = _loaded(f"import {module}")
    assert loaded <= ALLOWED[module], f"{module} loads {sorted(loaded - ALLOWED[module])}"


def test_swarm_sim_never_imports_torch(tmp_path: Path) -> None:
    code = ("from swarm_cli.main import main\n"
            "assert main(['sim', '--vehicles', '1', '--duration', '1', '--speedup', '0', '--param-dir', '',"
            " '--udp-base', '0', '--tcp-base', '0']) == 0")
    loaded = _loaded(code)
    assert "torch" not in loaded and "rl_agents" not in loaded and "ground_station" not in loaded, loaded


def test_type_checker_passes_on_the_typed_layers() -> None:
    """mypy over every package (configured in pyproject.toml's [tool.mypy])."""
    res = subprocess.run([sys.executable, "-m", "mypy"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]
