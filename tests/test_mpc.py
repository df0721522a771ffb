"""MPC cueing (`[cueing] algorithm = "mpc"`): its model is the chain's, its plans hold every limit,
more preview does better, a failing QP falls back and is counted, bad keys are refused."""

import dataclasses
import functools
import json

import numpy as np
import pytest
from conftest import ROOT, STUDIES, run_workbench, with_cueing

import workbench.cueing.mpc as mpc
from workbench.chain import run_study
from workbench.cueing.mpc import MpcParams
from workbench.evaluation.limits import mean_jerk
from workbench.optimal.objective import objective_value
from workbench.optimal.stage import chain_stage
from workbench.study import load_study

DRIVE = """
name = "mpc_drive"
[input]
sample_rate_hz = 50.0
[input.drive]
initial_speed_mps = 20.0
[[input.drive.maneuvers]]
kind = "cruise"
duration_s = 0.5
[[input.drive.maneuvers]]
kind = "brake"
duration_s = 2.0
peak_mps2 = 4.0
ramp_s = 0.5
[[input.drive.maneuvers]]
kind = "turn_left"
duration_s = 1.5
peak_mps2 = 3.0
ramp_s = 0.5

[cueing]
algorithm = "mpc"
{cueing}

[platform]
type = "pneumatic_3dof"
[limits]
stroke_m = 0.1
velocity_mps = 0.2
acceleration_mps2 = 2.0
"""


def _study(tmp_path, cueing=""):
    path = tmp_path / "mpc_drive.toml"
    path.write_text(DRIVE.format(cueing=cueing))
    return path


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    return load_study(_study(tmp_path_factory.mktemp("mpc")))


def test_the_horizons_linear_model_is_the_chain_stage(drive):
    """The jets, legs and perceived cues the QP is built from equal the chain's stage run over
    the same plan (the nonlinear model the offline optimum uses), for every phase of the grid."""
    platform = drive.platform.build()
    dt = drive.load_signal().period_s
    stage = chain_stage(drive.platform, platform.kinematics, drive.perception, 9.81, dt, derivatives="none")
    horizons = mpc._horizons(stage, dt, drive.cueing, (1.0,) * 6, 0.0)
    rng = np.random.default_rng(1)
    for hz in (horizons[0], horizons[-1]):
        n = len(hz.lengths)
        x = np.zeros(stage.n_states)
        x[:9] = rng.normal(size=9) * np.repeat([0.01, 0.02, 0.1], 3)
        u = rng.normal(size=3 * n) * 0.5
        states, legs = [x], []
        for j, h in enumerate(hz.lengths):
            x_next, leg = stage.step(states[-1], u[3 * j:3 * j + 3], stage.constants_at(h))
            states.append(np.asarray(x_next).ravel())
            legs.append(np.asarray(leg).ravel())
        # the check point: the sample after the first node, on the second stage's jerk
        check = stage.step(states[1], u[3:6], stage.constants)[0] if hz.lengths[1] > dt else states[2]
        z = (hz.z0 @ x[:9] + hz.tz.reshape(9 * (n + 1), -1) @ u).reshape(n + 1, 9)
        expected = [s[:9] for s in states[1:]] + [np.asarray(check).ravel()[:9]]
        np.testing.assert_allclose(z, expected, atol=1e-14)
        pose = mpc._pose_jacobians(stage, n + 1)
        pose.inputs[0][:] = z.T
        pose()
        np.testing.assert_allclose(pose.outputs[0][:, :n].T, legs, atol=1e-14)
        felt = pose.outputs[1][:, :n] - stage.felt_at_rest[:, None]
        perceived = hz.phi @ x[9:] + np.matmul(hz.psi, felt[:, :, None])[:, :, 0].T.ravel()
        np.testing.assert_allclose(perceived, np.ravel([stage.perceived_map @ s for s in states[1:]]),
                                   atol=1e-13)


