"""`workbench optimize`: the optimum holds every limit, is a bound on every feasible washout of a
tuning, converges (KKT residual below the tolerance), does not hang on the grid or the windows'
overlap, and is reported like a run."""

import functools
import json
import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from conftest import ROOT, run_workbench

import workbench.optimal.problem as problem
from workbench.chain import run_study
from workbench.evaluation.limits import mean_jerk
from workbench.optimal.objective import known_optimum, objective_value, record_optimum
from workbench.optimal.problem import InfeasibleProblem, optimize_study
from workbench.sources.motion import MotionSignal
from workbench.study import load_study, parse_study, read_study_document

DRIVE = """
name = "{name}"
[input]
sample_rate_hz = {rate}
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
algorithm = "classical"
[cueing.specific_force]
scale = {{ x = 0.5, y = 0.5, z = 0.5 }}
[cueing.translational.z]
omega_n_radps = 4.0
[cueing.tilt]
max_angle_rad = 0.1396
x = {{ omega_n_radps = 3.0 }}
y = {{ omega_n_radps = 3.0 }}

[platform]
type = "pneumatic_3dof"
[limits]
stroke_m = 0.1
velocity_mps = 0.2
acceleration_mps2 = 2.0

[optimize]
window_s = {window}
overlap_s = {overlap}
"""


def _study(tmp_path, name="short_drive", rate=50.0, window=20.0, overlap=10.0, extra=""):
    path = tmp_path / f"{name}.toml"
    path.write_text(DRIVE.format(name=name, rate=rate, window=window, overlap=overlap) + extra)
    return path


@pytest.fixture(scope="module")
def optimum(tmp_path_factory):
    study = load_study(_study(tmp_path_factory.mktemp("optimum")))
    return study, optimize_study(study, study.optimize)


def test_the_optimum_holds_every_limit_and_its_solver_converged(optimum):
    study, result = optimum
    run = result.run
    assert run.limits_passed and run.passed
    assert result.converged and len(result.windows) == 1
    window = result.windows[0]
    # The KKT residual as IPOPT tests it: primal and dual infeasibility below its tolerance.
    assert window.primal_infeasibility <= study.optimize.solver_tolerance
    assert window.dual_infeasibility <= study.optimize.solver_tolerance
    # Every axis strictly inside: the peaks the evaluation finds are the solver's bounds at most.
    for check in run.limits.axes:
        assert check.peaks["velocity"] <= check.axis.limits.max_velocity
        assert check.peaks["acceleration"] <= check.axis.limits.max_acceleration


def test_the_solvers_cost_is_the_reports_objective_plus_the_regularisation(optimum):
    """The transcription's cost (its own model of legs, felt cues and sensors) equals the
    objective the evaluation computes on the motion it found: one definition, two evaluations."""
    _, result = optimum
    assert result.windows[0].cost == pytest.approx(result.objective + result.regularisation, rel=1e-7)
    assert result.regularisation < 1e-3 * result.objective


def test_the_optimum_beats_the_studys_washout_on_the_same_input(optimum):
    study, result = optimum
    washout = run_study(study, result.run.signal)
    assert washout.limits_passed
    assert result.objective < objective_value(washout, study.optimize)
    assert result.warm_start_objective == pytest.approx(objective_value(washout, study.optimize))


def test_an_mpc_seeing_the_whole_input_approaches_the_optimum(optimum):
    """MPC cueing with the oracle preview and a horizon over the whole input (4 s) solves one QP
    per sample about its last plan instead of the whole problem to convergence: it gets within
    a few percent of the optimum (measured 1.050 with 0.1 s stages, 2 % limit margin; 1.040
    without margin), and no lower."""
    from workbench.cueing.mpc import MpcParams

    study, result = optimum
    params = MpcParams(horizon_s=4.0, step_s=0.1, preview="oracle", limit_margin=0.02)
    run = run_study(replace(study, cueing=params), result.run.signal)
    assert run.passed
    assert 1.0 <= objective_value(run, study.optimize) / result.objective < 1.06


