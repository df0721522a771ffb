"""Tuning and comparing serial-robot studies: joint and head-lag constraints, outputs, errors."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, with_cueing

from workbench.chain import run_study
from workbench.errors import InputError
from workbench.reports.tune_report import write_tuning
from workbench.study import load_study
from workbench.tuning import load_spec, run_tuning
from workbench.tuning.evaluate import evaluate
from workbench.tuning.refine import refine

STEP = (ROOT / "studies" / "cms_lateral_step.toml").read_text().replace(
    "duration_s = 20.0", "duration_s = 4.0")

TUNE = '''
[tolerances]
max_head_error_m = {tol}
max_head_error_rad = 0.5
[tune]
trials = 3
seed = 2
sampler = "random"
[[tune.parameter]]
path = "cueing.acceleration.scale.y"
low = 0.2
high = 1.0
[[tune.objective]]
metric = "perception.rms_error"
weights = {{ fy = 1.0, wx = 3.0 }}
'''


def _write(tmp_path, name, text):
    path = tmp_path / f"{name}.toml"
    path.write_text(text.replace('name = "cms_lateral_step"', f'name = "{name}"'))
    return path


def test_robot_constraints_are_joint_limits_and_head_lag(tmp_path):
    spec = load_spec(_write(tmp_path, "robot_tune", STEP + TUNE.format(tol=0.02)))
    assert spec.tolerances == {"max_head_error_m": 0.02, "max_head_error_rad": 0.5}
    values = {"cueing.acceleration.scale.y": 1.0}
    outcome = evaluate(spec, values)
    joints = [f"A{i}.{k}" for i in range(1, 7) for k in ("position", "velocity", "acceleration", "jerk")]
    assert set(outcome.constraints) == set(joints) | {"head.position_error", "head.orientation_error"}
    result = run_study(spec.study_with(values))
    err = result.realisation.deviations["head.position_error"].series.max()
    assert outcome.constraints["head.position_error"] == pytest.approx(err / 0.02 - 1)
    # The IK holds every joint limit by braking: position and rates are never beyond.
    assert all(outcome.constraints[k] <= 1e-9 for k in joints if not k.endswith("jerk"))
    # Seed 000's step lags the head by more than 2 cm (measured 4.6 cm), so this trial is not feasible.
    assert err > 0.02 and not outcome.feasible


def test_robot_tuning_writes_a_tuned_study_that_runs(tmp_path):
    path = _write(tmp_path, "robot_tune", STEP + TUNE.format(tol=2.0))
    run = run_tuning(load_spec(path), tmp_path / "out")
    assert run.best is not None
    write_tuning(run, tmp_path / "out")
    tuned = load_study(tmp_path / "out" / "tuned.toml")
    assert tuned.cueing.acceleration.scale.y == pytest.approx(run.best.params["cueing.acceleration.scale.y"])
    result = run_study(tuned)
    assert np.isfinite(result.felt_cues).all()
    report = (tmp_path / "out" / "report.md").read_text()
    assert "Every limit of every axis is a constraint" in report and "max_head_error_m = 2" in report
    with pytest.raises(InputError,
                       match="--refine: the CasADi model covers the classical washout on a parallel"):
        refine(load_spec(path), run.study)


def test_tolerances_are_the_platforms_and_belong_to_the_study(tmp_path):
    text = (ROOT / "studies" / "pneumatic_3dof_tune.toml").read_text()
    text = text.replace("[tune]\n", "[tolerances]\nmax_head_error_m = 0.1\n[tune]\n", 1)
    with pytest.raises(InputError, match=r"tolerances: unknown key 'max_head_error_m' \(allowed: max_gap_m"):
        load_spec(_write(tmp_path, "dof3", text))
    text = STEP + TUNE.format(tol=0.05).replace("[tune]\n", "[tune]\nmax_head_error_m = 1\n")
    with pytest.raises(InputError, match=r"tune.max_head_error_m: tolerances belong to the study"):
        load_spec(_write(tmp_path, "robot", text))


def test_a_run_fails_when_the_head_lags_beyond_the_tolerance(tmp_path):
    """Seed 000's lateral step: every joint limit holds, but the head lags its path by 0.15 m
    (issue 16), more than the robot's default 0.05 m: the verdict is FAIL (exit 1) and says why
    on its own line; a tolerance of 0.5 m / 0.5 rad passes the same motion."""
    out = tmp_path / "out"
    command = [sys.executable, "-m", "workbench", "run", _write(tmp_path, "step", STEP), "--out", out]
    proc = subprocess.run(command, capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                          timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert "limits: PASS" in proc.stdout and "head.position_error" in proc.stdout
    assert "FAIL from t =" in proc.stdout
    report = json.loads((out / "report.json").read_text())
    assert report["limits_pass"] is True and report["tolerances_pass"] is False and report["pass"] is False
    assert report["tolerances"]["head.position_error"]["tolerance"] == 0.05
    relaxed = load_study(_write(tmp_path, "relaxed", STEP + "[tolerances]\nmax_head_error_m = 0.5\n"
                                                                "max_head_error_rad = 0.5\n"))
    result = run_study(relaxed)
    assert result.passed and all(c.passed for c in result.tolerances)


def test_compare_two_robot_studies(tmp_path):
    a = _write(tmp_path, "paper", STEP)
    b = _write(tmp_path, "softer",
               STEP.replace("inertial_compensation = true", "inertial_compensation = false"))
    out = tmp_path / "cmp"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-m", "workbench", "compare", a, b, "--out", out],
                          capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    report = (out / "report.md").read_text()
    assert "## Joint peaks and margins" in report and "head.position_error peak" in report
    assert "`cueing.inertial_compensation`" in report
    assert (out / "joints.png").is_file() and (out / "cues.png").is_file()
    # a washout beside an MPC, whose joints move as planned (nothing brakes)
    mpc = _write(tmp_path, "mpc", with_cueing(STEP, '[cueing]\nalgorithm = "mpc"'))
    proc = subprocess.run([sys.executable, "-m", "workbench", "compare", a, mpc, "--out",
                           tmp_path / "cmp_mpc"], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "| braking share (any axis) |" in (tmp_path / "cmp_mpc" / "report.md").read_text()
    mixed = subprocess.run(
        [sys.executable, "-m", "workbench", "compare", a, ROOT / "studies" / "pneumatic_3dof_paper.toml",
         "--out", tmp_path / "mixed"],
        capture_output=True, text=True, env=env, timeout=300,
    )
    assert mixed.returncode == 2 and "different platforms" in mixed.stderr and "serial_robot" in mixed.stderr
