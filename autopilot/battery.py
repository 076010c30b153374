"""A simulated battery: charge drawn in proportion to thrust, voltage falling with charge used."""

from __future__ import annotations

from dataclasses import dataclass

CELL_FULL_V, CELL_EMPTY_V = 4.2, 3.3
CELL_RANGE_V = CELL_FULL_V - CELL_EMPTY_V


@dataclass
class Battery:
    cells: int
    capacity_mah: float
    hover_current_a: float
    used_mah: float = 0.0
    current_a: float = 0.0

    def update(self, dt_s: float, thrust_ratio: float, motors_on: bool, drain_scale: float = 1.0) -> None:
        """thrust_ratio = collective thrust / weight; idle electronics draw 2 % of hover current."""
        load = thrust_ratio**1.5 if motors_on else 0.0
        self.current_a = self.hover_current_a * (0.02 + load)
        self.used_mah += self.current_a * dt_s / 3.6 * drain_scale

    @property
    def remaining_frac(self) -> float:
        # max() written out (max(0.0, x) returns 0.0 for NaN too): the mode logic of every vehicle reads this
        # through voltage_v at the mode rate
        cap = self.capacity_mah
        frac = 1.0 - self.used_mah / cap if cap > 0 else 1.0
        return frac if frac > 0.0 else 0.0

    @property
    def voltage_v(self) -> float:
        rest = CELL_EMPTY_V + CELL_RANGE_V * self.remaining_frac
        hover = self.hover_current_a
        sag = 0.02 * self.current_a / (1e-6 if hover < 1e-6 else hover)     # max(hover, 1e-6)
        v = rest - sag
        return self.cells * (0.0 if v < 0.0 else v)                          # max(v, 0.0)
