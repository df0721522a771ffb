"""Command line over the library.

    workbench run STUDY.toml [--out DIR]     simulate a study, write its report
    workbench optimize STUDY.toml [--out DIR]
                                             the best motion the platform can give on the input
    workbench omct STUDY.toml [--out DIR]    objective motion cueing test of the study's chain
    workbench tune STUDY.toml [...] [--trials N] [--jobs J] [--storage URL]
                                             search the study's [tune] space against its limits
    workbench storage-proxy --storage URL [--host H] [--port P]
                                             Optuna's gRPC proxy in front of a PostgreSQL storage
    workbench compare A.toml B.toml [...]    side-by-side report of several studies
    workbench lap TRACK [--car CAR] [--out DIR] [--rate-hz R]
                                             simulate a flying lap (database name or track CSV)
    workbench keys [--format markdown|json-schema]
                                             every study key: docs/study-keys.md or a JSON Schema

Exit codes: 0 done (``run``: every limit held and the motion within its tolerances; ``optimize``:
that, and the solver converged on every window; ``tune``: a feasible best was found), 1 ``run`` or
``optimize`` completed but a limit or a tolerance is exceeded (or the solver did not converge) /
``tune`` found no feasible trial, 2 bad input (``optimize``: also limits that cannot hold) (one message
on stderr, nothing written; also an output that cannot be written, e.g. a full disk: the previous
output is kept), 130 interrupted by SIGINT (Ctrl-C), 143 by SIGTERM (``tune``: every finished
trial is kept, the same command resumes), each with one line on stderr.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import threading
from pathlib import Path

from workbench.errors import InputError
from workbench.progress import listening
from workbench.stopping import interruptible

__all__ = ["main"]


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the command is (so that its clean-up runs), like Ctrl-C's KeyboardInterrupt."""

    signum = signal.SIGTERM


def _number(x: float | None, fmt: str, scale: float = 1.0) -> str:
    """``x`` (times ``scale``) formatted, or "n/a" where there is none."""
    return "n/a" if x is None else format(scale * x, fmt)


def _run(args: argparse.Namespace) -> int:
    from workbench.reports.output import check_destination
    from workbench.reports.run_report import run_and_write
    from workbench.study import load_study

    study = load_study(args.study)
    out = Path(args.out) if args.out else Path("results") / study.name
    check_destination(out, "run", study.name, args.force, study.files())  # before the simulation
    # a Ctrl-C inside CasADi stops it too (SWIG may swallow the exception)
    with interruptible(), listening(_progress):
        result = run_and_write(study, out, force=args.force, plots=not args.no_plots, progress=_progress)
    verdict = "PASS" if result.passed else "FAIL"
    kind = result.platform.axis_kind
    print(f"{study.name}: {verdict} ({result.t_s.size} samples, {result.signal.duration_s:.1f} s, "
          f"{study.cueing.algorithm} cueing on {study.platform.type})")
    for check in result.limits.axes:
        lim, unit = check.axis.limits, check.axis.unit
        scale, fmt, u = (math.degrees(1.0), ".3f", "deg") if unit == "rad" else (1.0, ".4f", unit)
        shown = (lambda x, fmt=fmt, scale=scale: _number(x, fmt, scale))
        print(f"  {check.name}: position {shown(check.lowest)} .. {shown(check.highest)} in "
              f"{shown(lim.min_position)} .. {shown(lim.max_position)} {u}, "
              f"velocity {shown(check.peaks.get('velocity'))}/{shown(lim.max_velocity)} {u}/s, "
              f"acceleration {shown(check.peaks.get('acceleration'))}/{shown(lim.max_acceleration)} {u}/s^2"
              + ("" if check.passed else f"  <- exceeded from t = {_number(check.first_violation, '.2f')} s"))
    for name, check in result.phase_limits.items():
        if not check.passed:
            print(f"  {name} phase: a {kind} limit is exceeded")
    print(f"  limits: {'PASS' if result.limits_passed else 'FAIL'}")
    for c in result.tolerances:
        scale, u = (math.degrees(1.0), "deg") if c.unit == "rad" else (1.0, c.unit)
        state = "PASS" if c.passed else f"FAIL from t = {_number(c.first_exceeded_s, '.2f')} s"
        print(f"  motion as commanded: {c.name} peak {_number(c.peak, '.4g', scale)} {u}, tolerance "
              f"{_number(c.tolerance, '.4g', scale)} {u}: {state}")
    print(f"wrote {out}/ (report.md, report.json, timeseries.csv{'' if args.no_plots else ', plots'})")
    return 0 if result.passed else 1


