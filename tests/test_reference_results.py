"""The committed reference results (results/) still hold for the code as it is: a tuned set
re-evaluates to the recorded objective, respects every constraint, and beats the baseline (or the
baseline breaks a constraint); an MPC run gives its recorded objective and verdict again."""

import json
import shutil

import pytest
from conftest import ROBOT_OBJECTIVE_REL, ROOT, robot_study

from workbench.study import load_study
from workbench.tuning import load_spec
from workbench.tuning.evaluate import evaluate


@pytest.mark.parametrize("study,folder", [
    ("pneumatic_3dof_tune", "pneumatic_3dof_tune"),
    pytest.param("cms_f1_lap_tune", "cms_f1_lap_tune", marks=pytest.mark.skipif(
        shutil.which("g++") is None,
        reason="recorded with the compiled IK loop; its Python twin differs by round-off, "
        "which the robot's IK amplifies")),
    ("hexapod_hobby", "hexapod_hobby_tune"),
    ("hexapod_driving_sim", "hexapod_driving_sim_tune"),
    ("pneumatic_3dof_monza_tune", "pneumatic_3dof_monza_tune"),
])
def test_committed_tuning_reproduces(study, folder):
    summary = json.loads((ROOT / "results" / folder / "summary.json").read_text())
    spec = load_spec(ROOT / "studies" / f"{study}.toml")
    best, base = summary["best"], summary["baseline"]
    outcome = evaluate(spec, best["parameters"])
    rel = ROBOT_OBJECTIVE_REL if robot_study(study) else 1e-6   # the robot's IK: conftest
    assert outcome.objectives[0] == pytest.approx(best["objectives"][0], rel=rel)
    assert outcome.feasible
    assert best["objectives"][0] < base["objectives"][0] or not base["feasible"]
    tuned = load_study(ROOT / "results" / folder / "tuned.toml")   # accepted by `workbench run` as is
    assert tuned.name == f"{study}_tuned"


@pytest.mark.skipif(shutil.which("g++") is None, reason="recorded with the compiled IK loop")
def test_the_committed_robot_tuning_does_not_hang_on_round_off():
    """Five copies of the Monza lap's input with 1e-12 relative noise (draws the tuning's own
    robustness check did not use) move the committed robot tuned set's objective by less than
    0.1 % and never change its feasibility. Before the IK's gains came down to 3 rad/s and its
    wishes inside the limits, such noise moved the objective by 1-2 % and made draws infeasible."""
    summary = json.loads((ROOT / "results" / "cms_f1_lap_tune" / "summary.json").read_text())
    spec = load_spec(ROOT / "studies" / "cms_f1_lap_tune.toml")
    params = summary["best"]["parameters"]
    clean = evaluate(spec, params)
    for seed in range(10, 15):
        noisy = evaluate(spec, params, perturbation=seed)
        assert noisy.objectives[0] == pytest.approx(clean.objectives[0], rel=1e-3)
        assert noisy.feasible == clean.feasible


@pytest.mark.parametrize("study", ["pneumatic_3dof_mpc", "pneumatic_3dof_monza_mpc", "cms_f1_lap_mpc"])
def test_committed_mpc_run_reproduces(study):
    from workbench.chain import run_study
    from workbench.optimal.objective import objective_value

    report = json.loads((ROOT / "results" / study / "report.json").read_text())
    spec = load_study(ROOT / "studies" / f"{study}.toml")
    run = run_study(spec)
    assert run.passed and report["pass"]
    # measured: 1e-12 relative noise on the input moves the drive's objective by < 1e-12
    assert objective_value(run, spec.optimize) == pytest.approx(report["objective"]["value"], rel=1e-6)
