"""KR 500-class robot with cabin: forward kinematics, home pose, best-feasible-motion IK."""

import math
import os
import platform
import shutil
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT
from scipy.spatial.transform import Rotation

from workbench.evaluation.limits import mean_jerk
from workbench.platforms.serial_robot import IkParams, SerialRobot, best_feasible_motion
from workbench.rotations import rotation_zyx

ROBOT = SerialRobot()
LIMITS = tuple(np.array(col) for col in zip(*(lim.row() for lim in ROBOT.axis_limits)))  # q_min .. j_max
TOL = 1e-9


def test_forward_kinematics_at_poses_checked_by_hand():
    g = ROBOT.geometry
    flange = np.array([g.a1_m + g.a2_m + g.d4_m + g.d6_m, 0.0, g.axis2_height_m + g.a3_m])  # (3.115, 0, 1.1)
    head0 = flange + np.array(g.head_offset_m)
    np.testing.assert_allclose(ROBOT.head(np.zeros(6)).position_m, head0, atol=1e-12)
    # A1 = +90 deg turns the whole arm to +y.
    np.testing.assert_allclose(ROBOT.head(np.radians([90, 0, 0, 0, 0, 0])).position_m,
                               [0.0, head0[0], head0[2]], atol=1e-12)
    # A2 = -90 deg raises the upper arm vertical and the forearm (still in line) with it: the elbow
    # offset a3 now points backwards, the flange's x axis up and its z axis backwards.
    st = ROBOT.head(np.radians([0, -90, 0, 0, 0, 0]))
    off = g.head_offset_m
    mount = rotation_zyx(np.array(g.head_rotation_rad))  # head in the flange frame
    np.testing.assert_allclose(st.rotation @ mount.T @ [1, 0, 0], [0, 0, 1], atol=1e-12)  # flange x points up
    np.testing.assert_allclose(st.position_m, [g.a1_m - g.a3_m - off[2], 0.0,
                                               g.axis2_height_m + g.a2_m + g.d4_m + g.d6_m + off[0]],
                               atol=1e-12)
    # A2 = -90, A3 = +90: upper arm vertical, forearm horizontal forward again.
    st = ROBOT.head(np.radians([0, -90, 90, 0, 0, 0]))
    np.testing.assert_allclose(st.rotation, mount, atol=1e-12)  # flange frame = F_0
    np.testing.assert_allclose(st.position_m, [g.a1_m + g.d4_m + g.d6_m + off[0], 0.0,
                                               g.axis2_height_m + g.a2_m + g.a3_m + off[2]], atol=1e-12)


def test_home_pose_puts_the_head_at_2_5_m_inside_every_limit():
    st = ROBOT.head(ROBOT.home_q)
    assert math.hypot(st.position_m[0], st.position_m[1]) == pytest.approx(2.5, abs=1e-12)
    np.testing.assert_allclose(st.rotation, np.eye(3), atol=1e-12)  # level, facing +x
    lo, hi, *_ = LIMITS
    assert np.all(ROBOT.home_q > lo) and np.all(ROBOT.home_q < hi)
    np.testing.assert_allclose(st.felt_specific_force_mps2(9.81), [0, 0, 9.81], atol=1e-12)


def test_head_velocity_and_acceleration_match_finite_differences():
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, dq, ddq = ROBOT.home_q + rng.uniform(-0.4, 0.4, 6), rng.normal(size=6), rng.normal(size=6)
        st = ROBOT.head(q, dq, ddq)
        path = lambda t, q=q, dq=dq, ddq=ddq: q + dq * t + 0.5 * ddq * t * t
        h = 1e-4
        pos = lambda t, path=path: ROBOT.head(path(t)).position_m
        np.testing.assert_allclose((pos(h) - pos(-h)) / (2 * h), st.velocity_mps, atol=1e-7)
        np.testing.assert_allclose((pos(h) - 2 * pos(0) + pos(-h)) / h**2, st.acceleration_mps2, atol=1e-5)
        w = lambda t, path=path, dq=dq, ddq=ddq: ROBOT.head(path(t), dq + ddq * t).angular_velocity_radps
        np.testing.assert_allclose((w(h) - w(-h)) / (2 * h), st.angular_acceleration_radps2, atol=1e-6)
        rot = lambda t, path=path: ROBOT.head(path(t)).rotation
        skew = (rot(h) - rot(-h)) / (2 * h) @ rot(0).T
        np.testing.assert_allclose([skew[2, 1], skew[0, 2], skew[1, 0]], st.angular_velocity_radps, atol=1e-7)


