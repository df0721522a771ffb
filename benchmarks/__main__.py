"""`python -m benchmarks [--quick]`: throughput of the chains against per-sample baselines.

Prints a table and writes benchmarks/results.json: a list of rows with chain, samples_per_s,
baseline_samples_per_s, speedup, peak_memory_mb (and a note; tuning rows also seconds and trials,
their rates in trials/s). Times are the best of a few repetitions on one core (the tuning rows run
one and two worker processes).

Every row times what the commands run. The ``run_*`` rows: ``workbench.chain.run_study`` and the
report's figures (``reports.run_report.report_dict``: fidelity, perception, limit checks) as
`workbench run` computes them before writing files, the platform built from the study each time;
``run_3dof_60min_1khz`` in a fresh process for its peak resident memory, in blocks
(``workbench.blocks``) as the command runs a run longer than a block, and then the whole command
with its files. The ``tune_*``
rows run ``run_tuning`` or the `workbench tune` command itself (subprocesses, timed by the wall
clock from their start until the last one exits), on the default journal file and on a fresh
PostgreSQL database ($WORKBENCH_TEST_POSTGRES_URL's server, else a private one started with
tests/pgserver.py; without one those rows have no rate and say why).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tracemalloc
import uuid
from pathlib import Path

import numpy as np
import ruckig

from benchmarks.baseline import run_chain
from workbench.allocator import keep_freed_memory
from workbench.chain import run_study
from workbench.evaluation.limits import AxisLimits
from workbench.study import load_study
from workbench.tracking import RuckigTracker

ROOT = Path(__file__).resolve().parents[1]


TIMING_S = 2.0
"""``_best_time`` repeats a call until it has timed it this long [s] (at most 50 times): the least
of many calls of 60 ms is what the code takes once the shared machine leaves it alone, where
the least of three was up to 40 % above it."""


def _best_time(fn, repeat=3):
    """The least time [s] of at least ``repeat`` calls of ``fn``, repeated up to ``TIMING_S``."""
    best, spent, count = float("inf"), 0.0, 0
    while count < repeat or (spent < TIMING_S and count < 50):
        t0 = time.perf_counter()
        fn()
        took = time.perf_counter() - t0
        best, spent, count = min(best, took), spent + took, count + 1
    return best


def _peak_mb(fn) -> float:
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 1e6


def _row(chain, samples, elapsed_s, baseline_samples, baseline_seconds, memory_mb, note="", **extra):
    sps = samples / elapsed_s
    base = baseline_samples / baseline_seconds if baseline_seconds else None  # None: no baseline
    return {"chain": chain, "samples_per_s": sps, "baseline_samples_per_s": base,
            "speedup": sps / base if base else None, "peak_memory_mb": memory_mb, "note": note, **extra}


def _as_run(study, signal=None) -> dict:
    """What `workbench run` computes before it writes files: the run and its report's figures."""
    from workbench.reports.run_report import report_dict

    return report_dict(run_study(study, signal), plots=False)


def _paper_study(rate_hz: float):
    """The default study (seed 001) with its drive sampled at ``rate_hz``."""
    study = load_study(ROOT / "studies" / "pneumatic_3dof_paper.toml")
    return dataclasses.replace(study, input=dataclasses.replace(study.input, sample_rate_hz=rate_hz))


def bench_3dof(rate_hz: float, baseline_samples: int) -> dict:
    """`workbench run` of the default study at ``rate_hz`` (``_as_run``: the platform built,
    washout, IK, every leg against its limits, fidelity, perception, the report's figures)."""
    study = _paper_study(rate_hz)
    signal = study.load_signal()
    chain = lambda: _as_run(study, signal)
    chain()   # builds (or loads) the compiled steps once
    seconds = _best_time(chain)
    kinematics = study.platform.build().kinematics
    short = signal.head(baseline_samples)
    base_seconds = _best_time(lambda: run_chain(study.cueing, kinematics, short), repeat=1)
    name = f"run_3dof_{rate_hz / 1000:g}khz" if rate_hz >= 1000 else f"run_3dof_{rate_hz:g}hz"
    return _row(name, signal.n_samples, seconds, baseline_samples, base_seconds, _peak_mb(chain),
                f"{signal.n_samples} samples in {seconds:.3f} s: run_study (compiled washout step, compiled "
                "3-DOF sample model, limit check) + the report's figures (fidelity, compiled perception "
                "sensors, delays); baseline: per-sample loop (washout + IK + peaks)")


def _repeated(one, minutes: float):
    """``one`` signal repeated end to end to at least ``minutes``."""
    from workbench.sources.motion import MotionSignal

    reps = int(np.ceil(minutes * 60.0 / one.duration_s))
    n = reps * (one.n_samples - 1) + 1
    f = np.vstack([one.specific_force_mps2[:-1]] * reps + [one.specific_force_mps2[-1:]])
    w = np.vstack([one.angular_velocity_radps[:-1]] * reps + [one.angular_velocity_radps[-1:]])
    return MotionSignal(np.arange(n) * one.period_s, f, w)


