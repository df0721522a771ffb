"""workbench tune / compare: search-space errors, constraints, resume, reproducibility, outputs."""

import dataclasses
import datetime
import functools
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import optuna
import pytest
from conftest import DATA, ROOT, run_workbench

from workbench.chain import run_study
from workbench.errors import InputError
from workbench.reports.tune_report import conclusions, write_tuning
from workbench.tuning import ledger, load_spec, run_tuning
from workbench.tuning.evaluate import TILT_RATE, evaluate
from workbench.tuning.runner import is_feasible
from workbench.tuning.storage import open_storage

BAD_TUNE = sorted((DATA / "bad_tune").glob("*.toml"))

SHORT_DRIVE = '''
[input]
sample_rate_hz = 50.0
[input.drive]
initial_speed_mps = 20.0
[[input.drive.maneuvers]]
kind = "cruise"
duration_s = 1.0
[[input.drive.maneuvers]]
kind = "brake"
duration_s = 3.0
peak_mps2 = 5.0
ramp_s = 0.6
[[input.drive.maneuvers]]
kind = "turn_left"
duration_s = 3.0
peak_mps2 = 4.0
ramp_s = 0.6
'''

TUNE = '''
[tune]
trials = {trials}
seed = 3
sampler = "{sampler}"
[[tune.parameter]]
path = "cueing.tilt.x.omega_n_radps"
also = ["cueing.tilt.y.omega_n_radps"]
low = 1.0
high = 12.0
log = true
[[tune.parameter]]
path = "cueing.specific_force.scale.x"
also = ["cueing.specific_force.scale.y"]
low = 0.2
high = 1.0
[[tune.objective]]
metric = "vehicle.rms_error"
weights = {{ fx = 1.0, fy = 1.0 }}
'''


def _tune_study(tmp_path: Path, name="quick", trials=8, sampler="tpe", limits="", extra="") -> Path:
    text = (f'name = "{name}"\n' + SHORT_DRIVE
            + '[cueing]\n[cueing.specific_force]\nscale = {{ x = 0.5, y = 0.5, z = 0.5 }}\n'
            .replace("{{", "{").replace("}}", "}")
            + '[cueing.tilt]\nmax_angle_rad = 0.15\n'
              'x = { zeta = 1.0, omega_n_radps = 3.0 }\ny = { zeta = 1.0, omega_n_radps = 3.0 }\n'
            + '[platform]\ntype = "pneumatic_3dof"\n' + limits + TUNE.format(trials=trials, sampler=sampler)
            + extra)
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


_cli = functools.partial(run_workbench, timeout=600)


@pytest.mark.parametrize("case", BAD_TUNE, ids=[p.stem for p in BAD_TUNE])
def test_bad_tune_section(case, tmp_path):
    expect = case.read_text().splitlines()[0].removeprefix("# expect: ")
    study = tmp_path / "s.toml"
    study.write_text(_tune_study(tmp_path).read_text().split("\n[tune]")[0] + "\n" + case.read_text())
    with pytest.raises(InputError) as exc:
        load_spec(study)
    assert expect in str(exc.value)
    proc = _cli("tune", study, "--out", tmp_path / "out")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and expect in proc.stderr
    assert not (tmp_path / "out").exists()


def test_same_seed_gives_the_same_trials(tmp_path):
    spec = load_spec(_tune_study(tmp_path, trials=6))
    a = run_tuning(spec, tmp_path / "a")
    b = run_tuning(spec, tmp_path / "b")
    pa = [t.params for t in a.study.trials]
    assert pa == [t.params for t in b.study.trials] and len(pa) == 6
    assert (a.study.trials[0].user_attrs["baseline"]
            and a.study.trials[0].params["cueing.tilt.x.omega_n_radps"] == 3.0)