def test_no_feasible_trial_of_a_tuning_beats_the_optimum(optimum, tmp_path):
    from workbench.tuning.evaluate import evaluate
    from workbench.tuning.runner import load_spec, run_tuning

    study, result = optimum
    path = _study(tmp_path, extra="""
[tune]
trials = 10
sampler = "random"
seed = 3
[[tune.parameter]]
path = "cueing.specific_force.scale.x"
also = ["cueing.specific_force.scale.y"]
low = 0.2
high = 1.0
[[tune.parameter]]
path = "cueing.tilt.x.omega_n_radps"
also = ["cueing.tilt.y.omega_n_radps"]
low = 1.0
high = 8.0
[[tune.objective]]
metric = "perception.rms_error"
weights = { fx = 1.0, fy = 1.0, fz = 1.0, wx = 1.0, wy = 1.0, wz = 1.0 }
""")
    spec = load_spec(path)
    run = run_tuning(spec, tmp_path / "tuning")
    values = []
    for trial in run.study.trials:
        if trial.params and evaluate(spec, trial.params).feasible:
            tuned = run_study(spec.study_with(trial.params, spec.training_inputs[0]), result.run.signal)
            values.append(objective_value(tuned, study.optimize))
    assert len(values) >= 3, "the test needs feasible trials to compare with"
    assert min(values) >= result.objective


def test_a_finer_grid_and_a_longer_overlap_change_the_cost_by_less_than_one_percent(optimum, tmp_path):
    _, coarse = optimum
    fine_study = load_study(_study(tmp_path, "fine", rate=100.0))
    fine = optimize_study(fine_study, fine_study.optimize)
    assert fine.converged
    assert abs(fine.objective / coarse.objective - 1) < 0.01

    short = load_study(_study(tmp_path, "short_overlap", window=1.5, overlap=1.5))
    long = load_study(_study(tmp_path, "long_overlap", window=1.5, overlap=2.5))
    a, b = (optimize_study(s, s.optimize) for s in (short, long))
    assert len(a.windows) == 2 and a.converged and b.converged
    assert abs(a.objective / b.objective - 1) < 0.01
    assert b.objective >= coarse.objective * (1 - 1e-6)     # windows only restrict the one-window optimum


@pytest.mark.parametrize("solver", ["ipopt", "fatrop"])
def test_a_start_the_limits_cannot_recover_from_is_reported_as_infeasible(optimum, solver):
    study, result = optimum
    start = np.zeros(9)
    start[3] = 5.0        # heave rate 5 m/s from the neutral pose: the legs are far beyond 0.2 m/s
    spec = replace(study.optimize, max_iterations=200, solver=solver)
    with pytest.raises(InfeasibleProblem, match="cannot hold"):
        optimize_study(study, spec, result.run.signal, start=start)


def test_a_window_left_without_room_to_brake_is_blamed_on_the_windows_not_the_limits():
    """Windows of 1 s with no preview on 4 s of the robot's lap (50 Hz): the second keeps a motion
    that ends, at 2 s, where no joint motion keeps every limit; the input itself has a solution
    (with 2 s of preview both windows converge), so the message names the overlap."""
    study = load_study(ROOT / "studies" / "cms_f1_lap_50hz.toml")
    s = study.load_signal()
    short = s.head(201)
    with pytest.raises(InfeasibleProblem, match=r"t = 2\.00 s .*overlap_s"):
        optimize_study(study, replace(study.optimize, window_s=1.0, overlap_s=0.0), short)
    assert optimize_study(study, replace(study.optimize, window_s=1.0, overlap_s=2.0), short).converged


_cli = functools.partial(run_workbench, timeout=600)


def test_the_command_writes_a_runs_files_and_other_runs_report_their_ratio_to_it(tmp_path):
    path = _study(tmp_path)
    proc = _cli("optimize", path, "--out", tmp_path / "opt", "--no-plots")
    assert proc.returncode == 0, proc.stderr
    report = json.loads((tmp_path / "opt" / "report.json").read_text())
    solver = json.loads((tmp_path / "opt" / "solver.json").read_text())
    assert report["pass"] and solver["converged"]
    assert report["code_path"]["cueing"].startswith("optimal control (IPOPT")
    assert report["objective"]["value"] == pytest.approx(solver["objective"])
    assert (tmp_path / "opt" / "timeseries.csv").is_file()
    assert "The optimal motion" in (tmp_path / "opt" / "report.md").read_text()

    proc = _cli("run", path, "--out", tmp_path / "run", "--no-plots")
    assert proc.returncode == 0, proc.stderr
    run = json.loads((tmp_path / "run" / "report.json").read_text())["objective"]
    assert run["optimum"] == pytest.approx(solver["objective"])
    assert run["objective_vs_optimum"] >= 1.0


