"""What the flight software knows of its airframe: nominal mass, inertia and motor constants.

Built by whoever wires the autopilot to a vehicle (the SITL runner) from the vehicle model; the
autopilot never reads the simulator's files itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class Airframe:
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    kf_n_per_rpm2: float
    km_nm_per_rpm2: float
    max_rpm: float
    rotor_xy_m: tuple[tuple[float, float], ...]   # 4 rotors, body FLU
    rotor_spin: tuple[float, float, float, float]  # +1 counter-clockwise seen from above

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * GRAVITY_M_S2

    def mixer_matrix(self) -> np.ndarray:
        """(4, 4) M with [T, tau_x, tau_y, tau_z] = M @ rotor_thrusts."""
        xy = np.asarray(self.rotor_xy_m, dtype=float)
        spin = np.asarray(self.rotor_spin, dtype=float)
        return np.array([np.ones(4), xy[:, 1], -xy[:, 0], -spin * self.km_nm_per_rpm2 / self.kf_n_per_rpm2])
