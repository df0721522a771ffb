"""Double-track car model: rest, drag coast, free roll, steady cornering, combined slip."""

import math

import casadi as ca
import numpy as np
import pytest

from workbench.errors import InputError
from workbench.sources.car import (
    CARS,
    CarParameters,
    combined_slip_forces_n,
    magic_formula,
)
from workbench.sources.lap import rk4_step, simulate_lap
from workbench.sources.motion import GRAVITY_MPS2
from workbench.sources.tracks import load_track_csv
from workbench.sources.vehicle import STATES, chassis_dynamics, head_motion

CAR = CARS["f1_2019"]


def _plant(car=CAR, steer=0.0, slips=(0.0, 0.0, 0.0, 0.0)):
    """(rhs, head) CasADi functions of the free car under fixed inputs on a straight line."""
    x = ca.SX.sym("x", len(STATES))
    xdot = chassis_dynamics(car, x, steer, list(slips), 0.0)
    f, w = head_motion(car, x, xdot)
    return ca.Function("rhs", [x], [xdot]), ca.Function("head", [x], [f, w])


def _simulate(rhs, x0, duration_s, h=1e-3):
    n = int(round(duration_s / h))
    return np.vstack([x0, np.array(rk4_step(rhs, h).mapaccum("run", n)(x0)).T])


def test_car_at_rest_reads_one_g_up_and_stays_at_rest():
    rhs, head = _plant()
    x = np.zeros(len(STATES))
    np.testing.assert_allclose(np.array(rhs(x)).ravel(), 0.0, atol=1e-12)
    f, w = (np.array(v).ravel() for v in head(x))
    np.testing.assert_allclose(f, [0.0, 0.0, GRAVITY_MPS2], atol=1e-12)
    np.testing.assert_allclose(w, 0.0, atol=1e-12)
    states = _simulate(rhs, x, 1.0)
    assert np.abs(states).max() < 1e-12


def test_coasting_against_drag_follows_the_analytic_solution():
    # Zero slip, zero steer: only drag acts, m v' = -k v^2, so v(t) = v0 / (1 + k v0 t / m).
    rhs, _ = _plant()
    x0 = np.zeros(len(STATES))
    x0[3] = 90.0
    states = _simulate(rhs, x0, 5.0)
    t = np.arange(states.shape[0]) * 1e-3
    k, m = CAR.drag_coefficient_kgpm(), CAR.mass_kg
    np.testing.assert_allclose(states[:, 3], 90.0 / (1 + k * 90.0 * t / m), rtol=1e-10)
    # Kinetic energy lost equals the work done against drag (trapezoid on the 1 ms samples).
    work = np.trapezoid(k * states[:, 3] ** 3, t)
    assert 0.5 * m * (90.0**2 - states[-1, 3] ** 2) == pytest.approx(work, rel=1e-6)
    np.testing.assert_allclose(states[:, 0], m / k * np.log(1 + k * 90.0 * t / m), rtol=1e-9, atol=1e-9)


def test_free_roll_oscillates_at_the_suspension_frequency():
    # At rest the tyres carry no side force, so roll is a free damped oscillator:
    # I phi'' + c phi' + (K - m g h) phi = 0 (small angles), I = I_xx + m h^2.
    rhs, _ = _plant()
    x0 = np.zeros(len(STATES))
    x0[6] = 0.01
    states = _simulate(rhs, x0, 1.0, h=1e-4)
    roll = states[:, 6]
    m, h = CAR.mass_kg, CAR.cog_height_m
    inertia = CAR.roll_inertia_kgm2 + m * h * h
    stiffness = CAR.roll_stiffness_nmprad - m * GRAVITY_MPS2 * h
    damping = 2 * CAR.roll_damping_ratio * math.sqrt(CAR.roll_stiffness_nmprad * inertia)
    wn = math.sqrt(stiffness / inertia)
    zeta = damping / (2 * math.sqrt(stiffness * inertia))
    wd = wn * math.sqrt(1 - zeta**2)
    crossings = np.flatnonzero(np.diff(np.sign(roll)) != 0)
    t_cross = (crossings + roll[crossings] / (roll[crossings] - roll[crossings + 1])) * 1e-4
    assert np.mean(np.diff(t_cross[:4])) == pytest.approx(math.pi / wd, rel=2e-3)
    t = np.arange(roll.size) * 1e-4
    analytic = 0.01 * np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t))
    np.testing.assert_allclose(roll, analytic, atol=2e-5)  # sin(phi) ~ phi: 1e-5 relative nonlinearity


