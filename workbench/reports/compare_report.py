"""Side-by-side report of several runs of one platform (typically: published versus tuned)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from workbench.chain import RunResult
from workbench.evaluation.fidelity import AXES, UNITS
from workbench.reports.output import atomic_directory
from workbench.reports.plots import cue_grid, figure, save
from workbench.reports.run_report import report_dict

__all__ = ["write_comparison"]


def _flatten(d, prefix="") -> dict:
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}{k}."))
    elif isinstance(d, list) and d and all(isinstance(x, dict) for x in d):
        for i, v in enumerate(d):
            out.update(_flatten(v, f"{prefix}{i}."))
    else:
        out[prefix[:-1]] = d
    return out


def write_comparison(results: list[RunResult], out_dir: str | Path, force: bool = False) -> Path:
    """Runs of one platform side by side: parameters, axes, deviations, fidelity, overlaid plots
    (atomically, only over a comparison or with ``force``: ``reports.output``)."""
    reports = [report_dict(r) for r in results]
    names = [r.study.name for r in results]
    by_name = lambda key: dict(zip(names, (rep[key] for rep in reports)))
    with atomic_directory(out_dir, "compare", None, force) as tmp:
        params = [_flatten({**rep["parameters"], "platform": rep["platform"]}) for rep in reports]
        keys = sorted(set().union(*params))
        differing = [k for k in keys if len({json.dumps(p.get(k)) for p in params}) > 1]
        comparison = {
            "studies": names,
            "platform": reports[0]["platform"]["type"],
            "pass": by_name("pass"),
            "differing_parameters": {k: dict(zip(names, (p.get(k) for p in params))) for k in differing},
            "axes": by_name("axes"),
            "deviations": by_name("deviations"),
            "braking_share": by_name("braking_share"),
            "fidelity": by_name("fidelity"),
            "vehicle_fidelity": by_name("vehicle_fidelity"),
            "perception": dict(zip(names, (rep["perception"]["axes"] for rep in reports))),
            "objective": by_name("objective"),
        }
        (tmp / "comparison.json").write_text(json.dumps(comparison, indent=2, allow_nan=False) + "\n")
        (tmp / "report.md").write_text(_markdown(results, comparison, len(keys)))
        _overlay(results, tmp)
    return Path(out_dir)


def _cell(x, digits=4) -> str:
    if x is None:
        return "—"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def _markdown(results: list[RunResult], comparison: dict, n_params: int) -> str:
    names = comparison["studies"]
    kind = results[0].platform.axis_kind
    head = "| | " + " | ".join(names) + " |"
    sep = "|---|" + "---|" * len(names)
    row = lambda label, cells: f"| {label} | " + " | ".join(cells) + " |"
    lines = [f"# Comparison: {' vs '.join(names)} (`{comparison['platform']}`)", "", head, sep,
             row("result", ["PASS" if comparison["pass"][n] else "FAIL" for n in names]),
             row("study file", [f"`{r.study.path}`" for r in results]),
             row("objective ([optimize] of each study)",
                 [_cell(comparison["objective"][n]["value"]) for n in names]),
             row("× the optimum on the input", [_cell(comparison["objective"][n]["objective_vs_optimum"], 3)
                                               for n in names]), "",
             f"## Parameters that differ ({len(comparison['differing_parameters'])} of {n_params})", "",
             head, sep]
    for k, vals in comparison["differing_parameters"].items():
        lines.append(row(f"`{k}`", [_cell(vals[n], 5) for n in names]))
    lines += ["", f"## {kind.capitalize()} peaks and margins", "", head, sep]
    for j, axis in enumerate(results[0].platform.axes):
        for limit in ("position", "velocity", "acceleration", "jerk"):
            margins = [comparison["axes"][n][j]["margin_pct"][limit] for n in names]
            if all(m is None for m in margins):
                continue
            lines.append(row(f"{axis.name} {limit} margin", [_cell(m, 3) + " %" for m in margins]))
    for dev in comparison["deviations"][names[0]]:
        lines.append(row(f"{dev} peak [{comparison['deviations'][names[0]][dev]['unit']}]",
                         [_cell(comparison["deviations"][n][dev]["peak"], 3) for n in names]))
    shares = [comparison["braking_share"][n] for n in names]
    if any(share is not None for share in shares):   # None: nothing brakes (e.g. joints as planned)
        cells = ["—" if share is None else f"{100 * max(share.values()):.1f} %" for share in shares]
        lines.append(row("braking share (any axis)", cells))
    for group, title in (("vehicle_fidelity", "Felt versus unscaled vehicle cues"),
                         ("fidelity", "Felt versus desired cues"), ("perception", "Perceived cues")):
        lines += ["", f"## {title}: RMS error / correlation / delay [s]", "", head, sep]
        for axis in AXES:
            cells = []
            for n in names:
                m = comparison[group][n][axis]
                cells.append(f"{m['rms_error']:.4g} / {_cell(m['correlation'], 3)} / "
                             f"{_cell(m['delay_s'], 3)}")
            lines.append(row(f"{axis} [{UNITS[axis]}]", cells))
    lines += ["", "![cues](cues.png)", "", f"![{kind}s]({kind}s.png)", ""]
    return "\n".join(lines)


def _overlay(results: list[RunResult], folder: Path) -> None:
    ref = results[0]
    vehicle = ref.signal.cues
    cue_grid(ref.t_s, [(vehicle, "vehicle", {"lw": 1.0, "color": "0.6"})]
             + [(r.felt_cues, r.study.name, {"lw": 1.0}, r.t_s) for r in results], "felt cues",
             folder / "cues.png")   # each at its own times: the studies may sample differently
    axes = ref.platform.axes
    fig, panels = figure(len(axes), 3, sharex=True, figsize=(14, 2.0 * len(axes)), squeeze=False)
    for j, axis in enumerate(axes):
        scale, unit = (np.degrees(1.0), "deg") if axis.unit == "rad" else (1.0, axis.unit)
        lim = axis.limits
        columns = (("position", axis.rest, (lim.min_position, lim.max_position), unit),
                   ("velocity", 0.0, (-lim.max_velocity, lim.max_velocity), f"{unit}/s"),
                   ("acceleration", 0.0, (-lim.max_acceleration, lim.max_acceleration), f"{unit}/s²"))
        for c, (quantity, offset, bounds, label) in enumerate(columns):
            ax = panels[j, c]
            for r in results:
                values = getattr(r.realisation.motion, quantity)[:, j] - offset
                ax.plot(r.t_s, scale * values, lw=1.0, label=r.study.name)
            for bound in bounds:
                ax.axhline(scale * (bound - offset), color="k", ls=":", lw=0.8)
            ax.set_ylabel(f"{axis.name} [{label}]")
            ax.grid(alpha=0.3)
    for c, title in enumerate(("from neutral", "velocity", "acceleration")):
        panels[0, c].set_title(title, fontsize=9)
        panels[-1, c].set_xlabel("time [s]")
    panels[0, 0].legend(fontsize=7)
    fig.suptitle(f"{ref.platform.axis_kind}s: position, velocity and acceleration (dotted: limits)")
    save(fig, folder / f"{ref.platform.axis_kind}s.png")