def test_best_is_always_feasible_and_constraints_are_recorded(tmp_path):
    # Tight velocity limit: the upper part of the space violates it.
    spec = load_spec(_tune_study(tmp_path, trials=14, limits="[limits]\nvelocity_mps = 0.12\n"))
    run = run_tuning(spec, tmp_path / "out")
    complete = [t for t in run.study.trials if t.values]
    feasible = [t for t in complete if is_feasible(t)]
    assert 0 < len(feasible) < len(complete)  # both kinds occurred
    for t in complete:
        cons = t.constraints
        assert len(cons) == 9 and is_feasible(t) == all(v <= 0 for v in cons.values())
    assert run.best is not None and all(v <= 0 for v in run.best.constraints.values())
    assert run.best.values[0] == min(t.values[0] for t in feasible)
    # An infeasible trial with a better objective exists and was not chosen.
    assert any(t.values[0] < run.best.values[0] for t in complete if not is_feasible(t))


def test_a_best_whose_feasibility_hangs_on_round_off_is_passed_over(tmp_path, monkeypatch):
    """The tuned set must also be feasible on perturbed copies of its inputs (1e-12 relative
    noise). Here the best feasible trial is made infeasible on them (its constraints as a chaotic
    chain would move them); the next one becomes the tuned set and the report says why."""
    from workbench.tuning import runner

    spec = load_spec(_tune_study(tmp_path, trials=6))
    real, calls, doomed = runner.evaluate, [], []

    def fragile(spec_, values, inputs=None, against_optimum=False, perturbation=None):
        out = real(spec_, values, inputs, against_optimum, perturbation)
        if perturbation is not None:
            calls.append(perturbation)
            doomed[:] = doomed or [values]   # the first trial checked: the best feasible
            if values == doomed[0]:
                out = dataclasses.replace(out, constraints={**out.constraints, "A1.velocity": 0.01})
        return out

    monkeypatch.setattr(runner, "evaluate", fragile)
    run = run_tuning(spec, tmp_path / "out")
    ranked = sorted((t for t in run.study.trials if is_feasible(t)), key=lambda t: (t.values[0], t.number))
    assert len(ranked) >= 2 and doomed == [ranked[0].params]
    assert run.best.number == ranked[1].number and run.not_robust == (ranked[0].number,)
    assert calls == [0, 0, 1]   # the best fails on its first copy, the next holds on both
    summary = write_tuning(run, tmp_path / "out")
    assert summary["robustness"]["passed_over"] == [ranked[0].number]
    assert any(f"(trial {ranked[0].number}) was passed over" in c for c in summary["conclusions"])
    calls.clear()
    assert runner.robust_best(spec, run.study) == (run.best, run.not_robust) and not calls  # kept


def test_no_feasible_trial_is_said_plainly(tmp_path):
    study = _tune_study(tmp_path, name="hopeless", trials=4, limits="[limits]\nvelocity_mps = 0.01\n")
    proc = _cli("tune", study, "--out", tmp_path / "out")
    assert proc.returncode == 1, proc.stderr
    assert "NO FEASIBLE TRIAL" in proc.stdout and "closest:" in proc.stdout
    report = (tmp_path / "out" / "report.md").read_text()
    assert "No feasible trial" in report and not (tmp_path / "out" / "tuned.toml").exists()


def _complete_trials(out: Path, name: str):
    study = optuna.load_study(study_name=name, storage=open_storage(out, None))
    return [t.number for t in study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))]


