"""The one limit check: margins, time beyond, first violation; never PASS on a violation."""

import math

import numpy as np
import pytest

from workbench.errors import InputError
from workbench.evaluation.limits import ROUND_OFF, Axis, AxisLimits, check_axes, mean_jerk

AXIS = Axis("A1", "l1", "m", 0.7, AxisLimits.about(0.7, 0.1, 0.2, 2.0))
JERKY = Axis("J1", "q1", "rad", 0.0, AxisLimits(-1.0, 2.0, 1.0, 1.0, 10.0))


def _check(pos, vel=None, acc=None, period=0.01, axis=AXIS):
    n = len(pos)
    t = np.arange(n) * period
    z = np.zeros((n, 1))
    col = lambda v: z if v is None else np.asarray(v, dtype=float)[:, None]
    return check_axes(t, (axis,), axis.rest + col(pos), col(vel), col(acc))


def test_inside_every_limit_passes_with_margins():
    c = _check([0.0, 0.05, -0.08], [0.1, -0.15, 0.0], [1.0, -1.5, 0.5])
    a = c.axes[0]
    assert c.passed and a.first_violation is None
    assert a.peak_excursion == pytest.approx(0.08)
    assert a.margin_pct("position") == pytest.approx(20.0)
    assert a.margin_pct("velocity") == pytest.approx(25.0)
    assert a.margin_pct("acceleration") == pytest.approx(25.0)
    assert a.margin_pct("jerk") is None and a.excess("jerk") is None and a.violation_s["jerk"] is None
    assert a.excess("velocity") == pytest.approx(-0.25)


def test_exactly_at_the_limit_and_within_round_off_passes():
    assert _check([0.1, -0.1], [0.2, -0.2], [2.0, -2.0]).passed
    assert _check([0.1 * (1 + 0.5 * ROUND_OFF)], [0.2 * (1 + 0.5 * ROUND_OFF)]).passed
    assert not _check([0.0], [0.2 * (1 + 2 * ROUND_OFF)]).passed


def test_one_sample_beyond_fails_with_time_and_margin():
    c = _check([0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.25, 0.21], None)
    a = c.axes[0]
    assert not c.passed and not a.passed
    assert a.first_violation_s["velocity"] == pytest.approx(0.02)
    assert a.violation_s["velocity"] == pytest.approx(0.02)
    assert a.margin_pct("velocity") == pytest.approx(-25.0)
    assert a.excess("velocity") > 0
    assert a.first_violation_s["position"] is None and a.first_violation == pytest.approx(0.02)


def test_an_asymmetric_range_and_the_mean_jerk_of_a_joint():
    acc = [0.0, 0.05, 0.2, 0.2]   # jerk 5, 15, 0 (and 0 on the last sample): 15 > 10 from t = 0.01 s
    c = _check([1.5, 1.9, -0.5, 0.0], None, acc, axis=JERKY)
    a = c.axes[0]
    assert (a.lowest, a.highest) == (-0.5, 1.9)
    assert a.margin_pct("position") == pytest.approx(100 * 0.1 / 1.5)   # 0.1 rad to the upper end of 1.5
    assert a.peaks["jerk"] == pytest.approx(15.0)
    assert (a.first_violation_s["jerk"] == pytest.approx(0.01)
            and a.excess("jerk") == pytest.approx(0.5, abs=1e-8))
    np.testing.assert_allclose(mean_jerk(np.array(acc)[:, None], 0.01)[:, 0], [5.0, 15.0, 0.0, 0.0])


def test_non_finite_samples_never_pass():
    c = _check([0.0, math.nan, 0.0])
    assert not c.passed
    assert c.axes[0].peak_excursion == math.inf and c.axes[0].as_dict()["highest"] is None


@pytest.mark.parametrize("field", ["max_velocity", "max_acceleration", "max_jerk"])
@pytest.mark.parametrize("value", [0.0, -1.0, math.inf, math.nan])
def test_impossible_limits_are_refused(field, value):
    with pytest.raises(InputError, match=f"{field} must be a positive finite number"):
        AxisLimits(**{"min_position": -1.0, "max_position": 1.0, "max_velocity": 1.0, "max_acceleration": 1.0,
                      field: value})
    with pytest.raises(InputError, match="empty position range"):
        AxisLimits(1.0, 1.0, 1.0, 1.0)
