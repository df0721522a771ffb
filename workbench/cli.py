"""Command line over the library.

    workbench run STUDY.toml [--out DIR]     simulate a study, write its report
    workbench omct STUDY.toml [--out DIR]    objective motion cueing test of the study's chain

Exit codes: 0 done (for ``run``: every limit held), 1 ``run`` completed but a limit is exceeded,
2 bad input (one message on stderr, nothing written), 130 interrupted (nothing written).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from workbench.errors import InputError

__all__ = ["main"]


def _run(args: argparse.Namespace) -> int:
    from workbench.pipeline import run_study
    from workbench.reports import write_run
    from workbench.study import load_study

    study = load_study(args.study)
    result = run_study(study)
    out = Path(args.out) if args.out else Path("results") / study.name
    write_run(result, out)
    verdict = "PASS" if result.passed else "FAIL"
    print(f"{study.name}: {verdict} ({result.trajectory.t_s.size} samples, {result.signal.duration_s:.1f} s)")
    for a in result.limits.actuators:
        print(
            f"  {a.name}: stroke {a.peak_stroke_m:.4f}/{a.limits.stroke_m:g} m, "
            f"velocity {a.peak_velocity_mps:.4f}/{a.limits.velocity_mps:g} m/s, "
            f"acceleration {a.peak_acceleration_mps2:.4f}/{a.limits.acceleration_mps2:g} m/s^2"
            + ("" if a.passed else f"  <- exceeded from t = {a.first_violation_s:.2f} s")
        )
    print(f"wrote {out}/ (report.md, report.json, timeseries.csv, plots)")
    return 0 if result.passed else 1


def _progress(done: int, total: int, what: str) -> None:
    end = "\n" if done == total or not sys.stderr.isatty() else "\r"
    print(f"  [{done}/{total}] {what}" + " " * 10, end=end, file=sys.stderr, flush=True)


def _omct(args: argparse.Namespace) -> int:
    from workbench.omct import analytic_omct, run_omct
    from workbench.reports.omct_report import write_omct
    from workbench.study import load_study

    from workbench.omct import OMCT_TESTS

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
    points = run_omct(study, tests=tests, progress=_progress)
    out = Path(args.out) if args.out else Path("results") / f"{study.name}-omct"
    write_omct(study, points, analytic_omct(study), out)
    print(f"{study.name}: OMCT of {len(points)} points; wrote {out}/ (omct.csv, omct.md, omct.png)")
    return 0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="workbench", description="Motion-simulator cueing workbench")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="simulate a study and write its limit and fidelity report")
    run.add_argument("study", help="study file (TOML)")
    run.add_argument("--out", help="output folder (default: results/<study name>/)")
    run.set_defaults(func=_run)
    om = sub.add_parser("omct", help="objective motion cueing test (10 tests x 12 frequencies) of a study's chain")
    om.add_argument("study", help="study file (TOML)")
    om.add_argument("--out", help="output folder (default: results/<study name>-omct/)")
    om.add_argument("--tests", help="comma-separated test numbers to run (default: all 10)")
    om.set_defaults(func=_omct)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return args.func(args)
    except InputError as exc:
        print(f"workbench: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("workbench: interrupted; no output written", file=sys.stderr)
        return 130