def test_a_killed_run_resumes_keeping_every_finished_trial(tmp_path):
    study = _tune_study(tmp_path, name="resumable", trials=60)
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "workbench", "tune", str(study), "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        time.sleep(0.5)
        if (out / "tune.log").exists():
            try:
                if len(_complete_trials(out, "resumable")) >= 4:
                    break
            except KeyError:  # the study is not created yet
                pass
    proc.send_signal(signal.SIGKILL)  # the worst case: no chance to clean up
    proc.wait()
    before = _complete_trials(out, "resumable")
    assert len(before) >= 4
    spec = load_spec(study)
    first = {t.number: t.params for t in run_tuning(spec, out, trials=len(before)).study.trials if t.values}
    resumed = run_tuning(spec, out, trials=len(before) + 3)
    after = {t.number: t.params for t in resumed.study.trials if t.values}
    assert all(after[n] == first[n] for n in before)  # every finished trial kept as it was
    assert len([t for t in resumed.study.trials if t.state.is_finished()]) >= len(before) + 3
    # The trial the kill interrupted is marked failed, not left running for ever.
    assert not [t for t in resumed.study.trials if t.state == optuna.trial.TrialState.RUNNING]


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc to find the worker processes")
def test_sigterm_stops_the_worker_processes_too(tmp_path):
    study = _tune_study(tmp_path, name="terminated", trials=200)
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "workbench", "tune", str(study), "--out", str(out), "--jobs", "2"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
    )
    deadline = time.monotonic() + 120
    workers = []
    while time.monotonic() < deadline and len(workers) < 2:
        time.sleep(0.5)
        workers = [c for c in _children(proc.pid) if "spawn_main" in Path(f"/proc/{c}/cmdline").read_text()]
    assert len(workers) == 2
    time.sleep(2.0)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=30)
    time.sleep(1.0)
    alive = [w for w in workers
             if Path(f"/proc/{w}").exists() and "spawn_main" in Path(f"/proc/{w}/cmdline").read_text()]
    assert alive == [], "workers outlived their parent"


def test_tuned_study_runs_and_compare_reports_both(tmp_path):
    study = _tune_study(tmp_path, name="shipped", trials=6)
    out = tmp_path / "out"
    proc = _cli("tune", study, "--out", out)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["best"]["feasible"] and summary["baseline"]["trial"] == 0
    assert summary["best"]["objectives"][0] <= summary["baseline"]["objectives"][0]
    header = (out / "trials.csv").read_text().splitlines()[0]
    assert (header.startswith("number,state,baseline,feasible,objective_0")
            and "constraint_A2.velocity" in header)
    for name in ("report.md", "tuned.toml", "history.png", "margins.png"):
        assert (out / name).exists(), name
    run = _cli("run", out / "tuned.toml", "--out", tmp_path / "tuned_run")
    assert run.returncode == 0 and "PASS" in run.stdout, run.stderr
    cmp = _cli("compare", study, out / "tuned.toml", "--out", tmp_path / "cmp")
    assert cmp.returncode == 0, cmp.stderr
    comparison = json.loads((tmp_path / "cmp" / "comparison.json").read_text())
    assert comparison["studies"] == ["shipped", "shipped_tuned"]
    assert ("cueing.tilt.x.omega_n_radps" in comparison["differing_parameters"]
            or summary["best"]["trial"] == 0)
    assert "Parameters that differ" in (tmp_path / "cmp" / "report.md").read_text()
    assert all(comparison["objective"][n]["value"] > 0 for n in comparison["studies"])


def test_run_refuses_to_overwrite_a_tuning_folder(tmp_path):
    study = _tune_study(tmp_path, name="guarded", trials=2)
    assert _cli("tune", study, cwd=tmp_path).returncode == 0
    proc = _cli("run", study, cwd=tmp_path)
    assert proc.returncode == 2 and "tune.log" in proc.stderr
    assert (tmp_path / "results" / "guarded" / "tune.log").exists()


def test_a_finished_tuning_without_its_journal_is_not_replaced_unless_forced(tmp_path):
    """A committed reference tuning keeps its results, not its tune.log: tuning its study again
    into that folder cannot resume and would replace 150 trials with a fresh few. Refused, the
    folder untouched; --force starts over."""
    study = _tune_study(tmp_path, name="finished", trials=2)
    out = tmp_path / "results" / "finished"
    assert _cli("tune", study, cwd=tmp_path).returncode == 0
    (out / "tune.log").unlink()
    before = {f.name: f.read_bytes() for f in out.iterdir() if f.is_file()}
    proc = _cli("tune", study, "--trials", "3", cwd=tmp_path)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "holds a finished tuning (2 trials) without its journal tune.log" in proc.stderr
    assert {f.name: f.read_bytes() for f in out.iterdir() if f.is_file()} == before
    assert _cli("tune", study, "--trials", "3", "--force", cwd=tmp_path).returncode == 0
    assert json.loads((out / "summary.json").read_text())["trials_finished"] == 3


