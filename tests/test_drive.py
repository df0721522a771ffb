"""Synthetic drives: physical consistency of the maneuver signals."""

import math

import numpy as np
import pytest

from workbench.errors import InputError
from workbench.sources.drive import DriveSpec, Maneuver, synthesize_drive


def test_turn_gives_left_specific_force_yaw_rate_and_right_roll():
    spec = DriveSpec(20.0,
                     (Maneuver("cruise", 1.0), Maneuver("turn_left", 6.0, 4.0, 1.0), Maneuver("cruise", 1.0)),
                     roll_gradient_rad_per_mps2=0.0, pitch_gradient_rad_per_mps2=0.0)
    s = synthesize_drive(spec, 0.01)
    mid = np.searchsorted(s.t_s, 4.0)
    # Level road, no body motion: f = (a_x, a_y, g) and yaw rate = a_y / v.
    np.testing.assert_allclose(s.specific_force_mps2[mid], [0.0, 4.0, 9.81], atol=1e-12)
    assert s.angular_velocity_radps[mid, 2] == pytest.approx(4.0 / 20.0)
    np.testing.assert_allclose(s.specific_force_mps2[[0, -1]], [[0, 0, 9.81]] * 2, atol=1e-12)


def test_speed_integrates_longitudinal_acceleration():
    # 2 m/s^2 plateau, 1 s ramps, 5 s: delta v = 2 * (5 - 1) = 8 m/s -> yaw rate in a later turn.
    spec = DriveSpec(10.0, (Maneuver("accelerate", 5.0, 2.0, 1.0), Maneuver("turn_left", 4.0, 3.0, 1.0)))
    s = synthesize_drive(spec, 0.001)
    k = np.searchsorted(s.t_s, 7.0)
    assert s.angular_velocity_radps[k, 2] == pytest.approx(3.0 / 18.0, rel=1e-3)  # tiny roll coupling


def test_braking_dives_the_nose_which_adds_forward_gravity():
    spec = DriveSpec(30.0, (Maneuver("brake", 4.0, 5.0, 1.0),), pitch_gradient_rad_per_mps2=0.002)
    s = synthesize_drive(spec, 0.01)
    k = np.searchsorted(s.t_s, 2.0)
    pitch = 0.002 * 5.0
    assert s.specific_force_mps2[k, 0] == pytest.approx(-5.0 * math.cos(pitch) - 9.81 * math.sin(pitch))


def test_braking_below_walking_speed_is_refused():
    spec = DriveSpec(5.0, (Maneuver("brake", 4.0, 5.0, 1.0),))
    with pytest.raises(InputError, match="speed falls to"):
        synthesize_drive(spec, 0.01)


def test_ramp_longer_than_half_the_maneuver_is_refused():
    with pytest.raises(InputError, match="ramp_s"):
        Maneuver("turn_left", 2.0, 3.0, 1.5)
