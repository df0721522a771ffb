"""The files of one run, for every platform: report.json, report.md, timeseries.csv and the plots."""

from __future__ import annotations

import contextlib
import json
import math
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from workbench import __version__, budget
from workbench.blocks import PerceptionSummary, RunSummary, goes_in_blocks, run_in_blocks
from workbench.chain import RunResult, run_study
from workbench.config import to_table
from workbench.evaluation.fidelity import ROTATION_DOF, UNITS
from workbench.evaluation.perception import PerceptionModel, PerceptionResult
from workbench.optimal.objective import OBJECTIVE_DEFINITION, against_optimum, objective_terms
from workbench.platforms.base import DOFS
from workbench.reports.columns import (
    append_columns,
    axis_names,
    cue_names,
    pose_names,
    write_columns,
    write_header,
)
from workbench.reports.output import atomic_directory
from workbench.reports.plots import Series, ThinnedSeries, plot_names, write_plots
from workbench.sources.motion import MotionSignal
from workbench.stopping import check_stop
from workbench.study import Study

__all__ = ["DOFS", "axes_table", "block_columns", "cue_columns", "perception_markdown", "perception_report",
           "report_dict", "run_and_write", "timeseries_columns", "write_run"]

FIDELITY_DEFINITION = (
    "RMS of (felt - desired), Pearson correlation and delay by cross-correlation (positive: felt lags), "
    "per axis, and in fidelity the change ratio (chatter: the RMS of the felt cue's change from sample to "
    "sample over the desired's); desired = the cues the cueing algorithm means the rider to feel "
    "(classical washout: the vehicle cues after scaling and limiting; cylindrical washout: the cues of its "
    "desired head motion; MPC and the optimum: the unscaled vehicle cues; a washout planned ahead, "
    "[optimize] reference = \"cueing\": the washout's), felt = specific force and angular velocity at the "
    "rider's reference point (rider frame) on the motion the platform makes; vehicle_fidelity: the same "
    "against the unscaled vehicle cues; commanded_fidelity: against the cues of the commanded motion on "
    "ideal axes (where a tracker stands between)")


def write_run(result: RunResult, out_dir: str | Path, force: bool = False, plots: bool = True,
              kind: str = "run", extra: dict | None = None, markdown_extra: tuple[str, ...] = ()) -> Path:
    """Write every output file of ``result`` into ``out_dir`` (replaced whole, atomically, only if
    workbench wrote it as a ``kind`` output, or ``force``: ``reports.output``); ``plots=False``
    leaves the PNG files out (most of a short run's time). ``extra``: further JSON files by name
    (``optimize``'s solver.json); ``markdown_extra``: lines for report.md after the verdict."""
    out_dir = Path(out_dir)
    with atomic_directory(out_dir, kind, result.study.name, force) as tmp:
        _write_files(tmp, result, plots, extra, markdown_extra)
    return out_dir


def _write_files(folder: Path, result: RunResult, plots: bool, extra: dict | None = None,
                 markdown_extra: tuple[str, ...] = ()) -> None:
    columns = timeseries_columns(result)   # computes the perception here, before the report's thread
    series = Series(result.t_s, {**columns, **{f"deviation {name}": d.series
                                               for name, d in result.realisation.deviations.items()}})
    # the report and plots made while the series are written (matplotlib in this one other thread
    # only): a long run's CSV waits on the disk, 2.6 GB for an hour at 1 kHz
    with ThreadPoolExecutor(1) as pool:
        drawn = pool.submit(_write_report, folder, result, series if plots else None, extra, markdown_extra)
        write_columns(folder / "timeseries.csv", columns)
        drawn.result()


def run_and_write(study: Study, out_dir: str | Path, force: bool = False, plots: bool = True,
                  signal: MotionSignal | None = None, progress=None):
    """`workbench run`: ``study`` on ``signal`` (default: its input), its files written into
    ``out_dir`` (as ``write_run``); a run longer than a block goes in blocks where its chain
    does (``blocks.run_in_blocks``), its timeseries.csv written as the blocks come, and
    ``progress(samples done, samples, what)`` told after each. Returns the ``chain.RunResult``
    or ``blocks.RunSummary``."""
    out_dir = Path(out_dir)
    with atomic_directory(out_dir, "run", study.name, force) as tmp:
        if signal is None:
            with budget.in_blocks() if goes_in_blocks(study) else contextlib.nullcontext():
                signal = study.load_signal()
        writer = _BlockFiles(tmp / "timeseries.csv", plots, progress)
        with writer:
            result = run_in_blocks(study, signal, writer.add)
        if result is None:
            result = run_study(study, signal)
            _write_files(tmp, result, plots)
        else:
            _write_report(tmp, result, writer.series, None, ())
        check_stop()   # a stop signal swallowed on the way (inside CasADi): no output swapped in
    return result