def test_an_optimum_is_found_by_problem_then_input_and_a_problem_without_one_hashes_no_input(
        tmp_path, monkeypatch):
    """The optima are kept a folder per problem (platform, limits, models, cost), a file per input:
    a run whose problem has no optimum yet looks no further than the folder (hashing the input
    costs 2.7 ms of a 1 kHz minute); one with an optimum finds it on its input only."""
    monkeypatch.setenv("WORKBENCH_CACHE", str(tmp_path))
    study = load_study(ROOT / "studies" / "pneumatic_3dof_paper.toml")
    signal = study.load_signal()
    run, other = run_study(study, signal.head(300)), run_study(study, signal.head(200))
    with monkeypatch.context() as m:
        m.setattr(MotionSignal, "digest", property(lambda _: pytest.fail("the input was hashed")))
        assert known_optimum(run) is None
    record_optimum(study, run.signal, 1.25)
    assert known_optimum(run) == 1.25 and known_optimum(other) is None
    assert known_optimum(run_study(replace(study, perception=replace(
        study.perception, threshold_specific_force_mps2=replace(
            study.perception.threshold_specific_force_mps2, x=0.2))), run.signal)) is None


@pytest.mark.parametrize("table, key", [
    ('solver = "snopt"', "solver"),
    ("tolerance = -1.0", "tolerance"),
    ("mu_init = 0.0", "mu_init"),
    ("weights = { fx = -1.0 }", "fx"),
    ("horizon_s = 3.0", "unknown key 'horizon_s'"),
    ('reference = "washout"', "reference"),
])
def test_bad_optimize_values_are_refused_naming_the_key(tmp_path, table, key):
    path = tmp_path / "bad.toml"
    text = _study(tmp_path).read_text().replace("[optimize]\n", f"[optimize]\n{table}\n")
    path.write_text(text)
    proc = _cli("optimize", path, "--out", tmp_path / "out")
    assert proc.returncode == 2
    message = proc.stderr.strip()
    assert "Traceback" not in message and len(message.splitlines()) == 1
    assert f"{path}: optimize" in message and key in message
    assert not (tmp_path / "out").exists()


def test_windows_shorter_than_the_period_are_refused(tmp_path):
    """A window of 1 ms at 20 ms periods kept one period each: 'optimum PASS: objective 31.4 vs 12.0
    for its classical cueing' (found by fuzzing)."""
    proc = _cli("optimize", _study(tmp_path, window=0.001, overlap=0.0), "--out", tmp_path / "out")
    *announced, said = proc.stderr.strip().splitlines()   # the command's own line "... -> out/" first
    assert proc.returncode == 2 and len(announced) <= 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "optimize.window_s: 0.001 s is shorter than the 0.02 s period the motion is planned" in said
    assert not (tmp_path / "out").exists()


def test_behind_a_jerk_limited_tracker_the_optimum_is_followed_without_a_gap(tmp_path, monkeypatch):
    """With [tracking] tracker = "ruckig" the optimum also holds the tracker's jerk limit (each
    period's mean jerk) and braking rate (v + a |a| / 2j), every limit TRACKED_MARGIN inside, and
    the tracker follows it: measured gaps 7e-9 m, objective 31.5 (the MPC: 61.6). Without the jerk
    rows the tracker falls behind (gaps of centimetres, FAIL)."""
    study = load_study(_study(tmp_path, extra='\n[tracking]\ntracker = "ruckig"\njerk_mps3 = 20.0\n'))

    def solved():
        result = optimize_study(study, study.optimize)
        run = result.run
        reference = run.realisation.reference
        a, v = reference.acceleration, reference.velocity
        gap = max(t.peak for t in run.tolerances if t.name.endswith(".gap"))
        jerk = np.abs(mean_jerk(a, run.signal.period_s)).max()
        return result, gap, jerk, np.abs(v + a * np.abs(a) / 40).max()

    result, gap, jerk, braked = solved()
    assert result.converged and result.run.passed
    assert gap < 1e-6 and jerk <= 20.0 and braked <= 0.2
    mpc = run_study(replace(study, cueing=load_study(ROOT / "studies" / "pneumatic_3dof_mpc.toml").cueing))
    assert mpc.passed and result.objective < objective_value(mpc, study.optimize)
    monkeypatch.setattr(problem, "jerk_limits", lambda platform: None)
    result, gap, jerk, _ = solved()
    assert not result.run.passed and gap > 0.01 and jerk > 20.0


