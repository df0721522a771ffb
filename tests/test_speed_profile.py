"""toppra speed profiles: constraints hold at the solution, analytic top speed, Monza figures."""

import math

import numpy as np
import pytest

from workbench.sources.car import CARS
from workbench.sources.speed_profile import _LinearisedCarConstraint, speed_profile
from workbench.sources.tracks import load_track, load_track_csv

CAR = CARS["f1_2019"]


@pytest.fixture(scope="module")
def monza():
    return load_track("Monza"), speed_profile(load_track("Monza"), CAR)


def test_monza_profile_is_a_plausible_flying_lap(monza):
    # docs/reference.md §4: pole laps 1:19-1:21, top speed 340-360 km/h, braking peaks 5-5.6 g,
    # ~3 g in the fast corners. The profile uses the full grip (margin 1), so it is the fastest
    # this car model can go: a little under a real pole (no tyre temperature or driver limits).
    track, p = monza
    assert 76.0 < p.lap_time_s < 82.0
    assert 335 < p.speed_mps.max() * 3.6 < 360
    assert 55 < p.speed_mps.min() * 3.6 < 100
    assert 4.5 * 9.81 < -p.accel_mps2.min() < 6.5 * 9.81      # tyres, brakes and drag together
    assert 3.0 * 9.81 < np.abs(p.lateral_mps2).max() < 5.0 * 9.81
    assert p.speed_mps[0] == pytest.approx(p.speed_mps[-1], rel=1e-6)   # a flying lap closes
    assert p.s_m[-1] == pytest.approx(track.length_m)
    assert p.iterations < 10


def test_every_constraint_holds_at_the_solution_speed(monza):
    # The linearised rows are exact at their own speed: evaluate the nonlinear rows at (u, v^2).
    track, p = monza
    kappa = track.at(p.s_m, "curvature_1pm")
    rows = _LinearisedCarConstraint(CAR, kappa, CAR.drs_open(kappa), None, 1.0, 16, 120.0)
    a, h = rows._rows(p.speed_mps**2)
    value = p.accel_mps2[:-1, None] * a + h[:-1]
    assert value.max() < 1e-3   # m/s^2 (convergence tolerance of the linearisation)
    # and some row is active nearly everywhere: time-optimal means always at a limit
    assert np.mean(value.max(axis=1) > -0.05) > 0.95


def test_top_speed_on_a_long_straight_is_where_power_meets_drag(tmp_path):
    # A 6 km straight between two 150 m semicircles: DRS open, v_top = (P / k_drs)^(1/3).
    pts = []
    length, radius = 6000.0, 150.0
    for x in np.arange(0, length, 10.0):
        pts.append((x, -radius))
    for a in np.linspace(-math.pi / 2, math.pi / 2, 60, endpoint=False):
        pts.append((length + radius * math.cos(a), radius * math.sin(a)))
    for x in np.arange(length, 0, -10.0):
        pts.append((x, radius))
    for a in np.linspace(math.pi / 2, 3 * math.pi / 2, 60, endpoint=False):
        pts.append((radius * math.cos(a), radius * math.sin(a)))
    path = tmp_path / "Oval.csv"
    path.write_text("x_m,y_m\n" + "\n".join(f"{x:.4f},{y:.4f}" for x, y in pts))
    p = speed_profile(load_track_csv(path), CAR, lead_m=8000.0)
    v_top = (CAR.drive_power_w / CAR.drag_coefficient_kgpm(1.0)) ** (1 / 3)
    assert p.speed_mps.max() == pytest.approx(v_top, rel=2e-3)
    assert 340 < v_top * 3.6 < 355   # docs/reference.md §4: 340-360 km/h


def test_less_grip_means_a_slower_lap(monza):
    track, p = monza
    slower = speed_profile(track, CAR, margin=0.9)
    assert slower.lap_time_s > p.lap_time_s + 1.0
    assert np.all(slower.speed_mps <= p.speed_mps * (1 + 1e-3))