def _optimize(args: argparse.Namespace) -> int:
    from workbench.cache import cache_dir
    from workbench.optimal.objective import record_optimum
    from workbench.optimal.problem import covered_platform, optimize_study
    from workbench.reports import write_run
    from workbench.reports.output import check_destination
    from workbench.study import load_study

    study = load_study(args.study)
    out = Path(args.out) if args.out else Path("results") / f"{study.name}-optimum"
    check_destination(out, "optimize", study.name, args.force, study.files())
    spec = study.optimize
    covered_platform(study)
    held_to = ("the vehicle's perceived cues" if spec.reference == "vehicle"
               else f"the perceived cues its {study.cueing.algorithm} cueing desires")
    print(f"{study.name}: optimal motion on {study.platform.type}, held to {held_to} ({spec.solver}, "
          f"windows of {spec.window_s:g} s + {spec.overlap_s:g} s preview) -> {out}/", file=sys.stderr)
    try:   # the windows solved so far are kept in the cache: an interrupted run goes on from them
        result = optimize_study(study, spec, progress=_progress, checkpoints=cache_dir("optimize"))
    except KeyboardInterrupt:
        print("workbench: the windows solved so far are kept; run the same command to go on from them",
              file=sys.stderr)
        raise
    run = result.run
    if result.converged and run.limits_passed:
        record_optimum(study, run.signal, result.objective)
    stats = result.as_dict()
    lines = ("", f"The optimal motion held to {held_to} (`workbench optimize`): objective "
             f"{result.objective:.6g} "
             f"(the study's own cueing: {result.warm_start_objective:.6g}), regularisation "
             f"{result.regularisation:.3g}; {len(result.windows)} window(s), solver "
             f"{'converged' if result.converged else 'DID NOT CONVERGE'} "
             f"in {result.seconds:.1f} s{_time_split(result.windows)} (`solver.json`).")
    write_run(run, out, force=args.force, plots=not args.no_plots, kind="optimize",
              extra={"solver.json": stats}, markdown_extra=lines)
    if result.checkpoint is not None:
        result.checkpoint.unlink(missing_ok=True)
    verdict = "PASS" if run.passed and result.converged else "FAIL"
    what = "optimum" if spec.reference == "vehicle" else "planned motion"
    print(f"{study.name}: {what} {verdict}: objective {result.objective:.6g} vs "
          f"{result.warm_start_objective:.6g} for its {study.cueing.algorithm} cueing "
          f"({run.t_s.size} samples, {len(result.windows)} window(s), {result.seconds:.1f} s; limits "
          f"{'PASS' if run.limits_passed else 'FAIL'}, solver "
          f"{'converged' if result.converged else 'did not converge'})")
    plots = "" if args.no_plots else ", plots"
    print(f"wrote {out}/ (report.md, report.json, solver.json, timeseries.csv{plots})")
    return 0 if run.passed and result.converged else 1


def _time_split(windows) -> str:
    """Where the solves' time went, as a clause: in the stage's functions and derivatives, and
    in fatrop's search directions where the solver says (empty if neither is known)."""
    parts = [f"{sum(values):.1f} s {what}" for what, values in (
        ("evaluating the stage", [w.evaluation_s for w in windows]),
        ("in the solver's search directions", [w.search_direction_s for w in windows]))
        if values and all(v is not None for v in values)]
    return f" ({', '.join(parts)})" if parts else ""


def _progress(done: int, total: int, what: str) -> None:
    end = "\n" if done == total or not sys.stderr.isatty() else "\r"
    print(f"  [{done}/{total}] {what}" + " " * 10, end=end, file=sys.stderr, flush=True)