def test_two_objectives_with_nsga2_give_a_pareto_plot(tmp_path):
    extra = '[[tune.objective]]\nmetric = "perception.false_cue_share"\nweights = { wx = 1.0, wy = 1.0 }\n'
    study = _tune_study(tmp_path, name="pareto", trials=6, sampler="nsga2", extra=extra)
    proc = _cli("tune", study, "--out", tmp_path / "out")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "out" / "pareto.png").exists()


def test_parallel_jobs_share_one_storage(tmp_path):
    study = _tune_study(tmp_path, name="parallel", trials=6)
    proc = _cli("tune", study, "--jobs", "2", "--out", tmp_path / "out")
    assert proc.returncode == 0, proc.stderr
    assert len(_complete_trials(tmp_path / "out", "parallel")) == 6


@pytest.mark.parametrize("sampler", ["cmaes", "random"])
def test_every_sampler_runs_and_keeps_the_best_feasible(sampler, tmp_path):
    spec = load_spec(_tune_study(tmp_path, name=sampler, trials=4, sampler=sampler))
    run = run_tuning(spec, tmp_path / "out")
    assert len(run.study.trials) == 4 and run.best is not None and is_feasible(run.best)


def test_batch_inputs_aggregate_the_worst_and_constrain_all(tmp_path):
    extra = '''
[[tune.input]]
sample_rate_hz = 50.0
[tune.input.drive]
initial_speed_mps = 20.0
[[tune.input.drive.maneuvers]]
kind = "turn_right"
duration_s = 4.0
peak_mps2 = 5.0
ramp_s = 1.0
[[tune.input]]
validation = true
sample_rate_hz = 50.0
[tune.input.drive]
initial_speed_mps = 15.0
[[tune.input.drive.maneuvers]]
kind = "accelerate"
duration_s = 4.0
peak_mps2 = 3.0
ramp_s = 1.0
'''
    study = _tune_study(tmp_path, name="batch", trials=3, extra=extra).read_text().replace(
        'sampler = "tpe"', 'sampler = "tpe"\naggregate = "worst"')
    path = tmp_path / "batch.toml"
    path.write_text(study)
    spec = load_spec(path)
    assert len(spec.training_inputs) == 2 and len(spec.validation_inputs) == 1
    run = run_tuning(spec, tmp_path / "out")
    for t in run.study.trials:
        per_input = t.user_attrs["per_input"]
        assert len(per_input) == 2 and t.values[0] == pytest.approx(max(p[0] for p in per_input))
    from workbench.reports.tune_report import write_tuning

    summary = write_tuning(run, tmp_path / "out")
    assert "validation" in summary["best"] and len(summary["best"]["per_input_objectives"]) == 2


@pytest.mark.parametrize("jobs", [1, 2])
def test_timeout_stops_starting_trials_and_keeps_the_finished_ones(tmp_path, jobs):
    study = tmp_path / "timed.toml"
    study.write_text(_tune_study(tmp_path, name="timed", trials=100000).read_text()
                     .replace("[tune]\n", "[tune]\ntimeout_s = 3.0\n"))
    run = run_tuning(load_spec(study), tmp_path / "out", jobs=jobs)
    assert 1 <= run.trials_run < 100000
    assert all(t.state != optuna.trial.TrialState.RUNNING for t in run.study.trials)
    # After the deadline a worker starts a trial only if it has started none yet (a slow start-up
    # on a busy machine). The deadline is set before any trial starts, so it is at the latest 3 s
    # after the first trial's start: whatever starts later is a worker's first trial, however
    # fast or slow the machine is (counting from before the call counted the set-up's time too).
    trials = sorted((t for t in run.study.trials if t.datetime_start is not None),
                    key=lambda t: t.datetime_start)
    latest_deadline = trials[0].datetime_start + datetime.timedelta(seconds=3.0)
    by_worker = {}
    for t in trials:
        by_worker.setdefault(t.user_attrs[ledger.WORKER], []).append(t)
    assert len(by_worker) <= jobs
    for own in by_worker.values():
        assert all(t.datetime_start <= latest_deadline for t in own[1:])