_LONG_RUN = """
import json, resource, shutil, sys, tempfile, time
from pathlib import Path
from workbench.allocator import keep_freed_memory
keep_freed_memory()   # as the command does
from benchmarks.__main__ import _paper_study, _repeated
from workbench.blocks import run_in_blocks
from workbench.chain import run_study
from workbench.reports.run_report import report_dict, run_and_write
study = _paper_study(1000.0)
signal = _repeated(study.load_signal(), float(sys.argv[1]))
rss = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e6
before = rss()
t0 = time.perf_counter()
result = run_in_blocks(study, signal)   # what `workbench run` runs for a run longer than a block
report_dict(result, plots=False)
t1 = time.perf_counter()
peak = rss()
import tracemalloc   # the run's own allocations, untimed (making the input set the process's peak)
tracemalloc.start()
report_dict(run_in_blocks(study, signal), plots=False)
traced = tracemalloc.get_traced_memory()[1] / 1e6
tracemalloc.stop()
t1b = time.perf_counter()
folder = Path(tempfile.mkdtemp())
try:
    run_and_write(study, folder / "out", signal=signal)   # the command: the run and its files
    t2 = time.perf_counter()
    csv_mb = (folder / "out" / "timeseries.csv").stat().st_size / 1e6
finally:
    shutil.rmtree(folder)
print(json.dumps({"n": signal.n_samples, "seconds": t1 - t0, "memory_mb": peak,
                  "input_mb": 7 * 8 * signal.n_samples / 1e6, "before_mb": before,
                  "files_seconds": t2 - t1b, "files_memory_mb": rss(), "csv_mb": csv_mb,
                  "run_traced_mb": traced,
                  "path": result.code_path["run"]}))
"""


def bench_long_run(minutes: float) -> dict:
    """`workbench run` of the default drive repeated to ``minutes`` at 1 kHz, in a fresh process:
    the time and peak resident memory (the whole process, input included) of the run in blocks
    and the report's figures (``blocks.run_in_blocks``, the command's path for a run longer
    than a block), then of the whole command again with its files (``run_and_write``: report,
    timeseries.csv, plots). Two such processes, one after the other; the row is the faster,
    and ``first_seconds`` the first's time. On this virtual machine memory the guest has not
    touched for a while costs about 1.2 s/GB to touch again (the host backs it anew: a fresh
    process's first GB took 1.37 s, its second 0.15 s; 8 GB 9.9 s, then 1.2 s), so the first
    process can take longer for the same work."""
    def once() -> dict:
        child = subprocess.run([sys.executable, "-c", _LONG_RUN, str(minutes)], cwd=ROOT, check=True,
                               capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)))
        return json.loads(child.stdout.splitlines()[-1])

    runs = [once() for _ in range(2)]
    run = min(runs, key=lambda r: r["seconds"])
    n, seconds = run["n"], run["seconds"]
    return _row(f"run_3dof_{minutes:g}min_1khz", n, seconds, n, None, run["memory_mb"],
                f"{n} samples ({n / 3.6e6:.2f} h at 1 kHz) run {run['path']} with the report's figures in "
                f"{seconds:.1f} s (the first of two processes: {runs[0]['seconds']:.1f} s), "
                f"{run['memory_mb']:.0f} MB peak resident memory (the input alone {run['input_mb']:.0f} MB; "
                f"{run['before_mb']:.0f} MB before the run, the input made; the run's own allocations "
                f"{run['run_traced_mb']:.0f} MB at most, tracemalloc); the whole command with its "
                f"files (report, {run['csv_mb']:.0f} MB timeseries.csv, plots) {run['files_seconds']:.1f} s, "
                f"{run['files_memory_mb']:.0f} MB peak; no baseline",
                files_seconds=run["files_seconds"], files_peak_memory_mb=run["files_memory_mb"],
                run_traced_mb=run["run_traced_mb"], first_seconds=runs[0]["seconds"])


def _hexapod_study(rate_hz: float, compiled_scope: bool = False):
    """studies/hexapod_hobby.toml at ``rate_hz``; ``compiled_scope``: on ideal legs and with the
    specific force only scaled (the per-sample baseline's scope)."""
    from workbench.cueing.classical import SpecificForceShaping
    from workbench.tracking.spec import TrackingSpec

    study = load_study(ROOT / "studies" / "hexapod_hobby.toml")
    study = dataclasses.replace(study, input=dataclasses.replace(study.input, sample_rate_hz=rate_hz))
    if compiled_scope:
        scaled = SpecificForceShaping(study.cueing.specific_force.scale)
        study = dataclasses.replace(study, cueing=dataclasses.replace(study.cueing, specific_force=scaled),
                                    platform=dataclasses.replace(study.platform, tracking=TrackingSpec()))
    return study