def _reference_from_joints(t, q, dq, ddq):
    states = [ROBOT.head(q[k], dq[k], ddq[k]) for k in range(len(t))]
    euler = np.array([Rotation.from_matrix(s.rotation).as_euler("ZYX")[::-1] for s in states])
    get = lambda name: np.array([getattr(s, name) for s in states])
    return (get("position_m"), euler, get("velocity_mps"), get("angular_velocity_radps"),
            get("acceleration_mps2"), get("angular_acceleration_radps2"))


def test_ik_reproduces_a_feasible_reference():
    """A reference made by FK of a smooth joint motion (well inside the limits) is tracked to
    0.1 mm / 0.1 mrad once the start transient (the robot starts at rest; the task error decays
    at 3 rad/s) has died out (measured 2.6e-5 m, 2.5e-5 rad)."""
    dt = 0.004
    t = np.arange(0, 6, dt)
    amp = np.radians([10, 5, 5, 5, 5, 5])
    w = np.array([0.7, 0.9, 1.1, 0.5, 1.3, 0.8])
    q = ROBOT.home_q + amp * np.sin(np.outer(t, w))
    dq = amp * w * np.cos(np.outer(t, w))
    ddq = -amp * w * w * np.sin(np.outer(t, w))
    motion = best_feasible_motion(ROBOT, t, *_reference_from_joints(t, q, dq, ddq))
    settled = t > 4.0
    assert np.abs(motion.task_error[settled, :3]).max() < 1e-4
    assert np.abs(motion.task_error[settled, 3:]).max() < 1e-4
    assert not motion.braked.any()


def _assert_joint_limits(m):
    lo, hi, v, a, j = LIMITS
    assert np.isfinite(m.q_rad).all()
    assert np.all(m.q_rad >= lo - TOL) and np.all(m.q_rad <= hi + TOL)
    assert np.all(np.abs(m.dq_radps) <= v * (1 + TOL))
    assert np.all(np.abs(m.ddq_radps2) <= a * (1 + TOL))
    dt = m.t_s[1] - m.t_s[0]
    assert np.all(np.abs(mean_jerk(m.ddq_radps2, dt)) <= j * (1 + TOL))


COMPILED = [False, pytest.param(True, marks=pytest.mark.skipif(shutil.which("g++") is None,
                                                               reason="no g++ here"))]


@pytest.mark.parametrize("compiled", COMPILED)
@pytest.mark.parametrize("seed", range(4))
def test_joint_limits_hold_on_infeasible_references(seed, compiled):
    """Seeded random head references with large steps (metres, radians): the robot follows as
    best it can and never leaves a joint limit."""
    rng = np.random.default_rng(seed)
    dt = 0.004
    t = np.arange(0, 6, dt)
    home = ROBOT.head(ROBOT.home_q).position_m
    n_steps = 6
    idx = np.minimum((t / t[-1] * n_steps).astype(int), n_steps - 1)
    pos = home + rng.uniform(-2.0, 2.0, size=(n_steps, 3))[idx]
    euler = rng.uniform(-1.5, 1.5, size=(n_steps, 3))[idx]
    zero = np.zeros_like(pos)
    vel = rng.normal(scale=3.0, size=pos.shape)
    motion = best_feasible_motion(ROBOT, t, pos, euler, vel, zero, zero, zero, IkParams(period_s=dt),
                                  compiled=compiled)
    _assert_joint_limits(motion)
    # It did try: the joints moved substantially towards the targets.
    assert np.abs(motion.q_rad - ROBOT.home_q).max() > 0.3