def test_the_plan_holds_every_limit_and_more_preview_does_better(drive):
    paper = load_study(STUDIES / "pneumatic_3dof_paper.toml")
    washout = run_study(dataclasses.replace(drive, cueing=paper.cueing))
    objective = {}
    for preview in ("none", "constant", "oracle"):
        run = run_study(dataclasses.replace(drive, cueing=MpcParams(preview=preview)))
        assert run.passed, preview
        assert "0 fallback steps" in run.cueing.code_path["cueing"]
        assert not run.cueing.columns["mpc_fallback"].any()
        objective[preview] = objective_value(run, drive.optimize)
    # measured: none 131, constant 60.3, oracle 33.9; the paper's washout 75.0
    assert objective["oracle"] < objective["constant"] < objective["none"]
    assert objective["constant"] < objective_value(washout, drive.optimize)


def test_on_the_monza_lap_the_oracle_mpc_beats_the_tuned_washout():
    """The committed tuned washout (results/pneumatic_3dof_monza_tune/, tuned at 1 kHz on its own
    weights) against the MPC with the oracle preview, both on the lap at 100 Hz and scored by the
    MPC study's objective; measured 5944 against 4387 (the causal "constant" preview: 4803)."""
    mpc_study = load_study(STUDIES / "pneumatic_3dof_monza_mpc.toml")
    tuned = load_study(ROOT / "results" / "pneumatic_3dof_monza_tune" / "tuned.toml")
    tuned = dataclasses.replace(tuned, input=mpc_study.input, optimize=mpc_study.optimize)
    washout = run_study(tuned)
    mpc_run = run_study(dataclasses.replace(mpc_study, cueing=dataclasses.replace(mpc_study.cueing,
                                                                                  preview="oracle")))
    assert washout.passed and mpc_run.passed
    assert objective_value(mpc_run, mpc_study.optimize) < objective_value(washout, mpc_study.optimize)


def test_a_failing_qp_falls_back_to_the_least_relaxed_bounds_and_is_counted(drive, monkeypatch):
    monkeypatch.setattr(mpc, "FEASIBILITY_TOL", -1.0)       # no solution counts: every sample falls back
    run = run_study(drive)
    n = run.signal.n_samples
    assert run.cueing.columns["mpc_fallback"].sum() == n
    assert f"{n} fallback steps" in run.cueing.code_path["cueing"]
    assert np.isfinite(run.realisation.motion.position).all()
    assert run.limits_passed       # on this input the relaxed bounds are the bounds: nothing to give up


def test_behind_a_jerk_limited_tracker_the_plan_is_one_the_tracker_follows(tmp_path, monkeypatch):
    """With [tracking] tracker = "ruckig" the plan keeps the tracker's jerk limit (mean jerk per
    sample, as the evaluation counts it) and, at every node, the rate a leg reaches once its
    acceleration is brought to zero at that limit (v + a |a| / 2j, what the tracker's safety filter
    checks): the tracker then follows the plan without a gap. Measured on this drive: gaps 1.2e-6 m
    at most and peak mean jerk 17.9 m/s^3; without those rows 5.5 cm (FAIL) and 44 m/s^3."""
    path = _study(tmp_path)
    path.write_text(path.read_text() + '\n[tracking]\ntracker = "ruckig"\njerk_mps3 = 20.0\n')
    study = load_study(path)

    def gaps_and_jerk():
        run = run_study(study)
        gaps = [t.peak for t in run.tolerances if t.name.endswith(".gap")]
        reference = run.realisation.reference
        jerk = mean_jerk(reference.acceleration, run.signal.period_s)
        a, v = reference.acceleration, reference.velocity
        return run, max(gaps), np.abs(jerk).max(), np.abs(v + a * np.abs(a) / (2 * 20.0)).max()

    run, gap, jerk, braked = gaps_and_jerk()
    assert run.passed and "0 fallback steps" in run.cueing.code_path["cueing"]
    assert gap < 1e-4                      # the tolerance is 1e-2 m
    assert jerk <= 20.0 * (1 + 1e-6) and braked <= 0.2 * (1 + 1e-6)
    monkeypatch.setattr(mpc, "jerk_limits", lambda platform: None)
    run, gap, jerk, _ = gaps_and_jerk()
    assert not run.passed and gap > 0.01 and jerk > 20.0