def _robot_step(duration_s: float = 1.2):
    """Seed 000 §II-C's lateral step (studies/cms_lateral_step.toml) cut to ``duration_s``."""
    path = ROOT / "studies" / "cms_lateral_step.toml"
    doc = read_study_document(path)
    doc["input"]["step"]["duration_s"] = duration_s
    return parse_study(doc, path)


@pytest.fixture(scope="module")
def robot_optimum():
    study = _robot_step()
    return study, optimize_study(study, study.optimize)


def test_the_washout_planned_ahead_gives_seed_000s_lateral_step_on_the_robot():
    """Seed 000 §II-C (Figs. 3(b), 7): felt lateral 4 +- 0.5 m/s^2 and forward within +-0.5 m/s^2
    from 1 s after the step's onset to its end (20 s), every joint limit held, on the robot's
    4 ms run. The washout through the IK, period by period, misses it (its lateral dips to 2.3,
    its forward reaches 0.7); planned over the whole input (studies/cms_lateral_step_planned.toml,
    reference = "cueing") it holds (measured 3.57..4.16 and -0.23..0.24). Not the optimum: its
    objective is above the vehicle-referenced optimum's on the same input."""
    study = load_study(ROOT / "studies" / "cms_lateral_step_planned.toml")
    result = optimize_study(study, study.optimize)
    run = result.run
    band = run.t_s >= 1.02   # the step's onset: the 50 Hz input's second sample, at 20 ms
    fx, fy = run.felt_cues[band, 0], run.felt_cues[band, 1]
    assert result.converged and run.limits_passed
    assert np.all(np.abs(fy - 4.0) <= 0.5) and np.all(np.abs(fx) <= 0.5), (fy.min(), fy.max(), fx.max())
    through_ik = run_study(study)
    np.testing.assert_array_equal(run.desired_cues, through_ik.desired_cues)   # the washout's desired
    felt = through_ik.felt_cues[band]
    assert felt[:, 1].min() < 3.5 and np.abs(felt[:, 0]).max() > 0.5   # what the greedy IK gives
    vehicle = optimize_study(study, replace(study.optimize, reference="vehicle"))
    assert vehicle.converged and vehicle.objective <= result.objective
    record_optimum(study, run.signal, result.objective)   # not the bound: not kept for other reports
    assert known_optimum(run) is None


def test_the_serial_robots_optimum_plans_its_joints_and_holds_every_limit(robot_optimum):
    """The robot is planned in its joints (jerk the control): the run realises that joint motion
    as it is (no IK; the head's path is its forward kinematics, so nothing lags), every joint
    limit holds, jerk included, the solver converged, and its cost is the report's objective."""
    study, result = robot_optimum
    run = result.run
    assert result.converged and run.limits_passed and run.passed
    window = result.windows[0]
    assert window.primal_infeasibility <= study.optimize.solver_tolerance
    assert window.dual_infeasibility <= study.optimize.solver_tolerance
    assert run.realisation.code_path["ik"] == "none: joints as planned"
    assert all(d.series.max() == 0.0 for d in run.realisation.deviations.values())
    dt = run.signal.period_s
    jerk = np.abs(mean_jerk(run.realisation.motion.acceleration, dt)).max(axis=0)
    assert np.all(jerk <= [a.limits.max_jerk for a in run.platform.axes])
    assert window.cost == pytest.approx(result.objective + result.regularisation, rel=1e-6)


def test_a_step_input_starts_at_rest_so_that_the_objective_sees_the_step(robot_optimum):
    """The perception models take an input's first sample as the state held before it: a step's
    first sample is the vehicle at rest, or the step would be perceived as no change at all
    (the optimum was then to stay at home, objective 4e-11)."""
    study, result = robot_optimum
    signal = study.load_signal()
    np.testing.assert_array_equal(signal.specific_force_mps2[0], [0.0, 0.0, 9.81])
    np.testing.assert_array_equal(signal.specific_force_mps2[1], [0.0, 4.0, 9.81])
    assert result.objective > 1.0 and np.abs(result.run.felt_cues[:, 1]).max() > 3.0


