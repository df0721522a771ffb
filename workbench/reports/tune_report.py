"""Outputs of a tuning: trials.csv, tuned.toml, summary.json, report.md and plots."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import shutil
from pathlib import Path

import numpy as np
import optuna
import tomli_w

from workbench.reports.output import private_folder
from workbench.reports.plots import figure, save
from workbench.stopping import interruptible
from workbench.tuning import ledger
from workbench.tuning.evaluate import PERTURBATION, TILT_RATE, TrialOutcome, evaluate, headroom, is_axis_limit
from workbench.tuning.ledger import census
from workbench.tuning.runner import ROBUSTNESS_DRAWS, TuneRun, is_feasible, validate
from workbench.tuning.space import METRICS

__all__ = ["ON_LIMIT_PCT", "conclusions", "write_tuning"]

ON_LIMIT_PCT = 2.0
"""A best trial with less headroom than this on a constraint [%] sits on that limit (conclusions)."""


def write_tuning(run: TuneRun, out_dir: Path, refinement=None) -> dict:
    """Write every output file into ``out_dir`` (each replaced whole); return the summary."""
    tmp = private_folder(out_dir, ".tune.tmp-")
    try:
        # a signal while writing stops it before any file is replaced, even where its exception
        # is swallowed (a weakref callback prints and drops it)
        with interruptible():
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
    cnames = sorted(next((t.constraints for t in trials if t.constraints), {}))
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["number", "state", "baseline", "feasible"]
                   + [f"objective_{k}" for k in range(len(spec.objectives))]
                   + names + [f"constraint_{c}" for c in cnames] + ["duration_s"])
        for t in trials:
            if ledger.SURPLUS in t.user_attrs:
                continue   # pruned before it sampled anything: not a trial of the search
            values = list(t.values) if t.values else [""] * len(spec.objectives)
            cons = t.constraints
            dur = t.duration.total_seconds() if t.duration else ""
            w.writerow([t.number, t.state.name, bool(t.user_attrs.get("baseline")),
                        is_feasible(t) if t.values else ""]
                       + values + [t.params.get(n, "") for n in names] + [cons.get(c, "") for c in cnames]
                       + [dur])


def _sorted(constraints: dict) -> dict:
    """The constraints by name: the order a storage returns them in is its own (PostgreSQL's row
    order varies), and every machine must write the same files."""
    return dict(sorted(constraints.items()))


def _headroom_pct(constraints: dict, margin: float) -> dict:
    return {c: _finite(100 * headroom(c, v, margin)) for c, v in constraints.items()}


def _tilt_dict(spec, params, outcome: TrialOutcome) -> dict:
    """Peak tilt-coordination rates of ``outcome`` next to the canal thresholds of the study's
    perception model (roll: x, pitch: y)."""
    threshold = spec.study_with(params).perception.threshold_angular_velocity_radps
    return {"peak_radps": {k: _finite(v) for k, v in outcome.peak_tilt_rate_radps.items()},
            "canal_threshold_radps": {"roll": threshold.x, "pitch": threshold.y}}


def _outcome_dict(trial, spec, validation) -> dict:
    """One trial in summary.json. Its training inputs are run again for the tilt rates and the
    [optimize] objective against the optimum (the trial records only its objectives and
    constraints)."""
    d = {
        "trial": trial.number,
        "objectives": list(trial.values),
        "feasible": is_feasible(trial),
        "parameters": trial.params,
        "constraints": _sorted(trial.constraints),
        "headroom_pct": _headroom_pct(_sorted(trial.constraints), spec.margin),
        "per_input_objectives": trial.user_attrs.get("per_input", []),
    }
    outcome = evaluate(spec, trial.params, against_optimum=True)
    d["tilt_rate"] = _tilt_dict(spec, trial.params, outcome)
    d["objective_vs_optimum"] = list(outcome.optimum)
    if validation is not None:
        d["validation"] = {"objectives": list(validation.objectives), "feasible": validation.feasible,
                           "constraints": _sorted(validation.constraints),
                           "headroom_pct": _headroom_pct(_sorted(validation.constraints), spec.margin),
                           "per_input_objectives": [list(x) for x in validation.per_input],
                           "tilt_rate": _tilt_dict(spec, trial.params, validation)}
    return d


def _summary(run: TuneRun, trials) -> dict:
    spec = run.spec
    complete = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    feasible = [t for t in complete if is_feasible(t)]
    counted = census(trials).counted
    summary = {
        "study": spec.name,
        "study_file": str(spec.path),
        "sampler": spec.sampler,
        "objectives": [{"metric": o.metric, "definition": METRICS[o.metric], "weights": o.weights}
                       for o in spec.objectives],
        "aggregate": spec.aggregate,
        "margin": spec.margin,
        "max_tilt_rate_radps": spec.max_tilt_rate_radps,
        "training_inputs": len(spec.training_inputs),
        "validation_inputs": len(spec.validation_inputs),
        "trials_finished": len(counted),
        "trials_complete": len(complete),
        "trials_failed": len([t for t in counted if t.state == optuna.trial.TrialState.FAIL]),
        "trials_feasible": len(feasible),
        "trial_time_s": sum(t.duration.total_seconds() for t in counted if t.duration),
        "baseline": (_outcome_dict(run.baseline, spec, validate(spec, run.baseline))
                     if run.baseline and run.baseline.values else None),
        "best": _outcome_dict(run.best, spec, validate(spec, run.best)) if run.best else None,
        "robustness": {"perturbed_copies": ROBUSTNESS_DRAWS, "relative_noise": PERTURBATION,
                       "passed_over": list(run.not_robust)},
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
    summary["conclusions"] = conclusions(summary)
    return summary


def _pct(x: float) -> str:
    return f"{x:.1f} %" if abs(x) >= 0.1 or x == 0 else f"{x:.2g} %"


def _worst(constraints: dict, margin: float) -> tuple[str, str]:
    """(name, phrase) of the constraint most beyond: 'exceeds `A1.velocity` by 3.1 %', or for an
    axis limit inside its limit but not its design margin, 'keeps only 2.0 % off `A1.velocity`
    (the design margin is 5 %)'."""
    name = max(constraints, key=constraints.get)
    left = 100 * headroom(name, constraints[name], margin)
    if left < 0 or not is_axis_limit(name):
        return name, f"exceeds `{name}` by {_pct(-left)}"
    return name, f"keeps only {_pct(left)} off `{name}` (the design margin is {_pct(100 * margin)})"