@pytest.fixture(scope="module")
def circle_lap(tmp_path_factory):
    radius = 80.0
    a = np.linspace(0, 2 * math.pi, 400, endpoint=False)
    path = tmp_path_factory.mktemp("ring") / "Ring.csv"
    path.write_text("x_m,y_m\n"
                    + "\n".join(f"{radius * math.cos(t):.6f},{radius * math.sin(t):.6f}" for t in a))
    return radius, simulate_lap(load_track_csv(path), run_in_m=300.0)


def test_steady_cornering_reproduces_v2_over_r(circle_lap):
    radius, lap = circle_lap
    half = slice(lap.motion.n_samples // 2, None)   # settled
    v = lap.speed_mps[half]
    f = lap.motion.specific_force_mps2[half]
    w = lap.motion.angular_velocity_radps[half]
    roll = lap.roll_rad[half]
    assert np.ptp(v) < 0.01 * v.mean()
    n = lap.lateral_offset_m[half]
    assert np.abs(n).max() < 0.5
    a_y = v**2 / (radius - n)                  # centripetal; the car runs n to the left (inside)
    # Head in the rolled body: f_y = a_y cos(roll) + g sin(roll) - r^2 * head_y (head_y = 0).
    np.testing.assert_allclose(f[:, 1], a_y * np.cos(roll) + GRAVITY_MPS2 * np.sin(roll), rtol=5e-3)
    np.testing.assert_allclose(w[:, 2], v / (radius - n), rtol=5e-3)   # yaw rate v / R
    # Steady roll: K phi = m h a_y + m g h sin(phi).
    m, h = CAR.mass_kg, CAR.cog_height_m
    np.testing.assert_allclose(roll, m * h * a_y / (CAR.roll_stiffness_nmprad - m * GRAVITY_MPS2 * h),
                               rtol=1e-2)
    # The profile on a circle is the steady cornering limit: well above 2 g for an F1 car at R = 80 m.
    assert 2.0 * GRAVITY_MPS2 < a_y.mean() < 5.0 * GRAVITY_MPS2


def test_magic_formula_pure_and_combined_slip():
    slip = np.linspace(-0.5, 0.5, 201)
    fz = 4000.0
    fx, fy = combined_slip_forces_n(np, CAR, "front", slip, 0.0, fz)
    d = CAR.friction("front", "x", fz) * fz
    np.testing.assert_allclose(fx, magic_formula(np, slip / (1 + slip), CAR.pacejka_b_x, CAR.pacejka_c_x,
                                                 CAR.pacejka_e_x, d), atol=1e-6)
    np.testing.assert_allclose(fy, 0.0, atol=1e-9)
    # Combined: the resultant stays inside the friction ellipse on a grid of slips.
    k, a = np.meshgrid(np.linspace(-0.6, 0.6, 61), np.linspace(-0.4, 0.4, 61))
    fx, fy = combined_slip_forces_n(np, CAR, "rear", k, a, fz)
    dx, dy = (CAR.friction("rear", c, fz) * fz for c in "xy")
    assert np.max((fx / dx) ** 2 + (fy / dy) ** 2) <= 1 + 1e-9
    # Adding slip ratio at a fixed slip angle takes side force away (the combined-slip effect).
    fy_pure = combined_slip_forces_n(np, CAR, "rear", 0.0, 0.05, fz)[1]
    fy_braking = combined_slip_forces_n(np, CAR, "rear", -0.1, 0.05, fz)[1]
    assert 0 < fy_braking < 0.7 * fy_pure


def test_car_parameters_are_validated():
    with pytest.raises(InputError, match="mass_kg"):
        CarParameters(mass_kg=0.0)
    with pytest.raises(InputError, match="pacejka_c_y"):
        CarParameters(pacejka_c_y=2.5)
    with pytest.raises(InputError, match="roll_stiffness_nmprad"):
        CarParameters(roll_stiffness_nmprad=100.0)
    with pytest.raises(InputError, match="mu_load_sensitivity_per_n"):
        CarParameters(mu_load_sensitivity_per_n=1e-3)