def test_the_serial_robots_mpc_plans_its_joints_between_its_washout_and_its_optimum(robot_optimum):
    """MPC cueing on the robot plans its joints (the optimum's stage): the run realises that joint
    motion as it is, every joint limit holds, jerk included, and it scores between the optimum and
    the study's washout through the IK. On this 1.2 s step it stays well above the optimum
    (measured 1.74x with 0.1 s stages: the step's first tenths of a second, where one Gauss-Newton
    step per sample lags the optimum's plan; 10 steps per sample give the same, a 3 s horizon
    1.6x); on the 20 s step 6.92 against 6.42."""
    from workbench.cueing.mpc import MpcParams

    study, result = robot_optimum
    mpc = replace(study, cueing=MpcParams(horizon_s=1.5, step_s=0.1, preview="oracle"))
    run = run_study(mpc)
    assert run.passed and run.realisation.code_path["ik"] == "none: joints as planned"
    assert run.cueing.code_path["cueing"].startswith("MPC (real-time iteration")
    jerk = np.abs(mean_jerk(run.realisation.motion.acceleration, run.signal.period_s)).max(axis=0)
    assert np.all(jerk <= [a.limits.max_jerk for a in run.platform.axes])
    assert result.objective < objective_value(run, study.optimize) < result.warm_start_objective


def test_the_serial_robots_optimum_bounds_its_washouts(robot_optimum):
    """No washout of the lateral step scores better than the optimum: the study's own (the warm
    start) and variants of its scale and high-pass frequency, all through the IK."""
    study, result = robot_optimum
    assert result.objective < result.warm_start_objective
    for scale, omega_n in ((0.5, 0.5), (1.0, 1.0), (0.25, 2.0)):
        doc = read_study_document(study.path)
        doc["input"]["step"]["duration_s"] = 1.2
        doc["cueing"]["acceleration"] = {"scale": {"x": scale, "y": scale, "z": scale}}
        doc["cueing"]["translational"]["y"]["omega_n_radps"] = omega_n
        washout = run_study(parse_study(doc, study.path), result.run.signal)
        assert washout.limits_passed and objective_value(washout, study.optimize) > result.objective


