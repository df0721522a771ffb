"""Optuna studies over a ``[tune]`` space: samplers, workers, resume, best feasible trial.

The trials live in a storage (``tuning.storage``): Optuna's journal file ``tune.log`` in the
output folder by default (checked before it is opened, ``tuning.journal``), PostgreSQL or the
gRPC proxy in front of it for workers on several machines. Running the same command again
resumes: it runs only the trials still missing.

The total is exact whatever shares the storage (``tuning.ledger``): a trial is admitted only if
fewer than the total of live trials precede it; a dead worker's trial (heartbeat) is failed and
queued again. Each trial's sampler is seeded from the study's seed and the trial's number, so
no two workers anywhere draw from the same seed, and ``--jobs 1`` repeats itself exactly.

SIGINT and SIGTERM stop a tuning cleanly (``workbench.stopping``): the trial they cut short is
marked failed and replaced (it does not count toward the total), and :func:`run_tuning` raises
``stopping.Interrupted``. One ``workbench tune`` at a time may use an output folder (a lock).
"""

from __future__ import annotations

import contextlib
import datetime
import json
import math
import multiprocessing
import multiprocessing.connection
import os
import re
import signal
import socket
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import optuna

from workbench.allocator import keep_freed_memory
from workbench.errors import InputError
from workbench.reports.output import claim_directory
from workbench.stopping import (
    Interrupted,
    StopSignals,
    TrialStopped,
    block_stop_signals,
    die_with_parent,
    exit_code,
    parent_alive,
    unblock_stop_signals,
)
from workbench.study import read_study_document
from workbench.tuning import ledger
from workbench.tuning.evaluate import TrialOutcome, evaluate
from workbench.tuning.journal import check_file, check_journal
from workbench.tuning.space import TuneSpec, parse_tune
from workbench.tuning.storage import (
    JOURNAL_FILE,
    STOP_GRACE_S,
    check_unlocked,
    folder_lock,
    hold_workers_lock,
    open_storage,
    storage_failure,
)
from workbench.workers import MAX_JOBS, check_jobs, one_blas_thread

__all__ = ["MAX_JOBS", "MAX_TRIALS", "ROBUSTNESS_DRAWS", "TuneRun", "best_feasible", "check_counts",
           "check_output", "is_feasible", "load_spec", "robust_best", "run_tuning", "tuning_folder",
           "validate"]

optuna.logging.set_verbosity(optuna.logging.WARNING)
warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
warnings.filterwarnings("ignore", message="Constraints have been set, but CmaEsSampler")  # they pick the best


def load_spec(path: str | Path) -> TuneSpec:
    path = Path(path)
    return parse_tune(read_study_document(path), path)


MAX_TRIALS = 1_000_000
POLL_S = 0.5
"""How often a worker with nothing to start looks again (the live trials fill the total)."""


def check_counts(trials: int | None, jobs: int) -> None:
    """One ``InputError`` unless ``--trials`` and ``--jobs`` are in range for this machine."""
    if trials is not None and not 1 <= trials <= MAX_TRIALS:
        raise InputError(f"--trials must be in 1..{MAX_TRIALS:,}, got {trials}")
    check_jobs(jobs)


def check_output(spec: TuneSpec, out_dir: Path, storage: str | None = None, force: bool = False) -> None:
    """Raise one ``InputError`` unless ``spec``'s tuning may be written to ``out_dir`` (the check
    before any trial: the folder, no other tuning running on it, the journal a resume appends to)."""
    from workbench.reports.output import check_destination

    check_destination(out_dir, "tune", spec.name, force, spec.files())
    check_unlocked(Path(out_dir))
    journal = Path(out_dir) / JOURNAL_FILE
    if storage is None and os.path.lexists(journal) and not force:
        check_file(journal)
        if not os.access(journal, os.R_OK | os.W_OK):
            raise InputError(f"{journal}: the tuning journal is not writable; give another --out")
    elif storage is None and not force:
        _check_not_orphaned(Path(out_dir))


