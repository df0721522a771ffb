"""The Stewart hexapod: kinematics against its definition, symmetry, forward kinematics, limits,
bad geometry, and the whole chain (OMCT, report contract, compiled twin)."""

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT

from workbench import registry
from workbench.chain import run_study
from workbench.cueing.classical import Axes, ClassicalWashoutParams, SpecificForceShaping
from workbench.errors import InputError
from workbench.omct import OMCT_TESTS, analytic_omct, run_omct
from workbench.platforms.stewart_6dof import Stewart6Dof, Stewart6DofGeometry, Stewart6DofSpec
from workbench.reports.run_report import report_dict
from workbench.rotations import rotation_zyx
from workbench.study import Study, load_study
from workbench.tracking.spec import TrackingSpec

HOBBY = ROOT / "studies" / "hexapod_hobby.toml"
SIM = ROOT / "studies" / "hexapod_driving_sim.toml"


def _legs_by_definition(base, top, height, pose):
    """|(surge, sway, height + heave) + R top_i - base_i| for poses (N, 6), R = Rz Ry Rx."""
    p = pose[:, :3] + [0.0, 0.0, height]
    r = rotation_zyx(pose[:, 3:])
    return np.linalg.norm(p[:, None, :] + np.einsum("nij,kj->nki", r, top) - base, axis=2)


def _inside(kin, stroke_m, n, rng, scale):
    """n random poses whose legs are all within +-stroke_m of their neutral lengths."""
    out = []
    while sum(len(o) for o in out) < n:
        q = rng.uniform(-1, 1, (4 * n, 6)) * scale
        ok = np.all(np.abs(kin.legs(q) - kin.rest_actuator_m) <= stroke_m, axis=1)
        out.append(q[ok])
    return np.vstack(out)[:n]


@pytest.fixture(scope="module")
def hobby():
    return load_study(HOBBY)


@pytest.fixture(scope="module")
def kin(hobby):
    return hobby.platform.build().kinematics


def test_parametric_joints_lie_on_their_circles_in_mirrored_pairs(kin, hobby):
    geo = hobby.platform.geometry
    for joints, radius, spacing in ((kin.base_m, geo.base_radius_m, geo.base_pair_spacing_m),
                                    (kin.top_m, geo.top_radius_m, geo.top_pair_spacing_m)):
        np.testing.assert_allclose(np.linalg.norm(joints[:, :2], axis=1), radius, rtol=1e-12)
        assert np.all(joints[:, 2] == 0.0)
        # Some other joint of the same side is exactly `spacing` away (its pair partner).
        gaps = np.linalg.norm(joints[:, None] - joints[None], axis=2) + np.eye(6) * 1e9
        np.testing.assert_allclose(gaps.min(axis=1), spacing, rtol=1e-12)


def test_legs_are_the_distance_between_their_joints(kin, hobby):
    rng = np.random.default_rng(1)
    q = rng.uniform(-1, 1, (500, 6)) * [0.1, 0.1, 0.05, 0.2, 0.2, 0.3]
    want = _legs_by_definition(kin.base_m, kin.top_m, hobby.platform.geometry.neutral_height_m, q)
    np.testing.assert_allclose(kin.legs(q), want, rtol=0, atol=1e-14)


def test_forward_kinematics_inverts_inverse_kinematics_in_few_newton_steps(kin):
    """10,000 random poses inside the hobby rig's workspace: Newton from the neutral pose, <= 6
    iterations and a leg residual below 1e-12 m on 99.9 % of them; the pose to 1e-10 m / rad."""
    poses = _inside(kin, 0.05, 10_000, np.random.default_rng(2), [0.12, 0.12, 0.06, 0.2, 0.2, 0.35])
    fk = kin.forward(kin.legs(poses))
    good = (fk.iterations <= 6) & (fk.residual_m < 1e-12)
    assert good.mean() >= 0.999 and fk.converged.all()
    np.testing.assert_allclose(fk.pose, poses, rtol=0, atol=1e-10)