def conclusions(s: dict) -> list[str]:
    """Plain sentences, each with its numbers, on what a tuning's summary (``_summary``) shows:
    (a) the best worse than the baseline on a held-out validation input (an objective higher, or a
    limit exceeded where the baseline held every one); (b) the best sitting on a limit (less than
    ``ON_LIMIT_PCT`` of headroom); (c) the best's tilt coordination faster than the canal
    threshold; (d) no feasible trial, and the one closest to feasible."""
    out = []
    margin = s.get("margin") or 0.0
    best, base = s.get("best"), s.get("baseline")
    metrics = [o["metric"] for o in s.get("objectives", [])]
    if best is None:
        c = s.get("closest_to_feasible")
        text = f"No trial respected every constraint: all {s.get('trials_complete', 0)} complete trials " \
               "exceeded at least one"
        if c:
            text += (f"; the closest to feasible, trial {c['trial']}, exceeds `{c['limit']}` by "
                     f"{_pct(c['exceeded_by_pct'])}")
            if margin and is_axis_limit(c["limit"]):
                text += f" (counted from the limit less the {_pct(100 * margin)} design margin)"
        out.append(text + ".")
        return out

    robust = s.get("robustness") or {}
    if robust.get("passed_over"):
        skipped = robust["passed_over"]
        out.append(f"{len(skipped)} better feasible trial{'s' if len(skipped) > 1 else ''} (trial "
                   f"{', '.join(str(n) for n in skipped)}) {'were' if len(skipped) > 1 else 'was'} passed "
                   f"over: infeasible on a copy of the inputs perturbed by {robust['relative_noise']:g} "
                   "relative noise, so their feasibility hangs on round-off.")

    val, bval = best.get("validation"), (base or {}).get("validation")
    if val is not None and bval is not None:
        tuned_in, base_in = val.get("per_input_objectives"), bval.get("per_input_objectives")
        if not tuned_in or not base_in or len(tuned_in) != len(base_in):
            tuned_in, base_in = [val["objectives"]], [bval["objectives"]]
        for i, (t_obj, b_obj) in enumerate(zip(tuned_in, base_in)):
            for k, (t, b) in enumerate(zip(t_obj, b_obj)):
                if t > b:
                    where = (f"held-out validation input {i + 1}" if len(tuned_in) > 1
                             else "the held-out validation input" + ("s" if s.get("validation_inputs", 1) > 1
                                                                     else ""))
                    rel = f" ({100 * (t - b) / abs(b):+.1f} %)" if b else ""
                    out.append(f"On {where} the tuned set is worse than the baseline: "
                               f"`{metrics[k] if k < len(metrics) else k}` {t:.4g} against {b:.4g}{rel}.")
    if val is not None and not val["feasible"]:
        _, phrase = _worst(val["constraints"], margin)
        if bval is not None and bval["feasible"]:
            left = min(((k, v) for k, v in bval.get("headroom_pct", {}).items() if v is not None),
                       key=lambda kv: kv[1], default=None)
            keeps = f" (its tightest, `{left[0]}`, keeps {_pct(left[1])})" if left else ""
            out.append(f"On the held-out validation input(s) the tuned set {phrase}, while the baseline "
                       f"respects every constraint{keeps}: the tuned set is worse there.")
        else:
            extra = ""
            if bval is not None:
                extra = f"; so does the baseline, which {_worst(bval['constraints'], margin)[1]}"
            out.append(f"On the held-out validation input(s) the tuned set {phrase}{extra}.")

    room = {k: v for k, v in best.get("headroom_pct", {}).items() if v is not None}
    tight = sorted((v, k) for k, v in room.items() if v < ON_LIMIT_PCT)
    if tight:
        v, name = tight[0]
        others = ", ".join(f"`{k}` {_pct(x)}" for x, k in tight[1:])
        text = (f"The tuned set sits on a limit: its tightest constraint, `{name}`, is within {_pct(v)} "
                f"of its limit (less than {ON_LIMIT_PCT:g} %)" + (f"; also below {ON_LIMIT_PCT:g} %: {others}"
                                                                   if others else ""))
        advice = []
        if any(is_axis_limit(k) for _, k in tight):
            advice.append("set `[tune] margin = 0.05` to keep 5 % off every axis limit" if not margin
                          else f"raise `[tune] margin` (now {margin:g}) to keep more off every axis limit")
        if any(k == TILT_RATE for _, k in tight):
            advice.append("the tilt rate is at its bound `max_tilt_rate_radps` = "
                          f"{s['max_tilt_rate_radps']:g} rad/s")
        if any(not is_axis_limit(k) and k != TILT_RATE for _, k in tight):
            advice.append("`[tune] margin` keeps nothing off a tolerance: lower it in [tolerances] for "
                          "headroom")
        out.append(text + "; " + "; ".join(advice) + ".")

    tilt = best.get("tilt_rate")
    if tilt:
        peak, th = tilt["peak_radps"], tilt["canal_threshold_radps"]
        above = [k for k in ("roll", "pitch") if k in peak and (peak[k] is None or peak[k] > th[k])]
        if above:
            parts = " and ".join(
                f"{k} {peak[k]:.3g} rad/s ({peak[k] / th[k]:.1f} × its {th[k]:.3g} rad/s canal threshold)"
                if peak[k] is not None else f"{k} not finite" for k in above)
            bpeak = ((base or {}).get("tilt_rate") or {}).get("peak_radps", {})
            btext = ("; the baseline's peaks are " + ", ".join(
                f"{k} {bpeak[k]:.3g} rad/s" for k in ("roll", "pitch") if bpeak.get(k) is not None)
                if any(bpeak.get(k) is not None for k in ("roll", "pitch")) else "")
            bound = min(th["roll"], th["pitch"])
            limit = s.get("max_tilt_rate_radps")
            advice = (f"set `[tune] max_tilt_rate_radps = {bound:.3g}` to keep it below the threshold"
                      if limit is None else
                      f"lower `[tune] max_tilt_rate_radps` (now {limit:g}) to {bound:.3g} to keep it below "
                      "the threshold")
            out.append(f"The tuned set's tilt coordination rotates the rider faster than the canals' "
                       f"threshold, so the tilt is felt as rotation: peak {parts}{btext}; {advice}.")
    return out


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
    styles = ((run.baseline, {"marker": "*", "s": 140, "label": "baseline"}),
              (run.best, {"marker": "o", "s": 80, "label": "tuned (best)"}))
    marked = [(trial, style) for trial, style in styles if trial is not None and trial.values is not None]

    def mark(ax, x_of, y_of):
        for trial, style in marked:
            ax.scatter([x_of(trial)], [y_of(trial)], facecolors="none", edgecolors="k", zorder=3, **style)

    fig, ax = figure(figsize=(8, 4.5))
    ax.scatter(num[feas], vals[feas, 0], s=14, label="feasible")
    ax.scatter(num[~feas], vals[~feas, 0], s=14, marker="x", color="tab:red", label="limit exceeded")
    if n_obj == 1 and feas.any():
        best_so_far = np.minimum.accumulate(np.where(feas, vals[:, 0], np.inf))
        ax.step(num, best_so_far, where="post", color="k", lw=1, label="best feasible so far")
    mark(ax, lambda t: t.number, lambda t: t.values[0])
    ax.set_xlabel("trial")
    ax.set_ylabel(run.spec.objectives[0].metric)
    ax.set_title(f"{run.spec.name}: optimisation history")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save(fig, folder / "history.png", dpi=110)

    cnames = sorted(complete[0].constraints)
    if cnames:
        cols = 3
        rows = math.ceil(len(cnames) / cols)
        fig, axes = figure(rows, cols, figsize=(11, 2.8 * rows), squeeze=False)
        for k, c in enumerate(cnames):
            ax = axes[k // cols, k % cols]
            margin = np.array([100 * headroom(c, t.constraints[c], run.spec.margin) for t in complete])
            ax.scatter(margin, vals[:, 0], s=8, c=np.where(feas, "tab:blue", "tab:red"))
            mark(ax, lambda t, c=c: 100 * headroom(c, t.constraints[c], run.spec.margin),
                 lambda t: t.values[0])
            ax.axvline(0, color="k", lw=0.8)
            finite = margin[np.isfinite(margin)]
            if finite.size:   # the region near zero, where the limits bind, stays in view
                ax.set_xlim(max(finite.min(), -25.0) - 2.0, min(max(finite.max(), 10.0), 100.0) + 2.0)
            if k % cols == 0:
                ax.set_ylabel(run.spec.objectives[0].metric, fontsize=8)
            if run.spec.margin and is_axis_limit(c):
                ax.axvline(100 * run.spec.margin, color="k", lw=0.8, ls="--")  # the design margin
            ax.set_title(f"{c} margin [%]", fontsize=9)
            ax.grid(alpha=0.3)
        for k in range(len(cnames), rows * cols):
            axes[k // cols, k % cols].axis("off")
        fig.suptitle(f"{run.spec.name}: objective versus limit margins (red: infeasible; star: baseline, "
                     "circle: tuned" + ("; dashed: design margin)" if run.spec.margin else ")"))
        save(fig, folder / "margins.png", dpi=100)

    varied = [p.name for p in run.spec.parameters if len({t.params.get(p.name) for t in complete}) > 1]
    if len(complete) >= 4 and varied and n_obj == 1:
        try:
            imp = optuna.importance.get_param_importances(run.study, params=varied)  # PED-ANOVA: no RNG
        except (RuntimeError, ValueError):
            imp = {}
        if imp:
            fig, ax = figure(figsize=(8, 0.5 * len(imp) + 1.5))
            ax.barh(list(imp)[::-1], list(imp.values())[::-1])
            ax.set_xlabel("importance (PED-ANOVA)")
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
        mark(ax, lambda t: t.values[0], lambda t: t.values[1])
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
        f"{s['trial_time_s']:.1f} s of trial time.",
        "",
        "Objective" + ("s" if len(spec.objectives) > 1 else "") + " (minimised, aggregated by "
        f"{spec.aggregate} over {s['training_inputs']} training input(s)):",
        "",
    ]
    for o in s["objectives"]:
        lines.append(f"- `{o['metric']}` — {o['definition']}; weights "
                     + ", ".join(f"{a} {w:g}" for a, w in o["weights"].items()))
    tolerances = "".join(f", {k} = {v:g}" for k, v in spec.tolerances.items())
    margin = (f" with a design margin of {_pct(100 * spec.margin)} (`[tune] margin = {spec.margin:g}`: "
              f"peaks at most {100 * (1 - spec.margin):g} % of every limit, positions "
              f"{_pct(100 * spec.margin)} of the half range inside either end)" if spec.margin else "")
    tilt = (f", and so is the tilt coordination's peak roll and pitch rate, at most "
            f"`max_tilt_rate_radps` = {spec.max_tilt_rate_radps:g} rad/s (`{TILT_RATE}`)"
            if spec.max_tilt_rate_radps is not None else "")
    lines += ["", "Every limit of every axis is a constraint "
              "(position: how far beyond the range, rates: peak / "
              "limit − 1; ≤ 0 is inside)" + margin + ", over the run, the phases before and after it and "
              "all inputs"
              + (f", and so is every tolerance on the motion made versus commanded ({tolerances[2:]})"
                 if tolerances else "") + tilt + "; only trials that respect all of them can be best, and "
              f"only one that also respects them on {ROBUSTNESS_DRAWS} copies of its inputs perturbed by "
              f"{PERTURBATION:g} relative noise (round-off sized).", ""]
    for label in ("baseline", "best"):
        shown = []
        for k, o in enumerate((s.get(label) or {}).get("objective_vs_optimum", [])):
            ratio = o["objective_vs_optimum"]
            shown.append(f"input {k + 1}: {o['objective']:.4g}"
                         + ("" if ratio is None else f" ({ratio:.3f} × the optimum, {o['optimum']:.4g})"))
        if shown:
            lines.append(f"[optimize] objective of the {label} trial (`workbench optimize` gives the "
                         "optimum): " + "; ".join(shown) + ".")
    lines += ["", "## Conclusions", ""]
    lines += [f"- {c}" for c in s["conclusions"]] or [
        f"Nothing to flag: no held-out input on which the tuned set is worse, at least {ON_LIMIT_PCT:g} % "
        "headroom on every constraint, tilt rates below the canal thresholds."]
    lines.append("")
    if s["best"] is None:
        c = s.get("closest_to_feasible")
        lines += ["**No feasible trial: every trial exceeded at least one limit.**", ""]
        if c:
            lines.append(f"Closest: trial {c['trial']}, which exceeds `{c['limit']}` "
                         f"by {c['exceeded_by_pct']:.1f} %"
                         + (" (of the limit less the design margin)."
                            if spec.margin and is_axis_limit(c["limit"]) else "."))
        lines.append("")
        if s["baseline"]:
            lines += _tilt_table(s["baseline"], None)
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
            gain = s["improvement_pct"]
            lines += ["", f"The tuned set improves the objective by {gain:.1f} % over the baseline."
                      if gain >= 0 else
                      f"The tuned set's objective is {-gain:.1f} % higher than the baseline's"
                      + (", which exceeds a limit." if base and not base["feasible"] else ".")]
        lines += ["", "Limit margins (100 × (1 − peak/limit))"
                  + (f"; the search required at least {_pct(100 * spec.margin)} on every axis limit"
                     if spec.margin else "") + ":", "", "| limit | baseline | tuned |", "|---|---|---|"]
        for c, v in best["headroom_pct"].items():
            b = _pct_cell(base["headroom_pct"].get(c)) if base else "—"
            lines.append(f"| {c} | {b} | {_pct_cell(v)} |")
        lines += ["", *_tilt_table(base, best)]
        if "validation" in best:
            bv = base.get("validation") if base else None
            lines += ["", "## Held-out validation inputs", "", "| | baseline | tuned |", "|---|---|---|"]
            for k, o in enumerate(spec.objectives):
                b = f"{bv['objectives'][k]:.6g}" if bv else "—"
                lines.append(f"| `{o.metric}` | {b} | {best['validation']['objectives'][k]:.6g} |")
            lines.append("| every limit respected | "
                         f"{'yes' if bv and bv.get('feasible') else 'no'} "
                         f"| {'yes' if best['validation']['feasible'] else '**no**'} |")
            for axis in ("roll", "pitch"):
                lines.append(f"| peak tilt rate, {axis} [rad/s] | {_tilt_cell(bv, axis)} | "
                             f"{_tilt_cell(best['validation'], axis)} |")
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


def _pct_cell(v) -> str:
    return "—" if v is None else f"{v:.1f} %"


def _tilt_cell(outcome, axis: str) -> str:
    peak = (outcome or {}).get("tilt_rate", {}).get("peak_radps", {}).get(axis) if outcome else None
    return "—" if peak is None else f"{peak:.3g}"


def _tilt_table(base, best) -> list[str]:
    """Peak tilt-coordination rates of the baseline (and the best) next to the canal thresholds."""
    ref = best or base
    th = ref["tilt_rate"]["canal_threshold_radps"]
    cols = "| | baseline | tuned | canal threshold |" if best else "| | baseline | canal threshold |"
    lines = ["Peak tilt-coordination rate over the training inputs (the tilt is felt as rotation above the "
             "canal threshold of the study's perception model):", "", cols,
             "|---|---|---|---|" if best else "|---|---|---|"]
    for axis in ("roll", "pitch"):
        row = f"| {axis} [rad/s] | {_tilt_cell(base, axis)} |"
        if best:
            row += f" {_tilt_cell(best, axis)} |"
        lines.append(row + f" {th[axis]:.3g} ({math.degrees(th[axis]):.1f} deg/s) |")
    return lines


def _fmt(v) -> str:
    if v is None:
        return "—"
    return f"{v:.5g}" if isinstance(v, float) else str(v)