# --- design margin, tilt-rate constraint, conclusions ------------------------------------------

def _with_tune(path: Path, lines: str) -> Path:
    """The study at ``path`` with ``lines`` added to its [tune] table."""
    path.write_text(path.read_text().replace("[tune]\n", "[tune]\n" + lines, 1))
    return path


@pytest.mark.parametrize("line, expect", [
    ("margin = 0.5", "margin: expected a fraction in [0, 0.5)"),
    ("margin = -0.01", "margin: expected a fraction in [0, 0.5)"),
    ("margin = true", "margin: expected a number"),
    ("max_tilt_rate_radps = 0.0", "max_tilt_rate_radps: expected a positive number"),
    ("max_tilt_rate_radps = \"fast\"", "max_tilt_rate_radps: expected a positive number"),
])
def test_margin_and_tilt_rate_keys_are_checked(tmp_path, line, expect):
    with pytest.raises(InputError, match=re.escape(expect)):
        load_spec(_with_tune(_tune_study(tmp_path), line + "\n"))


def test_margin_makes_a_set_on_the_edge_infeasible_and_keeps_the_run_verdict(tmp_path):
    spec0 = load_spec(_tune_study(tmp_path, name="nomargin"))
    assert spec0.margin == 0.0 and spec0.max_tilt_rate_radps is None
    base = spec0.baseline_values()
    c0 = evaluate(spec0, base).constraints
    # The study file's own set keeps 21.5 % on its tightest limits, the strokes of A2 and A3
    # (22.0 % on A1's).
    tightest = max(c0, key=c0.get)
    assert tightest in ("A2.position", "A3.position") and -c0[tightest] == pytest.approx(0.21517, abs=1e-5)
    assert all(v <= 0 for v in c0.values())

    # 21 % margin: still feasible; 21.8 %: beyond the margin on those two strokes, so infeasible.
    spec21 = load_spec(_with_tune(_tune_study(tmp_path, name="margin21"), "margin = 0.21\n"))
    assert evaluate(spec21, base).feasible
    spec218 = load_spec(_with_tune(_tune_study(tmp_path, name="margin218"), "margin = 0.218\n"))
    c218 = evaluate(spec218, base).constraints
    assert set(c218) == set(c0)
    assert all(c218[k] == pytest.approx(c0[k] + 0.218, abs=1e-15) for k in c0)
    assert c218["A2.position"] == pytest.approx(0.218 - 0.21517, abs=1e-5)
    assert sorted(k for k, v in c218.items() if v > 0) == ["A2.position", "A3.position"]

    # The Optuna constraints, the best's feasibility and the report use it ...
    run = run_tuning(spec218, tmp_path / "out")
    trial0 = run.study.trials[0]
    assert trial0.user_attrs["baseline"] and not is_feasible(trial0)
    assert trial0.constraints == pytest.approx(c218, abs=1e-15)
    for t in run.study.trials:
        if t.values:
            assert is_feasible(t) == all(v <= -0.218 for v in
                                         evaluate(spec0, t.params).constraints.values())
    summary = write_tuning(run, tmp_path / "out")
    assert summary["margin"] == 0.218
    assert summary["baseline"]["headroom_pct"]["A2.position"] == pytest.approx(21.517, abs=1e-3)
    assert "design margin of 21.8 %" in (tmp_path / "out" / "report.md").read_text()
    # ... but not the run's verdict: the study file's set still passes `workbench run`.
    assert run_study(spec218.study_with(base)).passed


def test_margin_is_not_kept_off_tolerances(tmp_path):
    tracked = '[tracking]\ntracker = "ruckig"\npreview_s = 0.02\njerk_mps3 = 20.0\n'
    spec0 = load_spec(_tune_study(tmp_path, name="tracked", limits=tracked))
    spec = load_spec(_with_tune(_tune_study(tmp_path, name="tracked_m", limits=tracked), "margin = 0.1\n"))
    c0 = evaluate(spec0, spec0.baseline_values()).constraints
    c = evaluate(spec, spec.baseline_values()).constraints
    tolerances = [k for k in c0 if k.endswith(".gap") or k == "forward_kinematics.residual"]
    assert len(tolerances) == 4 and all(c[k] == c0[k] for k in tolerances)
    assert all(c[k] == pytest.approx(c0[k] + 0.1, abs=1e-15) for k in c0 if k not in tolerances)


