"""``steps.StepLoop``: a CasADi step iterated over a whole input, compiled or in CasADi's virtual
machine, with the same numbers whatever the layout of its inputs."""

import shutil

import casadi as ca
import numpy as np
import pytest

from workbench import steps

needs_gxx = pytest.mark.skipif(shutil.which("g++") is None, reason="no g++ here")


def _step() -> ca.Function:
    """x (2,), u (4,) = (v_k, v_k+1) of a 2-channel input, c (1,) -> (x_next, y (3,))."""
    x, u, c = ca.SX.sym("x", 2), ca.SX.sym("u", 4), ca.SX.sym("c", 1)
    x_next = ca.vertcat(c * x[0] + u[0] * u[3], x[1] - u[1] + ca.sin(u[2]))
    return ca.Function("test_pairs_step", [x, u, c], [x_next, ca.vertcat(x[0], x[1] * u[2], u[3])])


@pytest.mark.parametrize("compiled", [pytest.param(True, marks=needs_gxx), False])
def test_overlapping_rows_are_read_where_they_lie(compiled, monkeypatch):
    """Rows k = (v_k, v_k+1) as overlapping views of one series (``perceive``'s and the washout's
    inputs) give what their contiguous copy gives, and the VM path what the compiled one does."""
    if not compiled:
        monkeypatch.setenv("WORKBENCH_NATIVE", "off")
    steps._build_loop.cache_clear()                      # built (or not) under this test's mode
    loop = steps.StepLoop(_step())
    assert loop.compiled is compiled
    series = np.random.default_rng(3).standard_normal((1001, 2))
    pairs = np.lib.stride_tricks.sliding_window_view(series.ravel(), 4)[::2]   # (1000, 4), overlapping
    assert pairs.shape == (1000, 4) and not pairs.flags.c_contiguous
    x_view, y_view = loop.run(np.array([0.1, -0.2]), pairs, np.array([0.9]))
    x_copy, y_copy = loop.run(np.array([0.1, -0.2]), pairs.copy(), np.array([0.9]))
    np.testing.assert_array_equal(y_view, y_copy)
    np.testing.assert_array_equal(x_view, x_copy)
    np.testing.assert_array_equal(y_view[:, 2], series[1:, 1])             # each row's v_k+1
    # the same numbers as the VM's mapaccum over the contiguous inputs
    inputs = (pairs.T.copy(), np.full((1, 1000), 0.9))
    states, outputs = steps.run_steps(_step(), np.array([0.1, -0.2]), inputs, 1000)
    np.testing.assert_allclose(y_view, outputs.T, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(x_view, states[:, -1], rtol=1e-13, atol=1e-13)