class _BlockFiles:
    """A run's timeseries.csv written and its plots' series kept as its blocks come."""

    def __init__(self, path: Path, plots: bool, progress=None):
        self.path, self.plots, self.progress, self.series, self._file = path, plots, progress, None, None

    def add(self, block) -> None:
        columns = block_columns(block)
        if self._file is None:
            self._file, self._names = open(self.path, "wb"), list(columns)
            write_header(self._file, columns)
            if self.plots:
                self.series = ThinnedSeries(block.n_run)
        if list(columns) != self._names:
            raise RuntimeError(f"block at sample {block.i0}: columns other than the first block's")
        append_columns(self._file, columns)
        if self.series is not None:
            self.series.add(block.i0, columns)
        if self.progress is not None:
            self.progress(block.i0 + len(block.signal.t_s), block.n_run, "samples run and written")

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        if self._file is not None:
            self._file.close()


def _write_report(folder: Path, result, series, extra: dict | None, markdown_extra: tuple[str, ...]) -> None:
    """report.json, report.md, ``extra``'s files and, with ``series``, the plots, into ``folder``."""
    report = report_dict(result, series is not None)
    (folder / "report.json").write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")
    (folder / "report.md").write_text(_markdown(result, report, markdown_extra))
    for name, content in (extra or {}).items():
        (folder / name).write_text(json.dumps(content, indent=2, allow_nan=False) + "\n")
    if series is not None:
        write_plots(result, series, folder)


def cue_columns(tag: str, cues: np.ndarray) -> dict[str, np.ndarray]:
    """(N, 6) cues as columns f{x,y,z}_{tag}_mps2 and w{x,y,z}_{tag}_radps (``cue_names``)."""
    return {name: cues[:, j] for j, name in enumerate(cue_names(tag))}


def _pose_columns(tag: str, pose) -> dict[str, np.ndarray]:
    values = [*pose.position_m.T, *pose.euler_rad.T]
    return dict(zip(pose_names(tag), values, strict=True))


def _axis_columns(platform, tag: str, motion) -> dict[str, np.ndarray]:
    cols = {}
    for j, axis in enumerate(platform.axes):
        rates = (motion.position, motion.velocity, motion.acceleration)
        for name, values in zip(axis_names(axis, tag), rates, strict=True):
            cols[name] = values[:, j]
    return cols


def timeseries_columns(result: RunResult) -> dict[str, np.ndarray]:
    """Every column of timeseries.csv, in order, units in the names."""
    return _columns(result.signal, result.platform, result.cueing, result.realisation,
                    result.perception.vehicle, result.perception.simulator)


def block_columns(block) -> dict[str, np.ndarray]:
    """``timeseries_columns`` of a ``blocks.Block``'s samples."""
    return _columns(block.signal, block.platform, block.cueing, block.realisation, block.perceived_vehicle,
                    block.perceived_simulator)


def _columns(signal, platform, cueing, real, perceived_vehicle, perceived_simulator) -> dict[str, np.ndarray]:
    cols = dict(signal.as_columns())
    cols.update(cue_columns("des", cueing.desired_cues))
    cols.update(cueing.columns)
    cols.update(_pose_columns("cmd", real.commanded_pose))
    cols.update(_pose_columns("", real.pose))
    displacement = real.pose.position_m - platform.neutral_position_m
    cols.update({f"{d}_m": displacement[:, j] for j, d in enumerate(("surge", "sway", "heave"))})
    cols.update(_axis_columns(platform, "", real.motion))
    if real.reference is not None:
        cols.update(_axis_columns(platform, "ref", real.reference))
    if real.commanded_cues is not None:
        cols.update(cue_columns("cmd", real.commanded_cues))
    cols.update(cue_columns("sim", real.felt_cues))
    cols.update(cue_columns("veh_perceived", perceived_vehicle))
    cols.update(cue_columns("sim_perceived", perceived_simulator))
    return cols


