"""Ruckig tracking and its safety guarantee; start/park phases; servo lag; felt cues."""


import numpy as np
import pytest
import ruckig
from conftest import PAPER_STUDY, ROOT
from hypothesis import given, settings
from hypothesis import strategies as st

from workbench.chain import run_study
from workbench.evaluation.limits import AxisLimits
from workbench.study import load_study
from workbench.tracking import RuckigTracker, TrackedMotion, ruckig_native
from workbench.tracking.ruckig_tracker import _position_range, stop_excursion_bound
from workbench.tracking.servo import ServoLag, apply_servo

LIM = AxisLimits(-0.1, 0.1, 0.2, 2.0, 20.0)
DT = 0.01
TOL = 1e-9  # relative tolerance of the limit checks on sampled output (floating point only)
# Both implementations of the safety filter: Python, and compiled against Ruckig's C++ library.
NATIVE = [False, pytest.param(True, marks=pytest.mark.skipif(ruckig_native.load() is None,
                                                             reason="no g++ here"))]


def _assert_within(out: TrackedMotion, lim: AxisLimits = LIM):
    for arr in (out.position_m, out.velocity_mps, out.acceleration_mps2, out.jerk_mps3):
        assert np.isfinite(arr).all()
    span = lim.max_position - lim.min_position
    assert out.position_m.min() >= lim.min_position - TOL * span
    assert out.position_m.max() <= lim.max_position + TOL * span
    assert np.abs(out.velocity_mps).max() <= lim.max_velocity * (1 + TOL)
    assert np.abs(out.acceleration_mps2).max() <= lim.max_acceleration * (1 + TOL)
    assert np.abs(out.jerk_mps3).max() <= lim.max_jerk * (1 + TOL)