def bench_tracked(chain_name: str, study, plain_cueing, baseline_samples: int, what: str) -> dict:
    """`workbench run` of a tracked parallel-platform study: ``run_study`` with the legs' Ruckig
    tracking (park -> start, the run, stop -> park) and forward kinematics of the legs' motion,
    beside the per-sample chain (with ``plain_cueing``, the baseline's scope) and the same tracker."""
    signal = study.load_signal()
    chain = lambda: _as_run(study, signal)
    chain()
    seconds = _best_time(chain, repeat=2)
    platform = study.platform.build()
    tracker = platform.tracker(signal.period_s)
    short = signal.head(baseline_samples)

    def baseline():
        legs, v, a, _ = run_chain(plain_cueing, platform.kinematics, short)
        tracker.track(short.t_s, legs, v, a)

    base_seconds = _best_time(baseline, repeat=1)
    return _row(chain_name, signal.n_samples, seconds, baseline_samples, base_seconds, _peak_mb(chain),
                f"{signal.n_samples} samples in {seconds:.3f} s: run_study with Ruckig tracking (start, run, "
                f"park), {what}, + the report's figures; baseline: per-sample chain + the same tracker over "
                "the run")


def bench_ruckig(axes: int, steps: int = 3000) -> dict:
    lim = AxisLimits(-0.1, 0.1, 0.2, 2.0, 20.0)
    rng = np.random.default_rng(0)
    t = np.arange(steps) * 0.01
    ref = np.repeat(rng.uniform(-0.15, 0.15, size=(steps // 50 + 1, axes)), 50, axis=0)[:steps]
    tracker = RuckigTracker((lim,) * axes, 0.01)
    seconds = _best_time(lambda: tracker.track(t, ref, np.zeros_like(ref), np.zeros_like(ref)))
    python = RuckigTracker((lim,) * axes, 0.01, native=False)
    python_s = _best_time(lambda: python.track(t, ref, np.zeros_like(ref), np.zeros_like(ref)), repeat=1)

    def plain():  # Ruckig's own online update per control cycle, no safety filter
        otg, inp, out = ruckig.Ruckig(axes, 0.01), ruckig.InputParameter(axes), ruckig.OutputParameter(axes)
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = [0.2] * axes, [2.0] * axes, [20.0] * axes
        inp.current_position = [0.0] * axes
        inp.current_velocity, inp.current_acceleration = [0.0] * axes, [0.0] * axes
        for k in range(steps):
            inp.target_position = list(np.clip(ref[k], -0.1, 0.1))
            inp.target_velocity, inp.target_acceleration = [0.0] * axes, [0.0] * axes
            otg.update(inp, out)
            out.pass_to_input(inp)

    kind = "compiled" if tracker.native else "Python (no g++ found)"
    return _row(f"ruckig_tracker_{axes}_axes", steps * axes, seconds, steps * axes, _best_time(plain), None,
                f"axis-updates/s with the position safety filter ({kind}; its Python implementation: "
                f"{steps * axes / python_s:.3g}/s); baseline: plain Ruckig update from Python, "
                "no range guarantee")


def bench_cms(baseline_seconds_of_input: float) -> dict:
    """`workbench run` of the robot study, the Monza lap at 250 Hz: ``run_study``. The baseline
    (on the lap's first seconds) runs the same ``run_study`` with the washout's per-sample loop,
    the Python IK loop, box least squares and safety filter (tests hold each equal to its twin)."""
    from unittest import mock

    from benchmarks.baseline import PerSampleCylindricalWashout
    from workbench.cueing import cylindrical
    from workbench.platforms import box_qp, ik_native
    from workbench.tracking import ruckig_native

    study = load_study(ROOT / "studies" / "cms_f1_lap.toml")
    signal = study.load_signal()
    run_study(study, signal)   # builds (or loads) the compiled parts once
    seconds = _best_time(lambda: _as_run(study, signal), repeat=2)
    short = signal.head(int(baseline_seconds_of_input / signal.period_s) + 1)
    # CylindricalWashoutParams.build looks CylindricalWashout up in its module when called.
    with mock.patch.object(cylindrical, "CylindricalWashout", PerSampleCylindricalWashout), \
            mock.patch.object(ruckig_native, "load", lambda: None), \
            mock.patch.object(ik_native, "load", lambda fn: None), \
            mock.patch.object(box_qp, "_library", lambda: None):
        base_seconds = _best_time(lambda: run_study(study, short), repeat=1)
    return _row("run_robot_250hz", signal.n_samples, seconds, short.n_samples, base_seconds,
                _peak_mb(lambda: _as_run(study, signal)),
                f"Monza lap, {signal.n_samples} periods in {seconds:.2f} s, run_study: cylindrical washout "
                "(compiled step) + best-feasible IK (compiled loop: generated period code, box QP, Ruckig "
                "filter) + FK (compiled head path) + limit check + the report's figures (fidelity, "
                "perception); baseline: run_study with the washout, IK, box QP and filter loops in Python "
                "(the head path's FK compiled in both)")


_CSV_RUN = """
import contextlib, json, resource, sys, time
from workbench import budget
from workbench.allocator import keep_freed_memory
keep_freed_memory()   # as the command does
from workbench.blocks import goes_in_blocks, run_in_blocks
from workbench.chain import run_study
from workbench.study import load_study
try:
    before = int(open("/proc/self/statm").read().split()[1]) * resource.getpagesize()
except OSError:
    before = 0
t0 = time.perf_counter()
study = load_study(sys.argv[1])
in_blocks = goes_in_blocks(study)   # as `workbench run` (reports.run_report.run_and_write)
with budget.in_blocks() if in_blocks else contextlib.nullcontext():
    signal = study.load_signal()
t1 = time.perf_counter()
summary = run_in_blocks(study, signal)
path = "run_study" if summary is None else f"run_in_blocks {summary.code_path['run']}"
if summary is None:
    run_study(study, signal)
t2 = time.perf_counter()
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"read_s": t1 - t0, "run_s": t2 - t1, "memory_mb": (peak - before) / 1e6, "path": path}))
"""


def bench_csv(rows: int) -> dict:
    """`workbench run` of a study whose input is a ``rows``-row motion CSV (the default drive at
    1 kHz repeated; the default study's 3-DOF platform and washout): ``load_study``, the CSV read by
    ``read_motion_csv`` (a vectorised pass and numpy's C reader) and the run as the command runs it
    (in blocks beyond a block's samples, their figures summed; else ``run_study``), in a fresh
    process whose peak resident memory above its start is the row's memory (tracemalloc would
    double the run's time); beside the same with the precise row-by-row reader (baseline: its read
    time measured here plus the same run's time)."""
    import subprocess
    import sys
    from unittest import mock

    import tomli_w

    from workbench.sources import motion
    from workbench.study import read_study_document

    one = _paper_study(1000.0).load_signal()
    signal = _repeated(one, rows / 60_000).head(rows)
    data = np.column_stack([signal.as_columns()[c] for c in motion.CSV_COLUMNS])
    doc = read_study_document(ROOT / "studies" / "pneumatic_3dof_paper.toml")
    doc.update(name="bench_csv", input={"csv": "drive.csv"})
    with tempfile.TemporaryDirectory() as folder:
        path, study_path = Path(folder) / "drive.csv", Path(folder) / "study.toml"
        with open(path, "w") as fh:
            fh.write(",".join(motion.CSV_COLUMNS) + "\n")
            np.savetxt(fh, data, delimiter=",", fmt="%.10g")
        study_path.write_text(tomli_w.dumps(doc))
        del data, signal
        child = subprocess.run([sys.executable, "-c", _CSV_RUN, str(study_path)], cwd=ROOT, check=True,
                               capture_output=True, text=True)
        run = json.loads(child.stdout.splitlines()[-1])
        seconds = run["read_s"] + run["run_s"]
        read_s = _best_time(lambda: motion.read_motion_csv(path), repeat=2)
        read_mb = _peak_mb(lambda: motion.read_motion_csv(path))
        size_mb = path.stat().st_size / 1e6
        with mock.patch.object(motion, "_read_fast", lambda p, w: None):
            precise_s = _best_time(lambda: motion.read_motion_csv(path), repeat=1)
    return _row(f"motion_csv_{rows // 1000}k_rows_run", rows, seconds, rows, precise_s + run["run_s"],
                run["memory_mb"],
                f"workbench run of a {rows}-row, {size_mb:.0f} MB motion CSV study (3-DOF; load_study, read, "
                f"{run['path']}, no files): {seconds:.1f} s, {run['memory_mb']:.0f} MB peak resident memory; "
                f"the read alone {rows / read_s:.3g} rows/s, {read_mb:.0f} MB tracemalloc peak; baseline: "
                f"the precise row-by-row reader ({rows / precise_s:.3g} rows/s) + the same run")


def bench_tuning(study: str, trials: int, repeat: int = 2, name: str | None = None) -> dict:
    """Trials per second of ``run_tuning`` (what `workbench tune` runs) on
    ``studies/<study>.toml``, best of ``repeat`` runs of each, --jobs 1 and --jobs 2 alternating."""
    from workbench.tuning import load_spec, run_tuning

    spec = load_spec(ROOT / "studies" / f"{study}.toml")
    rates = {1: 0.0, 2: 0.0}
    for _ in range(repeat):
        for jobs in (1, 2):
            out = Path(tempfile.mkdtemp(prefix="bench-tune-"))
            try:
                t0 = time.perf_counter()
                run_tuning(spec, out, trials=trials, jobs=jobs)
                rates[jobs] = max(rates[jobs], trials / (time.perf_counter() - t0))
            finally:
                shutil.rmtree(out, ignore_errors=True)
    return _row(name or f"tune_{study}", rates[2], 1.0, rates[1], 1.0, None,
                f"trials/s with --jobs 2 (samples_per_s) against --jobs 1 (baseline), {trials} trials, "
                f"best of {repeat}; {1 / rates[1]:.2f} s per trial with one job",
                seconds=trials / rates[2], trials=trials)


def bench_tune_command(name: str, study: Path, trials: int) -> dict:
    """`workbench tune STUDY --trials trials` itself, --jobs 2 against --jobs 1: trials/s by the
    wall clock from start to exit (the compiled steps built once beforehand, as on any machine
    after its first run)."""
    run_study(load_study(study))   # builds (or loads) the compiled steps
    one, two = _run_tunes(trials, 1, study=study), _run_tunes(trials, 2, study=study)
    done = two["complete"]
    return _row(name, trials, two["seconds"], trials, one["seconds"], None,
                f"`workbench tune {study.relative_to(ROOT)} --trials {trials} --jobs 2`: "
                f"{two['seconds']:.1f} s wall from start to exit, {done} trials COMPLETE in the storage; "
                f"baseline: --jobs 1 ({one['seconds']:.1f} s)",
                seconds=two["seconds"], trials=trials)


TUNE_STUDY = ROOT / "studies" / "pneumatic_3dof_tune.toml"
TUNE_TIMEOUT_S = 900.0   # per measurement, for all of its processes together


class _TuneFailed(RuntimeError):
    """A `workbench tune` process failed or outran TUNE_TIMEOUT_S; the message has its output's tail."""


def _complete_trials(storage_url: str | None, journal: Path, study: Path = TUNE_STUDY) -> tuple[int, int]:
    """How many trials of the tune study are COMPLETE in the storage at ``storage_url``, or in the
    journal file ``journal`` if there is no URL, and how many worker processes ran them."""
    import optuna

    from workbench.tuning import load_spec

    if storage_url is None:
        storage = optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(journal)))
    else:
        storage = optuna.storages.RDBStorage(storage_url)
    try:
        found = optuna.load_study(study_name=load_spec(study).name, storage=storage)
        complete = found.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
        return len(complete), len({t.user_attrs.get("worker") for t in complete})
    finally:
        if storage_url is not None:
            storage.engine.dispose()


def _run_tunes(trials: int, jobs: int, machines: int = 1, storage_url: str | None = None,
               study: Path = TUNE_STUDY) -> dict:
    """``machines`` `workbench tune STUDY --trials trials --jobs jobs --out DIR [--storage URL]`
    processes started together, each with a fresh output folder (its journal file the storage if
    there is no URL): the wall-clock seconds until the last exits, then the COMPLETE trials in the
    storage and the number of worker processes that ran them."""
    from workbench.tuning.storage import JOURNAL_FILE

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    command = [sys.executable, "-m", "workbench", "tune", str(study), "--trials", str(trials),
               "--jobs", str(jobs)] + (["--storage", storage_url] if storage_url else [])
    folder = Path(tempfile.mkdtemp(prefix="bench-tune-storage-"))
    procs = []
    try:
        with contextlib.ExitStack() as stack:
            logs = [stack.enter_context(tempfile.TemporaryFile("w+")) for _ in range(machines)]
            try:
                t0 = time.perf_counter()
                for k, log in enumerate(logs):
                    procs.append(subprocess.Popen(command + ["--out", str(folder / f"out{k}")], cwd=ROOT,
                                                  env=env, stdin=subprocess.DEVNULL, stdout=log,
                                                  stderr=subprocess.STDOUT))
                for proc in procs:
                    proc.wait(timeout=max(t0 + TUNE_TIMEOUT_S - time.perf_counter(), 0.1))
                seconds = time.perf_counter() - t0
            except subprocess.TimeoutExpired:
                seconds = None
            finally:   # a timeout or an interrupted benchmark: stop what still runs (SIGTERM, then kill)
                for proc in procs:
                    if proc.poll() is None:
                        proc.terminate()
                        try:
                            proc.wait(timeout=30)
                        except subprocess.TimeoutExpired:
                            proc.kill()
                            proc.wait()
            outputs = []
            for log in logs:
                log.seek(0)
                outputs.append(log.read())
        what = f"workbench tune --trials {trials} --jobs {jobs}" + (" --storage <PostgreSQL>" if storage_url
                                                                     else "")
        tail = lambda text: " | ".join(text.strip().splitlines()[-6:])
        if seconds is None:
            raise _TuneFailed(f"`{what}` still running after {TUNE_TIMEOUT_S:.0f} s (stopped); output ends: "
                              + " || ".join(tail(o) for o in outputs))
        for k, (proc, output) in enumerate(zip(procs, outputs)):
            if proc.returncode not in (0, 1):   # 1: no feasible trial, but the trials ran
                raise _TuneFailed(f"`{what}` (process {k + 1} of {machines}) exited {proc.returncode}: "
                                  f"{tail(output)}")
        complete, workers = _complete_trials(storage_url, folder / "out0" / JOURNAL_FILE, study)
        return {"seconds": seconds, "complete": complete, "workers": workers}
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _load_pgserver():
    """tests/pgserver.py as a module (tests/ is no package)."""
    spec = importlib.util.spec_from_file_location("_bench_pgserver", ROOT / "tests" / "pgserver.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@contextlib.contextmanager
def _postgres_server():
    """(pgserver module, superuser URL, what the server is): $WORKBENCH_TEST_POSTGRES_URL's, else a
    private one in a temporary folder, stopped and removed afterwards. Raises if there is none."""
    pgserver = _load_pgserver()
    url = os.environ.get("WORKBENCH_TEST_POSTGRES_URL")
    if url:
        yield pgserver, url, "the server in $WORKBENCH_TEST_POSTGRES_URL"
        return
    folder = tempfile.mkdtemp(prefix="bench-pg-")
    try:
        url = pgserver.start(folder)
        try:
            yield pgserver, url, "a private server (tests/pgserver.py, fsync and synchronous_commit off)"
        finally:
            pgserver.stop(folder)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _run_tunes_on_fresh_database(pgserver, server_url: str, trials: int, machines: int) -> dict:
    name = f"bench_tune_{uuid.uuid4().hex[:12]}"
    url = pgserver.create_database(server_url, name)
    try:
        return _run_tunes(trials, 2, machines, url)
    finally:
        try:
            pgserver.drop_database(server_url, name)
        except Exception as exc:   # left on the server: harmless, but say so
            print(f"benchmarks: could not drop database {name}: {exc}", file=sys.stderr)


def _storage_row(chain: str, trials: int, run, baseline, note: str) -> dict:
    """A trials/s row from ``run`` (a _run_tunes dict, or the reason there is none) against
    ``baseline`` (the same, or None)."""
    base_s = baseline["seconds"] if isinstance(baseline, dict) else None
    if not isinstance(run, dict):
        return {"chain": chain, "samples_per_s": None, "baseline_samples_per_s": trials / base_s if base_s
                else None, "speedup": None, "peak_memory_mb": None, "note": f"FAILED: {run}; {note}"}
    done = run["complete"]
    total = (f"{done} trials COMPLETE in the storage (exact)" if done == trials else
             f"{done} trials COMPLETE in the storage, not {trials}") + f", run by {run['workers']} workers"
    note = f"{note}; {total}; {run['seconds']:.1f} s wall"
    if done != trials:
        note = f"TOTAL WRONG: {done} COMPLETE trials, not {trials}! {note}"
    return _row(chain, trials, run["seconds"], trials, base_s, None, note)


def bench_tuning_storage(trials: int) -> list[dict]:
    """Trials/s of `workbench tune studies/pneumatic_3dof_tune.toml --trials trials` as the command
    runs (subprocesses, wall clock from start to exit of all of them): --jobs 2 on the default
    journal file (baseline --jobs 1), --jobs 2 on a fresh PostgreSQL database (baseline the
    journal's --jobs 2), and two such commands at once on one fresh database sharing the total
    (baseline one command on PostgreSQL). One run of each."""
    def attempt(fn, *args):   # the result, or why there is none (one failure does not stop the others)
        try:
            return fn(*args)
        except _TuneFailed as exc:
            return str(exc)
        except Exception as exc:   # e.g. the database cannot be created
            return f"{type(exc).__name__}: {' '.join(str(exc).split())[:400]}"

    journal1, journal2 = attempt(_run_tunes, trials, 1), attempt(_run_tunes, trials, 2)
    rows = [_storage_row("tune_journal_1machine_jobs2", trials, journal2, journal1,
                         f"`workbench tune --jobs 2`, {trials} trials, on its journal file (tune.log); "
                         "baseline: the same with --jobs 1, so the speedup is the parallel gain")]
    pg1_note = (f"`workbench tune --jobs 2 --storage postgresql://...`, {trials} trials, on a fresh "
                "database of {server}; baseline: the journal row's --jobs 2 (speedup < 1: PostgreSQL "
                "costs throughput)")
    pg2_note = (f"two `workbench tune --jobs 2 --storage postgresql://...` started together on one fresh "
                f"database of {{server}}, each with its own --out, --trials {trials} the shared total; "
                f"trials/s = {trials} / the wall time until both exit; baseline: the 1-machine PostgreSQL "
                f"row. Both 'machines' run on this one {os.cpu_count()}-core machine and share its cores "
                "(4 workers on them), so ~1x is expected, not the gain of a real second machine")
    pg1 = pg2 = server = None
    try:
        with _postgres_server() as (pgserver, server_url, server):
            pg1 = attempt(_run_tunes_on_fresh_database, pgserver, server_url, trials, 1)
            pg2 = attempt(_run_tunes_on_fresh_database, pgserver, server_url, trials, 2)
    except Exception as exc:   # no server binaries, no psycopg, a server that does not start (or stop)
        what = "the PostgreSQL server failed to stop" if pg2 is not None else "no PostgreSQL server"
        print(f"benchmarks: {what}: {exc}", file=sys.stderr)
        reason = f"{what} ({type(exc).__name__}: {' '.join(str(exc).split())[:400]})"
        pg1, pg2 = pg1 or reason, pg2 or reason
        server = server or ("a PostgreSQL server (none could be had: set WORKBENCH_TEST_POSTGRES_URL or "
                            "install one)")
    rows.append(_storage_row("tune_postgresql_1machine_jobs2", trials, pg1, journal2,
                             pg1_note.format(server=server)))
    rows.append(_storage_row("tune_postgresql_2machines_jobs2", trials, pg2, pg1,
                             pg2_note.format(server=server)))
    return rows


def bench_optimize(name: str, study: Path, seconds_of_input: float | None) -> dict:
    """`workbench optimize`'s computation (``optimize_study``: the washout warm start, the windows'
    solves, the evaluation) on ``study``'s input (its first ``seconds_of_input``; None: all), the
    stage library built beforehand; baseline: the study's washout run on the same input."""
    from workbench.optimal.problem import optimize_study

    study = load_study(study)
    signal = study.load_signal()
    if seconds_of_input is not None:
        signal = signal.head(int(round(seconds_of_input / signal.period_s)) + 1)
    warm = signal.head(min(signal.n_samples, 201))
    optimize_study(study, dataclasses.replace(study.optimize, window_s=1.0, overlap_s=2.0), warm)  # builds
    t0 = time.perf_counter()
    _as_run(study, signal)
    base_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = optimize_study(study, study.optimize, signal)
    elapsed = time.perf_counter() - t0
    iterations, spec = [w.iterations for w in result.windows], study.optimize
    return _row(name, signal.n_samples, elapsed, signal.n_samples, base_s, None,
                f"{signal.n_samples} samples in {len(result.windows)} windows of {spec.window_s:g} s "
                f"+ {spec.overlap_s:g} s, {result.code_path}: {elapsed:.1f} s, iterations "
                f"{iterations}, converged {result.converged}, objective {result.objective:.6g} (washout "
                f"{result.warm_start_objective:.6g}); baseline: the washout run of the same input",
                seconds=elapsed)


def bench_mpc(name: str, study: Path, seconds_of_input: float | None = None,
              washout_study: str = "pneumatic_3dof_paper.toml") -> dict:
    """`workbench run` of an MPC study (``_as_run``: the MPC's QP per sample, the legs or joints,
    limits, fidelity, perception) on its input (its first ``seconds_of_input``; None: all), the
    compiled parts built beforehand; the controller's own time per sample from the run
    (``mpc_step_seconds``: its p99 and worst); baseline: the washout of ``washout_study`` run the
    same way on the same input."""
    study = load_study(study)
    signal = study.load_signal()
    if seconds_of_input is not None:
        signal = signal.head(int(round(seconds_of_input / signal.period_s)) + 1)
    washout = dataclasses.replace(study, cueing=load_study(ROOT / "studies" / washout_study).cueing)
    run_study(study, signal.head(101))          # builds (or loads) the compiled parts
    _as_run(washout, signal)
    base_s = _best_time(lambda: _as_run(washout, signal), repeat=1)
    from workbench.reports.run_report import report_dict

    t0 = time.perf_counter()
    run = run_study(study, signal)
    report_dict(run, plots=False)                 # what _as_run computes, keeping the run
    elapsed = time.perf_counter() - t0
    steps = run.cueing.channels["mpc_step_seconds"]
    p99, worst = float(np.percentile(steps, 99)), float(steps.max())
    c = study.cueing
    return _row(name, signal.n_samples, elapsed, signal.n_samples, base_s, None,
                f"{signal.n_samples} samples, {signal.duration_s / elapsed:.1f}x real time; MPC horizon "
                f"{c.horizon_s:g} s in {c.step_s:g} s stages, preview {c.preview}: per sample mean "
                f"{steps.mean() * 1e3:.3f} ms, p99 {p99 * 1e3:.3f} ms, worst {worst * 1e3:.3f} ms; "
                f"{run.cueing.code_path['cueing']}; baseline: {washout_study}'s washout, same input",
                realtime_factor=signal.duration_s / elapsed, step_p99_ms=p99 * 1e3, step_max_ms=worst * 1e3)


def tracked_3dof(baseline_samples: int) -> dict:
    study = load_study(ROOT / "studies" / "pneumatic_3dof_tracked.toml")
    study = dataclasses.replace(study, input=dataclasses.replace(study.input, sample_rate_hz=1000.0))
    return bench_tracked("run_3dof_tracked_1khz", study, study.cueing, baseline_samples,
                         "servo lag and forward kinematics of the legs' motion, 1 kHz")


def tracked_hexapod(baseline_samples: int) -> dict:
    study = _hexapod_study(100.0)
    return bench_tracked("run_hexapod_tracked_100hz", study, _hexapod_study(100.0, True).cueing,
                         baseline_samples, "six legs, Newton forward kinematics (the baseline's washout "
                         "without input limiting)")


def _rows(quick: bool) -> dict:
    """Every row, by name: a function that measures it."""
    base_n = 600 if quick else 2000
    short = 20.0 if quick else None
    return {
        "run_3dof_100hz": lambda: bench_3dof(100.0, base_n),
        "run_3dof_1khz": lambda: bench_3dof(1000.0, base_n),
        "run_3dof_tracked_1khz": lambda: tracked_3dof(base_n),
        f"run_3dof_{6.0 if quick else 60.0:g}min_1khz": lambda: bench_long_run(6.0 if quick else 60.0),
        "run_hexapod_tracked_100hz": lambda: tracked_hexapod(base_n),
        "ruckig_tracker_3_axes": lambda: bench_ruckig(3),
        "ruckig_tracker_6_axes": lambda: bench_ruckig(6),
        "run_robot_250hz": lambda: bench_cms(2.0 if quick else 8.0),
        f"motion_csv_{100 if quick else 1000}k_rows_run": lambda: bench_csv(100_000 if quick else 1_000_000),
        "tune_pneumatic_3dof_tune": lambda: bench_tuning("pneumatic_3dof_tune", 8 if quick else 150),
        "tune_monza_1khz_jobs2": lambda: bench_tune_command(
            "tune_monza_1khz_jobs2", ROOT / "studies" / "pneumatic_3dof_monza_tune.toml",
            10 if quick else 1000),
        "tune_robot_jobs2": lambda: bench_tuning("cms_f1_lap_tune", 4 if quick else 150, repeat=1,
                                                 name="tune_robot_jobs2"),
        "tune_storages_jobs2": lambda: bench_tuning_storage(8 if quick else 60),
        "optimize_3dof_monza_100hz": lambda: bench_optimize(
            "optimize_3dof_monza_100hz", ROOT / "studies" / "pneumatic_3dof_monza.toml", short),
        "optimize_robot_monza_50hz": lambda: bench_optimize(
            "optimize_robot_monza_50hz", ROOT / "studies" / "cms_f1_lap_50hz.toml", short),
        "mpc_3dof_100hz": lambda: bench_mpc("mpc_3dof_100hz", ROOT / "studies" / "pneumatic_3dof_mpc.toml"),
        "mpc_3dof_monza_100hz": lambda: bench_mpc(
            "mpc_3dof_monza_100hz", ROOT / "studies" / "pneumatic_3dof_monza_mpc.toml", short),
        "mpc_robot_monza_250hz": lambda: bench_mpc(
            "mpc_robot_monza_250hz", ROOT / "studies" / "cms_f1_lap_mpc.toml", 10.0 if quick else None,
            washout_study="cms_f1_lap.toml"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks")
    parser.add_argument("--quick", action="store_true", help="smaller baselines and fewer tuning trials")
    parser.add_argument("--only", metavar="NAMES",
                        help="comma-separated rows to measure; the others keep their results.json entries")
    args = parser.parse_args()
    keep_freed_memory()   # the commands' allocator (workbench.cli.main), for every row and baseline
    table = _rows(args.quick)
    names = list(table) if args.only is None else args.only.split(",")
    unknown = [n for n in names if n not in table]
    if unknown:
        parser.error(f"--only: unknown rows {unknown}; rows: {', '.join(table)}")
    rows = []
    for name in names:
        got = table[name]()
        rows += got if isinstance(got, list) else [got]
    print(f"{'chain':34} {'samples/s':>12} {'baseline/s':>12} {'speedup':>8} {'peak MB':>8}")
    fmt = lambda x, width, spec: format(x, f"{width}{spec}") if x is not None else format("—", f">{width}")
    for r in rows:
        print(f"{r['chain']:34} {fmt(r['samples_per_s'], 12, '.4g')} "
              f"{fmt(r['baseline_samples_per_s'], 12, '.4g')} {fmt(r['speedup'], 8, '.2f')} "
              f"{fmt(r['peak_memory_mb'], 8, '.1f')}")
    path = Path(__file__).resolve().parent / "results.json"
    if args.only is not None and path.is_file():   # the rows measured replace theirs, the rest stay
        fresh = {r["chain"]: r for r in rows}
        kept = json.loads(path.read_text())
        rows = [fresh.pop(r["chain"], r) for r in kept] + list(fresh.values())
    path.write_text(json.dumps(rows, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