def _checks(check) -> list[dict]:
    return [a.as_dict() for a in check.axes]


def report_dict(result: RunResult | RunSummary, plots: bool = True) -> dict:
    """The content of report.json of ``result`` (a ``chain.RunResult`` or a ``blocks.RunSummary``;
    ``plots``: whether the PNG files are written beside it)."""
    study, platform, figures = result.study, result.platform, result.figures
    t = result.signal.t_s
    return {
        "workbench_version": __version__,
        "study": study.name,
        "study_file": str(study.path),
        "description": study.description,
        "platform": study.platform.as_table(),
        "cueing": study.cueing.algorithm,
        "code_path": result.code_path,
        "pass": result.passed,
        "limits_pass": result.limits_passed,
        "tolerances_pass": result.tolerances_passed,
        "tolerances": {c.name: {"unit": c.unit, "peak": c.peak, "tolerance": c.tolerance, "pass": c.passed,
                                "first_exceeded_s": c.first_exceeded_s} for c in result.tolerances},
        "limit_check": f"every sample, period {result.limits.period_s:g} s",
        "samples": int(t.size),
        "duration_s": float(t[-1] - t[0]),
        "period_s": result.limits.period_s,
        "axis_kind": platform.axis_kind,
        "realised_dofs": list(platform.realised_dofs),
        "axes": _checks(result.limits),
        "phases": {name: {"duration_s": figures.phase_durations_s[name], "pass": check.passed,
                          "axes": _checks(check)}
                   for name, check in result.phase_limits.items()},
        "reference": None if result.reference_limits is None else {
            "pass": result.reference_limits.passed, "axes": _checks(result.reference_limits)},
        "braking_share": figures.braking_share,
        "deviations": figures.deviations,
        "pose": {"neutral_position_m": platform.neutral_position_m.tolist(), **figures.pose_ranges},
        "notes": list(result.notes),
        "diagnostics": result.diagnostics,
        "fidelity": {f.axis: {**f.as_dict(), "change_ratio": f.change_ratio} for f in result.fidelity},
        "vehicle_fidelity": {f.axis: f.as_dict() for f in result.vehicle_fidelity},
        "commanded_fidelity": None if result.commanded_fidelity is None else {
            f.axis: f.as_dict() for f in result.commanded_fidelity},
        "fidelity_definition": FIDELITY_DEFINITION,
        "perception": perception_report(result.perception, study.perception),
        "objective": objective_report(result),
        "parameters": {
            "cueing": {"algorithm": study.cueing.algorithm, **to_table(result.cueing_params)},
            "perception": to_table(study.perception),
        },
        "plots": list(plot_names(result)) if plots else [],
    }


def objective_report(result: RunResult | RunSummary) -> dict:
    """The ``objective`` section: the value, each axis' term, the optimum on the same input where
    ``workbench optimize`` has computed it on this machine, and the ratio (>= 1 when feasible)."""
    spec = result.study.optimize
    known = against_optimum(result, spec)
    return {"value": known["objective"], "terms": objective_terms(result, spec),
            "definition": OBJECTIVE_DEFINITION, "weights": to_table(spec.weights),
            "optimum": known["optimum"], "objective_vs_optimum": known["objective_vs_optimum"]}


def perception_report(perception: PerceptionResult | PerceptionSummary, model: PerceptionModel) -> dict:
    """The ``perception`` section of a report."""
    return {
        "axes": {m.axis: m.as_dict() for m in perception.metrics},
        "tilt_rate_above_threshold_share": perception.tilt_rate_above_threshold_share,
        "thresholds": dict(zip(("fx", "fy", "fz", "wx", "wy", "wz"), model.thresholds.tolist())),
        "definition": (
            "vehicle occupant's perceived cues (unscaled vehicle cues through the canal and otolith "
            "models) versus the rider's (cues felt on the simulator's motion through the same models); "
            "specific force as deviation from the rest cue"
        ),
    }


# -- report.md ------------------------------------------------------------------------------


def _fmt(x, digits=4) -> str:
    return "—" if x is None else f"{x:.{digits}g}"


def _shown(value, unit: str, digits=4) -> str:
    """A value in the unit shown to people: rad as degrees, m as it is."""
    if value is None:
        return "—"
    return _fmt(math.degrees(value) if unit.startswith("rad") else value, digits)


