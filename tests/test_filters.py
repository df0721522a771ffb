"""Filter sections and their exact first-order-hold discretisation."""

import numpy as np
import pytest
from scipy import signal as sps

from workbench.cueing.filters import (
    MAX_NORM,
    FirstOrderHold,
    HighPass2,
    HighPass3,
    LowPass2,
    companion,
    squarings_for,
)
from workbench.errors import InputError


def test_high_pass3_is_the_product_of_its_two_sections():
    hp = HighPass3(0.7, 2.0, 0.5)
    np.testing.assert_allclose(hp.denominator, np.polymul([1, 2 * 0.7 * 2.0, 4.0], [1, 0.5]))


@pytest.mark.parametrize("period_s", [0.1, 0.01, 0.003])
def test_low_pass_step_response_is_exact_at_every_sample(period_s):
    # zeta = 1: y(t) = 1 - (1 + w t) exp(-w t); a step held from t = 0 is linear between samples.
    lp = LowPass2(1.0, 3.0)
    t = np.arange(0, 5, period_s)
    a, b = companion(lp.denominator)
    z = FirstOrderHold(a, b, period_s).run(np.ones_like(t))
    y = lp.omega_n_radps**2 * z[:, 0]
    np.testing.assert_allclose(y, 1 - (1 + 3.0 * t) * np.exp(-3.0 * t), atol=1e-12)


def test_piecewise_linear_input_matches_independent_solver_on_a_coarse_grid():
    # A ramp-hold-ramp input is exactly linear between the 0.25 s samples: compare with scipy's
    # lsim evaluated on a 100x finer grid of the same piecewise-linear input.
    hp = HighPass3(1.0, 2.5, 1.0)
    a, b = companion(hp.denominator)
    t = np.arange(0, 8, 0.25)
    u = np.interp(t, [0, 1, 3, 4, 8], [0, 2, 2, -1, -1])
    x = FirstOrderHold(a, b, 0.25).run(u)
    t_fine = np.linspace(0, t[-1], 100 * (t.size - 1) + 1)
    sys = sps.StateSpace(a, b[:, None], np.eye(3), np.zeros((3, 1)))
    _, _, x_fine = sps.lsim(sys, np.interp(t_fine, t, u), t_fine)
    np.testing.assert_allclose(x, x_fine[::100], atol=1e-9)


def test_held_input_state_does_not_drift_over_long_runs():
    a, b = companion(HighPass2(1.0, 1.0).denominator)
    foh = FirstOrderHold(a, b, 0.001)
    u = np.sin(np.arange(200_000) * 0.001)
    x = foh.run(u)
    # z' of s/(s^2 + 2 s + 1) driven by sin t: steady state is bounded and finite.
    assert np.isfinite(x).all() and np.abs(x).max() < 1.0


@pytest.mark.parametrize("cls, kwargs", [(HighPass2, {"zeta": 0.0}), (LowPass2, {"omega_n_radps": -1.0}),
                                         (HighPass3, {"omega_b_radps": float("nan")})])
def test_filter_parameters_must_be_positive(cls, kwargs):
    with pytest.raises(InputError, match="must be a positive finite number"):
        cls(**kwargs)


@pytest.mark.parametrize("pole", [-2.0, -1e3, -1e6, -1e9])
def test_first_order_hold_is_exact_for_stiff_filters_too(pole):
    """A time constant far below the period (a perception model's 1e-9 s at 10 ms) made the Taylor
    series with 8 squarings overflow into NaN; the squarings now grow with the matrix' norm, and
    Phi, Gamma equal scipy's expm of the augmented system. A filter at a sensible rate keeps 8
    (the same numbers as before)."""
    from scipy.linalg import expm

    dt = 0.01
    foh = FirstOrderHold([[pole]], [[-pole]], dt)
    big = np.zeros((3, 3))
    big[0, 0], big[0, 1], big[1, 2] = pole, -pole, 1.0
    e = expm(big * dt)
    np.testing.assert_allclose(foh.phi, e[:2, :2], rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(foh.gamma, e[:2, 2:], rtol=1e-9, atol=1e-15)
    assert (squarings_for(big * dt) == 8) == (2 * abs(pole) * dt <= MAX_NORM)   # ||M|| = 2 |pole| dt
