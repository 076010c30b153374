"""Vehicle models: physical constants of a quadrotor, read from a YAML data file and validated."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from frames.safe_input import short_repr
from sitl.validation import ConfigError, Fields, load_yaml_mapping

MODELS_DIR = Path(__file__).parent / "models"
URDF_MAX_BYTES = 4 << 20        # a quadrotor's URDF is a few KB (meshes are separate files)
GRAVITY_M_S2 = 9.80665

# X layout, rotor i at 45 + 90 i degrees (front-left first, counter-clockwise seen from above in FLU):
# front-left (+x,+y) CW, back-left (-x,+y) CCW, back-right (-x,-y) CW, front-right (+x,-y) CCW.
ROTOR_ANGLES_RAD = np.radians([45.0, 135.0, 225.0, 315.0])
# Spin sign: +1 = counter-clockwise seen from above; reaction torque on the body is -spin * km w^2.
ROTOR_SPIN = np.array([-1.0, 1.0, -1.0, 1.0])


@dataclass(frozen=True)
class BatterySpec:
    cells: int
    capacity_mah: float
    hover_current_a: float


@dataclass(frozen=True)
class VehicleModel:
    """Physical constants of one airframe. Rotor speeds are in rpm unless a name says rad/s."""

    name: str
    urdf_path: Path
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    arm_length_m: float
    prop_radius_m: float
    kf_n_per_rpm2: float
    km_nm_per_rpm2: float
    max_rpm: float
    motor_time_constant_s: float
    drag_coeff_xy: float
    drag_coeff_z: float
    ground_effect_coeff: float
    ground_effect_clip_m: float
    downwash_coeffs: tuple[float, float, float]
    collision_radius_m: float
    crash_speed_m_s: float
    rangefinder_max_m: float
    battery: BatterySpec
    autopilot_defaults: dict[str, float] = field(default_factory=dict)

    @property
    def weight_n(self) -> float:
        return self.mass_kg * GRAVITY_M_S2

    @property
    def hover_rpm(self) -> float:
        return math.sqrt(self.weight_n / (4.0 * self.kf_n_per_rpm2))

    @property
    def max_thrust_n(self) -> float:
        return 4.0 * self.kf_n_per_rpm2 * self.max_rpm**2

    @property
    def rotor_positions_m(self) -> np.ndarray:
        """(4, 3) rotor hub positions in the body frame (FLU)."""
        a = self.arm_length_m
        return np.stack([a * np.cos(ROTOR_ANGLES_RAD), a * np.sin(ROTOR_ANGLES_RAD), np.zeros(4)], axis=1)

    def scaled(self, mass_scale: float = 1.0, kf_scale: float = 1.0, km_scale: float = 1.0) -> VehicleModel:
        """A copy with mass/inertia and motor constants scaled (domain randomisation)."""
        inertia = tuple(i * mass_scale for i in self.inertia_kg_m2)
        return replace(self, mass_kg=self.mass_kg * mass_scale, inertia_kg_m2=inertia,  # type: ignore[arg-type]
                       kf_n_per_rpm2=self.kf_n_per_rpm2 * kf_scale, km_nm_per_rpm2=self.km_nm_per_rpm2 * km_scale)


MODEL_FIELDS = {
    "name", "urdf", "mass_kg", "inertia_kg_m2", "arm_length_m", "prop_radius_m", "kf_n_per_rpm2",
    "km_nm_per_rpm2", "max_rpm", "motor_time_constant_s", "drag_coeff_xy", "drag_coeff_z",
    "ground_effect_coeff", "ground_effect_clip_m", "downwash_coeffs", "collision_radius_m",
    "crash_speed_m_s", "rangefinder_max_m", "battery", "autopilot_defaults",
}


def available_models() -> list[str]:
    return sorted(p.stem for p in MODELS_DIR.glob("*.yaml"))


def resolve_model_path(name_or_path: str | Path) -> Path:
    """A shipped model name (e.g. 'crazyflie2x') or a path to a model YAML file."""
    candidate = Path(name_or_path)
    if candidate.suffix in (".yaml", ".yml"):
        return candidate
    shipped = MODELS_DIR / f"{name_or_path}.yaml"
    if not shipped.is_file():
        shipped_names = ", ".join(available_models())
        raise ConfigError(str(name_or_path), "model", f"no such vehicle model; shipped: {shipped_names}")
    return shipped


def _is_number(text: str | None) -> bool:
    try:
        return text is not None and math.isfinite(float(text))
    except ValueError:
        return False


def urdf_problem(urdf: Path) -> str | None:
    """Why PyBullet would refuse this URDF file (its own error only says "Cannot load URDF file."), or None:
    not well-formed XML, a DTD or entities (refused: a quadrotor's URDF needs none), no `<robot>` root, no named
    `<link>`, an `<inertial>` without a numeric `<mass value=...>`."""
    size = urdf.stat().st_size
    if size > URDF_MAX_BYTES:
        return f"file is {size} bytes, over the {URDF_MAX_BYTES}-byte limit for a URDF"
    raw = urdf.read_bytes()
    if b"<!DOCTYPE" in raw or b"<!ENTITY" in raw:
        return "declares a DTD or entities (not allowed in a vehicle URDF)"
    try:
        root = ET.fromstring(raw)
    except ET.ParseError as exc:
        line, column = exc.position
        return f"not well-formed XML (line {line}, column {column + 1}: {str(exc).split(':')[0]})"
    if root.tag != "robot":
        return f"the root element must be <robot>, got <{short_repr(root.tag, 40)}>"
    links = root.findall("link")
    if not links:
        return "no <link> element (a vehicle needs at least its base link)"
    for i, link in enumerate(links):
        name = link.get("name")
        if not name:
            return f"link {i + 1} has no name"
        for inertial in link.findall("inertial"):
            mass = inertial.find("mass")
            if mass is None:
                return f"link {name!r}: <inertial> has no <mass>"
            if not _is_number(mass.get("value")):
                return f"link {name!r}: <mass value=...> must be a number, got {short_repr(mass.get('value'))}"
    return None


def load_vehicle_model(name_or_path: str | Path = "crazyflie2x") -> VehicleModel:
    """Load and validate a vehicle model file; a bad file raises ConfigError naming the field."""
    path = resolve_model_path(name_or_path)
    f = Fields(path, load_yaml_mapping(path))
    f.reject_unknown(MODEL_FIELDS)
    urdf = path.parent / f.string("urdf")
    if not urdf.is_file():
        raise f.fail("urdf", f"URDF file not found: {urdf}")
    problem = urdf_problem(urdf)
    if problem:
        raise f.fail("urdf", f"{urdf}: {problem}")
    inertia = f.vector("inertia_kg_m2", 3)
    if min(inertia) <= 0:
        raise f.fail("inertia_kg_m2", f"every component must be > 0, got {inertia}")
    bat = f.mapping("battery", required=True)
    battery = BatterySpec(cells=int(bat.number("cells", lo=1, hi=14)),
                          capacity_mah=bat.number("capacity_mah", positive=True),
                          hover_current_a=bat.number("hover_current_a", positive=True))
    defaults_raw = f.data.get("autopilot_defaults") or {}
    if not isinstance(defaults_raw, dict):
        raise f.fail("autopilot_defaults", "must be a mapping of parameter name: value")
    defaults = {}
    for key, value in defaults_raw.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(path, f"autopilot_defaults.{key}", f"must be a finite number, got {short_repr(value)}")
        defaults[str(key)] = float(value)
    model = VehicleModel(
        name=f.string("name"), urdf_path=urdf, mass_kg=f.number("mass_kg", positive=True),
        inertia_kg_m2=tuple(inertia),  # type: ignore[arg-type]
        arm_length_m=f.number("arm_length_m", positive=True), prop_radius_m=f.number("prop_radius_m", positive=True),
        kf_n_per_rpm2=f.number("kf_n_per_rpm2", positive=True),
        km_nm_per_rpm2=f.number("km_nm_per_rpm2", positive=True),
        max_rpm=f.number("max_rpm", positive=True),
        motor_time_constant_s=f.number("motor_time_constant_s", lo=0.0, hi=1.0),
        drag_coeff_xy=f.number("drag_coeff_xy", lo=0.0), drag_coeff_z=f.number("drag_coeff_z", lo=0.0),
        ground_effect_coeff=f.number("ground_effect_coeff", lo=0.0),
        ground_effect_clip_m=f.number("ground_effect_clip_m", positive=True),
        downwash_coeffs=tuple(f.vector("downwash_coeffs", 3)),  # type: ignore[arg-type]
        collision_radius_m=f.number("collision_radius_m", positive=True),
        crash_speed_m_s=f.number("crash_speed_m_s", positive=True),
        rangefinder_max_m=f.number("rangefinder_max_m", positive=True),
        battery=battery, autopilot_defaults=defaults,
    )
    if model.max_thrust_n <= model.weight_n:
        raise f.fail("max_rpm", f"max thrust {model.max_thrust_n:.3f} N does not exceed the weight "
                                f"{model.weight_n:.3f} N")
    return model