@pytest.mark.parametrize("solver", ["ipopt", "fatrop"])
def test_ctrl_c_during_a_solve_stops_the_command_and_writes_nothing(optimum, tmp_path, solver):
    """CasADi swallows a KeyboardInterrupt raised inside IPOPT (it returns a failed status and the
    windows would go on); the command must stop with 130 instead. Each solver gets its input in
    one window, built beforehand, that takes many times the 5 s after which the signal comes
    (IPOPT: the 60 s drive, about 25 s here; fatrop: the 83 s Monza lap, about 100 s), so the
    signal lands inside the solve on a machine many times faster too. fatrop runs in one C call
    that Python's handler cannot interrupt: the compiled driver notices the signal at its next
    evaluation and ends the solve there, so no window is finished. (A signal that lands earlier,
    inside CasADi while the problem is built, or while fatrop builds its solver, is the next two
    tests' and test_interrupts' case: the CI machine once sent it there.)"""
    import signal
    import time

    name, window = ("pneumatic_3dof_monza", 90.0) if solver == "fatrop" else ("pneumatic_3dof_paper", 60.0)
    text = (ROOT / "studies" / f"{name}.toml").read_text()
    text = text.replace("[optimize]\n", f"[optimize]\nwindow_s = {window}\n") if "[optimize]\n" in text \
        else text + f"\n[optimize]\nwindow_s = {window}\n"
    study_file = tmp_path / f"{name}_one_window.toml"
    study_file.write_text(text)
    study = load_study(study_file)
    assert study.optimize.solver == solver and study.optimize.window_s == window
    optimize_study(study, study.optimize, study.load_signal().head(101))   # builds the library
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "workbench", "optimize", study_file, "--out", out,
                             "--no-plots"],
                            stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONPATH=str(ROOT)),
                            # Ctrl-C's default action even where this test runs in a background job
                            # (which ignores SIGINT, and a child inherits that)
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    proc.stderr.readline()            # the command's first line: it is past parsing
    time.sleep(5.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted; no output written" in err and "Traceback" not in err
    assert not out.exists()
    if solver == "fatrop":
        assert "window to t" not in err    # stopped inside the window, not after it


def test_a_signal_while_fatrop_builds_its_solver_ends_the_solve_before_its_first_iteration(optimum,
                                                                                            monkeypatch):
    """fatrop's solver is built and run in one C call; a signal once the driver watches for it
    (while fatrop builds its solver, say: 0.3 s a window, longer on a slow machine) must end the
    solve at once, though Python's handler cannot act until the call returns. Here the signal
    comes as the watch starts, and the exception Python's handler raises is swallowed (as CasADi
    would), so only the driver's record of it can stop the solve."""
    import signal

    from workbench.optimal import fatrop_native
    from workbench.stopping import Interrupted, TrialStopped

    study, _ = optimum
    real_library, solves = fatrop_native.library, []

    def library(functions):
        lib = real_library(functions)
        watch = lib.wb_watch_stop_signals

        def watch_then_signal():
            watch()
            try:
                signal.raise_signal(signal.SIGINT)
            except TrialStopped:
                pass

        monkeypatch.setattr(lib, "wb_watch_stop_signals", watch_then_signal)
        return lib

    real_solve = fatrop_native.FatropWindow.solve
    monkeypatch.setattr(fatrop_native, "library", library)
    monkeypatch.setattr(fatrop_native.FatropWindow, "solve",
                        lambda *args, **kw: solves.append(real_solve(*args, **kw)) or solves[-1])
    with pytest.raises(Interrupted):
        optimize_study(study, replace(study.optimize, solver="fatrop"), study.load_signal().head(151))
    assert [(status, iterations) for _, _, status, iterations, *_ in solves] == [("Exception", 0)]


@pytest.mark.parametrize("name,ratio", [("pneumatic_3dof_paper", 3.27), ("pneumatic_3dof_monza", 1.51),
                                        ("cms_f1_lap_50hz", 2.95)])
def test_the_committed_optimum_bounds_the_studys_washout(name, ratio):
    """results/<name>-optimum (the seed-001 drive and the Monza lap on the 3-DOF, seed 000's lap
    on the serial robot planned at 50 Hz): its objective is the solver's,
    every window converged, it holds every limit, and the study's washout run now on the same
    input is the README table's ``ratio`` times it."""
    folder = ROOT / "results" / f"{name}-optimum"
    report = json.loads((folder / "report.json").read_text())
    solver = json.loads((folder / "solver.json").read_text())
    assert report["limits_pass"] and solver["converged"]
    assert all(w["status"] in ("Solve_Succeeded", "Success") for w in solver["windows"])   # IPOPT, fatrop
    assert all(w["primal_infeasibility"] <= solver["tolerance"] for w in solver["windows"])
    assert report["objective"]["value"] == pytest.approx(solver["objective"], rel=1e-12)
    study = load_study(ROOT / "studies" / f"{name}.toml")
    washout = objective_value(run_study(study), study.optimize)
    assert washout / report["objective"]["value"] == pytest.approx(ratio, abs=0.01)   # the README's table


def _lap_slice(name: str, t0_s: float, t1_s: float):
    study = load_study(ROOT / "studies" / f"{name}.toml")
    sig = study.load_signal()
    k = (sig.t_s >= t0_s) & (sig.t_s < t1_s)
    return study, type(sig)(sig.t_s[k] - t0_s, sig.specific_force_mps2[k], sig.angular_velocity_radps[k])


def test_the_washout_planned_ahead_does_not_chatter_on_the_lap():
    """Issue 16: the felt cues carry no chatter the desired ones do not have (felt f_z's RMS change
    per 4 ms at most 2x the desired's). On 10 s of the Monza lap (30-40 s) the washout through
    the IK gives 5.4x (joints at their jerk limits); planned ahead with jerk_weight 10
    (studies/cms_f1_lap_planned.toml) 1.3x, every joint limit held."""
    study, lap = _lap_slice("cms_f1_lap_planned", 30.0, 40.0)
    through_ik = run_study(study, lap)
    assert through_ik.fidelity[2].change_ratio > 2.0
    result = optimize_study(study, study.optimize, lap)
    assert result.converged and result.run.limits_passed
    assert result.run.fidelity[2].change_ratio <= 2.0


def test_the_committed_planned_lap_is_smoother_and_closer_to_its_washout_than_the_ik():
    """results/cms_f1_lap_planned-optimum (the whole lap, README): every joint limit held, every
    window converged, no axis' felt cue changes more than 2x its desired from sample to sample,
    and every axis' RMS error against the washout's desired cues below the IK's on the same input."""
    folder = ROOT / "results" / "cms_f1_lap_planned-optimum"
    report = json.loads((folder / "report.json").read_text())
    solver = json.loads((folder / "solver.json").read_text())
    assert report["pass"] and solver["converged"] and solver["reference"] == "cueing"
    assert all(f["change_ratio"] <= 2.0 for f in report["fidelity"].values())
    through_ik = run_study(load_study(ROOT / "studies" / "cms_f1_lap_planned.toml"))
    assert all(report["fidelity"][f.axis]["rms_error"] < f.rms_error for f in through_ik.fidelity)
    assert report["objective"]["value"] < objective_value(through_ik, through_ik.study.optimize)


def test_fatrop_finds_the_same_optimum_as_ipopt(optimum, monkeypatch):
    """Two solvers of the casadi wheel, one structure-exploiting, agree on a short stretch: fatrop
    fed the stage's compiled blocks through its optimal-control interface, and (without a
    compiler) through CasADi's plugin, which differentiates the NLP itself. The residuals fatrop's
    path reports are recomputed from its solution (constraint violation, and the gradient of the
    Lagrangian with fatrop's multipliers): below its tolerance only if the blocks, their layout and
    the multipliers' signs are right."""
    study, _ = optimum
    short = study.load_signal().head(151)
    solve = lambda solver: optimize_study(study, replace(study.optimize, solver=solver), short)
    ipopt, fatrop = solve("ipopt"), solve("fatrop")
    monkeypatch.setenv("WORKBENCH_NATIVE", "off")
    plugin = solve("fatrop")
    for result in (ipopt, fatrop, plugin):
        assert result.converged and result.run.limits_passed
        assert result.objective == pytest.approx(ipopt.objective, rel=1e-5)
    assert fatrop.code_path == ("optimal control (fatrop), stage compiled into fatrop's optimal-control "
                                "interface, BLASFEO's dgemm/dgemv kernels built for this CPU")
    assert plugin.code_path.startswith("optimal control (fatrop), stage in CasADi's virtual machine")
    tolerance = replace(study.optimize, solver="fatrop").solver_tolerance
    assert tolerance == 1e-6 and study.optimize.solver_tolerance == 1e-8   # each solver's default
    for window in fatrop.windows:
        assert window.status == "Success"
        assert window.primal_infeasibility <= tolerance and window.dual_infeasibility <= tolerance
        assert window.cost == pytest.approx(fatrop.objective + fatrop.regularisation, rel=1e-6)
    # where the time went: fatrop's own clocks, within the solve's wall time; IPOPT's functions' only
    for window in fatrop.windows:
        assert 0 < window.evaluation_s and 0 < window.search_direction_s
        assert window.evaluation_s + window.search_direction_s <= window.seconds
    for window in ipopt.windows + plugin.windows:
        assert 0 < window.evaluation_s < window.seconds and window.search_direction_s is None


def test_the_robot_planned_at_50_hz_holds_every_limit_at_its_4_ms_period(monkeypatch):
    """Planned every 20 ms, run every 4 ms: between the plan's samples the joints move exactly
    (constant jerk), and the plan keeps velocities and positions j dt^2 / 2 and a dt^2 / 2 inside
    their limits, what they can overshoot there. Without that the 4 ms run breaks a limit."""
    from workbench.optimal import stage

    study = _robot_step(4.0)
    doc = read_study_document(study.path)
    doc["input"]["step"]["duration_s"], doc["input"]["sample_rate_hz"] = 4.0, 50.0
    study = parse_study(doc, study.path)
    result = optimize_study(study, study.optimize)
    assert result.converged and result.run.passed and result.run.signal.period_s == pytest.approx(0.004)
    real = stage.limit_bounds
    monkeypatch.setattr(problem, "limit_bounds", lambda p, jerk, between_s: real(p, jerk))
    assert not optimize_study(study, study.optimize).run.limits_passed


@pytest.mark.parametrize("robot", [False, True], ids=["3dof", "serial_robot"])
def test_ipopts_assembled_derivatives_are_casadis_differentiation_of_the_same_nlp(optimum, robot):
    """jac_g and hess_lag, placed from the stage's own Jacobian and Hessian, equal CasADi's
    differentiation of the window's NLP (built on the stage's SX step), at a random point with
    random multipliers: a misplaced block or a wrong sign fails. The robot's stage is planned in
    its joints, with their jerk limits."""
    import casadi as ca

    from workbench.optimal.problem import _Window
    from workbench.optimal.stage import chain_stage, jerk_limits, limit_bounds

    study = _robot_step() if robot else optimum[0]
    platform = study.platform.build()
    jerk = jerk_limits(platform) if robot else None
    stage = chain_stage(study.platform, platform.kinematics, study.perception, study.cueing.gravity_mps2,
                        0.02, jerk_mps3=jerk)
    lower, upper = limit_bounds(platform, jerk=robot)
    window = _Window(stage, lower, upper, 7, study.optimize)
    reference = _Window(replace(stage, step=stage.step_sx), lower, upper, 7, study.optimize).solver
    jac_g, hess_lag = (window.solver.get_function(f) for f in ("nlp_jac_g", "nlp_hess_l"))
    w, p = ca.MX.sym("w", jac_g.size1_in(0)), ca.MX.sym("p", jac_g.size1_in(1))
    g, f = reference.get_function("nlp_g")(w, p), reference.get_function("nlp_f")(w, p)
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.numel())
    rng = np.random.default_rng(3)
    at = rng.normal(size=w.numel()) * 0.05
    params = np.abs(rng.normal(size=p.numel()))
    multipliers = (0.7, rng.normal(size=g.numel()))
    expected_jac = ca.Function("j", [w, p], [ca.jacobian(g, w)])(at, params).full()
    expected_hess = ca.Function("h", [w, p, lam_f, lam_g], [ca.triu(ca.hessian(
        lam_f * f + ca.dot(lam_g, g), w)[0])])(at, params, *multipliers).full()
    assert np.abs(expected_jac).max() >= 1 and np.abs(expected_hess).max() > 1
    np.testing.assert_allclose(jac_g(at, params)[1].full(), expected_jac, rtol=0, atol=1e-12)
    np.testing.assert_allclose(hess_lag(at, params, *multipliers).full(), expected_hess, rtol=0, atol=1e-12)