def test_the_leg_jacobian_is_the_legs_derivative(kin):
    """dl/dq (from the twist Jacobian, which the condition number shares) against central
    differences of the legs by definition."""
    q = _inside(kin, 0.05, 200, np.random.default_rng(5), [0.12, 0.12, 0.06, 0.2, 0.2, 0.35])
    jac, h = kin.leg_jacobian(q), 1e-6
    for j in range(6):
        e = np.zeros(6)
        e[j] = h
        np.testing.assert_allclose(jac[:, :, j], (kin.legs(q + e) - kin.legs(q - e)) / (2 * h), atol=1e-8)


def test_forward_kinematics_says_when_no_pose_has_the_legs(kin):
    """Legs 1 and 2 of 0.1 m cannot span their top joints (0.46 m apart) from base joints 0.16 m
    apart: no pose exists, and Newton reports it instead of failing."""
    legs = np.tile(kin.rest_actuator_m, (3, 1))
    legs[1, :2] = 0.1
    fk = kin.forward(legs)
    assert fk.converged.tolist() == [True, False, True]
    assert fk.residual_m[1] > 1e-3 and np.isfinite(fk.pose).all()


@pytest.mark.parametrize("dof", range(6))
def test_leg_rates_and_accelerations_are_the_time_derivatives(kin, dof):
    """A smooth motion in every DOF at once (dominated by ``dof``): exact l', l'' against central
    differences, whose error falls as dt^2."""
    def pose(t):
        amp = np.full(6, 0.2) * [0.05, 0.05, 0.03, 0.1, 0.1, 0.1]
        amp[dof] *= 5
        w = 1.0 + 0.3 * np.arange(6)
        return (amp * np.sin(w * t[:, None] + np.arange(6)), amp * w * np.cos(w * t[:, None] + np.arange(6)),
                -amp * w * w * np.sin(w * t[:, None] + np.arange(6)))

    t = np.linspace(0.1, 3.0, 7)
    exact = kin.trajectory(t, *pose(t))
    errors = []
    for h in (1e-3, 5e-4):
        (lp, ln, l0) = (kin.legs(pose(t + s)[0]) for s in (h, -h, 0.0))
        errors.append((np.abs((lp - ln) / (2 * h) - exact.actuator_mps).max(),
                       np.abs((lp - 2 * l0 + ln) / h**2 - exact.actuator_mps2).max()))
    (v1, a1), (v2, a2) = errors
    assert v1 < 1e-5 and a1 < 1e-4
    assert 3.0 < v1 / v2 < 5.0 and 3.0 < a1 / a2 < 5.0   # second order: halving h quarters the error


def _mirror(joints):
    """The permutation taking each joint to the joint at its mirror image y -> -y."""
    mirrored = joints * [1.0, -1.0, 1.0]
    return [int(np.argmin(np.linalg.norm(joints - m, axis=1))) for m in mirrored]


@pytest.mark.parametrize("dof,sign", [(0, 1), (1, -1), (2, 1), (3, -1), (4, 1), (5, -1)])
def test_a_pure_motion_moves_the_legs_with_the_geometry_s_mirror_symmetry(kin, dof, sign):
    """The layout is symmetric about the x-z plane (checked). Under that mirror surge, heave and
    pitch keep their sign and sway, roll and yaw flip: leg i at pose q has the length of its
    mirror leg at the mirrored pose."""
    perm = _mirror(kin.base_m)
    assert perm == _mirror(kin.top_m) and sorted(perm) == list(range(6)) and perm != list(range(6))
    for amount in (0.02, -0.03) if dof < 3 else (0.05, -0.1):
        q = np.zeros((1, 6))
        q[0, dof] = amount
        mirrored = q.copy()
        mirrored[0, dof] *= sign
        np.testing.assert_allclose(kin.legs(q)[0], kin.legs(mirrored)[0][perm], atol=1e-14)


def test_heave_stretches_every_leg_alike_and_yaw_keeps_the_three_fold_symmetry(kin):
    up = kin.legs(np.array([[0, 0, 0.03, 0, 0, 0]]))[0]
    np.testing.assert_allclose(up, up[0], atol=1e-14)
    assert up[0] > kin.rest_actuator_m[0]
    # Turning the pose by 120 deg maps the layout onto itself: every other leg alike under yaw.
    yaw = kin.legs(np.array([[0, 0, 0, 0, 0, 0.1]]))[0]
    np.testing.assert_allclose(yaw[::2], yaw[0], atol=1e-14)
    np.testing.assert_allclose(yaw[1::2], yaw[1], atol=1e-14)
    assert abs(yaw[0] - yaw[1]) > 1e-3