def _omct(args: argparse.Namespace) -> int:
    from workbench.omct import OMCT_TESTS, analytic_omct, run_omct
    from workbench.reports.omct_report import write_omct
    from workbench.reports.output import check_destination
    from workbench.study import load_study

    study = load_study(args.study)
    tests = OMCT_TESTS
    if args.tests:
        try:
            wanted = {int(x) for x in args.tests.split(",")}
        except ValueError:
            raise InputError(f"--tests: expected test numbers like 1,4,6, got {args.tests!r}") from None
        if not wanted <= {t.number for t in OMCT_TESTS}:
            raise InputError(f"--tests: OMCT tests are numbered 1-10, got {args.tests!r}")
        tests = tuple(t for t in OMCT_TESTS if t.number in wanted)
    out = Path(args.out) if args.out else Path("results") / f"{study.name}-omct"
    check_destination(out, "omct", study.name, args.force, study.files())
    with interruptible():
        points = run_omct(study, tests=tests, progress=_progress, jobs=args.jobs)
    write_omct(study, points, analytic_omct(study), out, force=args.force)
    print(f"{study.name}: OMCT of {len(points)} points; wrote {out}/ (omct.csv, omct.md, omct.png)")
    return 0


def _ipopt_progress(iteration: int, objective: float, excess: float) -> None:
    end = "\r" if sys.stderr.isatty() else "\n"
    print(f"  IPOPT iteration {iteration}: objective {objective:.6g}, worst constraint "
          f"{'held' if excess <= 0 else f'exceeded by {excess:.3g}'}" + " " * 10, end=end, file=sys.stderr,
          flush=True)


def _tune(args: argparse.Namespace) -> int:
    from workbench.tuning.evaluate import check_inputs
    from workbench.tuning.runner import check_counts, check_output, load_spec

    if args.out and len(args.studies) > 1:
        raise InputError("--out works with one study file; several studies write to results/<name>/ each")
    if args.repair and args.storage:
        raise InputError("--repair mends the journal file tune.log; a --storage database has none to mend")
    check_counts(args.trials, args.jobs)
    specs = [load_spec(p) for p in args.studies]  # validate every file before the first trial
    outs = [Path(args.out) if args.out else Path("results") / spec.name for spec in specs]
    for spec, out in zip(specs, outs):  # every output folder and input, and what --refine needs
        check_output(spec, out, args.storage, args.force)
        check_inputs(spec)
        if args.refine:
            from workbench.tuning.refine import check_refinable

            check_refinable(spec)
    status = 0
    for spec, out in zip(specs, outs):
        status = max(status, _tune_one(args, spec, out))
        if status > 1:
            return status
    return status


def _tune_one(args: argparse.Namespace, spec, out: Path) -> int:
    from workbench.reports.tune_report import write_tuning
    from workbench.stopping import Interrupted
    from workbench.tuning.runner import run_tuning, tuning_folder
    from workbench.tuning.storage import JOURNAL_FILE, redact, storage_failure

    where = f"{out}/{JOURNAL_FILE}" if args.storage is None else redact(args.storage)
    note = lambda text: print(f"workbench: {text}", file=sys.stderr)
    try:
        with storage_failure(args.storage, where), \
                tuning_folder(spec, out, args.storage, args.force, args.repair, note) as study:
            print(f"{spec.name}: tuning ({spec.sampler}, {args.trials or spec.trials} trials, "
                  f"{args.jobs} job(s)) -> {out}/", file=sys.stderr)
            try:
                run = run_tuning(spec, out, trials=args.trials, jobs=args.jobs, storage=args.storage,
                                 progress=_progress, study=study)
            except Interrupted as exc:
                kept = "the finished trials" if exc.finished is None else \
                    f"{exc.finished} finished trial{'' if exc.finished == 1 else 's'}"
                print(f"workbench: interrupted; {kept} kept in {where}; run the same command to resume",
                      file=sys.stderr)
                return 128 + exc.signum
            except OSError as exc:
                raise InputError(f"{out}: cannot write the tuning ({exc.strerror or exc}); the finished "
                                 f"trials are kept in {where}") from None
            print(f"{spec.name}: this call ran {run.trials_run} trial{'' if run.trials_run == 1 else 's'} "
                  f"in {run.elapsed_s:.1f} s", file=sys.stderr)
            run, refinement = _refine(spec, run) if args.refine and run.best is not None else (run, None)
            try:
                summary = write_tuning(run, out, refinement)
            except OSError as exc:
                raise InputError(f"{out}: cannot write the tuning outputs ({exc.strerror or exc}); the "
                                 f"previous ones are kept, the trials are in {where}") from None
    except KeyboardInterrupt as exc:   # outside the trials (opening the storage, writing outputs)
        print(f"workbench: interrupted; the finished trials are kept in {where}", file=sys.stderr)
        return 128 + int(getattr(exc, "signum", signal.SIGINT))
    if run.best is None:
        c = summary.get("closest_to_feasible")
        closest = (f"; closest: {c['limit']} exceeded by {c['exceeded_by_pct']:.1f} % "
                   f"(trial {c['trial']})" if c else "")
        print(f"{spec.name}: NO FEASIBLE TRIAL in {summary['trials_complete']} trials{closest}")
        return 1
    best = summary["best"]
    pct = summary.get("improvement_pct")
    gain = "" if pct is None else (f", {pct:.1f} % better than the study file" if pct >= 0
                                   else f", {-pct:.1f} % worse than the study file")
    print(f"{spec.name}: best feasible trial {best['trial']}: objective "
          + ", ".join(f"{v:.6g}" for v in best["objectives"]) + gain + f"; wrote {out}/tuned.toml")
    return 0


