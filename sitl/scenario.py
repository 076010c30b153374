"""Scenarios: arena, home location, obstacles, start poses, wind and sensor preset, from YAML."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from frames.safe_input import short_repr
from sitl.validation import ConfigError, Fields, load_yaml_mapping

SCENARIOS_DIR = Path(__file__).parent / "scenarios"
SENSOR_PRESETS = ("ideal", "realistic")


@dataclass(frozen=True)
class Obstacle:
    """A static obstacle in ENU. `pos_m` is the centre; box `size_m` is full extents."""

    kind: str  # box | cylinder | sphere
    pos_m: tuple[float, float, float]
    size_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius_m: float = 0.0
    height_m: float = 0.0

    def as_dict(self) -> dict:
        if self.kind == "box":
            return {"type": "box", "pos": list(self.pos_m), "size": list(self.size_m)}
        if self.kind == "cylinder":
            return {"type": "cylinder", "pos": list(self.pos_m), "radius": self.radius_m, "height": self.height_m}
        return {"type": "sphere", "pos": list(self.pos_m), "radius": self.radius_m}


@dataclass(frozen=True)
class Wind:
    steady_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    gust_tau_s: float = 2.0


@dataclass(frozen=True)
class Home:
    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0


@dataclass(frozen=True)
class Scenario:
    name: str
    arena_min_m: tuple[float, float, float] = (-10.0, -10.0, 0.0)
    arena_max_m: tuple[float, float, float] = (10.0, 10.0, 10.0)
    home: Home = field(default_factory=Home)
    obstacles: tuple[Obstacle, ...] = ()
    start_poses: tuple[tuple[float, float, float, float], ...] = ()  # x, y, z, yaw_rad
    start_spacing_m: float = 1.0
    wind: Wind = field(default_factory=Wind)
    sensor_preset: str = "ideal"
    source: str = "<built-in>"

    def start_pose(self, index: int, n_vehicles: int) -> tuple[float, float, float, float]:
        """Explicit pose if the file lists one, else a centred grid with `start_spacing_m`."""
        if index < len(self.start_poses):
            return self.start_poses[index]
        cols = math.ceil(math.sqrt(n_vehicles))
        row, col = divmod(index, cols)
        rows = math.ceil(n_vehicles / cols)
        s = self.start_spacing_m
        return ((col - (cols - 1) / 2) * s, (row - (rows - 1) / 2) * s, 0.0, 0.0)


SCENARIO_FIELDS = {"name", "arena", "home", "obstacles", "start", "wind", "sensor_preset"}


def available_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIOS_DIR.glob("*.yaml"))


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    candidate = Path(name_or_path)
    if candidate.suffix in (".yaml", ".yml"):
        return candidate
    shipped = SCENARIOS_DIR / f"{name_or_path}.yaml"
    if not shipped.is_file():
        raise ConfigError(str(name_or_path), "scenario",
                          f"no such scenario; shipped: {', '.join(available_scenarios())}")
    return shipped


def _obstacle(f: Fields) -> Obstacle:
    kind = f.string("type", choices=("box", "cylinder", "sphere"))
    pos = tuple(f.vector("pos", 3))
    if kind == "box":
        f.reject_unknown({"type", "pos", "size"})
        size = f.vector("size", 3)
        if min(size) <= 0:
            raise f.fail("size", f"every extent must be > 0, got {size}")
        return Obstacle("box", pos, size_m=tuple(size))  # type: ignore[arg-type]
    if kind == "cylinder":
        f.reject_unknown({"type", "pos", "radius", "height"})
        return Obstacle("cylinder", pos, radius_m=f.number("radius", positive=True),  # type: ignore[arg-type]
                        height_m=f.number("height", positive=True))
    f.reject_unknown({"type", "pos", "radius"})
    return Obstacle("sphere", pos, radius_m=f.number("radius", positive=True))  # type: ignore[arg-type]


def load_scenario(name_or_path: str | Path = "empty") -> Scenario:
    """Load and validate a scenario; a bad file raises ConfigError naming file, field and reason."""
    path = resolve_scenario_path(name_or_path)
    f = Fields(path, load_yaml_mapping(path))
    f.reject_unknown(SCENARIO_FIELDS)
    arena = f.mapping("arena")
    arena.reject_unknown({"min", "max"})
    lo, hi = arena.vector("min", 3, [-10.0, -10.0, 0.0]), arena.vector("max", 3, [10.0, 10.0, 10.0])
    for axis in range(3):
        if hi[axis] <= lo[axis]:
            raise arena.fail("max", f"must exceed arena.min on every axis, got min {lo} max {hi}")
    home_f = f.mapping("home")
    home_f.reject_unknown({"lat", "lon", "alt_m"})
    home = Home(home_f.number("lat", 47.397742, -90, 90), home_f.number("lon", 8.545594, -180, 180),
                home_f.number("alt_m", 488.0, -500, 9000))
    obstacles = tuple(_obstacle(o) for o in f.items("obstacles"))
    start = f.mapping("start")
    start.reject_unknown({"poses", "spacing_m"})
    poses = []
    raw_poses = start.data.get("poses") or []
    if not isinstance(raw_poses, list):
        raise start.fail("poses", f"must be a list of [x, y, z, yaw_deg], got {short_repr(raw_poses)}")
    for i, pose in enumerate(raw_poses):
        entry = Fields(path, {"pose": pose}, f"start.poses[{i}].")
        x, y, z, yaw_deg = entry.vector("pose", 4)
        poses.append((x, y, z, math.radians(yaw_deg)))
    wind_f = f.mapping("wind")
    wind_f.reject_unknown({"steady_m_s", "gust_std_m_s", "gust_tau_s"})
    wind = Wind(tuple(wind_f.vector("steady_m_s", 3, [0.0, 0.0, 0.0])),  # type: ignore[arg-type]
                wind_f.number("gust_std_m_s", 0.0, lo=0.0, hi=30.0), wind_f.number("gust_tau_s", 2.0, positive=True))
    return Scenario(
        name=f.string("name", path.stem), arena_min_m=tuple(lo), arena_max_m=tuple(hi),  # type: ignore[arg-type]
        home=home, obstacles=obstacles, start_poses=tuple(poses),
        start_spacing_m=start.number("spacing_m", 1.0, positive=True), wind=wind,
        sensor_preset=f.string("sensor_preset", "ideal", choices=SENSOR_PRESETS), source=str(path),
    )