def test_tilt_rate_constraint_is_the_peak_roll_and_pitch_rate_over_all_inputs(tmp_path):
    extra = '''
[[tune.input]]
sample_rate_hz = 50.0
[tune.input.drive]
initial_speed_mps = 20.0
[[tune.input.drive.maneuvers]]
kind = "turn_right"
duration_s = 4.0
peak_mps2 = 6.0
ramp_s = 0.5
'''
    plain = load_spec(_tune_study(tmp_path, name="tilt0", extra=extra))
    spec = load_spec(_with_tune(_tune_study(tmp_path, name="tilt", extra=extra),
                                "max_tilt_rate_radps = 0.1\n"))
    assert spec.max_tilt_rate_radps == 0.1 and len(spec.training_inputs) == 2
    values = spec.baseline_values()
    peaks = []
    for table in spec.training_inputs:
        rate = run_study(spec.study_with(values, table)).cueing.channels["tilt_euler_rate_radps"]
        peaks.append(float(np.abs(rate[:, :2]).max()))
    outcome = evaluate(spec, values)
    assert TILT_RATE not in evaluate(plain, values).constraints
    assert outcome.constraints[TILT_RATE] == pytest.approx(max(peaks) / 0.1 - 1, rel=1e-12)
    # The sharper right turn of the second input sets the peak: 0.333 rad/s roll, 3.3 x the bound
    # (the first input's peak is 0.266 rad/s, in pitch).
    assert peaks[0] == pytest.approx(0.26647, abs=1e-5) and peaks[1] == pytest.approx(0.33303, abs=1e-5)
    assert outcome.constraints[TILT_RATE] == pytest.approx(2.3303, abs=1e-4) and not outcome.feasible
    assert outcome.peak_tilt_rate_radps["roll"] == pytest.approx(peaks[1], rel=1e-12)
    assert outcome.peak_tilt_rate_radps["pitch"] == pytest.approx(peaks[0], rel=1e-12)


HARD_AND_GENTLE_VALIDATION = '''
[[tune.input]]
validation = true
sample_rate_hz = 50.0
[tune.input.drive]
initial_speed_mps = 20.0
[[tune.input.drive.maneuvers]]
kind = "cruise"
duration_s = 1.0
[[tune.input.drive.maneuvers]]
kind = "brake"
duration_s = 3.0
peak_mps2 = 6.0
ramp_s = 0.5
[[tune.input.drive.maneuvers]]
kind = "turn_left"
duration_s = 3.0
peak_mps2 = 6.0
ramp_s = 0.5
[[tune.input]]
validation = true
sample_rate_hz = 50.0
[tune.input.drive]
initial_speed_mps = 20.0
[[tune.input.drive.maneuvers]]
kind = "accelerate"
duration_s = 6.0
peak_mps2 = 1.0
ramp_s = 2.0
'''