def test_condition_number_grows_towards_a_singularity():
    """Raising the top towards full extension straightens the legs: they lose control of the
    horizontal motions, and the Jacobian's condition number grows."""
    kin = Stewart6Dof(Stewart6DofGeometry())
    heave = np.array([[0, 0, h, 0, 0, 0] for h in (0.0, 1.0, 3.0, 10.0)])
    cond = kin.condition_number(heave)
    assert np.all(np.diff(cond) > 0) and cond[-1] > 10 * cond[0]


def _study(spec, tracking=None, cueing=None):
    spec = spec if tracking is None else dataclasses.replace(spec, tracking=tracking)
    base = load_study(HOBBY)
    return dataclasses.replace(base, platform=spec, cueing=cueing or base.cueing)


def test_an_ideal_run_beyond_the_stroke_fails_naming_the_leg_and_the_amount(hobby):
    """Without tracking, twice the hobby study's scale asks the legs beyond their stroke: FAIL,
    with the legs beyond and by how much; the tracked run of the same stays inside."""
    loud = dataclasses.replace(hobby.cueing, specific_force=SpecificForceShaping(Axes(0.8, 0.8, 0.8)))
    ideal = run_study(_study(hobby.platform, TrackingSpec(), loud))
    assert not ideal.limits_passed and not ideal.passed
    beyond = [a for a in ideal.limits.axes if not a.passed]
    kinds = ("position", "velocity", "acceleration")
    assert beyond
    assert all(max(a.excess(k) for k in kinds) > 0 and a.first_violation is not None for a in beyond)
    report = report_dict(ideal, plots=False)
    worst = min(report["axes"], key=lambda a: a["margin_pct"]["position"])
    assert worst["margin_pct"]["position"] < 0 and worst["name"] in {a.name for a in beyond}
    tracked = run_study(_study(hobby.platform, cueing=loud))
    assert tracked.limits_passed and not tracked.reference_limits.passed