@pytest.mark.skipif(shutil.which("g++") is None, reason="no g++ here")
def test_compiled_ik_loop_computes_the_python_loop_motion():
    """Infeasible references (braking, active bounds, jerk yielding): the compiled loop gives
    the Python loop's motion; resumed in mid-run with a given wish (as after a period whose
    active set did not settle), it continues the same motion."""
    rng = np.random.default_rng(5)
    dt = 0.004
    t = np.arange(0, 3, dt)
    home = ROBOT.head(ROBOT.home_q).position_m
    idx = np.minimum((t / t[-1] * 4).astype(int), 3)
    pos, euler = home + rng.uniform(-1.5, 1.5, size=(4, 3))[idx], rng.uniform(-1.0, 1.0, size=(4, 3))[idx]
    zero = np.zeros_like(pos)
    runs = [best_feasible_motion(ROBOT, t, pos, euler, zero, zero, zero, zero, IkParams(period_s=dt),
                                 compiled=c)
            for c in (False, True)]
    assert runs[0].braked.any()
    np.testing.assert_array_equal(runs[1].braked, runs[0].braked)
    for name in ("q_rad", "dq_radps", "ddq_radps2", "task_error"):
        np.testing.assert_allclose(getattr(runs[1], name), getattr(runs[0], name), rtol=0, atol=1e-12)

    from workbench.platforms import ik_native
    from workbench.platforms.box_qp import BoxSolver
    from workbench.platforms.serial_robot import _ik_period
    from workbench.steps import InPlaceCall

    fn = _ik_period(ROBOT, IkParams(period_s=dt))
    k0, full = 300, runs[1]
    state = np.concatenate([full.q_rad[k0], full.dq_radps[k0], full.ddq_radps2[k0]])
    refs = np.hstack([pos, euler, zero, zero, zero, zero])
    period = InPlaceCall(fn)
    for buffer, x in zip(period.inputs, (state[:6], state[6:12], state[12:], refs[k0])):
        buffer[:] = x
    period()
    wish = BoxSolver(*period.outputs[:4])()
    out = [np.zeros((len(t), 6)) for _ in range(4)] + [np.zeros((len(t), 6), dtype=np.uint8)]
    loop = ik_native.CompiledIk(ik_native.load(fn), np.column_stack(LIMITS), dt)
    assert loop.run(k0, state, refs, wish, out) == len(t)
    np.testing.assert_array_equal(out[0][k0:], full.q_rad[k0:])
    np.testing.assert_array_equal(out[4][k0:].astype(bool), full.braked[k0:])


@pytest.mark.parametrize("compiled", COMPILED)
def test_box_least_squares_matches_scipy_on_random_problems(compiled):
    from scipy.optimize import lsq_linear

    from workbench.platforms.box_qp import BoxSolver, box_least_squares_py

    rng = np.random.default_rng(7)
    h, g, lo, hi = np.zeros((6, 6)), np.zeros(6), np.zeros(6), np.zeros(6)
    solve = BoxSolver(h, g, lo, hi, compiled=compiled)
    active = 0
    for _ in range(500):
        a, b = rng.normal(size=(12, 6)), 3 * rng.normal(size=12)
        h[:], g[:] = a.T @ a, a.T @ b
        lo[:], hi[:] = -rng.uniform(0, 1, 6), rng.uniform(0, 1, 6)
        x = solve()
        assert x is not None
        np.testing.assert_allclose(x, lsq_linear(a, b, bounds=(lo, hi), method="bvls").x, atol=1e-10)
        np.testing.assert_allclose(x, box_least_squares_py(h, g, lo, hi), rtol=0, atol=1e-12)
        active += np.any((x == lo) | (x == hi))
    assert active > 400   # most problems have active bounds


def test_rotation_vector_matches_scipy_from_zero_to_pi():
    import casadi as ca
    from scipy.spatial.transform import Rotation

    from workbench.platforms.serial_robot import _rotation_vector

    r = ca.SX.sym("r", 3, 3)
    log = ca.Function("log", [r], [_rotation_vector(r)])
    rng = np.random.default_rng(3)
    for angle in (0.0, 1e-9, 1e-4, 1e-3, 0.1, 1.0, 3.0, 3.01, 3.1, 3.14, np.pi - 1e-6):
        for _ in range(4):
            axis = rng.normal(size=3)
            rotvec = angle * axis / np.linalg.norm(axis)
            got = np.asarray(log(Rotation.from_rotvec(rotvec).as_matrix())).ravel()
            np.testing.assert_allclose(got, rotvec, atol=1e-9)


def test_felt_cues_over_a_run_match_the_per_sample_head_state():
    rng = np.random.default_rng(0)
    q = ROBOT.home_q + 0.2 * rng.normal(size=(5, 6))
    dq, ddq = rng.normal(size=(5, 6)), rng.normal(size=(5, 6))
    pos, rot, felt = ROBOT.felt_cues(q, dq, ddq, 9.81)
    for k in range(5):
        st = ROBOT.head(q[k], dq[k], ddq[k])
        np.testing.assert_allclose(pos[k], st.position_m, atol=1e-12)
        np.testing.assert_allclose(rot[k], st.rotation, atol=1e-12)
        np.testing.assert_allclose(felt[k],
                                   np.r_[st.felt_specific_force_mps2(9.81), st.felt_angular_velocity_radps()],
                                   atol=1e-10)


