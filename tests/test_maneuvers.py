"""Maneuver library: shapes, rest cue, composition, errors."""


import numpy as np
import pytest

from workbench.errors import InputError
from workbench.sources import maneuvers as m

G = 9.81


def test_step_is_seed_000s_lateral_step():
    s = m.step("fy", 4.0, 20.0, 0.004)
    assert s.n_samples == 5001
    np.testing.assert_allclose(s.specific_force_mps2, np.tile([0.0, 4.0, G], (5001, 1)))
    assert np.all(s.angular_velocity_radps == 0)


def test_shapes():
    r = m.ramp("fx", 2.0, 1.0, 3.0, 0.01, start_s=0.5)
    assert r.specific_force_mps2[50, 0] == 0 and r.specific_force_mps2[100, 0] == pytest.approx(1.0)
    assert r.specific_force_mps2[-1, 0] == pytest.approx(2.0)
    p = m.pulse("wz", 0.3, 2.0, 4.0, 0.01, start_s=1.0)
    assert p.angular_velocity_radps[200, 2] == pytest.approx(0.3) and p.angular_velocity_radps[50, 2] == 0.0
    s = m.sinusoid("wx", 0.1, 0.5, 4.0, 0.01)
    assert s.angular_velocity_radps[50, 0] == pytest.approx(0.1)  # quarter period at 0.5 s
    sw = m.sine_sweep("fz", 1.0, 0.1, 2.0, 10.0, 0.001)
    crossings = np.flatnonzero(np.diff(np.sign(sw.specific_force_mps2[1:, 2] - G)))
    gaps = np.diff(sw.t_s[1:][crossings])
    assert gaps[0] > 3 * gaps[-1]  # the frequency rises
    assert np.all(sw.specific_force_mps2[:, :2] == 0)


def test_compose_adds_deviations_from_rest():
    a = m.step("fx", 1.0, 2.0, 0.01)
    b = m.sinusoid("fz", 0.5, 1.0, 2.0, 0.01)
    c = m.compose(a, b, m.rest(2.0, 0.01))
    np.testing.assert_allclose(c.specific_force_mps2[:, 0], 1.0)
    np.testing.assert_allclose(c.specific_force_mps2[:, 2], G + b.specific_force_mps2[:, 2] - G)


@pytest.mark.parametrize("call, expect", [
    (lambda: m.step("fw", 1.0, 2.0, 0.01), "unknown axis 'fw'"),
    (lambda: m.step("fx", 1.0, 2.0, 0.0), "0 < period_s < duration_s"),
    (lambda: m.compose(m.rest(2.0, 0.01), m.rest(2.0, 0.02)), "one time grid"),
    (lambda: m.compose(), "at least one signal"),
])
def test_errors(call, expect):
    with pytest.raises(InputError, match=expect):
        call()