def test_the_report_gives_the_geometry_that_reproduces_the_legs_of_the_timeseries(tmp_path):
    """Contract, through `workbench run`: leg i = |(surge, sway, neutral height + heave) + R top_i
    - base_i| from report.json's platform and timeseries.csv's columns alone."""
    out = tmp_path / "run"
    command = [sys.executable, "-m", "workbench", "run", str(HOBBY), "--out", str(out), "--no-plots"]
    proc = subprocess.run(command, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((out / "report.json").read_text())
    table = np.genfromtxt(out / "timeseries.csv", delimiter=",", names=True)
    cols = {name: table[name] for name in table.dtype.names}
    platform = report["platform"]
    base, top = np.array(platform["base_joints_m"]), np.array(platform["top_joints_m"])
    assert base.shape == top.shape == (6, 3) and platform["type"] == "stewart_6dof"
    pose = np.column_stack([cols[k] for k in ("surge_m", "sway_m", "heave_m", "roll_rad", "pitch_rad",
                                              "yaw_rad")])
    legs = np.column_stack([cols[f"l{i}_m"] for i in range(1, 7)])
    np.testing.assert_allclose(_legs_by_definition(base, top, platform["neutral_height_m"], pose), legs,
                               atol=1e-9)
    assert all(f"l{i}_{u}" in cols for i in range(1, 7) for u in ("mps", "mps2"))
    fk = report["diagnostics"]["forward_kinematics"]
    assert fk["unconverged_samples"] == 0 and fk["max_residual_m"] < 1e-12
    cond = report["diagnostics"]["leg_jacobian_condition"]
    assert 1.0 < cond["neutral"] <= cond["max"] < 10.0
    assert report["tolerances"]["forward_kinematics.residual"]["pass"]


def test_yaw_surge_and_sway_reach_the_rider_as_the_linear_washout_predicts():
    """OMCT tests 3 (yaw), 4 (surge) and 5 (sway) respond on a hexapod (the 3-DOF platform drops
    them) and match the linearised classical washout on ideal legs to 1 % and 1 deg."""
    spec = registry.platform_class("stewart_6dof").parse({}, {}, "test")
    study = Study("omct", "", HOBBY, load_study(HOBBY).input, ClassicalWashoutParams(), spec)
    tests = [t for t in OMCT_TESTS if t.number in (3, 4, 5)]
    frequencies = (0.5, 2.0)
    sim = run_omct(study, frequencies=frequencies, tests=tests)
    for s, a in zip(sim, analytic_omct(study, frequencies=frequencies, tests=tests)):
        assert s.gain > 0.1 and s.gain == pytest.approx(a.gain, rel=0.01), (s.test.name, s.frequency_radps)
        assert abs((s.phase_deg - a.phase_deg + 180) % 360 - 180) < 1.0


def test_the_compiled_chain_is_the_numpy_chain(hobby):
    """The CasADi model evaluates the same leg formulas: legs, felt and desired cues to 1e-9."""
    from workbench.tuning.casadi_model import ChainModel

    study = _study(hobby.platform, TrackingSpec())
    unlimited = SpecificForceShaping(study.cueing.specific_force.scale)   # the model has no input limiting
    study = dataclasses.replace(study, cueing=dataclasses.replace(study.cueing, specific_force=unlimited))
    result = run_study(study)
    out = np.asarray(ChainModel(study, result.signal, ()).run(np.zeros(0))).T
    m = result.realisation.motion
    for got, want in ((out[:, 0:6], m.position), (out[:, 6:12], m.velocity), (out[:, 12:18], m.acceleration),
                      (out[:, 18:24], result.realisation.felt_cues), (out[:, 24:30], result.desired_cues)):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


BAD = [
    ({"base_radius_m": 0.0}, "base_radius_m"),
    ({"top_pair_spacing_m": math.nan}, "top_pair_spacing_m"),
    ({"base_pair_spacing_m": 0.8}, "base_pair_spacing_m"),
    ({"neutral_height_m": 1e-4}, "singular"),
    ({"top_joints_m": [[0.3, 0, -0.6]] * 6}, "coincide"),
    ({"base_joints_m": [[0, 0, 0]] * 5}, "base_joints_m"),
    ({"base_joints_m": [[1, 0, 0]] * 6, "base_radius_m": 0.4}, "not both"),
    ({"top_radius_m": 2.0, "top_pair_spacing_m": 0.2, "neutral_height_m": 0.05}, "singular"),
]


@pytest.mark.parametrize("table,words", BAD, ids=[w for _, w in BAD])
def test_bad_geometry_is_an_input_error_naming_the_key(table, words):
    with pytest.raises(InputError, match=words):
        Stewart6DofSpec.parse(table, {}, "study.toml")


def test_crossed_legs_are_refused():
    """Swapping two top joints of neighbouring pairs makes their legs cross."""
    kin = Stewart6Dof(Stewart6DofGeometry())
    top = kin.top_m.copy()
    top[[1, 2]] = top[[2, 1]]
    with pytest.raises(InputError, match="legs 2 and 3 cross"):
        Stewart6DofSpec.parse({"base_joints_m": kin.base_m.tolist(), "top_joints_m": top.tolist()}, {},
                              "study.toml")


def test_the_cli_refuses_bad_geometry_with_exit_2(tmp_path):
    text = HOBBY.read_text().replace("top_radius_m = 0.30", "top_radius_m = -0.3")
    study = tmp_path / "bad.toml"
    study.write_text(text)
    command = [sys.executable, "-m", "workbench", "run", str(study), "--out", str(tmp_path / "o")]
    proc = subprocess.run(command, capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "platform: top_radius_m" in proc.stderr and not (tmp_path / "o").exists()


@pytest.mark.parametrize("path", [HOBBY, SIM], ids=["hobby", "driving_sim"])
def test_reference_studies_pass_on_their_drive(path):
    result = run_study(load_study(path))
    assert result.passed, [c for c in result.tolerances if not c.passed]