def test_every_pose_the_joints_give_is_inside_the_reach_and_a_straight_arm_is_on_its_edge():
    robot = SerialRobot()
    rng = np.random.default_rng(5)
    lo = np.array([lim.min_position for lim in robot.axis_limits])
    hi = np.array([lim.max_position for lim in robot.axis_limits])
    q = lo + (hi - lo) * rng.random((200, 6))
    heads = [robot.head(qk) for qk in q]
    excess = robot.reach_excess_m(np.array([h.position_m for h in heads]),
                                  np.array([h.rotation for h in heads]))
    assert excess.max() <= 1e-9 and excess.min() < -0.1
    g = robot.geometry
    straight = robot.home_q.copy()
    straight[2] = math.atan2(g.a3_m, g.d4_m)   # the forearm in line with the upper arm
    head = robot.head(straight)
    assert abs(robot.reach_excess_m(head.position_m[None], head.rotation[None])[0]) < 1e-9


def test_the_seeds_lateral_step_commands_a_head_path_beyond_the_arm_and_the_report_says_so(tmp_path):
    """Issue finding on `studies/cms_lateral_step.toml` (seed 000 §II-C input) with the washout as
    the seed prints it (``translation_frame = "cabin"``): the desired head rises about 1 m and the
    wrist centre would have to be up to about 0.46 m beyond the arm's reach for about 4.7 s. The
    report gives that share and the worst excess. With the default frame the path stays inside."""
    import json

    from conftest import STUDIES

    from workbench.chain import run_study
    from workbench.reports.run_report import write_run
    from workbench.study import load_study, parse_study, read_study_document

    path = STUDIES / "cms_lateral_step.toml"
    doc = read_study_document(path)
    doc["cueing"]["translation_frame"] = "cabin"
    result = run_study(parse_study(doc, path))
    reach = result.realisation.diagnostics["reach"]
    assert 3.5 < reach["commanded_outside_s"] < 6.0 and 0.35 < reach["worst_excess_m"] < 0.55
    assert result.t_s[0] < reach["worst_at_s"] < result.t_s[-1]
    out = write_run(result, tmp_path / "out", plots=False)
    report = json.loads((out / "report.json").read_text())
    assert report["diagnostics"]["reach"] == pytest.approx(reach)
    assert "Reach: commanded outside s" in (out / "report.md").read_text()
    inside = run_study(load_study(path)).realisation.diagnostics["reach"]
    assert inside["commanded_outside_s"] == 0.0 and inside["worst_excess_m"] == 0.0


@pytest.mark.skipif(platform.machine() != "x86_64", reason="OpenBLAS's x86 kernels")
def test_robot_motion_does_not_depend_on_the_cpus_blas_kernel():
    """The IK amplifies round-off (1e-12 relative noise on the lap's input moves joints by radians
    within seconds), so nothing before it may depend on CPU-specific arithmetic. Before the
    filters' matrix exponential moved to CasADi's own arithmetic, OpenBLAS's kernel choice
    changed the lateral step's A1 peak in the 9th digit (Sandybridge kernel 0.4095930568,
    Haswell/Zen kernels 0.4095930599) and the lap's by 5 %."""
    script = ("import hashlib, numpy as np\n"
              "from workbench.study import load_study\nfrom workbench.chain import run_study\n"
              "r = run_study(load_study('studies/cms_lateral_step.toml'))\n"
              "print(hashlib.sha256(np.ascontiguousarray(r.realisation.motion.position).tobytes()).hexdigest())")
    run = lambda kernel: subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True,
                                        text=True, check=True,
                                        env={**os.environ, "OPENBLAS_CORETYPE": kernel}).stdout
    prints = {run(kernel) for kernel in ("", "Sandybridge")}
    assert len(prints) == 1, prints


@pytest.mark.skipif(shutil.which("g++") is None, reason="counts the compiled loop's hand-overs to Python")
def test_the_box_least_squares_settles_on_every_period_of_the_monza_lap(monkeypatch):
    """The compiled IK loop hands a period to scipy's BVLS only where its box least squares does
    not settle; the exact active set settles on all 20,695 periods of the seed's lap (the former
    clip-and-resolve iteration failed on 402 of them)."""
    from workbench.chain import run_study
    from workbench.platforms import ik_native
    from workbench.study import load_study

    calls = []
    run = ik_native.CompiledIk.run
    monkeypatch.setattr(ik_native.CompiledIk, "run", lambda self, *args: calls.append(1) or run(self, *args))
    result = run_study(load_study(ROOT / "studies" / "cms_f1_lap.toml"))
    assert result.limits_passed and len(calls) == 1
