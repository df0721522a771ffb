"""Outputs of a tuning: trials.csv, tuned.toml, summary.json, report.md and plots."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import optuna
import tomli_w

from workbench.reports.plots import figure, save
from workbench.tuning.runner import TuneRun, is_feasible, validate
from workbench.tuning.space import METRICS

__all__ = ["write_tuning"]


def write_tuning(run: TuneRun, out_dir: Path, refinement=None) -> dict:
    """Write every output file into ``out_dir`` (each replaced whole); return the summary."""
    tmp = Path(tempfile.mkdtemp(prefix=".tune.tmp-", dir=out_dir))
    try:
        trials = run.study.get_trials(deepcopy=False)
        _trials_csv(run, trials, tmp / "trials.csv")
        summary = _summary(run, trials)
        if refinement is not None:
            summary["refinement"] = dataclasses.asdict(refinement)
        if run.best is not None:
            (tmp / "tuned.toml").write_text(_tuned_toml(run, out_dir))
        plots = _plots(run, trials, tmp)
        summary["plots"] = plots
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
        (tmp / "report.md").write_text(_markdown(run, summary))
        for f in tmp.iterdir():
            os.replace(f, out_dir / f.name)
        if run.best is None and (out_dir / "tuned.toml").exists():
            (out_dir / "tuned.toml").unlink()  # a stale best from another run must not survive
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return summary


def _finite(x):
    return x if isinstance(x, (int, float)) and math.isfinite(x) else None


def _trials_csv(run: TuneRun, trials, path: Path) -> None:
    spec = run.spec
    names = [p.name for p in spec.parameters]
    cnames = list(next((t.constraints for t in trials if t.constraints), {}))
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["number", "state", "baseline", "feasible"]
                   + [f"objective_{k}" for k in range(len(spec.objectives))]
                   + names + [f"constraint_{c}" for c in cnames] + ["duration_s"])
        for t in trials:
            values = list(t.values) if t.values else [""] * len(spec.objectives)
            cons = t.constraints
            dur = t.duration.total_seconds() if t.duration else ""
            w.writerow([t.number, t.state.name, bool(t.user_attrs.get("baseline")),
                        is_feasible(t) if t.values else ""]
                       + values + [t.params.get(n, "") for n in names] + [cons.get(c, "") for c in cnames]
                       + [dur])


def _outcome_dict(trial, spec, validation) -> dict:
    d = {
        "trial": trial.number,
        "objectives": list(trial.values),
        "feasible": is_feasible(trial),
        "parameters": trial.params,
        "constraints": trial.constraints,
        "per_input_objectives": trial.user_attrs.get("per_input", []),
    }
    if validation is not None:
        d["validation"] = {"objectives": list(validation.objectives), "feasible": validation.feasible,
                           "constraints": validation.constraints}
    return d


def _summary(run: TuneRun, trials) -> dict:
    spec = run.spec
    complete = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    feasible = [t for t in complete if is_feasible(t)]
    summary = {
        "study": spec.name,
        "study_file": str(spec.path),
        "sampler": spec.sampler,
        "objectives": [{"metric": o.metric, "definition": METRICS[o.metric], "weights": o.weights}
                       for o in spec.objectives],
        "aggregate": spec.aggregate,
        "training_inputs": len(spec.training_inputs),
        "validation_inputs": len(spec.validation_inputs),
        "trials_finished": len([t for t in trials if t.state.is_finished()]),
        "trials_complete": len(complete),
        "trials_failed": len([t for t in trials if t.state == optuna.trial.TrialState.FAIL]),
        "trials_feasible": len(feasible),
        "trials_run_now": run.trials_run,
        "elapsed_s": run.elapsed_s,
        "baseline": (_outcome_dict(run.baseline, spec, validate(spec, run.baseline))
                     if run.baseline and run.baseline.values else None),
        "best": _outcome_dict(run.best, spec, validate(spec, run.best)) if run.best else None,
    }
    if run.best is None:
        closest = None
        for t in complete:
            cons = t.constraints
            if cons:
                worst = max(cons, key=cons.get)
                if closest is None or cons[worst] < closest[2]:
                    closest = (t.number, worst, cons[worst])
        summary["closest_to_feasible"] = None if closest is None else {
            "trial": closest[0], "limit": closest[1], "exceeded_by_pct": 100 * closest[2]}
    if summary["baseline"] and summary["best"] and len(spec.objectives) == 1:
        b, t = summary["baseline"]["objectives"][0], summary["best"]["objectives"][0]
        summary["improvement_pct"] = _finite(100 * (b - t) / b) if b else None
    return summary


def _tuned_toml(run: TuneRun, out_dir: Path) -> str:
    spec = run.spec
    doc = spec.document_with(run.best.params)
    doc["name"] = f"{spec.name}_tuned"
    doc["description"] = (f"{spec.document.get('description', spec.name)} — tuned by workbench tune "
                          f"(trial {run.best.number}, "
                          f"objective {', '.join(f'{v:.6g}' for v in run.best.values)})")
    if "csv" in doc.get("input", {}):  # keep the input reachable from where tuned.toml lives
        source = (spec.path.parent / doc["input"]["csv"]).resolve()
        doc["input"]["csv"] = os.path.relpath(source, out_dir.resolve())
    header = (f"# Written by `workbench tune {spec.path}`: the study with the best feasible parameters.\n"
              f"# Run it with `workbench run {out_dir / 'tuned.toml'}`.\n")
    return header + tomli_w.dumps(doc)


def _plots(run: TuneRun, trials, folder: Path) -> list[str]:
    complete = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not complete:
        return []
    files = ["history.png", "margins.png"]
    n_obj = len(run.spec.objectives)
    feas = np.array([is_feasible(t) for t in complete])
    num = np.array([t.number for t in complete])
    vals = np.array([t.values for t in complete])

    fig, ax = figure(figsize=(8, 4.5))
    ax.scatter(num[feas], vals[feas, 0], s=14, label="feasible")
    ax.scatter(num[~feas], vals[~feas, 0], s=14, marker="x", color="tab:red", label="limit exceeded")
    if n_obj == 1 and feas.any():
        best_so_far = np.minimum.accumulate(np.where(feas, vals[:, 0], np.inf))
        ax.step(num, best_so_far, where="post", color="k", lw=1, label="best feasible so far")
    ax.set_xlabel("trial")
    ax.set_ylabel(run.spec.objectives[0].metric)
    ax.set_title(f"{run.spec.name}: optimisation history")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save(fig, folder / "history.png", dpi=110)

    cnames = list(complete[0].constraints)
    if cnames:
        cols = 3
        rows = math.ceil(len(cnames) / cols)
        fig, axes = figure(rows, cols, figsize=(11, 2.8 * rows), squeeze=False)
        for k, c in enumerate(cnames):
            ax = axes[k // cols, k % cols]
            margin = np.array([-100 * t.constraints[c] for t in complete])
            ax.scatter(margin, vals[:, 0], s=8, c=np.where(feas, "tab:blue", "tab:red"))
            ax.axvline(0, color="k", lw=0.8)
            ax.set_title(f"{c} margin [%]", fontsize=9)
            ax.grid(alpha=0.3)
        for k in range(len(cnames), rows * cols):
            axes[k // cols, k % cols].axis("off")
        fig.suptitle(f"{run.spec.name}: objective versus limit margins (red: infeasible)")
        save(fig, folder / "margins.png", dpi=100)

    varied = [p.name for p in run.spec.parameters if len({t.params.get(p.name) for t in complete}) > 1]
    if len(complete) >= 4 and varied and n_obj == 1:
        try:
            imp = optuna.importance.get_param_importances(run.study, params=varied)
        except (RuntimeError, ValueError):
            imp = {}
        if imp:
            fig, ax = figure(figsize=(8, 0.5 * len(imp) + 1.5))
            ax.barh(list(imp)[::-1], list(imp.values())[::-1])
            ax.set_xlabel("importance (fANOVA)")
            ax.set_title(f"{run.spec.name}: parameter importances")
            save(fig, folder / "importances.png", dpi=110)
            files.append("importances.png")

    if n_obj == 2:
        fig, ax = figure(figsize=(6, 5))
        ax.scatter(vals[feas, 0], vals[feas, 1], s=12, label="feasible")
        ax.scatter(vals[~feas, 0], vals[~feas, 1], s=12, marker="x", color="tab:red", label="limit exceeded")
        front = [t for t in run.study.best_trials if is_feasible(t)]
        if front:
            f = np.array(sorted(t.values for t in front))
            ax.plot(f[:, 0], f[:, 1], "k-", lw=1, label="Pareto front")
        ax.set_xlabel(run.spec.objectives[0].metric)
        ax.set_ylabel(run.spec.objectives[1].metric)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        save(fig, folder / "pareto.png", dpi=110)
        files.append("pareto.png")
    return files


def _markdown(run: TuneRun, s: dict) -> str:
    spec = run.spec
    lines = [
        f"# Tuning: {spec.name}",
        "",
        f"Study file `{spec.path}`; sampler `{spec.sampler}`; {s['trials_finished']} trials finished "
        f"({s['trials_feasible']} feasible, {s['trials_failed']} failed), "
        f"{s['trials_run_now']} of them in this call "
        f"({s['elapsed_s']:.1f} s).",
        "",
        "Objective" + ("s" if len(spec.objectives) > 1 else "") + " (minimised, aggregated by "
        f"{spec.aggregate} over {s['training_inputs']} training input(s)):",
        "",
    ]
    for o in s["objectives"]:
        lines.append(f"- `{o['metric']}` — {o['definition']}; weights "
                     + ", ".join(f"{a} {w:g}" for a, w in o["weights"].items()))
    tolerances = "".join(f", {k} = {v:g}" for k, v in spec.tolerances.items())
    lines += ["", "Every limit of every axis is a constraint "
              "(position: how far beyond the range, rates: peak / "
              "limit − 1; ≤ 0 is inside), over the run, the phases before and after it and all inputs"
              + (f", and so is every tolerance on the motion made versus commanded ({tolerances[2:]})"
                 if tolerances else "") + "; only trials that respect all of them can be best.", ""]
    if s["best"] is None:
        c = s.get("closest_to_feasible")
        lines += ["**No feasible trial: every trial exceeded at least one limit.**", ""]
        if c:
            lines.append(f"Closest: trial {c['trial']}, which exceeds `{c['limit']}` "
                         f"by {c['exceeded_by_pct']:.1f} %.")
        lines.append("")
    else:
        best, base = s["best"], s["baseline"]
        lines += ["## Result", "", "| | baseline (study file) | tuned |", "|---|---|---|"]
        lines.append(f"| trial | {base['trial'] if base else '—'} | {best['trial']} |")
        for k, o in enumerate(spec.objectives):
            b = f"{base['objectives'][k]:.6g}" if base else "—"
            lines.append(f"| objective `{o.metric}` | {b} | {best['objectives'][k]:.6g} |")
        lines.append(f"| every limit respected | {'yes' if base and base['feasible'] else 'no'} | yes |")
        for p in spec.parameters:
            b = base["parameters"].get(p.name) if base else None
            lines.append(f"| `{p.name}`" + (f" (+{len(p.paths) - 1} tied)" if len(p.paths) > 1 else "") +
                         f" | {_fmt(b)} | {_fmt(best['parameters'][p.name])} |")
        if "improvement_pct" in s and s["improvement_pct"] is not None:
            lines += ["", f"The tuned set improves the objective by {s['improvement_pct']:.1f} % "
                      "over the baseline."]
        lines += ["", "Limit margins (100 × (1 − peak/limit)):", "", "| limit | baseline | tuned |",
                  "|---|---|---|"]
        for c, v in best["constraints"].items():
            b = f"{-100 * base['constraints'][c]:.1f} %" if base else "—"
            lines.append(f"| {c} | {b} | {-100 * v:.1f} % |")
        if "validation" in best:
            lines += ["", "## Held-out validation inputs", "", "| | baseline | tuned |", "|---|---|---|"]
            for k, o in enumerate(spec.objectives):
                b = f"{base['validation']['objectives'][k]:.6g}" if base and "validation" in base else "—"
                lines.append(f"| `{o.metric}` | {b} | {best['validation']['objectives'][k]:.6g} |")
            lines.append("| every limit respected | "
                         f"{'yes' if base and base.get('validation', {}).get('feasible') else 'no'} "
                         f"| {'yes' if best['validation']['feasible'] else '**no**'} |")
        ref = s.get("refinement")
        if ref:
            lines += ["", "## Gradient refinement (IPOPT on the CasADi model)", "",
                      f"From trial {ref['start_trial']} (objective {ref['start_objective']:.6g}) over "
                      + ", ".join(f"`{v}`" for v in ref["variables"])
                      + f": IPOPT {ref['ipopt_status']} after {ref['iterations']} iterations; "
                      f"model objective {ref['model_objective_before']:.6g} → "
                      f"{ref['model_objective_after']:.6g}. Re-run through the simulation "
                      f"as trial {ref['refined_trial']}: objective {_fmt(ref['refined_objective'])}, "
                      f"{'every limit held' if ref['refined_feasible'] else 'a limit exceeded'}; "
                      + ("accepted as the best." if ref["accepted"] else "not better, the best trial stays.")]
        lines += ["", "`tuned.toml` is the complete study with the tuned parameters; "
                  "`workbench run` accepts it as is."]
    lines += ["", *[f"![{Path(p).stem}]({p})\n" for p in s.get("plots", [])], "Every trial: `trials.csv`."]
    return "\n".join(lines) + "\n"


def _fmt(v) -> str:
    if v is None:
        return "—"
    return f"{v:.5g}" if isinstance(v, float) else str(v)