def _check_not_orphaned(out_dir: Path) -> None:
    """A finished tuning whose journal is gone (a committed reference tuning keeps its results, not
    its storage) cannot be resumed: a new one there would replace its results, so it is refused."""
    try:
        finished = json.loads((out_dir / "summary.json").read_text()).get("trials_finished")
    except (OSError, ValueError, AttributeError):
        return
    raise InputError(f"{out_dir} holds a finished tuning ({finished} trials) without its journal "
                     f"{JOURNAL_FILE} to resume (nor --storage); a new tuning would replace it: give "
                     "another --out, the --storage it ran on, or --force to start over")


# --- samplers and the objective -------------------------------------------------------------------

def _sampler(spec: TuneSpec, seed: int) -> optuna.samplers.BaseSampler:
    if spec.sampler == "tpe":
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=10)  # reads the trials' constraints
    if spec.sampler == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=seed, population_size=20)
    if spec.sampler == "cmaes":  # Optuna's CMA-ES takes no constraints: they still decide the best
        return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False)
    return optuna.samplers.RandomSampler(seed=seed)


class _SeededPerTrial(optuna.samplers.BaseSampler):
    """The study's sampler, made anew before each trial with a seed from the study's seed and the
    trial's number: workers anywhere draw different candidates, and the same history with the
    same seed gives the same trial (the samplers keep no state between trials but their RNG)."""

    def __init__(self, spec: TuneSpec):
        self._spec, self._inner = spec, _sampler(spec, spec.seed)

    def before_trial(self, study, trial) -> None:
        self._inner = _sampler(self._spec, (self._spec.seed * 1_000_003 + trial.number) % 2**32)
        self._inner.before_trial(study, trial)

    def infer_relative_search_space(self, study, trial):
        return self._inner.infer_relative_search_space(study, trial)

    def sample_relative(self, study, trial, search_space):
        return self._inner.sample_relative(study, trial, search_space)

    def sample_independent(self, study, trial, param_name, param_distribution):
        return self._inner.sample_independent(study, trial, param_name, param_distribution)

    def after_trial(self, study, trial, state, values) -> None:
        self._inner.after_trial(study, trial, state, values)

    def reseed_rng(self) -> None:
        self._inner.reseed_rng()


def _space_signature(spec: TuneSpec) -> str:
    """What a stored study must have been made with to be resumed (the margin and the tilt-rate
    bound only where set, so that storages made before they existed still resume)."""
    bounds = ([f"margin={spec.margin!r}"] if spec.margin else []) + (
        [f"max_tilt_rate_radps={spec.max_tilt_rate_radps!r}"] if spec.max_tilt_rate_radps is not None else [])
    return repr([(p.name, p.paths, p.low, p.high, p.log, p.choices) for p in spec.parameters]
                + [o.label for o in spec.objectives] + [spec.aggregate, len(spec.training_inputs)] + bounds)


