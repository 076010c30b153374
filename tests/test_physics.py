"""Physics against closed-form expectations: hover thrust, free fall, motor lag, ground effect, drag, downwash,
and determinism of the whole loop (world + autopilot) under seeds."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest
from numba import njit

from autopilot.modes import Mode
from sitl.physics import Effects
from sitl.vehicle_model import GRAVITY_M_S2, load_vehicle_model
from sitl.world import World
from sitl_runner.swarm import SimSwarm

MODELS = ("crazyflie2x", "quad_x500")
NO_EFFECTS = Effects(motor_lag=False, rotor_drag=False, ground_effect=False, downwash=False, wind=False)


def hold_command(world: World, frac: float, seconds: float) -> None:
    cmd = np.full((world.n, 4), frac)
    for _ in range(int(round(seconds * world.physics_hz))):
        world.step(cmd)


@pytest.mark.parametrize("model_name", MODELS)
def test_hover_rpm_balances_weight(model_name: str) -> None:
    model = load_vehicle_model(model_name)
    with World(1, model=model, effects=NO_EFFECTS) as w:
        w.reset(poses=np.array([[0.0, 0.0, 5.0, 0.0]]))
        hover = model.hover_rpm / model.max_rpm
        hold_command(w, hover, 1.0)
        # net vertical acceleration ~ 0: after 1 s at hover rpm the body has neither moved nor sped up
        assert abs(w.state.vel_m_s[0, 2]) < 1e-3
        assert abs(w.state.pos_m[0, 2] - 5.0) < 1e-3
        np.testing.assert_allclose(w.rpm[0], model.hover_rpm, rtol=1e-12)
        # the IMU at hover reads +g along body z
        assert w.sensor_sample.accel_m_s2[0, 2] == pytest.approx(GRAVITY_M_S2, abs=1e-2)
        # 5 % above hover rpm: net acceleration g ((1.05)^2 - 1) upward
        w.reset(poses=np.array([[0.0, 0.0, 5.0, 0.0]]))
        hold_command(w, 1.05 * hover, 0.5)
        a_up = w.state.vel_m_s[0, 2] / 0.5
        assert a_up > 0
        assert a_up == pytest.approx(GRAVITY_M_S2 * (1.05**2 - 1), rel=0.02)


def test_free_fall_follows_gravity() -> None:
    with World(1, effects=Effects()) as w:
        z0 = 10.0
        w.reset(poses=np.array([[0.3, -0.2, z0, 0.0]]))
        hold_command(w, 0.0, 1.0)
        assert w.time_s == pytest.approx(1.0)
        assert w.state.pos_m[0, 2] == pytest.approx(z0 - GRAVITY_M_S2 / 2, abs=0.03)
        assert w.state.vel_m_s[0, 2] == pytest.approx(-GRAVITY_M_S2, abs=0.01)
        np.testing.assert_allclose(w.state.pos_m[0, :2], [0.3, -0.2], atol=1e-6)
        assert not w.pop_events()  # still 5 m above the ground


def test_motor_lag_first_order() -> None:
    model = load_vehicle_model("crazyflie2x")
    with World(1, model=model, effects=Effects(motor_lag=True, rotor_drag=False, ground_effect=False,
                                               downwash=False, wind=False)) as w:
        w.reset(poses=np.array([[0.0, 0.0, 5.0, 0.0]]))
        tau = model.motor_time_constant_s
        ticks = 7                              # ~ one time constant (0.03 s) at 240 Hz
        hold_command(w, 1.0, ticks / w.physics_hz)
        # first-order step response, exact for the discrete lag: 1 - exp(-t / tau), ~ 62 %
        assert w.rpm[0, 0] / model.max_rpm == pytest.approx(1 - math.exp(-ticks / w.physics_hz / tau), abs=1e-9)
        assert 0.55 < w.rpm[0, 0] / model.max_rpm < 0.7
        hold_command(w, 1.0, 5 * tau)
        assert w.rpm[0, 0] / model.max_rpm == pytest.approx(1.0, abs=0.01)


def test_ground_effect_adds_lift_near_ground_only() -> None:
    model = load_vehicle_model("crazyflie2x")
    ge_only = Effects(motor_lag=False, rotor_drag=False, ground_effect=True, downwash=False, wind=False)
    hover = model.hover_rpm / model.max_rpm
    with World(1, model=model, effects=ge_only) as w:
        h = 0.05
        w.reset(poses=np.array([[0.0, 0.0, h, 0.0]]))
        w.step(np.full((1, 4), hover))
        expected = GRAVITY_M_S2 * model.ground_effect_coeff * (model.prop_radius_m / (4 * h)) ** 2
        assert w.state.vel_m_s[0, 2] * w.physics_hz == pytest.approx(expected, rel=0.05)
        w.reset(poses=np.array([[0.0, 0.0, 3.0, 0.0]]))
        w.step(np.full((1, 4), hover))
        assert abs(w.state.vel_m_s[0, 2] * w.physics_hz) < 0.01  # negligible at 3 m


def test_rotor_drag_opposes_air_velocity() -> None:
    model = load_vehicle_model("crazyflie2x")
    drag_only = Effects(motor_lag=False, rotor_drag=True, ground_effect=False, downwash=False, wind=False)
    with World(1, model=model, effects=drag_only) as w:
        w.reset(poses=np.array([[0.0, 0.0, 3.0, 0.0]]))
        p.resetBaseVelocity(w.bodies[0], [1.0, 0.0, 0.0], [0, 0, 0], physicsClientId=w.cid)
        w._read_state()
        w.step(np.full((1, 4), model.hover_rpm / model.max_rpm))
        omega_sum = 4 * model.hover_rpm * 2 * math.pi / 60
        expected = -model.drag_coeff_xy * omega_sum * 1.0 / model.mass_kg
        assert (w.state.vel_m_s[0, 0] - 1.0) * w.physics_hz == pytest.approx(expected, rel=0.02)


def test_downwash_pushes_lower_vehicle_down() -> None:
    model = load_vehicle_model("crazyflie2x")
    dw_only = Effects(motor_lag=False, rotor_drag=False, ground_effect=False, downwash=True, wind=False)
    with World(2, model=model, effects=dw_only) as w:
        w.reset(poses=np.array([[0.0, 0.0, 2.0, 0.0], [0.0, 0.0, 2.3, 0.0]]))
        hold_command(w, model.hover_rpm / model.max_rpm, 0.2)
        assert w.state.vel_m_s[0, 2] < -0.05           # the lower one sinks
        assert abs(w.state.vel_m_s[1, 2]) < 1e-3       # the upper one does not feel it


def test_downwash_skips_only_pairs_whose_force_is_exactly_zero() -> None:
    """The kernel skips pairs too far apart sideways for the Gaussian to be anything but 0.0: its downwash must
    equal, bit for bit, the fit summed over every pair (near pairs, pairs at the underflow edge, other slots)."""
    from sitl.physics import GRAVITY_M_S2 as G
    from sitl.physics import downwash_on
    rng = np.random.default_rng(3)
    model = load_vehicle_model("crazyflie2x")
    n = 60
    pos = np.concatenate([rng.uniform([-2, -2, 0.5], [2, 2, 3.0], (20, 3)),           # a swarm
                          rng.uniform([-2, -2, 0.5], [2, 2, 3.0], (20, 3)) + [60.0, 0, 0],  # another slot
                          np.zeros((20, 3))])
    sigma = 0.16 * 2.0 - 0.11                                   # at dz = 2 m
    for k in range(20):                                         # straddling 0.5 d^2 / sigma^2 = 745
        d = sigma * math.sqrt(2 * (735 + k))
        pos[40 + k] = [d, 0.0, 3.0 + 1e-3 * k]
    pos[40:, 2] -= 2.0                                          # 2 m below vehicle 59's altitude band
    pos[59] = [0.0, 0.0, 3.0]
    thrust = rng.uniform(0.2, 0.4, n)
    mass, prop_r = np.full(n, model.mass_kg), np.full(n, model.prop_radius_m)
    dw = np.tile(np.array(model.downwash_coeffs, dtype=float), (n, 1))

    @njit
    def every_pair(i: int) -> float:                            # the kernel's fit with no pair skipped
        f = 0.0
        for j in range(n):
            dz = pos[j, 2] - pos[i, 2]
            if j == i or dz <= 1e-3 or dz >= 10.0:
                continue
            dx, dy = pos[j, 0] - pos[i, 0], pos[j, 1] - pos[i, 1]
            alpha = dw[j, 0] * (prop_r[j] / (4.0 * dz)) ** 2
            s = max(dw[j, 1] * dz + dw[j, 2], 0.5 * prop_r[j])
            f -= min(alpha * np.exp(-0.5 * (dx * dx + dy * dy) / (s * s)) * (thrust[j] / (mass[j] * G)), thrust[j])
        return f

    got = [downwash_on(i, pos, thrust, mass, prop_r, dw) for i in range(n)]
    want = [every_pair(i) for i in range(n)]
    assert got == want
    assert sum(f < 0 for f in got) > 10                         # and some vehicles do feel a wake


# ---- determinism ----------------------------------------------------------------------------------
def fly_and_record(seed: int, scenario: str = "obstacle_course") -> np.ndarray:
    """Two vehicles, realistic sensors and gusty wind (the obstacle_course scenario): take off, fly a velocity."""
    rows = []
    with SimSwarm(2, scenario=scenario, seed=seed) as s:
        for v in s.vehicles:
            v.set_mode(Mode.GUIDED)
            assert v.arm()[0]
            assert v.takeoff(0.8)[0]
        for k in range(int(2.5 * 240)):
            if k == 240:
                for v in s.vehicles:
                    v.guided_velocity([0.5, 0.2, 0.0])
            s.step()
            st = s.world.state
            rows.append(np.concatenate([st.pos_m.ravel(), st.quat.ravel(), st.vel_m_s.ravel(),
                                        s.world.sensor_sample.accel_m_s2.ravel(), s.world.wind_m_s]))
    return np.array(rows)


def test_same_seed_bit_identical_different_seed_differs() -> None:
    a, b = fly_and_record(7), fly_and_record(7)
    assert a.shape == b.shape
    assert np.array_equal(a, b)           # bit-identical, noise and gusts included
    assert np.isfinite(a).all()
    assert np.ptp(a[:, -3]) > 0            # the gust actually varied the wind
    c = fly_and_record(8)
    assert not np.array_equal(a, c)
    assert np.max(np.abs(a[:, :6] - c[:, :6])) > 1e-4   # positions differ, not just rounding
