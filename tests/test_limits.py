"""Limit evaluation: margins, time beyond, first violation; never PASS on a violation."""

import math

import numpy as np
import pytest

from workbench.errors import InputError
from workbench.evaluation.limits import ActuatorLimits, check_limits

LIM = (ActuatorLimits(0.1, 0.2, 2.0),)


def _check(pos, vel=None, acc=None, period=0.01):
    n = len(pos)
    t = np.arange(n) * period
    z = np.zeros((n, 1))
    col = lambda v: z if v is None else np.asarray(v, dtype=float)[:, None]
    return check_limits(t, ("A1",), np.array([0.7]), 0.7 + col(pos), col(vel), col(acc), LIM)


def test_inside_every_limit_passes_with_margins():
    c = _check([0.0, 0.05, -0.08], [0.1, -0.15, 0.0], [1.0, -1.5, 0.5])
    a = c.actuators[0]
    assert c.passed and a.first_violation_s is None
    assert a.stroke_margin_pct == pytest.approx(20.0)
    assert a.velocity_margin_pct == pytest.approx(25.0)
    assert a.acceleration_margin_pct == pytest.approx(25.0)


def test_exactly_at_the_limit_passes():
    assert _check([0.1, -0.1], [0.2, -0.2], [2.0, -2.0]).passed


def test_one_sample_beyond_fails_with_time_and_margin():
    c = _check([0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.25, 0.21], None)
    a = c.actuators[0]
    assert not c.passed and not a.passed
    assert a.velocity_first_violation_s == pytest.approx(0.02)
    assert a.velocity_violation_s == pytest.approx(0.02)
    assert a.velocity_margin_pct == pytest.approx(-25.0)
    assert a.stroke_first_violation_s is None and a.first_violation_s == pytest.approx(0.02)


def test_non_finite_samples_never_pass():
    c = _check([0.0, math.nan, 0.0])
    assert not c.passed
    assert c.actuators[0].peak_stroke_m == math.inf


@pytest.mark.parametrize("field", ["stroke_m", "velocity_mps", "acceleration_mps2"])
@pytest.mark.parametrize("value", [0.0, -1.0, math.inf, math.nan])
def test_impossible_limits_are_refused(field, value):
    with pytest.raises(InputError, match=f"limits.{field}"):
        ActuatorLimits(**{field: value})