def test_an_interrupted_optimum_goes_on_after_its_last_finished_window(tmp_path, monkeypatch):
    """Stopped after two windows, the next call on the same problem starts at the third (the two
    windows' statistics are the first run's) and ends where an uninterrupted run ends. Neither
    another problem nor code whose stage poses another model (its digest) takes the windows up."""
    import workbench.optimal.problem as problem

    study = load_study(_study(tmp_path, name="windows", window=1.0, overlap=0.5))
    whole = optimize_study(study, study.optimize)
    assert len(whole.windows) >= 4

    def stop_after_two(done, total, what):
        if done == 2:
            raise KeyboardInterrupt

    folder = tmp_path / "checkpoints"
    with pytest.raises(KeyboardInterrupt):
        optimize_study(study, study.optimize, progress=stop_after_two, checkpoints=folder)
    seen = []
    resumed = optimize_study(study, study.optimize, progress=lambda *a: seen.append(a), checkpoints=folder)
    assert seen[0][0] == 2 and seen[0][2].startswith("resumed after t = ")
    assert len(seen) == len(whole.windows) - 1           # the resumption, then the windows left
    first_two = json.loads(str(np.load(resumed.checkpoint)["windows"]))
    assert [w.__dict__ for w in resumed.windows[:2]] == first_two[:2]
    assert [w.iterations for w in resumed.windows] == [w.iterations for w in whole.windows]
    assert resumed.objective == pytest.approx(whole.objective, rel=1e-12)
    seen.clear()                                           # another problem does not take it up
    optimize_study(study, replace(study.optimize, jerk_weight=2e-6), progress=lambda *a: seen.append(a),
                   checkpoints=folder)
    assert seen and not any("resumed" in a[2] for a in seen)
    seen.clear()
    digest = problem._model_digest
    monkeypatch.setattr(problem, "_model_digest", lambda stage: digest(stage) + "-other kinematics")
    optimize_study(study, study.optimize, progress=lambda *a: seen.append(a), checkpoints=folder)
    assert seen and not any("resumed" in a[2] for a in seen)