def _unit_shown(unit: str) -> str:
    return unit.replace("rad", "deg")


def _pct(value) -> str:
    return "—" if value is None else f"{value:.1f} %"


def axes_table(checks: list[dict], kind: str) -> list[str]:
    """Markdown rows of every axis against its limits (from the report's axis dicts)."""
    head = (f"| {kind} | range | reached | margin | peak vel. | limit | margin | peak acc. | limit "
            "| margin | peak jerk | limit | time beyond [s] | first violation [s] |")
    rows = [head, "|" + "---|" * 14]
    for a in checks:
        u, lim, peak, margin = a["unit"], a["limits"], a["peaks"], a["margin_pct"]
        us = _unit_shown(u)
        beyond = sum(v for v in a["violation_s"].values() if v is not None)
        cells = [a["name"], f"{_shown(lim['min_position'], u)} … {_shown(lim['max_position'], u)} {us}",
                 f"{_shown(a['lowest'], u)} … {_shown(a['highest'], u)}", _pct(margin["position"]),
                 _shown(peak["velocity"], u), f"{_shown(lim['velocity'], u)} {us}/s",
                 _pct(margin["velocity"]),
                 _shown(peak["acceleration"], u), f"{_shown(lim['acceleration'], u)} {us}/s²",
                 _pct(margin["acceleration"]), _shown(peak["jerk"], u), _shown(lim["jerk"], u),
                 f"{beyond:.2f}", _fmt(a["first_violation"])]
        rows.append("| " + " | ".join(cells) + " |")
    return rows


def _binding(checks: list[dict], kind: str) -> str:
    """The sentence naming the axis and limit closest to (or furthest beyond) its limit."""
    margin, name, limit = min((m, a["name"], k) for a in checks for k, m in a["margin_pct"].items()
                              if m is not None)
    where = "beyond its" if margin < 0 else "closest to its"
    return f"Binding: {kind} {name} is {where} {limit} limit (margin {margin:.1f} %)."


def _delay(x) -> str:
    return "undetermined" if x is None else _fmt(x, 3)


def _fidelity_table(fidelity, realised_dofs, chatter: bool = False) -> list[str]:
    """The fidelity table of report.md; ``chatter``: with each axis' change ratio."""
    rows = ["| axis | RMS error | correlation | delay [s] |" + (" change ratio |" if chatter else ""),
            "|---|---|---|---|" + ("---|" if chatter else "")]
    for f in fidelity:
        dof = ROTATION_DOF.get(f.axis)
        axis = f.axis if dof is None or dof in realised_dofs else f"{f.axis} (no {dof} on this platform)"
        rows.append(f"| {axis} | {f.rms_error:.4g} {UNITS[f.axis]} | {_fmt(f.correlation, 3)} "
                    f"| {_delay(f.delay_s)} |" + (f" {_fmt(f.change_ratio, 3)} |" if chatter else ""))
    return rows