def _refine(spec, run):
    """The tuning ``run`` with its best trial refined by IPOPT (and the refinement's record)."""
    import dataclasses

    from workbench.tuning.refine import refine
    from workbench.tuning.runner import robust_best

    print(f"{spec.name}: refining trial {run.best.number} with IPOPT on the CasADi model ...",
          file=sys.stderr)
    refinement = refine(spec, run.study, progress=_ipopt_progress)
    verdict = "accepted" if refinement.accepted else "not better or not feasible: kept the trial"
    print(f"{spec.name}: refinement {refinement.ipopt_status} after {refinement.iterations} iterations: "
          f"objective {refinement.start_objective:.6g} -> {refinement.refined_objective:.6g} ({verdict})",
          file=sys.stderr)
    best, passed_over = robust_best(spec, run.study)
    return dataclasses.replace(run, best=best, not_robust=passed_over), refinement


def _storage_proxy(args: argparse.Namespace) -> int:
    from workbench.tuning.storage import serve_storage_proxy

    if not 1 <= args.port <= 65535:
        raise InputError(f"--port must be in 1..65535, got {args.port}")
    try:
        serve_storage_proxy(args.storage, args.host, args.port)
    except KeyboardInterrupt:
        print("workbench: storage proxy stopped", file=sys.stderr)
        return 0
    return 0


def _compare(args: argparse.Namespace) -> int:
    from workbench.chain import run_study
    from workbench.reports.compare_report import write_comparison
    from workbench.reports.output import check_destination
    from workbench.study import load_study

    if len(args.studies) < 2:
        raise InputError("compare needs at least two study files")
    studies = [load_study(p) for p in args.studies]
    kinds = {s.platform.type for s in studies}
    if len(kinds) > 1:
        raise InputError("compare: the studies are of different platforms ("
                         + ", ".join(f"{s.name}: {s.platform.type}" for s in studies)
                         + "); their axes and limits cannot be compared side by side")
    names = [s.name for s in studies]
    if len(set(names)) != len(names):
        raise InputError(f"compare: study names must differ, got {', '.join(names)}")
    out = Path(args.out) if args.out else Path("results") / ("compare-" + "-vs-".join(names))
    check_destination(out, "compare", None, args.force, tuple(f for s in studies for f in s.files()))
    with interruptible(), listening(_progress):
        results = [run_study(s) for s in studies]
    write_comparison(results, out, force=args.force)
    print(f"compared {', '.join(names)}; wrote {out}/ (report.md, comparison.json, plots)")
    return 0


def _lap(args: argparse.Namespace) -> int:
    from workbench.reports.lap_report import write_lap
    from workbench.reports.output import check_destination
    from workbench.sources.car import CARS
    from workbench.sources.lap import cached_lap
    from workbench.sources.tracks import load_track, load_track_csv

    if args.car not in CARS:
        raise InputError(f"--car: unknown car {args.car!r}; available: {', '.join(CARS)}")
    if args.rate_hz is not None and not (1 <= args.rate_hz <= 1000):   # a study reads 1 Hz and up
        raise InputError(f"--rate-hz: must be in [1, 1000] (the lap is simulated at 1 kHz), "
                         f"got {args.rate_hz!r}")
    track = load_track_csv(args.track) if args.track.endswith(".csv") else load_track(args.track)
    if sys.stderr.isatty():
        print(f"{track.name}: {track.length_m:.0f} m, simulating with {args.car} ...",
              file=sys.stderr, flush=True)
    out = Path(args.out) if args.out else Path("results") / f"lap-{track.name}-{args.car}"
    track_file = (Path(args.track),) if args.track.endswith(".csv") else ()
    check_destination(out, "lap", None, args.force, track_file)
    lap = cached_lap(track, CARS[args.car])
    s = write_lap(lap, out, args.rate_hz, force=args.force)
    g = 9.81
    print(f"{track.name} with {args.car}: lap {s['lap_time_s']:.2f} s, "
          f"top speed {s['top_speed_kph']:.0f} km/h, "
          f"minimum {s['min_speed_kph']:.0f} km/h")
    print(f"  peak traction {s['peak_traction_mps2']:.1f} m/s^2 ({s['peak_traction_mps2'] / g:.2f} g), "
          f"braking {s['peak_braking_mps2']:.1f} m/s^2 ({s['peak_braking_mps2'] / g:.2f} g), "
          f"lateral {s['peak_lateral_mps2']:.1f} m/s^2 ({s['peak_lateral_mps2'] / g:.2f} g)")
    print(f"wrote {out}/ (lap.csv, lap.json, track.png, accelerations.png)")
    return 0