def _open(spec: TuneSpec, storage: optuna.storages.BaseStorage) -> optuna.Study:
    study = optuna.create_study(
        study_name=spec.name, storage=storage, load_if_exists=True, sampler=_SeededPerTrial(spec),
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


def _objective(spec: TuneSpec, stop: StopSignals | None = None, total: int | None = None):
    """The Optuna objective; with ``stop``, a stop signal ends the simulation at once; with
    ``total``, a trial that ``ledger.admitted`` refuses is pruned before it samples anything."""
    def objective(trial: optuna.Trial):
        if total is not None:
            why = ledger.admitted(trial.study.get_trials(deepcopy=False), trial.number, total)
            if why is not None:
                trial.set_user_attr(ledger.SURPLUS, why)
                raise optuna.TrialPruned(why)
        with ledger.heartbeat(trial):
            values = _suggest(trial, spec)
            with stop.trial(trial) if stop is not None else contextlib.nullcontext():
                outcome = evaluate(spec, values)
        for name, value in outcome.constraints.items():
            trial.set_constraint(name, value)
        trial.set_user_attr("per_input", [list(x) for x in outcome.per_input])
        return outcome.objectives if len(outcome.objectives) > 1 else outcome.objectives[0]

    return objective


def _finished(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
    """The trials that count toward the total (``ledger``)."""
    return ledger.census(study.get_trials(deepcopy=False)).counted


def is_feasible(trial: optuna.trial.FrozenTrial) -> bool:
    """True for a finished trial whose every limit constraint is <= 0."""
    return bool(trial.constraints) and all(v <= 0 for v in trial.constraints.values())


def best_feasible(study: optuna.Study) -> optuna.trial.FrozenTrial | None:
    """The best trial that respects every limit. Two objectives: the feasible Pareto point with the
    smallest sum of objectives normalised by their ranges over the feasible Pareto front."""
    ranked = _preference(study)
    return ranked[0] if ranked else None


ROBUSTNESS_DRAWS = 2
"""How many perturbed copies of its inputs (``evaluate.perturbed``) the tuned set must also be
feasible on."""


def _preference(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
    """The feasible trials, best first (``best_feasible``'s order; two objectives: the feasible
    Pareto front by the knee score, then the rest by theirs over the front's ranges)."""
    feasible = [t for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
                if is_feasible(t)]
    if not feasible or len(feasible[0].values) == 1:
        return sorted(feasible, key=lambda t: (t.values[0], t.number))
    front = {t.number for t in study.best_trials if is_feasible(t)}
    ranked = [t for t in feasible if t.number in front]
    lo = [min(t.values[k] for t in ranked) for k in range(2)]
    span = [max(t.values[k] for t in ranked) - lo[k] or 1.0 for k in range(2)]
    score = lambda t: sum((t.values[k] - lo[k]) / span[k] for k in range(2))
    return sorted(feasible, key=lambda t: (t.number not in front, score(t), t.number))


def robust_best(spec: TuneSpec, study: optuna.Study
                ) -> tuple[optuna.trial.FrozenTrial | None, tuple[int, ...]]:
    """The best feasible trial that stays feasible on ``ROBUSTNESS_DRAWS`` perturbed copies of its
    inputs, and the better trials passed over because they did not (their feasibility hung on
    round-off). Each verdict is kept in the study (a user attribute), so a resumed tuning or a
    second call does not run it again."""
    passed_over = []
    for trial in _preference(study):
        key = f"robust_{trial.number}"
        verdict = study.user_attrs.get(key)
        if verdict is None:
            verdict = all(evaluate(spec, trial.params, perturbation=seed).feasible
                          for seed in range(ROBUSTNESS_DRAWS))
            study.set_user_attr(key, verdict)
        if verdict:
            return trial, tuple(passed_over)
        passed_over.append(trial.number)
    return None, tuple(passed_over)


# --- workers ----------------------------------------------------------------------------------------

def _run_trials(study: optuna.Study, objective, total: int, deadline: float | None, stop: StopSignals,
                callbacks=(), parent_pid: int | None = None) -> None:
    """Start trials until ``total`` count in the storage (waiting while the live ones fill it), or
    the deadline (a ``time.time()`` instant) has passed after this worker started one; raise
    ``Interrupted`` once ``stop`` saw a signal (or the parent ``parent_pid`` is gone)."""
    watch, started = ledger.StaleWatch(), False
    while True:
        if parent_pid is not None and not parent_alive(parent_pid):
            stop.request(signal.SIGTERM)
        if stop.signum is not None:
            raise Interrupted(stop.signum)
        late = deadline is not None and time.time() >= deadline
        if late and started:
            return
        state = ledger.census(study.get_trials(deepcopy=False))
        if len(state.counted) >= total:
            return
        dead = watch.dead(state.running)
        for t in dead:
            ledger.abandon(study, t)
        if dead:
            continue
        if len(state.live) >= total and not state.waiting:
            if late:
                return
            time.sleep(POLL_S)   # a live trial may still fail and be queued again
            continue
        started = True
        try:
            study.optimize(objective, n_trials=1, catch=(InputError,), callbacks=callbacks)
        except TrialStopped as exc:
            if exc.trial is not None:
                ledger.abandon(study, exc.trial)
            raise Interrupted(stop.signum if stop.signum is not None else signal.SIGTERM) from None
        except ValueError as exc:   # its trial was taken as dead (heartbeat) and replaced meanwhile
            if not re.match(r"Cannot tell a (FAIL|COMPLETE|PRUNED) trial", str(exc)):
                raise


def _worker(spec_path: str, out_dir: str, url: str | None, total: int, deadline: float | None,
            parent_pid: int) -> None:
    """One worker process of ``--jobs J`` (started with SIGINT ignored: ``block_stop_signals``)."""
    keep_freed_memory()
    with StopSignals(handled=(signal.SIGTERM,), ignored=(signal.SIGINT,)) as stop:
        unblock_stop_signals()
        die_with_parent(parent_pid)
        hold_workers_lock(out_dir)
        try:
            with storage_failure(url, "the storage"):
                spec = load_spec(spec_path)
                study = _open(spec, open_storage(Path(out_dir), url))
                _run_trials(study, _objective(spec, stop, total), total, deadline, stop,
                            parent_pid=parent_pid)
        except Interrupted as exc:
            sys.exit(exit_code(exc.signum))
        except InputError as exc:
            print(f"workbench: error in worker {os.getpid()}: {exc}", file=sys.stderr)
            sys.exit(2)


@dataclass(frozen=True)
class TuneRun:
    """A finished (or stopped) tuning: the Optuna study and what it found."""

    spec: TuneSpec
    study: optuna.Study
    best: optuna.trial.FrozenTrial | None
    baseline: optuna.trial.FrozenTrial | None
    elapsed_s: float
    trials_run: int
    not_robust: tuple[int, ...] = ()
    """Feasible trials better than ``best`` passed over: infeasible on a perturbed copy of an input."""


@contextlib.contextmanager
def tuning_folder(spec: TuneSpec, out_dir: Path, storage: str | None = None, force: bool = False,
                  repair: bool = False, note: Callable[[str], None] | None = None) -> Iterator[optuna.Study]:
    """Claim ``out_dir`` and hold it while the block runs; yield the study, opened in its storage.

    ``out_dir`` must be absent, empty or this study's tuning folder (``reports.output``'s marker,
    written first), else ``force`` replaces it by an empty one; no other ``workbench tune`` may be
    using it (:func:`folder_lock`). The journal is checked first (``tuning.journal``: a torn last
    record is cut off and ``note`` told; ``repair`` also cuts at a corrupt record)."""
    out_dir = Path(out_dir)
    store = None if storage is None else open_storage(out_dir, storage)  # a bad URL before the folder
    check_unlocked(out_dir)   # before --force may replace a folder in use
    claim_directory(out_dir, "tune", spec.name, force)
    with folder_lock(out_dir):
        if store is None:
            message = check_journal(out_dir / JOURNAL_FILE, repair=repair)
            if message and note:
                note(message)
            store = open_storage(out_dir, None)
        study = _open(spec, store)
        if storage is None:
            _fail_interrupted(study)
        yield study


def run_tuning(spec: TuneSpec, out_dir: Path, trials: int | None = None, jobs: int = 1,
               storage: str | None = None,
               progress: Callable[[int, int, str], None] | None = None, force: bool = False,
               study: optuna.Study | None = None) -> TuneRun:
    """Run trials until ``trials`` (default: the spec's) count in the storage.

    Without ``study`` (one opened by :func:`tuning_folder`, held by the caller) it holds
    ``tuning_folder(spec, out_dir, storage, force)`` itself. SIGINT or SIGTERM stops it: the
    finished trials are kept, the one running is replaced, and ``stopping.Interrupted`` is raised
    (its ``finished``: the trials that count)."""
    total = spec.trials if trials is None else trials
    check_counts(total, jobs)
    with StopSignals() as stop:
        held = contextlib.nullcontext(study) if study is not None else \
            tuning_folder(spec, out_dir, storage, force)
        with held as study:
            try:
                run = _run(spec, study, Path(out_dir), total, jobs, storage, progress, stop)
            except Interrupted as exc:
                raise Interrupted(exc.signum, len(_finished(study))) from None
            finished = None if stop.signum is None else len(_finished(study))
    # a signal after the last trial (the workers' exit, the best trial's choice) stops the command
    # too (None finished: one after the count); once the handlers are restored, one raises
    # KeyboardInterrupt as usual
    if stop.signum is not None:
        raise Interrupted(stop.signum, finished)
    return run


def _run(spec: TuneSpec, study: optuna.Study, out_dir: Path, total: int, jobs: int,
         storage: str | None, progress, stop: StopSignals) -> TuneRun:
    if not study.trials:
        baseline = spec.baseline_values()
        if all(v is not None for v in baseline.values()):
            study.enqueue_trial(baseline, user_attrs={"baseline": True})
    done0 = len(_finished(study))
    start, began = time.monotonic(), datetime.datetime.now()
    shown = [-1]

    def report(_study=None, _trial=None):
        if progress:
            finished = _finished(study)
            if len(finished) == shown[0]:
                return
            shown[0] = len(finished)
            best = best_feasible(study)
            rate = (len(finished) - done0) / max(time.monotonic() - start, 1e-9)
            eta = max(0, total - len(finished)) / rate if rate > 0 else math.inf
            pace = "done" if len(finished) >= total else f"{rate:.2f} trials/s, ETA {eta:.0f} s"
            if best is None:
                best_text = "no feasible trial yet"
            elif len(best.values) == 1:
                best_text = f"best feasible {best.values[0]:.5g} (trial {best.number})"
            else:
                best_text = f"feasible knee point: trial {best.number}"
            progress(len(finished), total, f"{best_text}, {pace}")

    # Every worker (here, on other machines) starts trials until the total counts in the storage;
    # the admission rule of ``ledger`` keeps it exact, so a slow or late worker just runs fewer.
    deadline = None if spec.timeout_s is None else time.time() + spec.timeout_s
    procs = []
    todo = max(0, total - done0)
    if todo and jobs == 1:
        _run_trials(study, _objective(spec, stop, total), total, deadline, stop, [report])
    elif todo:
        ctx = multiprocessing.get_context("spawn")
        procs = [ctx.Process(target=_worker, args=(str(spec.path), str(out_dir), storage, total, deadline,
                                                   os.getpid()))
                 for _ in range(min(jobs, todo))]
        try:
            with block_stop_signals(), one_blas_thread():   # the workers start with SIGINT ignored
                for p in procs:
                    p.start()
            _watch(procs, stop, report)
        finally:
            _stop_workers(procs)
        if stop.signum is not None:
            if storage is None:   # every worker of this command has exited: what is RUNNING is stale
                _fail_interrupted(study)
            raise Interrupted(stop.signum)
    failed = [p.exitcode for p in procs if p.exitcode != 0]
    if failed:
        raise InputError(f"a tuning worker failed (exit code {failed[0]}; its message is above); the "
                         "finished trials are kept, run the same command to resume")
    if stop.signum is not None:
        raise Interrupted(stop.signum)
    report()
    host = socket.gethostname()
    ours = {f"{pid}@{host}" for pid in [os.getpid()] + [p.pid for p in procs]}
    finished = _finished(study)
    trials_run = sum(t.user_attrs.get(ledger.WORKER) in ours and t.datetime_start >= began for t in finished)
    base = next((t for t in finished if t.user_attrs.get("baseline")), None)
    best, passed_over = robust_best(spec, study)
    return TuneRun(spec, study, best, base, time.monotonic() - start, trials_run, passed_over)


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
    while this command holds the folder) are replaced."""
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        ledger.abandon(study, t)


def validate(spec: TuneSpec, trial: optuna.trial.FrozenTrial) -> TrialOutcome | None:
    """The trial's outcome on the held-out validation inputs (None if there are none)."""
    if not spec.validation_inputs:
        return None
    return evaluate(spec, trial.params, spec.validation_inputs)