def test_a_tuned_set_worse_on_a_held_out_input_is_said_with_numbers(tmp_path):
    # A set that trades scale for faster tilt (omega 6.45 rad/s, scale 0.4, queued as the second
    # trial so that the test does not hang on what a sampler draws): better on the training
    # drive, worse on the gentle sustained acceleration (more scale lost) and beyond a limit on
    # the sharper drive.
    spec = load_spec(_tune_study(tmp_path, name="heldout", trials=1, extra=HARD_AND_GENTLE_VALIDATION))
    run = run_tuning(spec, tmp_path / "out")
    run.study.enqueue_trial({"cueing.tilt.x.omega_n_radps": 6.45, "cueing.specific_force.scale.x": 0.4})
    run = run_tuning(spec, tmp_path / "out", trials=2)
    summary = write_tuning(run, tmp_path / "out")
    best, base = summary["best"], summary["baseline"]
    assert best["trial"] != 0 and best["objectives"][0] < base["objectives"][0]
    said = summary["conclusions"]
    assert said == json.loads((tmp_path / "out" / "summary.json").read_text())["conclusions"]
    tuned_in = [p[0] for p in best["validation"]["per_input_objectives"]]
    base_in = [p[0] for p in base["validation"]["per_input_objectives"]]
    worse = [k for k in range(2) if tuned_in[k] > base_in[k]]
    assert worse, "the tuned set should lose on a held-out input here"
    for k in worse:
        t, b = tuned_in[k], base_in[k]
        assert any(f"validation input {k + 1} the tuned set is worse than the baseline: "
                   f"`vehicle.rms_error` {t:.4g} against {b:.4g}" in c for c in said), said
    assert base["validation"]["feasible"] and not best["validation"]["feasible"]
    assert any("while the baseline respects every constraint" in c and "the tuned set is worse there" in c
               for c in said), said
    # Tilt rates: reported for both, with the study's canal thresholds, and flagged with numbers.
    tilt = best["tilt_rate"]
    assert tilt["canal_threshold_radps"] == pytest.approx({"roll": math.radians(3.0),
                                                            "pitch": math.radians(3.6)})
    assert tilt["peak_radps"]["pitch"] > 0.2 and base["tilt_rate"]["peak_radps"]["pitch"] > 0.2
    assert any("max_tilt_rate_radps = 0.0524" in c and f"pitch {tilt['peak_radps']['pitch']:.3g} rad/s" in c
               for c in said), said
    report = (tmp_path / "out" / "report.md").read_text()
    assert "## Conclusions" in report and all(c in report for c in said)
    assert "| pitch [rad/s] |" in report and "0.0628 (3.6 deg/s)" in report


def _outcome(objectives, headroom, tilt=(0.01, 0.01), validation=None, feasible=True):
    d = {"trial": 1, "objectives": objectives, "feasible": feasible,
         "constraints": {k: -v / 100 for k, v in headroom.items()}, "headroom_pct": headroom,
         "tilt_rate": {"peak_radps": {"roll": tilt[0], "pitch": tilt[1]},
                       "canal_threshold_radps": {"roll": math.radians(3.0), "pitch": math.radians(3.6)}}}
    if validation is not None:
        d["validation"] = validation
    return d


def _validation(per_input, headroom):
    return {"objectives": [max(p[0] for p in per_input)], "per_input_objectives": per_input,
            "feasible": all(v >= 0 for v in headroom.values()),
            "constraints": {k: -v / 100 for k, v in headroom.items()}, "headroom_pct": headroom}


def _synthetic(best, base, margin=0.0, max_tilt=None):
    return {"objectives": [{"metric": "perception.rms_error"}], "margin": margin,
            "max_tilt_rate_radps": max_tilt, "validation_inputs": 2, "trials_complete": 50,
            "best": best, "baseline": base}


