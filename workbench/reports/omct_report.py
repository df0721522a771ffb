"""OMCT outputs: omct.csv, omct.md and omct.png (gain and phase, one panel pair per test)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from workbench import omct
from workbench.evaluation.fidelity import ROTATION_DOF, UNITS
from workbench.reports.output import atomic_directory
from workbench.reports.plots import figure, save
from workbench.study import Study

__all__ = ["write_omct"]

CSV_COLUMNS = ("test", "input", "output", "frequency_radps", "gain", "phase_deg")


def write_omct(study: Study, points, analytic, out_dir: str | Path, force: bool = False) -> Path:
    """Write the OMCT of ``study`` (``points``) beside the linearised washout (``analytic``)
    (atomically, only over an OMCT output or with ``force``: ``reports.output``)."""
    out_dir = Path(out_dir)
    with atomic_directory(out_dir, "omct", study.name, force) as tmp:
        with open(tmp / "omct.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(CSV_COLUMNS)
            for p in points:
                w.writerow([p.test.number, p.test.input, p.test.output, f"{p.frequency_radps:.6g}",
                            f"{p.gain:.8g}", f"{p.phase_deg:.4f}"])
        realised = study.platform.build().realised_dofs
        (tmp / "omct.md").write_text(_markdown(study, points, analytic, realised))
        _plot(study, points, analytic, realised, tmp / "omct.png")
    return out_dir


def _unit(test) -> str:
    return f"({UNITS[test.output]})/({UNITS[test.input]})"


def _not_realised(test, realised) -> str | None:
    """Why a test has no response, where the platform lacks the output's degree of freedom."""
    dof = ROTATION_DOF.get(test.output)
    return None if dof is None or dof in realised else f"no response: the platform does not move in {dof}"


def _markdown(study: Study, points, analytic, realised) -> str:
    lines = [
        f"# OMCT: {study.name}",
        "",
        "Objective Motion Cueing Test (ICAO Doc 9625 structure) through the whole chain of the study: "
        "cueing, kinematics, tracking and forward kinematics, i.e. the cues the rider feels. "
        f"Inputs: angular velocity {omct.ROTATION_AMPLITUDE_RADPS} rad/s or specific force "
        f"{omct.SPECIFIC_FORCE_AMPLITUDE_MPS2} m/s² amplitude; gain = output/input amplitude, "
        "phase = output − input. "
        "'linear' is the linearised washout with ideal axes on the DOFs the platform realises "
        "(workbench.omct.analytic_omct), where the cueing algorithm has one"
        + ("" if analytic else f" (`{study.cueing.algorithm}` has none: '—')") + ".",
        "",
    ]
    ana = {(a.test.number, a.frequency_radps): a for a in analytic}
    for test in omct.OMCT_TESTS:
        rows = [p for p in points if p.test.number == test.number]
        if not rows:
            continue
        lines += [f"## Test {test.number}: {test.name} ({test.input} → {test.output}), "
                  f"gain in {_unit(test)}", "",
                  "| ω [rad/s] | gain | phase [deg] | linear gain | linear phase [deg] |",
                  "|---|---|---|---|---|"]
        for p in rows:
            a = ana.get((test.number, p.frequency_radps))
            linear = f"{a.gain:.4g} | {a.phase_deg:.1f}" if a else "— | —"
            lines.append(f"| {p.frequency_radps:.3f} | {p.gain:.4g} | {p.phase_deg:.1f} | {linear} |")
        why = _not_realised(test, realised)
        if why and all(p.gain < omct.NO_RESPONSE for p in rows):
            lines += ["", why.capitalize() + "."]
        lines.append("")
    lines.append("![omct](omct.png)\n")
    return "\n".join(lines)


def _plot(study: Study, points, analytic, realised, path: Path) -> None:
    fig, axes = figure(4, 5, figsize=(17, 10), sharex=True)
    for k, test in enumerate(omct.OMCT_TESTS):
        row, col = 2 * (k // 5), k % 5
        gain_ax, phase_ax = axes[row, col], axes[row + 1, col]
        for data, style, label in ((points, "o-", "simulated chain"), (analytic, "--", "linear washout")):
            rows = [p for p in data if p.test.number == test.number]
            if not rows:
                continue
            w = np.array([p.frequency_radps for p in rows])
            gain = np.array([p.gain for p in rows])
            phase = np.degrees(np.unwrap(np.radians([p.phase_deg for p in rows])))
            positive = gain > 0
            if positive.any():
                gain_ax.loglog(w[positive], gain[positive], style, ms=3, lw=1, label=label)
            phase_ax.semilogx(w, phase, style, ms=3, lw=1)
        gain_ax.set_title(f"{test.number}: {test.name}", fontsize=9)
        why = _not_realised(test, realised)
        if why and all(p.gain < omct.NO_RESPONSE for p in points if p.test.number == test.number):
            gain_ax.text(0.5, 0.5, why.replace(": ", ":\n"), transform=gain_ax.transAxes, ha="center",
                         va="center", fontsize=8, color="0.4")
        gain_ax.set_ylabel(f"gain {_unit(test)}", fontsize=7)
        phase_ax.set_ylabel("phase [deg]", fontsize=7)
        for ax in (gain_ax, phase_ax):
            ax.grid(alpha=0.3, which="both")
            ax.tick_params(labelsize=7)
        if row + 1 == 3:
            phase_ax.set_xlabel("ω [rad/s]", fontsize=8)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{study.name}: objective motion cueing test")
    save(fig, path, dpi=100)
