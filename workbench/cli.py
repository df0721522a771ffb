"""Command line: ``workbench run STUDY.toml [--out DIR]``.

Exit codes: 0 the run passed every limit, 1 it completed but a limit is exceeded, 2 bad input
(one message on stderr, nothing written), 130 interrupted.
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


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="workbench", description="Motion-simulator cueing workbench")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="simulate a study and write its limit and fidelity report")
    run.add_argument("study", help="study file (TOML)")
    run.add_argument("--out", help="output folder (default: results/<study name>/)")
    run.set_defaults(func=_run)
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