_cli = functools.partial(run_workbench, timeout=600)


@pytest.mark.parametrize("cueing, key", [
    ("horizon_s = -1.0", "cueing: horizon_s"),
    ('preview = "psychic"', "cueing.preview"),
    ("step_s = 3.0", "cueing: step_s"),
    ("limit_margin = 0.7", "cueing: limit_margin"),
    ("step_damping = 0.0", "cueing: step_damping"),
    ("omega_n_radps = 1.0", "unknown key 'omega_n_radps'"),
])
def test_bad_mpc_values_are_refused_naming_the_key(tmp_path, cueing, key):
    proc = _cli("run", _study(tmp_path, cueing), "--out", tmp_path / "out")
    assert proc.returncode == 2 and key in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert not (tmp_path / "out").exists()


def test_workbench_run_plans_the_serial_robots_joints(tmp_path):
    """`workbench run` of an MPC study on the robot (seed 000's lateral step, cut to 1 s): PASS,
    the joints moved as planned (no IK, no head lag), the MPC's own columns written."""
    text = (STUDIES / "cms_lateral_step.toml").read_text().replace("duration_s = 20.0", "duration_s = 1.0")
    path = tmp_path / "robot_mpc.toml"
    path.write_text(with_cueing(text, '[cueing]\nalgorithm = "mpc"'))
    proc = _cli("run", path, "--out", tmp_path / "out", "--no-plots")
    assert proc.returncode == 0 and ": PASS" in proc.stdout.splitlines()[0], proc.stdout + proc.stderr
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["code_path"]["ik"] == "none: joints as planned"
    assert report["code_path"]["cueing"].startswith("MPC (real-time iteration")
    assert "mpc_fallback" in (tmp_path / "out" / "timeseries.csv").read_text().splitlines()[0]


def test_run_writes_the_mpc_columns_and_code_path(tmp_path):
    proc = _cli("run", _study(tmp_path), "--out", tmp_path / "out", "--no-plots")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("mpc_drive: PASS")          # nothing of the QP solver's own printing
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["code_path"]["cueing"].startswith("MPC (real-time iteration, qpOASES")
    header = (tmp_path / "out" / "timeseries.csv").read_text().splitlines()[0]
    assert "mpc_fallback" in header and "mpc_extra_iterations" in header


def test_compare_tune_and_omct_take_an_mpc_study(tmp_path):
    """The MPC is a cueing like any: compared with a washout, tuned (its horizon), OMCT-tested (the
    command's points through the API: its lowest frequencies need minutes of input)."""
    mpc_study = _study(tmp_path)
    washout = tmp_path / "washout.toml"
    washout.write_text(DRIVE.format(cueing="").replace('algorithm = "mpc"', 'algorithm = "classical"')
                       .replace('name = "mpc_drive"', 'name = "washout_drive"'))
    proc = _cli("compare", mpc_study, washout, "--out", tmp_path / "compare")
    assert proc.returncode == 0, proc.stderr
    assert "mpc_drive" in (tmp_path / "compare" / "report.md").read_text()

    tune = tmp_path / "mpc_tune.toml"
    tune.write_text(mpc_study.read_text() + """
[tune]
trials = 2
sampler = "random"
seed = 1
[[tune.parameter]]
path = "cueing.horizon_s"
low = 1.0
high = 3.0
[[tune.objective]]
metric = "perception.rms_error"
""")
    proc = _cli("tune", tune, "--out", tmp_path / "tuned")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "tuned" / "summary.json").read_text())
    assert summary["trials_complete"] == 2 and summary["best"] is not None

    from workbench.omct import OMCT_TESTS, run_omct

    heave = next(t for t in OMCT_TESTS if t.name == "heave -> heave")
    points = run_omct(load_study(mpc_study), frequencies=(2.0, 6.0), tests=(heave,))
    # heave is washed out as the cost asks: a gain below one, finite, at either frequency
    assert all(0 < p.gain < 1 and np.isfinite(p.phase_deg) for p in points) and len(points) == 2
