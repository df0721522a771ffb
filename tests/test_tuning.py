"""workbench tune / compare: search-space errors, constraints, resume, reproducibility, outputs."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
from conftest import DATA, ROOT

from workbench.errors import InputError
from workbench.tuning import load_spec, run_tuning
from workbench.tuning.runner import is_feasible, open_storage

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


def _cli(*args, cwd=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(
        [sys.executable, "-m", "workbench", *map(str, args)],
        capture_output=True, text=True, cwd=cwd, env=env, timeout=600,
    )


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


def test_run_refuses_to_overwrite_a_tuning_folder(tmp_path):
    study = _tune_study(tmp_path, name="guarded", trials=2)
    assert _cli("tune", study, cwd=tmp_path).returncode == 0
    proc = _cli("run", study, cwd=tmp_path)
    assert proc.returncode == 2 and "tune.log" in proc.stderr
    assert (tmp_path / "results" / "guarded" / "tune.log").exists()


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
    t0 = time.monotonic()
    run = run_tuning(load_spec(study), tmp_path / "out", jobs=jobs)
    elapsed = time.monotonic() - t0
    assert 1 <= run.trials_run < 100000
    assert elapsed < 3.0 + 30.0   # one trial in flight per worker, plus the workers' start-up
    assert all(t.state != optuna.trial.TrialState.RUNNING for t in run.study.trials)