def test_ruckig_community_edition_does_not_enforce_position_limits():
    # Why the safety filter exists: with max_position = 0.1 a target at 0.5 is still reached.
    otg, inp, traj = ruckig.Ruckig(1), ruckig.InputParameter(1), ruckig.Trajectory(1)
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [0.0], [0.0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [0.5], [0.0], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [0.2], [2.0], [20.0]
    inp.min_position, inp.max_position = [-0.1], [0.1]
    otg.calculate(inp, traj)
    assert traj.at_time(traj.duration)[0][0] == pytest.approx(0.5)


def _random_reference(rng, n, kind):
    t = np.arange(n) * DT
    if kind == "steps":
        p = np.repeat(rng.uniform(-0.3, 0.3, size=n // 50 + 1), 50)[:n]
    elif kind == "noise":
        p = rng.normal(scale=0.2, size=n)
    elif kind == "far":
        p = np.where(rng.uniform(size=n) < 0.5, 10.0, -10.0)
    elif kind == "smooth":   # within every limit: followed, Ruckig's trajectories last the preview
        w = 2 * np.pi * rng.uniform(0.3, 0.6)
        p = 0.05 * np.sin(w * t)
        return t, p[:, None], (0.05 * w * np.cos(w * t))[:, None], (-w * w * p)[:, None]
    else:  # "chirp" near the limits
        p = 0.099 * np.sin(2 * np.pi * (0.1 + 2.0 * t / t[-1]) * t)
    v = rng.normal(scale=5.0, size=n) if kind != "chirp" else np.gradient(p, DT)
    a = rng.normal(scale=50.0, size=n) if kind != "chirp" else np.gradient(v, DT)
    return t, p[:, None], v[:, None], a[:, None]


@pytest.mark.parametrize("native", NATIVE)
@pytest.mark.parametrize("kind", ["steps", "noise", "far", "chirp"])
@pytest.mark.parametrize("seed", range(5))
def test_limits_hold_on_adversarial_references(kind, seed, native):
    rng = np.random.default_rng(seed)
    t, p, v, a = _random_reference(rng, 1500, kind)
    out = RuckigTracker((LIM,), DT, preview_s=DT * rng.integers(1, 6), native=native).track(t, p, v, a)
    _assert_within(out)


@pytest.mark.skipif(ruckig_native.load() is None, reason="no g++ here")
@pytest.mark.parametrize("kind", ["steps", "noise", "far", "chirp", "smooth"])
@pytest.mark.parametrize("previews", [3, 10])
def test_compiled_filter_computes_the_python_filter_states(kind, previews):
    """The compiled filter, which takes Ruckig's step 2 alone where the trajectory lasts the
    preview (``planned_to_preview``), gives the states of the Python filter, which asks Ruckig's
    whole calculation every period."""
    rng = np.random.default_rng(11)
    t, p, v, a = _random_reference(rng, 1500, kind)
    p, v, a = (np.hstack([x, -0.5 * x]) for x in (p, v, a))
    lims = (LIM, AxisLimits(-0.05, 0.2, 0.3, 3.0, 40.0))
    runs = [RuckigTracker(lims, DT, preview_s=previews * DT, native=n).track(t, p, v, a)
            for n in (False, True)]
    assert runs[0].braking.any() or kind == "smooth"   # the filter's braking branch is exercised
    np.testing.assert_array_equal(runs[0].braking, runs[1].braking)
    for name in ("position_m", "velocity_mps", "acceleration_mps2"):
        np.testing.assert_allclose(getattr(runs[1], name), getattr(runs[0], name), rtol=0, atol=1e-12)
    # One period of all axes at once (the robot's IK loop) equals the per-axis step.
    py, cc = (RuckigTracker(lims, DT, native=n) for n in (False, True))
    for k in range(0, 1400, 7):
        state = runs[0].position_m[k], runs[0].velocity_mps[k], runs[0].acceleration_mps2[k]
        ref = p[k + 1], v[k + 1], a[k + 1]
        for x, y in zip(py.step_all(*state, *ref), cc.step_all(*state, *ref)):
            np.testing.assert_allclose(y, x, rtol=0, atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(v=st.floats(-0.2, 0.2), a=st.floats(-2.0, 2.0), p=st.floats(-0.1, 0.1))
def test_stop_excursion_bound_contains_the_planned_stop(v, a, p):
    """The shortcut that proves a state safe without planning its stop is never optimistic."""
    tracker = RuckigTracker((LIM,), DT, native=False)
    traj = tracker._stop(0, p, v, a)
    lo, hi = (p, p) if traj is None else _position_range(traj, p)
    reach = stop_excursion_bound(v, a, LIM)
    assert p - reach <= lo + 1e-15 and hi - 1e-15 <= p + reach


@settings(max_examples=40, deadline=None)
@given(
    refs=st.lists(st.floats(-5.0, 5.0, allow_nan=False), min_size=2, max_size=60),
    vel=st.floats(-50, 50),
    preview=st.integers(1, 8),
    start=st.floats(-0.1, 0.1),
    native=st.booleans() if ruckig_native.load() is not None else st.just(False),
)
def test_property_limits_hold_for_any_finite_reference(refs, vel, preview, start, native):
    p = np.repeat(np.array(refs), 7)[:, None]
    t = np.arange(p.shape[0]) * DT
    v = np.full_like(p, vel)
    out = RuckigTracker((LIM,), DT, preview_s=preview * DT, native=native).track(
        t, p, v, -v, start_position_m=[start])
    _assert_within(out)


def test_feasible_smooth_reference_is_tracked_closely():
    # p = A (1 - cos w t)^2 starts at rest with zero acceleration, as the tracker does; peaks
    # 0.06 m/s, 0.1 m/s^2 and 0.2 m/s^3 are far inside the limits.
    t = np.arange(2000) * DT
    w, amp = 1.0, 0.02
    c, s_ = np.cos(w * t), np.sin(w * t)
    p = (amp * (1 - c) ** 2)[:, None]
    v = (2 * amp * w * (1 - c) * s_)[:, None]
    a = (2 * amp * w * w * (s_**2 + (1 - c) * c))[:, None]
    out = RuckigTracker((LIM,), DT).track(t, p, v, a)
    assert np.abs(out.position_m - p).max() < 1e-6
    assert np.abs(out.velocity_mps - v).max() < 1e-5
    assert not out.braking.any()


def test_infeasible_step_is_followed_at_the_limits_with_bang_bang_jerk():
    t = np.arange(300) * DT
    p = np.where(t >= 0.5, 0.09, 0.0)[:, None]
    out = RuckigTracker((LIM,), DT).track(t, p, np.zeros_like(p), np.zeros_like(p))
    _assert_within(out)
    assert out.position_m[-1, 0] == pytest.approx(0.09, abs=1e-12)
    jerk = np.round(out.jerk_mps3[:, 0], 9)
    # Time-optimal: jerk only at +-20 m/s^3 (or 0 on cruise/hold phases, or a partial period at a switch).
    assert np.count_nonzero(np.isclose(np.abs(jerk), 20.0)) >= 15
    assert np.abs(out.velocity_mps).max() == pytest.approx(0.2, rel=1e-9)  # cruises at the velocity limit
    assert np.abs(out.acceleration_mps2).max() == pytest.approx(2.0, rel=1e-9)


def test_reference_outside_the_range_parks_at_the_edge():
    t = np.arange(400) * DT
    p = np.full((400, 1), 0.5)
    out = RuckigTracker((LIM,), DT).track(t, p, np.zeros_like(p), np.zeros_like(p))
    _assert_within(out)
    assert out.position_m[-1, 0] == pytest.approx(0.1, abs=1e-12)


def test_move_and_stop_start_and_end_at_rest():
    tr = RuckigTracker((LIM, LIM), DT)
    m = tr.move(0.0, [0.0, 0.05], [0.08, -0.09])
    np.testing.assert_array_equal(m.position_m[-1], [0.08, -0.09])
    assert np.all(m.velocity_mps[[0, -1]] == 0) and np.all(m.acceleration_mps2[[0, -1]] == 0)
    _assert_within(m)
    s = tr.stop(1.0, [0.0, 0.05], [0.2, -0.15], [-0.5, 0.5])
    assert np.all(s.velocity_mps[-1] == 0) and np.all(s.acceleration_mps2[-1] == 0)
    _assert_within(s)


@pytest.mark.parametrize("lag", [ServoLag("first_order", time_constant_s=0.1),
                                 ServoLag("second_order", omega_n_radps=10.0, zeta=1.0)])
def test_servo_lag_of_a_ramp_settles_on_it_with_the_expected_delay(lag):
    t = np.arange(1000) * DT
    u = np.clip(t - 1.0, 0, None)[:, None] * 0.01
    du = np.where(t >= 1.0, 0.01, 0.0)[:, None]
    m = TrackedMotion(t, u, du, np.zeros_like(u), np.zeros_like(u), np.zeros(u.shape, bool))
    out = apply_servo((lag,), m, DT)
    # Steady ramp error = slope x (tau, or 2 zeta / w_n for the second-order lag).
    delay = lag.time_constant_s if lag.kind == "first_order" else 2 * lag.zeta / lag.omega_n_radps
    assert u[-1, 0] - out.position_m[-1, 0] == pytest.approx(0.01 * delay, rel=1e-3)
    assert out.velocity_mps[-1, 0] == pytest.approx(0.01, rel=1e-3)
    later = t > 1.2  # away from the kink of the ramp at t = 1 s
    np.testing.assert_allclose(np.gradient(out.position_m[:, 0], DT)[later], out.velocity_mps[later, 0],
                               atol=1e-5)


@pytest.mark.parametrize("a, b", [(np.array([[-20.0]]), np.array([20.0])),
                                  (np.array([[0.0, 1.0], [-900.0, -42.0]]), np.array([0.0, 900.0]))])
def test_servo_response_is_the_first_order_holds_recursion(a, b):
    """The servo's compiled step (``foh_advance_sx`` over the run) gives the states of
    ``FirstOrderHold.run`` (chunked powers of Phi, an independent evaluation) to round-off, on an
    input with fast and slow parts."""
    from workbench.cueing.filters import FirstOrderHold
    from workbench.tracking.servo import _response

    rng = np.random.default_rng(1)
    u = np.cumsum(np.cumsum(rng.standard_normal(20001))) * 1e-6
    u -= u[0]
    reference = FirstOrderHold(a, b, 0.001).run(u)
    np.testing.assert_allclose(_response(a, b, u, 0.001), reference, rtol=0,
                               atol=1e-13 * np.abs(reference).max())


@pytest.fixture(scope="module")
def tracked_calm_run():
    """The default study, calm (scale 0.2), with Ruckig tracking and no servo lag."""
    text = PAPER_STUDY.read_text().replace("scale = { x = 0.5, y = 0.5, z = 0.5 }",
                                           "scale = { x = 0.2, y = 0.2, z = 0.2 }")
    text += '\n[tracking]\ntracker = "ruckig"\njerk_mps3 = 20.0\n'
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "calm_tracked.toml"
        path.write_text(text)
        return run_study(load_study(path))


def test_felt_cues_of_a_calm_reference_equal_the_commanded(tracked_calm_run):
    cues = {f.axis: f for f in tracked_calm_run.commanded_fidelity}
    # Tolerances: 1 % of the 1.96 m/s^2 peak scaled surge cue for specific force, and 2e-3 rad/s
    # (0.1 deg/s, below the 3 deg/s canal threshold) for angular velocity.
    for axis in ("fx", "fy", "fz"):
        assert cues[axis].rms_error < 0.02, (axis, cues[axis])
    for axis in ("wx", "wy", "wz"):
        assert cues[axis].rms_error < 2e-3, (axis, cues[axis])
    assert cues["fx"].correlation > 0.999 and cues["fx"].delay_s == pytest.approx(0.0, abs=0.011)
    assert tracked_calm_run.passed and tracked_calm_run.reference_limits.passed


def test_start_and_park_phases_begin_and_end_at_rest(tracked_calm_run):
    rest = [a.rest for a in tracked_calm_run.platform.axes]
    phases = tracked_calm_run.realisation.phases
    for name, phase in phases.items():
        assert np.all(phase.velocity[[0, -1]] == 0) or name == "park"
        assert np.all(phase.velocity[-1] == 0) and np.all(phase.acceleration[-1] == 0)
    np.testing.assert_allclose(phases["park"].position[-1], rest, atol=1e-12)
    np.testing.assert_allclose(phases["start"].position[0], rest, atol=1e-12)


def test_start_phase_moves_from_a_distinct_park_position(tmp_path):
    text = PAPER_STUDY.read_text()
    text = text.replace('kind = "cruise"\nduration_s = 6.0', 'kind = "cruise"\nduration_s = 1.0')
    text += '\n[tracking]\ntracker = "ruckig"\npark_m = [0.70, 0.75, 0.75]\n'
    path = tmp_path / "parked.toml"
    path.write_text(text)
    res = run_study(load_study(path))
    start, park = res.realisation.phases["start"], res.realisation.phases["park"]
    np.testing.assert_allclose(start.position[0], [0.70, 0.75, 0.75], atol=1e-12)
    np.testing.assert_allclose(start.position[-1], res.realisation.motion.position[0], atol=1e-12)
    assert start.t_s[-1] == pytest.approx(res.t_s[0]) and start.t_s[0] < 0
    np.testing.assert_allclose(park.position[-1], [0.70, 0.75, 0.75], atol=1e-12)
    assert np.all(start.velocity[[0, -1]] == 0)
    assert res.phase_limits["start"].passed and res.phase_limits["park"].passed


def test_a_servo_that_leaves_the_legs_behind_fails_motion_as_commanded(tmp_path):
    """The gap is each leg as it moves (after its servo lag) behind its reference: with a 1000 s
    time constant the legs barely move, and the run used to PASS 'motion as commanded' because
    the gap was the tracker's output, before the servo. The shipped 30 ms lag passes."""
    shipped = (ROOT / "studies" / "pneumatic_3dof_tracked.toml").read_text()
    for tau, passed in ((1e3, False), (0.03, True)):
        path = tmp_path / "lagging.toml"
        path.write_text(shipped.replace("time_constant_s = 0.03", f"time_constant_s = {tau}"))
        res = run_study(load_study(path))
        gap = max(c.peak for c in res.tolerances if c.name.endswith(".gap"))
        actuated, reference = res.realisation.motion.position, res.realisation.reference.position
        assert gap == pytest.approx(np.abs(actuated - reference).max(), rel=1e-12)
        assert res.limits_passed and res.tolerances_passed is passed, (tau, gap)


def test_a_target_one_constant_jerk_period_reaches_is_where_ruckig_ends():
    """Where the preview is one period and constant jerk over it leads to the target inside the
    limits, the filter takes the target without calling Ruckig (the serial robot's IK asks for such
    targets): Ruckig's own trajectory there gives the same state to 1e-9, on random states; other
    targets still go to Ruckig."""
    from workbench.tracking import ruckig_tracker

    lim = AxisLimits(-1.0, 1.0, 1.5, 3.0, 30.0)
    dt = 0.004
    tracker = RuckigTracker((lim,), dt, native=False)
    rng = np.random.default_rng(3)
    shortcut = 0
    for _ in range(300):
        p, v, a = rng.uniform(-0.5, 0.5), rng.uniform(-1.2, 1.2), rng.uniform(-2.5, 2.5)
        j = rng.uniform(-35.0, 35.0)
        at = a + j * dt
        vt, pt = v + a * dt + j * dt**2 / 2, p + v * dt + a * dt**2 / 2 + j * dt**3 / 6
        taken = tracker._toward(0, p, v, a, pt, vt, at, dt)
        reachable = ruckig_tracker.one_jerk_segment(lim, dt, p, v, a, pt, vt, at)
        shortcut += reachable
        if reachable:
            assert taken == (pt, vt, at)
            saved = ruckig_tracker.one_jerk_segment
            try:
                ruckig_tracker.one_jerk_segment = lambda *args: False
                by_ruckig = tracker._toward(0, p, v, a, pt, vt, at, dt)
            finally:
                ruckig_tracker.one_jerk_segment = saved
            np.testing.assert_allclose(by_ruckig, taken, rtol=0, atol=1e-9)
        else:
            assert abs(j) > lim.max_jerk or abs(at) > lim.max_acceleration or abs(vt) > lim.max_velocity \
                or abs(v - a * a / (2 * j)) > lim.max_velocity
    assert 150 < shortcut < 300