def _keys(args: argparse.Namespace) -> int:
    from workbench.keys import json_schema, markdown

    if hasattr(sys.stdout, "reconfigure"):
        sys.stdout.reconfigure(encoding="utf-8")   # the reference quotes docstrings (§) whatever the locale
    if args.format == "json-schema":
        import json

        print(json.dumps(json_schema(), indent=2, ensure_ascii=False))
    else:
        print(markdown(), end="")
    return 0


FORCE_HELP = "replace DIR even if workbench did not write it"


class _Parser(argparse.ArgumentParser):
    """argparse's parser whose usage errors are one line, as every other error (its subcommands'
    parsers are of the same class)."""

    def error(self, message: str):
        self.exit(2, f"workbench: error: {self.prog}: {message} (see {self.prog} --help)\n")


class _StdoutFailed(Exception):
    """Standard output could not be written (a closed pipe, a full device)."""


class _GuardedStdout:
    """Standard output whose write failures are told apart from every other ``OSError``."""

    def __init__(self, stream):
        self._stream = stream

    def write(self, text: str) -> int:
        try:
            return self._stream.write(text)
        except OSError as exc:
            raise _StdoutFailed(exc) from None

    def flush(self) -> None:
        try:
            self._stream.flush()
        except OSError as exc:
            raise _StdoutFailed(exc) from None

    def __getattr__(self, name):
        return getattr(self._stream, name)


def _silence_stdout(stream) -> None:
    """Point ``stream``'s descriptor at /dev/null: what is still buffered for a closed pipe or a
    full device goes nowhere instead of failing again at exit."""
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, ValueError):   # not a file (a test's capture)
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    os.close(devnull)


