"""The files of one run: report.json, report.md, timeseries.csv and the plots."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from workbench import __version__
from workbench.config import to_table
from workbench.evaluation.fidelity import UNITS
from workbench.evaluation.perception import PerceptionModel, PerceptionResult
from workbench.pipeline import RunResult
from workbench.reports.output import atomic_directory, write_columns
from workbench.reports.plots import plot_files, write_plots

__all__ = ["cue_columns", "perception_markdown", "perception_report", "report_dict", "timeseries_columns", "write_run"]


def write_run(result: RunResult, out_dir: str | Path) -> Path:
    """Write every output file of ``result`` into ``out_dir`` (replaced whole, atomically)."""
    out_dir = Path(out_dir)
    with atomic_directory(out_dir) as tmp:
        report = report_dict(result)
        (tmp / "report.json").write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")
        (tmp / "report.md").write_text(_markdown(result, report))
        cols = timeseries_columns(result)
        write_columns(tmp / "timeseries.csv", cols)
        write_plots(result, tmp)
    return out_dir


def cue_columns(tag: str, cues: np.ndarray) -> dict[str, np.ndarray]:
    """(N, 6) cues as columns f{x,y,z}_{tag}_mps2 and w{x,y,z}_{tag}_radps."""
    cols = {f"f{axis}_{tag}_mps2": cues[:, j] for j, axis in enumerate("xyz")}
    cols.update({f"w{axis}_{tag}_radps": cues[:, 3 + j] for j, axis in enumerate("xyz")})
    return cols


def timeseries_columns(result: RunResult) -> dict[str, np.ndarray]:
    """Every column of timeseries.csv, in order, units in the names."""
    cols = dict(result.signal.as_columns())
    cols.update(cue_columns("scaled", result.desired_cues))
    m = result.cueing.motion
    cols["heave_m"] = m.position_m[:, 2]
    cols["roll_rad"] = m.euler_rad[:, 0]
    cols["pitch_rad"] = m.euler_rad[:, 1]
    tr = result.trajectory
    cols["px_m"], cols["py_m"] = tr.position_m[:, 0], tr.position_m[:, 1]
    cols["yaw_rad"] = tr.euler_rad[:, 2]
    for j in range(len(result.actuator_names)):
        cols[f"l{j + 1}_m"] = tr.actuator_m[:, j]
        cols[f"l{j + 1}_mps"] = tr.actuator_mps[:, j]
        cols[f"l{j + 1}_mps2"] = tr.actuator_mps2[:, j]
    if result.tracking is not None:
        tr = result.tracking
        servo = result.study.tracking.has_servo
        for j in range(len(result.actuator_names)):
            cols[f"l{j + 1}_trk_m"] = tr.tracked.position_m[:, j]
            cols[f"l{j + 1}_trk_mps"] = tr.tracked.velocity_mps[:, j]
            cols[f"l{j + 1}_trk_mps2"] = tr.tracked.acceleration_mps2[:, j]
            cols[f"l{j + 1}_trk_mps3"] = tr.tracked.jerk_mps3[:, j]
            if servo:
                cols[f"l{j + 1}_act_m"] = tr.actuated.position_m[:, j]
                cols[f"l{j + 1}_act_mps"] = tr.actuated.velocity_mps[:, j]
                cols[f"l{j + 1}_act_mps2"] = tr.actuated.acceleration_mps2[:, j]
        cols.update(cue_columns("des", tr.reference_cues))
    cols.update(cue_columns("sim", result.felt_cues))
    cols.update(cue_columns("veh_perceived", result.perception.vehicle))
    cols.update(cue_columns("sim_perceived", result.perception.simulator))
    return cols


def _finite_or_none(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def report_dict(result: RunResult) -> dict:
    """The content of report.json."""
    m = result.cueing.motion
    tr = result.trajectory
    study = result.study
    return {
        "workbench_version": __version__,
        "study": study.name,
        "study_file": str(study.path),
        "description": study.description,
        "pass": result.passed,
        "limit_check": f"every sample, period {result.limits.period_s:g} s",
        "samples": int(tr.t_s.size),
        "duration_s": float(tr.t_s[-1] - tr.t_s[0]),
        "period_s": result.limits.period_s,
        "actuators": _checks(result.limits),
        "fidelity": {f.axis: f.as_dict() for f in result.fidelity},
        "vehicle_fidelity": {f.axis: f.as_dict() for f in result.vehicle_fidelity},
        "fidelity_definition": (
            "RMS of (reproduced - desired), Pearson correlation and delay by cross-correlation "
            "(positive: reproduced lags), per axis; desired = vehicle cues after scaling and limiting "
            "(vehicle frame), reproduced = specific force and angular velocity at the platform "
            "centroid (platform frame) on the motion the platform makes; vehicle_fidelity: the same "
            "against the unscaled vehicle cues"
        ),
        "perception": perception_report(result.perception, result.study.perception),
        "tracking": _tracking_dict(result),
        "pose": {
            "peak_heave_m": float(np.max(np.abs(m.position_m[:, 2]))),
            "peak_roll_rad": float(np.max(np.abs(m.euler_rad[:, 0]))),
            "peak_pitch_rad": float(np.max(np.abs(m.euler_rad[:, 1]))),
            "dependent_px_range_m": [float(tr.position_m[:, 0].min()), float(tr.position_m[:, 0].max())],
            "dependent_py_range_m": [float(tr.position_m[:, 1].min()), float(tr.position_m[:, 1].max())],
            "dependent_yaw_range_rad": [float(tr.euler_rad[:, 2].min()), float(tr.euler_rad[:, 2].max())],
            "unrealised_surge_sway_yaw": "the 3-DOF platform drops the washout's surge, sway and yaw commands",
        },
        "parameters": {
            "cueing": {"algorithm": "classical", **to_table(study.cueing)},
            "platform": {"type": "pneumatic_3dof", **to_table(study.platform)},
            "limits": [to_table(lim) for lim in study.limits],
            "tracking": to_table(study.tracking),
            "perception": to_table(study.perception),
        },
        "plots": list(plot_files(result)),
    }


GAP_THRESHOLD_M = 1e-3
"""A reference-versus-tracked gap above 1 mm counts as "not followed" in the time share."""


def _checks(check) -> list[dict]:
    return [{k: _finite_or_none(v) for k, v in a.as_dict().items()} for a in check.actuators]


def _tracking_dict(result: RunResult) -> dict:
    tr = result.tracking
    if tr is None:
        return {"tracker": "ideal"}
    spec = result.study.tracking
    ref = result.reference
    actuators = []
    for j, name in enumerate(result.actuator_names):
        gap = tr.tracked.position_m[:, j] - ref.actuator_m[:, j]
        actuators.append({
            "name": name,
            "jerk_limit_mps3": spec.jerk_mps3[j],
            "peak_jerk_mps3": float(np.max(np.abs(tr.tracked.jerk_mps3[:, j]))),
            "peak_gap_m": float(np.max(np.abs(gap))),
            "rms_gap_m": float(np.sqrt(np.mean(gap**2))),
            "gap_time_share": float(np.mean(np.abs(gap) > GAP_THRESHOLD_M)),
            "braking_time_share": float(np.mean(tr.tracked.braking[:, j])),
        })
    return {
        "tracker": spec.tracker,
        "period_s": result.limits.period_s,
        "preview_s": spec.preview_s if spec.preview_s is not None else result.limits.period_s,
        "servo": [to_table(lag) for lag in spec.servo],
        "gap_threshold_m": GAP_THRESHOLD_M,
        "actuators": actuators,
        "reference_pass": tr.reference_limits.passed,
        "reference_actuators": _checks(tr.reference_limits),
        "phases": {
            name: {
                "duration_s": float(m.t_s[-1] - m.t_s[0]),
                "pass": tr.phase_limits[name].passed,
                "actuators": _checks(tr.phase_limits[name]),
            }
            for name, m in tr.phases.items()
        },
        "cues": {f.axis: f.as_dict() for f in tr.cues},
        "cues_definition": (
            "desired = cues of the platform motion the cueing commands (ideal actuators); "
            "reproduced = cues felt on the tracked motion; start and park phases excluded"
        ),
    }


def _fmt(x, digits=4) -> str:
    return "—" if x is None else f"{x:.{digits}g}"


def _markdown(result: RunResult, report: dict) -> str:
    study = result.study
    lines = [
        f"# {study.name}",
        "",
        study.description,
        "",
        f"**Result: {'PASS — every actuator stays inside every limit' if result.passed else 'FAIL — a limit is exceeded'}**",
        "",
        f"Study file `{study.path}`; {report['samples']} samples over {report['duration_s']:.2f} s; "
        f"limits checked at {report['limit_check']}.",
        "",
        "## Actuators",
        "",
        "| actuator | peak stroke [m] | limit | margin | peak velocity [m/s] | limit | margin "
        "| peak accel. [m/s²] | limit | margin | time beyond [s] | first violation [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for a in result.limits.actuators:
        beyond = a.stroke_violation_s + a.velocity_violation_s + a.acceleration_violation_s
        lines.append(
            f"| {a.name} | {a.peak_stroke_m:.4f} | {a.limits.stroke_m:g} | {a.stroke_margin_pct:.1f} % "
            f"| {a.peak_velocity_mps:.4f} | {a.limits.velocity_mps:g} | {a.velocity_margin_pct:.1f} % "
            f"| {a.peak_acceleration_mps2:.4f} | {a.limits.acceleration_mps2:g} | {a.acceleration_margin_pct:.1f} % "
            f"| {beyond:.2f} | {_fmt(a.first_violation_s)} |"
        )
    lines += [
        "",
        "Margin = 1 − peak/limit (negative: violated). Stroke is measured from the rest length "
        + ", ".join(f"{a.name} {a.rest_m:.4f} m" for a in result.limits.actuators)
        + ".",
        "",
        "## Cue fidelity",
        "",
        report["fidelity_definition"] + ".",
        "",
        *_fidelity_table(result.fidelity),
    ]
    lines += perception_markdown(report["perception"])
    if result.tracking is not None:
        lines += _tracking_markdown(result, report["tracking"])
    pose = report["pose"]
    lines += [
        "",
        "## Platform motion",
        "",
        f"Peak heave {pose['peak_heave_m'] * 1e3:.1f} mm, roll {math.degrees(pose['peak_roll_rad']):.2f}°, "
        f"pitch {math.degrees(pose['peak_pitch_rad']):.2f}°. {pose['unrealised_surge_sway_yaw'].capitalize()}; "
        "the dependent surge, sway and yaw of the mechanism are in timeseries.csv (px_m, py_m, yaw_rad).",
        "",
        *[f"![{Path(name).stem}]({name})\n" for name in plot_files(result)],
        "Full parameters: `report.json` → `parameters`.",
        "",
    ]
    return "\n".join(lines)


def _fidelity_table(fidelity) -> list[str]:
    rows = ["| axis | RMS error | correlation | delay [s] |", "|---|---|---|---|"]
    for f in fidelity:
        rows.append(f"| {f.axis} | {f.rms_error:.4g} {UNITS[f.axis]} | {_fmt(f.correlation, 3)} | {_fmt(f.delay_s, 3)} |")
    return rows


def perception_report(perception: PerceptionResult, model: PerceptionModel) -> dict:
    """The ``perception`` section of a report (shared by the 3-DOF and the robot reports)."""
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


def perception_markdown(perception: dict) -> list[str]:
    lines = ["", "## Perceived cues", "", perception["definition"] + ".", "",
             "| axis | RMS error | correlation | delay [s] | error above threshold | false cues | threshold |",
             "|---|---|---|---|---|---|---|"]
    for axis, m in perception["axes"].items():
        lines.append(
            f"| {axis} | {m['rms_error']:.4g} {m['unit']} | {_fmt(m['correlation'], 3)} | {_fmt(m['delay_s'], 3)} "
            f"| {100 * m['error_above_threshold_share']:.1f} % | {100 * m['false_cue_share']:.1f} % "
            f"| {perception['thresholds'][axis]:.3g} {m['unit']} |"
        )
    share = perception["tilt_rate_above_threshold_share"]
    lines += ["", f"Tilt-coordination rate above the canal threshold: roll {100 * share['roll']:.1f} %, "
              f"pitch {100 * share['pitch']:.1f} % of the time."]
    return lines


def _tracking_markdown(result: RunResult, tracking: dict) -> list[str]:
    ref_ok = tracking["reference_pass"]
    lines = [
        "",
        "## Tracking",
        "",
        f"Tracker `{tracking['tracker']}`, period {tracking['period_s']:g} s, preview {tracking['preview_s']:g} s. "
        "The limits above are checked on the motion the actuators make; the references the cueing asked for "
        + ("were inside every limit too." if ref_ok else "**exceeded a limit** (the tracker kept the machine inside)."),
        "",
        "| actuator | peak jerk [m/s³] | jerk limit | peak gap [m] | RMS gap [m] | time gap > 1 mm | time braking |",
        "|---|---|---|---|---|---|---|",
    ]
    for a in tracking["actuators"]:
        lines.append(
            f"| {a['name']} | {a['peak_jerk_mps3']:.3g} | {a['jerk_limit_mps3']:g} | {a['peak_gap_m']:.4f} "
            f"| {a['rms_gap_m']:.4f} | {100 * a['gap_time_share']:.1f} % | {100 * a['braking_time_share']:.1f} % |"
        )
    lines += ["", "Reference (wish) against the limits:", "",
              "| actuator | peak stroke [m] | peak velocity [m/s] | peak accel. [m/s²] | first violation [s] |",
              "|---|---|---|---|---|"]
    for a in tracking["reference_actuators"]:
        lines.append(f"| {a['name']} | {a['peak_stroke_m']:.4f} | {a['peak_velocity_mps']:.4f} "
                     f"| {a['peak_acceleration_mps2']:.4f} | {_fmt(a['first_violation_s'])} |")
    lines += ["", "Start and park phases (excluded from the cue figures, included in PASS):", ""]
    for name, ph in tracking["phases"].items():
        lines.append(f"- {name}: {ph['duration_s']:.2f} s, {'inside every limit' if ph['pass'] else 'LIMIT EXCEEDED'}")
    lines += ["", "Commanded versus felt cues (" + tracking["cues_definition"] + "):", "",
              *_fidelity_table(result.tracking.cues)]
    return lines
