"""Optuna studies over a ``[tune]`` space: storage, samplers, workers, resume, best feasible trial.

Default storage: Optuna's journal file ``tune.log`` in the output folder, an append-only log
with file locks, which several worker processes on one machine share safely and which keeps
every finished trial when a run is killed. ``--storage URL`` takes an RDB storage instead
(e.g. PostgreSQL, so that workers on several machines join one study), with heartbeats that mark
a killed worker's unfinished trial as failed. Running the same command again resumes: it runs
only the trials still missing to reach the requested total (unfinished trials do not count).

SIGINT and SIGTERM stop a tuning cleanly (``tuning.stopping``): the trial they cut short is
marked failed with the user attribute ``interrupted`` (so it does not count toward the total)
and its parameters are queued to run first on resume; :func:`run_tuning` then raises
``workers.Interrupted``. A trial a kill left RUNNING in the local journal is treated alike on the
next run.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import multiprocessing.connection
import os
import signal
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import optuna

from workbench.errors import InputError
from workbench.reports.output import claim_directory
from workbench.study import read_study_document
from workbench.tuning.evaluate import TrialOutcome, evaluate
from workbench.tuning.space import TuneSpec, parse_tune
from workbench.tuning.stopping import (
    Interrupted,
    StopSignals,
    TrialStopped,
    block_stop_signals,
    die_with_parent,
    exit_code,
    parent_alive,
    unblock_stop_signals,
)
from workbench.workers import one_blas_thread

__all__ = ["INTERRUPTED", "JOURNAL_FILE", "TuneRun", "best_feasible", "check_output", "interrupted",
           "is_feasible", "load_spec", "open_storage", "run_tuning", "validate"]

optuna.logging.set_verbosity(optuna.logging.WARNING)
warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)  # RDB heartbeats


def load_spec(path: str | Path) -> TuneSpec:
    path = Path(path)
    return parse_tune(read_study_document(path), path)


JOURNAL_FILE = "tune.log"
INTERRUPTED = "interrupted"
"""User attribute of a trial queued again after a signal or a kill cut one short: the number of
the trial it replaces (failed, but not counted as finished)."""
STOP_GRACE_S = 60.0
"""How long stopped workers may take to mark their trial and exit before they are killed."""


def check_output(spec: TuneSpec, out_dir: Path, storage: str | None = None, force: bool = False) -> None:
    """Raise one ``InputError`` unless ``spec``'s tuning may be written to ``out_dir`` (the check
    before any trial: the folder, and the journal file a resume appends to)."""
    from workbench.reports.output import check_destination

    check_destination(out_dir, "tune", spec.name, force)
    journal = Path(out_dir) / JOURNAL_FILE
    if storage is None and journal.exists() and not force and not os.access(journal, os.R_OK | os.W_OK):
        raise InputError(f"{journal}: the tuning journal is not writable; give another --out")


def open_storage(out_dir: Path, url: str | None) -> optuna.storages.BaseStorage:
    """The journal file in ``out_dir``, or the RDB storage at ``url``."""
    if url is None:
        return optuna.storages.JournalStorage(
            optuna.storages.journal.JournalFileBackend(str((out_dir / JOURNAL_FILE).resolve())))
    try:
        return optuna.storages.RDBStorage(url, heartbeat_interval=5, grace_period=20)
    except Exception as exc:  # bad URL, missing driver, unreachable server
        raise InputError(f"--storage {url!r}: {exc}") from None


def _sampler(spec: TuneSpec, seed: int) -> optuna.samplers.BaseSampler:
    if spec.sampler == "tpe":
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=10)  # reads the trials' constraints
    if spec.sampler == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=seed, population_size=20)
    if spec.sampler == "cmaes":  # Optuna's CMA-ES takes no constraints: they still decide the best
        return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False)
    return optuna.samplers.RandomSampler(seed=seed)


def _space_signature(spec: TuneSpec) -> str:
    """What a stored study must have been made with to be resumed (the margin and the tilt-rate
    bound only where set, so that storages made before they existed still resume)."""
    bounds = ([f"margin={spec.margin!r}"] if spec.margin else []) + (
        [f"max_tilt_rate_radps={spec.max_tilt_rate_radps!r}"] if spec.max_tilt_rate_radps is not None else [])
    return repr([(p.name, p.paths, p.low, p.high, p.log, p.choices) for p in spec.parameters]
                + [o.label for o in spec.objectives] + [spec.aggregate, len(spec.training_inputs)] + bounds)


def _open(spec: TuneSpec, storage: optuna.storages.BaseStorage, seed: int) -> optuna.Study:
    study = optuna.create_study(
        study_name=spec.name, storage=storage, load_if_exists=True, sampler=_sampler(spec, seed),
        directions=["minimize"] * len(spec.objectives),
    )
    signature = _space_signature(spec)
    stored = study.user_attrs.get("space")
    if stored is None:
        study.set_user_attr("space", signature)
    elif stored != signature:
        raise InputError(
            f"{spec.path}: the stored tuning study '{spec.name}' was made with another search space "
            "or objective; delete its storage or rename the study"
        )
    return study


def _suggest(trial: optuna.Trial, spec: TuneSpec) -> dict[str, Any]:
    values = {}
    for p in spec.parameters:
        if p.choices is not None:
            values[p.name] = trial.suggest_categorical(p.name, list(p.choices))
        else:
            values[p.name] = trial.suggest_float(p.name, p.low, p.high, log=p.log)
    return values


def _objective(spec: TuneSpec, stop: StopSignals | None = None):
    """The Optuna objective; with ``stop``, a stop signal ends the simulation at once."""
    def objective(trial: optuna.Trial):
        values = _suggest(trial, spec)
        with stop.trial(trial) if stop is not None else contextlib.nullcontext():
            outcome = evaluate(spec, values)
        for name, value in outcome.constraints.items():
            trial.set_constraint(name, value)
        trial.set_user_attr("per_input", [list(x) for x in outcome.per_input])
        return outcome.objectives if len(outcome.objectives) > 1 else outcome.objectives[0]

    return objective


def interrupted(trials) -> set[int]:
    """Numbers of the trials an interrupt cut short: each is named (user attribute ``INTERRUPTED``)
    by the trial that was queued again in its place."""
    return {t.user_attrs[INTERRUPTED] for t in trials if INTERRUPTED in t.user_attrs}


def _finished(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
    """The trials that count toward the total: complete, or failed other than by an interrupt."""
    trials = study.get_trials(deepcopy=False)
    cut = interrupted(trials)
    return [t for t in trials if t.state in (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.FAIL)
            and t.number not in cut]


def is_feasible(trial: optuna.trial.FrozenTrial) -> bool:
    """True for a finished trial whose every limit constraint is <= 0."""
    return bool(trial.constraints) and all(v <= 0 for v in trial.constraints.values())


def best_feasible(study: optuna.Study) -> optuna.trial.FrozenTrial | None:
    """The best trial that respects every limit. Two objectives: the feasible Pareto point with the
    smallest sum of objectives normalised by their ranges over the feasible Pareto front."""
    feasible = [t for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
                if is_feasible(t)]
    if not feasible:
        return None
    if len(feasible[0].values) == 1:
        return min(feasible, key=lambda t: (t.values[0], t.number))
    front = [t for t in study.best_trials if is_feasible(t)]   # Optuna's front of the feasible trials
    lo = [min(t.values[k] for t in front) for k in range(2)]
    span = [max(t.values[k] for t in front) - lo[k] or 1.0 for k in range(2)]
    return min(front, key=lambda t: (sum((t.values[k] - lo[k]) / span[k] for k in range(2)), t.number))


class _Count:
    """The ticket count of a tuning in one process (the ``multiprocessing.Value`` interface)."""

    def __init__(self, value: int):
        self.value = value

    def get_lock(self):
        return contextlib.nullcontext()


def _run_tickets(study: optuna.Study, objective, tickets, deadline: float | None, stop: StopSignals,
                 callbacks=(), parent_pid: int | None = None) -> None:
    """Run one trial per ticket taken from the shared counter until none are left (or the
    deadline, a ``time.time()`` instant, has passed); raise ``Interrupted`` once ``stop`` saw a
    signal (or the parent ``parent_pid`` is gone)."""
    while True:
        if parent_pid is not None and not parent_alive(parent_pid):
            stop.request(signal.SIGTERM)
        if stop.signum is not None:
            raise Interrupted(stop.signum)
        if deadline is not None and time.time() >= deadline:
            return
        with tickets.get_lock():
            if tickets.value <= 0:
                return
            tickets.value -= 1
        try:
            study.optimize(objective, n_trials=1, catch=(InputError,), callbacks=callbacks)
        except TrialStopped as exc:
            if exc.trial is not None:
                _abandon(study, exc.trial.number, exc.trial.params, exc.trial.user_attrs)
            raise Interrupted(stop.signum if stop.signum is not None else signal.SIGTERM) from None


def _abandon(study: optuna.Study, number: int, params: dict, user_attrs: dict) -> None:
    """Mark trial ``number`` (cut short) failed, and queue its parameters again in a trial that
    names it as interrupted (``interrupted``; Optuna's public API only)."""
    try:
        study.tell(number, state=optuna.trial.TrialState.FAIL)
    except (RuntimeError, ValueError):  # finished meanwhile (another process marked it)
        return
    keep = {k: v for k, v in user_attrs.items() if k in ("baseline", "refined_from")}
    study.enqueue_trial(dict(params), user_attrs={**keep, INTERRUPTED: number})


def _worker(spec_path: str, out_dir: str, url: str | None, tickets, seed: int,
            deadline: float | None, parent_pid: int) -> None:
    """One worker process of ``--jobs J`` (started with the stop signals blocked, see workers)."""
    with StopSignals(handled=(signal.SIGTERM,), ignored=(signal.SIGINT,)) as stop:
        unblock_stop_signals()
        die_with_parent(parent_pid)
        spec = load_spec(spec_path)
        study = _open(spec, open_storage(Path(out_dir), url), seed)
        try:
            _run_tickets(study, _objective(spec, stop), tickets, deadline, stop, parent_pid=parent_pid)
        except Interrupted as exc:
            sys.exit(exit_code(exc.signum))


@dataclass(frozen=True)
class TuneRun:
    """A finished (or stopped) tuning: the Optuna study and what it found."""

    spec: TuneSpec
    study: optuna.Study
    best: optuna.trial.FrozenTrial | None
    baseline: optuna.trial.FrozenTrial | None
    elapsed_s: float
    trials_run: int


def run_tuning(spec: TuneSpec, out_dir: Path, trials: int | None = None, jobs: int = 1,
               storage: str | None = None,
               progress: Callable[[int, int, str], None] | None = None, force: bool = False) -> TuneRun:
    """Run trials until ``trials`` (default: the spec's) have finished in the storage.

    ``out_dir`` is claimed first (``reports.output.claim_directory``): it must be absent, empty or
    this study's tuning folder (its ``.workbench-output`` marker, written first), else ``force``
    replaces it by an empty one. SIGINT or SIGTERM stops it: the finished trials are kept, the
    one running is marked interrupted, and ``workers.Interrupted`` is raised (its ``finished``:
    the trials that count)."""
    if jobs < 1:
        raise InputError(f"--jobs must be >= 1, got {jobs}")
    total = spec.trials if trials is None else trials
    if total < 1:
        raise InputError(f"--trials must be >= 1, got {total}")
    with StopSignals() as stop:
        store = None if storage is None else open_storage(out_dir, storage)  # a bad URL before the folder
        claim_directory(out_dir, "tune", spec.name, force)
        store = open_storage(out_dir, None) if store is None else store
        study = None
        try:
            done0 = len(_finished(optuna.load_study(study_name=spec.name, storage=store))) \
                if spec.name in optuna.get_all_study_names(storage=store) else 0
            study = _open(spec, store, spec.seed + done0)
            if storage is None:
                _fail_interrupted(study)
            return _run(spec, study, out_dir, total, done0, jobs, storage, progress, stop)
        except Interrupted as exc:
            raise Interrupted(exc.signum, None if study is None else len(_finished(study))) from None


def _run(spec: TuneSpec, study: optuna.Study, out_dir: Path, total: int, done0: int, jobs: int,
         storage: str | None, progress, stop: StopSignals) -> TuneRun:
    if not study.trials:
        baseline = spec.baseline_values()
        if all(v is not None for v in baseline.values()):
            study.enqueue_trial(baseline, user_attrs={"baseline": True})
    todo = max(0, total - len(_finished(study)))
    start = time.monotonic()
    shown = [-1]

    def report(_study=None, _trial=None):
        if progress:
            finished = _finished(study)
            if len(finished) == shown[0]:
                return
            shown[0] = len(finished)
            best = best_feasible(study)
            rate = (len(finished) - done0) / max(time.monotonic() - start, 1e-9)
            eta = (total - len(finished)) / rate if rate > 0 else math.inf
            if best is None:
                best_text = "no feasible trial yet"
            elif len(best.values) == 1:
                best_text = f"best feasible {best.values[0]:.5g} (trial {best.number})"
            else:
                best_text = f"feasible knee point: trial {best.number}"
            progress(len(finished), total, f"{best_text}, {rate:.2f} trials/s, ETA {eta:.0f} s")

    # Work is shared by tickets, one per trial still to run: each worker takes the next ticket
    # when its last trial is done, so a worker that starts late or runs slow trials simply runs
    # fewer of them, and the total is exact.
    deadline = None if spec.timeout_s is None else time.time() + spec.timeout_s
    procs = []
    if todo and jobs == 1:
        _run_tickets(study, _objective(spec, stop), _Count(todo), deadline, stop, [report])
    elif todo:
        ctx = multiprocessing.get_context("spawn")
        tickets = ctx.Value("i", todo)
        procs = [ctx.Process(target=_worker, args=(str(spec.path), str(out_dir), storage, tickets,
                                                   spec.seed + done0 + 7919 * (k + 1), deadline, os.getpid()))
                 for k in range(min(jobs, todo))]
        try:
            with block_stop_signals(), one_blas_thread():   # the workers start with them blocked
                for p in procs:
                    p.start()
            _watch(procs, stop, report)
        finally:
            _stop_workers(procs)
        if stop.signum is not None:
            if storage is None:   # every worker of this command has exited: what is RUNNING is stale
                _fail_interrupted(study)
            raise Interrupted(stop.signum)
    if any(p.exitcode != 0 for p in procs):
        raise RuntimeError("a tuning worker failed; see its message above")
    if stop.signum is not None:
        raise Interrupted(stop.signum)
    report()
    trials_run = len(_finished(study)) - done0
    cut = interrupted(study.trials)
    base = next((t for t in study.trials if t.user_attrs.get("baseline") and t.state.is_finished()
                 and t.number not in cut), None)
    return TuneRun(spec, study, best_feasible(study), base, time.monotonic() - start, trials_run)


def _watch(procs, stop: StopSignals, report) -> None:
    """Wait for the workers, reporting progress, until they are done or a stop signal arrived (or
    a worker was ended by one): then send every worker SIGTERM and return."""
    while any(p.is_alive() for p in procs):
        multiprocessing.connection.wait([p.sentinel for p in procs if p.is_alive()], timeout=0.5)
        report()
        for p in procs:
            if p.exitcode in (exit_code(signal.SIGINT), exit_code(signal.SIGTERM)):
                stop.request(p.exitcode - 128)
        if stop.signum is not None:
            for p in procs:
                if p.is_alive():
                    p.terminate()
            return


def _stop_workers(procs) -> None:
    """Send the workers still running SIGTERM (again: it is idempotent), give them
    ``STOP_GRACE_S`` to mark their trials and exit, then kill what is left."""
    started = [p for p in procs if p.pid is not None]
    for p in started:
        if p.is_alive():
            p.terminate()
    end = time.monotonic() + STOP_GRACE_S
    for p in started:
        p.join(timeout=max(0.0, end - time.monotonic()))
        if p.is_alive():
            p.kill()
            p.join()


def _fail_interrupted(study: optuna.Study) -> None:
    """Trials left RUNNING in the local journal by a killed earlier run (nothing else writes to it
    while this command runs: one `workbench tune` per output folder) are marked interrupted."""
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        _abandon(study, t.number, t.params, t.user_attrs)


def validate(spec: TuneSpec, trial: optuna.trial.FrozenTrial) -> TrialOutcome | None:
    """The trial's outcome on the held-out validation inputs (None if there are none)."""
    if not spec.validation_inputs:
        return None
    return evaluate(spec, trial.params, spec.validation_inputs)
