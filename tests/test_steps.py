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


_SPECIAL = np.array([0.0, -0.0, 0.3, -0.7, 1.0, -1.0, 2.5, -3.25, 1e-300, 1e300, np.inf, -np.inf, np.nan])


def _assert_same_bits(a: np.ndarray, b: np.ndarray, what: str) -> None:
    """a and b bit for bit (the sign of a zero too), NaN wherever either is NaN (its sign and
    payload aside)."""
    nan = np.isnan(a)
    np.testing.assert_array_equal(nan, np.isnan(b), err_msg=what)
    np.testing.assert_array_equal(a.view(np.uint64)[~nan], b.view(np.uint64)[~nan], err_msg=what)


@needs_gxx
def test_every_operation_written_out_gives_the_virtual_machines_numbers(monkeypatch):
    """``step_body`` writes each SX operation as C++; compiled, every one of them gives CasADi's
    virtual machine's result bit for bit (NaN where it gives NaN) on every pair of special values:
    zeros of both signs, +-1, tiny, huge, infinities, NaN."""
    monkeypatch.setenv("WORKBENCH_NATIVE", "require")
    x, u, c = ca.SX.sym("x", 0), ca.SX.sym("u", 2), ca.SX.sym("c", 0)
    ops = [*steps._BINARY_OPS, *steps._UNARY_OPS]
    y = [ca.SX.binary(op, u[0], u[1]) for op in steps._BINARY_OPS] + [ca.SX.unary(op, u[0])
                                                                      for op in steps._UNARY_OPS]
    fn = ca.Function("every_operation", [x, u, c], [ca.SX.zeros(0), ca.densify(ca.vertcat(*y))])
    assert {fn.instruction_id(k) for k in range(fn.n_instructions())} >= set(ops)   # none simplified away
    loop = steps.StepLoop(fn)
    assert loop.compiled and loop.emitted and loop.code_path == "compiled (step_loop.cpp)"
    pairs = np.array([(p, q) for p in _SPECIAL for q in _SPECIAL])
    with np.errstate(all="ignore"):
        _, compiled = loop.run(np.zeros(0), pairs, np.zeros(0))
        _, vm = steps.run_steps(fn, np.zeros(0), (pairs.T.copy(), np.zeros((0, len(pairs)))), len(pairs))
    for j, op in enumerate(ops):
        _assert_same_bits(compiled[:, j], vm[j], f"operation {op}")


@needs_gxx
def test_constants_that_are_not_finite_are_written_out_too(monkeypatch):
    """Infinite and NaN constants of a step (``ca.if_else(..., -ca.inf, ...)``) are C++ literals
    of the same values."""
    monkeypatch.setenv("WORKBENCH_NATIVE", "require")
    x, u, c = ca.SX.sym("x", 0), ca.SX.sym("u", 1), ca.SX.sym("c", 0)
    y = ca.vertcat(u * ca.inf, u * -ca.inf, u + np.nan, ca.if_else(u > 0, u, -ca.inf))
    fn = ca.Function("not_finite", [x, u, c], [ca.SX.zeros(0), y])
    loop = steps.StepLoop(fn)
    assert loop.compiled and loop.emitted
    with np.errstate(all="ignore"):
        _, compiled = loop.run(np.zeros(0), _SPECIAL[:, None], np.zeros(0))
        _, vm = steps.run_steps(fn, np.zeros(0), (_SPECIAL[None, :], np.zeros((0, _SPECIAL.size))),
                                _SPECIAL.size)
    for j in range(4):
        _assert_same_bits(compiled[:, j], vm[j], f"output {j}")


@needs_gxx
def test_a_step_with_an_operation_not_written_out_is_compiled_from_casadis_code(monkeypatch):
    """A step that ``step_body`` cannot write (here a call of another function, kept as a call)
    is compiled from CasADi's generated code instead, with the same numbers."""
    monkeypatch.setenv("WORKBENCH_NATIVE", "require")
    a = ca.SX.sym("a")
    inner = ca.Function("inner", [a], [ca.sin(a) + 1], {"never_inline": True})
    x, u, c = ca.SX.sym("x", 1), ca.SX.sym("u", 1), ca.SX.sym("c", 0)
    fn = ca.Function("with_a_call", [x, u, c], [x + inner(u), ca.vertcat(x * 2)])
    assert steps.step_body(fn) is None
    loop = steps.StepLoop(fn)
    assert loop.compiled and not loop.emitted
    assert loop.code_path == "compiled (step_loop.cpp), CasADi's generated code"
    u_series = np.linspace(-1.0, 1.0, 50)[:, None]
    x_end, y = loop.run(np.array([0.5]), u_series, np.zeros(0))
    states, outputs = steps.run_steps(fn, np.array([0.5]), (u_series.T.copy(), np.zeros((0, 50))), 50)
    np.testing.assert_allclose(y, outputs.T, rtol=1e-15)
    np.testing.assert_allclose(x_end, states[:, -1], rtol=1e-15)


@needs_gxx
def test_the_chains_steps_are_written_out_and_give_the_virtual_machines_numbers(monkeypatch):
    """Every step the chain runs (classical and cylindrical washouts, the 3-DOF's sample model and
    forward kinematics, the robot's head path, the perception sensors) is compiled from its own
    instructions and gives, on its inputs in the run, CasADi's virtual machine's numbers bit for
    bit (so compiled and Python runs agree exactly wherever these steps decide)."""
    from conftest import ROOT

    from workbench.chain import run_study
    from workbench.study import load_study

    monkeypatch.setenv("WORKBENCH_NATIVE", "require")
    seen, run = {}, steps.StepLoop.run

    def spy(loop, x0, u, c):
        seen.setdefault(loop.step.name(), (loop, np.array(x0, dtype=float), np.array(u[:2000]), np.array(c)))
        return run(loop, x0, u, c)

    monkeypatch.setattr(steps.StepLoop, "run", spy)
    for name in ("pneumatic_3dof_paper", "pneumatic_3dof_tracked", "cms_lateral_step"):
        assert run_study(load_study(ROOT / "studies" / f"{name}.toml")).perception.metrics   # the sensors
    assert {"washout_exact_10", "pneumatic_3dof_sample", "pneumatic_3dof_follow", "cylindrical_step_10",
            "head_path"} <= set(seen) and any(k.startswith("sensors_") for k in seen)
    for name, (loop, x0, u, c) in seen.items():
        assert loop.emitted, name
        x_end, y = run(loop, x0, u, c)
        coefficients = np.broadcast_to(c[:, None], (c.size, len(u)))
        states, outputs = steps.run_steps(loop.step, x0, (u.T.copy(), coefficients), len(u))
        _assert_same_bits(y, outputs.T, name)
        _assert_same_bits(x_end, states[:, -1], name)