def _markdown(result: RunResult | RunSummary, report: dict, extra: tuple[str, ...] = ()) -> str:
    study, kind = result.study, result.platform.axis_kind
    limits = (f"PASS — every {kind} stays inside every limit" if result.limits_passed
              else "FAIL — a limit is exceeded")
    verdict = "PASS" if result.passed else "FAIL"
    lines = [f"# {study.name}", "", study.description, "", f"**Result: {verdict}**", "",
             f"- Limits: {limits}"]
    for c in result.tolerances:
        u, us = c.unit, _unit_shown(c.unit)
        state = "PASS" if c.passed else f"FAIL from t = {c.first_exceeded_s:.2f} s"
        lines.append(f"- Motion as commanded: {c.name} peak {_shown(c.peak, u)} {us}, tolerance "
                     f"{_shown(c.tolerance, u)} {us} ([tolerances]): {state}")
    objective = report["objective"]
    ratio = objective["objective_vs_optimum"]
    lines.append(f"- Objective {objective['value']:.6g}" + ("" if ratio is None else
                 f", {ratio:.3f} × the optimum on this input ({objective['optimum']:.6g})")
                 + " (`report.json` → `objective`)")
    lines += [*extra]
    lines += [
        "",
        f"Study file `{study.path}`: `{report['cueing']}` cueing on `{report['platform']['type']}`; "
        f"{report['samples']} samples over {report['duration_s']:.2f} s; limits checked at "
        f"{report['limit_check']} (mean jerk over each period). Code path: "
        + "; ".join(f"{k}: {v}" for k, v in report["code_path"].items()) + ".",
        "", f"## {kind.capitalize()}s", "", *axes_table(report["axes"], kind), "",
        _binding(report["axes"], kind), "",
        "Margin = 1 − peak/limit (position: the closest range end, as a share of the half range; negative: "
        "violated). Neutral positions: "
        + ", ".join(f"{a['name']} {_shown(a['rest'], a['unit'])} {_unit_shown(a['unit'])}"
                    for a in report["axes"]) + ".",
    ]
    if report["phases"]:
        held = lambda ph: "inside every limit" if ph["pass"] else "LIMIT EXCEEDED"
        phases = [f"{name} {ph['duration_s']:.2f} s, {held(ph)}" for name, ph in report["phases"].items()]
        lines += ["", "Phases before and after the run (in PASS, excluded from the cue figures): "
                  + "; ".join(phases) + "."]
    if report["reference"] is not None:
        ok = report["reference"]["pass"]
        verdict = ("were inside every limit too." if ok
                   else "**exceeded a limit** (the tracker kept the machine inside):")
        lines += ["", f"The {kind}s' references (the wish of inverse kinematics) {verdict}",
                  *([] if ok else ["", *axes_table(report["reference"]["axes"], kind)])]
    if report["deviations"]:
        lines += ["", "## Motion made versus commanded", "", "| deviation | peak | RMS |", "|---|---|---|"]
        for name, d in report["deviations"].items():
            u, us = d["unit"], _unit_shown(d["unit"])
            lines.append(f"| {name} | {_shown(d['peak'], u)} {us} | {_shown(d['rms'], u)} {us} |")
    for name, figures in report["diagnostics"].items():
        shown = (f"{k.replace('_', ' ')} {_fmt(v) if isinstance(v, float) else v}"
                 for k, v in figures.items())
        lines += ["", f"{name.replace('_', ' ').capitalize()}: " + "; ".join(shown) + "."]
    if report["braking_share"] is not None:
        lines += ["", "Share of samples in which the safety filter braked: " + ", ".join(
            f"{k} {100 * v:.1f} %" for k, v in report["braking_share"].items()) + "."]
    lines += ["", "## Cue fidelity", "", report["fidelity_definition"] + ".", "",
              *_fidelity_table(result.fidelity, result.platform.realised_dofs, chatter=True)]
    if result.commanded_fidelity is not None:
        lines += ["", "Felt versus commanded (ideal axes):", "",
                  *_fidelity_table(result.commanded_fidelity, result.platform.realised_dofs)]
    lines += perception_markdown(report["perception"])
    pose = report["pose"]
    lines += ["", "## Pose", "", "| DOF | commanded | made |", "|---|---|---|"]
    for d in DOFS:
        unit = "rad" if d in DOFS[3:] else "m"
        cells = [f"{_shown(r[0], unit)} … {_shown(r[1], unit)} {_unit_shown(unit)}"
                 for r in (pose["commanded"][d], pose["made"][d])]
        lines.append(f"| {d} | {cells[0]} | {cells[1]} |")
    lines += ["", *report["notes"], "", *[f"![{Path(name).stem}]({name})\n" for name in report["plots"]],
              "Full parameters: `report.json` → `platform` and `parameters`.", ""]
    return "\n".join(lines)


def perception_markdown(perception: dict) -> list[str]:
    lines = ["", "## Perceived cues", "", perception["definition"] + ".", "",
             "| axis | RMS error | correlation | delay [s] | error above threshold | false cues "
             "| threshold |",
             "|---|---|---|---|---|---|---|"]
    for axis, m in perception["axes"].items():
        lines.append(
            f"| {axis} | {m['rms_error']:.4g} {m['unit']} | {_fmt(m['correlation'], 3)} "
            f"| {_delay(m['delay_s'])} "
            f"| {100 * m['error_above_threshold_share']:.1f} % | {100 * m['false_cue_share']:.1f} % "
            f"| {perception['thresholds'][axis]:.3g} {m['unit']} |"
        )
    share = perception["tilt_rate_above_threshold_share"]
    lines += ["", f"Tilt-coordination rate above the canal threshold: roll {100 * share['roll']:.1f} %, "
              f"pitch {100 * share['pitch']:.1f} % of the time."]
    return lines