def test_conclusions_say_what_is_wrong_with_numbers():
    room = {"A1.position": 30.0, "A1.velocity": 12.0}
    base = _outcome([3.0], room, validation=_validation([[2.0], [1.0]], {"A1.velocity": 4.0}))
    fine = _outcome([2.5], room, validation=_validation([[1.9], [0.9]], {"A1.velocity": 3.0}))
    assert conclusions(_synthetic(fine, base)) == []

    # (a) worse on held-out input 2, and beyond a limit where the baseline held every one
    worse = _outcome([2.5], room, validation=_validation([[1.9], [1.25]], {"A1.velocity": -3.2}))
    said = conclusions(_synthetic(worse, base))
    assert said == [
        "On held-out validation input 2 the tuned set is worse than the baseline: "
        "`perception.rms_error` 1.25 against 1 (+25.0 %).",
        "On the held-out validation input(s) the tuned set exceeds `A1.velocity` by 3.2 %, while the "
        "baseline respects every constraint (its tightest, `A1.velocity`, keeps 4.0 %): the tuned set is "
        "worse there."]

    # (b) on a limit: named, with its headroom, margin suggested; a tolerance gets other advice
    edge = _outcome([2.5], {"A1.position": 30.0, "A1.acceleration": 0.8, "head.position_error": 1.5})
    (said,) = conclusions(_synthetic(edge, base))
    assert said.startswith("The tuned set sits on a limit: its tightest constraint, `A1.acceleration`, "
                           "is within 0.8 % of its limit (less than 2 %); also below 2 %: "
                           "`head.position_error` 1.5 %")
    assert "set `[tune] margin = 0.05`" in said and "lower it in [tolerances]" in said
    kept = _outcome([2.5], {"A1.position": 30.0, "A1.acceleration": 5.3})
    assert conclusions(_synthetic(kept, base, margin=0.05)) == []
    thin = _outcome([2.5], {"A1.acceleration": 1.2})
    assert "raise `[tune] margin` (now 0.01)" in conclusions(_synthetic(thin, base, margin=0.01))[0]

    # (c) tilt faster than the canal threshold: by how much, and the key to bound it
    tilted = _outcome([2.5], room, tilt=(0.1, 0.4))
    (said,) = conclusions(_synthetic(tilted, _outcome([3.0], room, tilt=(0.2, 0.3))))
    assert ("peak roll 0.1 rad/s (1.9 × its 0.0524 rad/s canal threshold) and pitch 0.4 rad/s "
            "(6.4 × its 0.0628 rad/s canal threshold); the baseline's peaks are roll 0.2 rad/s, "
            "pitch 0.3 rad/s; set `[tune] max_tilt_rate_radps = 0.0524`") in said
    (said,) = conclusions(_synthetic(tilted, base, max_tilt=0.5))
    assert "lower `[tune] max_tilt_rate_radps` (now 0.5) to 0.0524" in said

    # (d) nothing feasible: the closest trial, with the margin it was measured against
    none = {**_synthetic(None, base, margin=0.05),
            "closest_to_feasible": {"trial": 7, "limit": "A2.velocity", "exceeded_by_pct": 1.25}}
    assert conclusions(none) == [
        "No trial respected every constraint: all 50 complete trials exceeded at least one; the closest "
        "to feasible, trial 7, exceeds `A2.velocity` by 1.2 % (counted from the limit less the 5.0 % "
        "design margin)."]


def free_port() -> int:
    """A TCP port free on 127.0.0.1 just now."""
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def dashboard_studies(storage: str, log: Path) -> list[str] | None:
    """The study names optuna-dashboard, started on ``storage`` (a journal file or a database
    URL) on 127.0.0.1, lists over HTTP; None if it gave none within 60 s (its output in ``log``)."""
    import json as json_module
    import time
    import urllib.request

    port = free_port()
    script = Path(sys.executable).with_name("optuna-dashboard")   # the package's console script
    if not script.is_file():
        script = Path(shutil.which("optuna-dashboard") or "optuna-dashboard")
    with open(log, "w") as sink:
        server = subprocess.Popen([str(script), storage, "--host", "127.0.0.1", "--port", str(port)],
                                  stdout=sink, stderr=subprocess.STDOUT)
    try:
        deadline, names = time.monotonic() + 60, None
        while names is None and time.monotonic() < deadline and server.poll() is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/studies", timeout=2) as reply:
                    names = [s["study_name"] for s in json_module.load(reply)["study_summaries"]]
            except OSError:
                time.sleep(0.2)
        return names
    finally:
        server.terminate()
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait(timeout=10)


def test_optuna_dashboard_serves_a_tunings_journal(tmp_path):
    """The README's `optuna-dashboard results/<study>/tune.log`: started on a real tuning's journal,
    it lists the study over HTTP on 127.0.0.1 and stops (bounded waits, loopback only)."""
    pytest.importorskip("optuna_dashboard")
    out = tmp_path / "out"
    assert _cli("tune", _tune_study(tmp_path, name="dash", trials=2), "--out", out).returncode == 0
    log = tmp_path / "dashboard.log"
    assert dashboard_studies(str(out / "tune.log"), log) == ["dash"], log.read_text()[-2000:]