def _parser() -> argparse.ArgumentParser:
    from workbench import __version__

    parser = _Parser(prog="workbench", description="Motion-simulator cueing workbench")
    parser.add_argument("--version", action="version", version=f"workbench {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="simulate a study and write its limit and fidelity report")
    run.add_argument("study", help="study file (TOML)")
    run.add_argument("--out", metavar="DIR", help="output folder (default: results/<study name>/)")
    run.add_argument("--force", action="store_true", help=FORCE_HELP)
    run.add_argument("--no-plots", action="store_true", help="write the report and timeseries without plots")
    run.set_defaults(func=_run)
    op = sub.add_parser("optimize", help="the optimal platform motion on the study's input (every limit "
                                         "a hard constraint), reported as a run")
    op.add_argument("study", help="study file (TOML); its [optimize] section sets the cost")
    op.add_argument("--out", metavar="DIR", help="output folder (default: results/<study name>-optimum/)")
    op.add_argument("--force", action="store_true", help=FORCE_HELP)
    op.add_argument("--no-plots", action="store_true", help="write the report and timeseries without plots")
    op.set_defaults(func=_optimize)
    om = sub.add_parser("omct",
                        help="objective motion cueing test (10 tests x 12 frequencies) of a study's chain")
    om.add_argument("study", help="study file (TOML)")
    om.add_argument("--out", metavar="DIR", help="output folder (default: results/<study name>-omct/)")
    om.add_argument("--force", action="store_true", help=FORCE_HELP)
    om.add_argument("--tests", help="comma-separated test numbers to run (default: all 10)")
    om.add_argument("--jobs", type=int, default=1, help="worker processes sharing the points (default 1)")
    om.set_defaults(func=_omct)
    tu = sub.add_parser("tune", help="tune a study's [tune] parameters with Optuna, limits as constraints")
    tu.add_argument("studies", nargs="+", help="study files with a [tune] section, tuned one after another")
    tu.add_argument("--trials", type=int, help="total number of trials (default: tune.trials); reruns resume")
    tu.add_argument("--jobs", type=int, default=1, help="worker processes on this machine (default 1)")
    tu.add_argument("--storage", help="Optuna storage URL (default: the journal file tune.log in the "
                                      "output folder, results/<study name>/tune.log), "
                                      "postgresql://user:pw@host/db for workers on several machines, "
                                      "or grpc://host:port for a storage-proxy in front of one")
    tu.add_argument("--out", metavar="DIR",
                    help="output folder (one study only; default: results/<study name>/)")
    tu.add_argument("--force", action="store_true", help=FORCE_HELP)
    tu.add_argument("--refine", action="store_true",
                    help="refine the best trial with IPOPT on the CasADi model of the chain "
                         "(rms_error objectives)")
    tu.add_argument("--repair", action="store_true",
                    help="cut a corrupt tune.log at its first bad record (what is cut is saved beside it)")
    tu.set_defaults(func=_tune)
    sp = sub.add_parser("storage-proxy",
                        help="serve an RDB tuning storage to many workers through Optuna's gRPC proxy")
    sp.add_argument("--storage", required=True, help="the RDB URL, e.g. postgresql://user:pw@host/db")
    sp.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    sp.add_argument("--port", type=int, default=13000, help="port (default 13000)")
    sp.set_defaults(func=_storage_proxy)
    co = sub.add_parser("compare", help="run several studies and report them side by side")
    co.add_argument("studies", nargs="+", help="two or more study files")
    co.add_argument("--out", metavar="DIR", help="output folder (default: results/compare-<A>-vs-<B>/)")
    co.add_argument("--force", action="store_true", help=FORCE_HELP)
    co.set_defaults(func=_compare)
    lp = sub.add_parser("lap",
                        help="simulate a flying lap: toppra speed profile, driver and double-track car")
    lp.add_argument("track", help="track name of the database (e.g. Monza) or a track CSV (x_m, y_m, ...)")
    lp.add_argument("--car", default="f1_2019", help="car (default f1_2019)")
    lp.add_argument("--out", metavar="DIR", help="output folder (default: results/lap-<track>-<car>/)")
    lp.add_argument("--force", action="store_true", help=FORCE_HELP)
    lp.add_argument("--rate-hz", type=float, help="CSV sample rate (default: the simulation's 1000 Hz)")
    lp.set_defaults(func=_lap)
    ke = sub.add_parser("keys", help="print every study key (type, unit, default, meaning) as "
                                     "docs/study-keys.md, or a JSON Schema of a study file for editors")
    ke.add_argument("--format", choices=("markdown", "json-schema"), default="markdown",
                    help="markdown (default: the reference by section) or json-schema (draft 2020-12)")
    ke.set_defaults(func=_keys)
    return parser


def _terminated(signum, frame):
    raise _Terminated


def main(argv: list[str] | None = None) -> int:
    from workbench.allocator import keep_freed_memory
    from workbench.native import NativeUnavailable

    keep_freed_memory()
    args = _parser().parse_args(argv)
    main_thread = threading.current_thread() is threading.main_thread()
    # SIGTERM (a kill, a job scheduler) unwinds like Ctrl-C, so that temporary folders are removed
    previous = signal.signal(signal.SIGTERM, _terminated) if main_thread else None
    stdout = sys.stdout
    try:
        for flag in ("out", "tests"):   # an empty value is a mistake, not "the default"
            if getattr(args, flag, None) == "":
                raise InputError(f"--{flag}: empty; give a value or leave --{flag} out")
        sys.stdout = _GuardedStdout(stdout)
        code = args.func(args)
        sys.stdout.flush()   # here, not at exit, where a failure is a traceback
        return code
    except (InputError, NativeUnavailable) as exc:
        print(f"workbench: error: {exc}", file=sys.stderr)
        return 2
    except _StdoutFailed as failed:
        _silence_stdout(stdout)
        exc = failed.args[0]
        if not isinstance(exc, BrokenPipeError):   # `| head`: the reader has all it wanted
            print(f"workbench: error: cannot write to standard output ({exc.strerror})", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        print("workbench: interrupted; no output written", file=sys.stderr)
        return 128 + int(getattr(exc, "signum", signal.SIGINT))
    finally:
        sys.stdout = stdout
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
