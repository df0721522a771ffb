"""Outputs of a serial-robot run: report.json, report.md, timeseries.csv and plots."""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from workbench import __version__  # noqa: E402
from workbench.cms import CmsResult  # noqa: E402
from workbench.config import to_table  # noqa: E402
from workbench.platforms.serial_robot import SerialRobot  # noqa: E402
from workbench.reports.output import atomic_directory, write_columns  # noqa: E402
from workbench.reports.plots import cue_grid  # noqa: E402
from workbench.reports.run_report import cue_columns, perception_markdown, perception_report  # noqa: E402

__all__ = ["write_cms_run"]

PLOTS = ("trajectory.png", "joints.png", "cues.png")


def _finite(x):
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    return None if isinstance(x, float) and not math.isfinite(x) else x


def cms_report_dict(r: CmsResult) -> dict:
    err = r.motion.task_error
    return {
        "workbench_version": __version__,
        "study": r.study.name,
        "study_file": str(r.study.path),
        "description": r.study.description,
        "pass": r.passed,
        "limit_check": f"every control period ({r.study.ik.period_s:g} s)",
        "samples": int(r.signal.n_samples),
        "duration_s": r.signal.duration_s,
        "joints": [_finite(j.as_dict()) for j in r.joints],
        "braking_share": {name: float(r.motion.braked[:, j].mean()) for j, name in enumerate(SerialRobot.joint_names)},
        "task_tracking_error": {
            "peak_position_m": float(np.max(np.linalg.norm(err[:, :3], axis=1))),
            "rms_position_m": float(np.sqrt(np.mean(np.sum(err[:, :3] ** 2, axis=1)))),
            "peak_orientation_rad": float(np.max(np.linalg.norm(err[:, 3:], axis=1))),
            "rms_orientation_rad": float(np.sqrt(np.mean(np.sum(err[:, 3:] ** 2, axis=1)))),
        },
        "fidelity": {f.axis: f.as_dict() for f in r.fidelity},
        "vehicle_fidelity": {f.axis: f.as_dict() for f in r.vehicle_fidelity},
        "perception": perception_report(r.perception, r.study.perception),
        "fidelity_definition": ("fidelity: cues felt at the head on the robot's motion versus the cues of the "
                                "washout's desired head motion (RMS, correlation, lag by cross-correlation); "
                                "vehicle_fidelity: felt versus the unscaled vehicle cues"),
        "parameters": {"cueing": {"algorithm": "cylindrical", **to_table(r.study.cueing)},
                       "platform": {"type": "serial_robot", **to_table(r.study.geometry),
                                    "joint_limits": to_table(r.study.joint_limits), "ik": to_table(r.study.ik)},
                       "home_q_rad": r.study.make_robot().home_q.tolist()},
        "plots": list(PLOTS),
    }


def cms_timeseries(r: CmsResult) -> dict[str, np.ndarray]:
    cols = dict(r.signal.as_columns())
    for j, axis in enumerate("xyz"):
        cols[f"{axis}_des_m"] = r.desired_position_m[:, j]
    for j, axis in enumerate("xyz"):
        cols[f"{axis}_m"] = r.actual_position_m[:, j]
    xi = r.cueing.channels["cylindrical"]
    cols["R_m"], cols["alpha_rad"] = xi[:, 0], xi[:, 1]
    for j, name in enumerate(("roll", "pitch", "yaw")):
        cols[f"{name}_rad"] = r.actual_euler_rad[:, j]
    for j in range(6):
        cols[f"q{j + 1}_rad"] = r.motion.q_rad[:, j]
        cols[f"q{j + 1}_radps"] = r.motion.dq_radps[:, j]
        cols[f"q{j + 1}_radps2"] = r.motion.ddq_radps2[:, j]
    cols.update(cue_columns("des", r.desired_cues))
    cols.update(cue_columns("sim", r.felt_cues))
    cols.update(cue_columns("veh_perceived", r.perception.vehicle))
    cols.update(cue_columns("sim_perceived", r.perception.simulator))
    return cols


def write_cms_run(r: CmsResult, out_dir: str | Path) -> Path:
    out_dir = Path(out_dir)
    with atomic_directory(out_dir) as tmp:
        report = cms_report_dict(r)
        (tmp / "report.json").write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")
        (tmp / "report.md").write_text(_markdown(r, report))
        cols = cms_timeseries(r)
        write_columns(tmp / "timeseries.csv", cols)
        _plots(r, tmp)
    return out_dir


def _markdown(r: CmsResult, rep: dict) -> str:
    lines = [f"# {r.study.name}", "", r.study.description, "",
             f"**Result: {'PASS — every joint stays inside every limit' if r.passed else 'FAIL — a joint limit is exceeded'}**",
             "", f"Serial robot (KR 500-class with cabin), {rep['samples']} control periods over {rep['duration_s']:.2f} s; "
             f"limits checked at {rep['limit_check']}.", "", "## Joints", "",
             "| joint | range [deg] | reached [deg] | margin | peak vel. [deg/s] | limit | peak acc. [deg/s²] | limit | peak jerk [deg/s³] | limit |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for j in r.joints:
        d = math.degrees
        lines.append(f"| {j.name} | {d(j.min_position):.1f} … {d(j.max_position):.1f} | {d(j.peak_low):.1f} … {d(j.peak_high):.1f} "
                     f"| {j.position_margin_pct:.1f} % | {d(j.peak_velocity):.1f} | {d(j.max_velocity):.1f} "
                     f"| {d(j.peak_acceleration):.1f} | {d(j.max_acceleration):.1f} | {d(j.peak_jerk):.0f} | {d(j.max_jerk):.0f} |")
    te = rep["task_tracking_error"]
    lines += ["", f"Head tracking error: peak {te['peak_position_m'] * 1e3:.1f} mm, RMS {te['rms_position_m'] * 1e3:.1f} mm; "
              f"orientation peak {math.degrees(te['peak_orientation_rad']):.2f}°, RMS {math.degrees(te['rms_orientation_rad']):.2f}°. "
              "Share of periods in which the safety filter braked a joint: "
              + ", ".join(f"{k} {100 * v:.1f} %" for k, v in rep["braking_share"].items()) + ".", "",
              "## Felt versus desired cues (seed 000 Fig. 7)", "", rep["fidelity_definition"] + ".", "",
              "| axis | RMS error | correlation | lag [s] |", "|---|---|---|---|"]
    for f in r.fidelity:
        lines.append(f"| {f.axis} | {f.rms_error:.4g} | {f.correlation if f.correlation is None else round(f.correlation, 3)} | {f.delay_s} |")
    lines += perception_markdown(rep["perception"])
    lines += ["", *[f"![{Path(p).stem}]({p})\n" for p in PLOTS]]
    return "\n".join(lines)


def _plots(r: CmsResult, folder: Path) -> None:
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.plot(r.desired_position_m[:, 0], r.desired_position_m[:, 1], "--", label="desired")
    ax.plot(r.actual_position_m[:, 0], r.actual_position_m[:, 1], label="actual")
    ax.plot([0], [0], "k+", ms=12)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (F_0)")
    ax.set_ylabel("y [m] (F_0)")
    ax.set_title(f"{r.study.name}: head path in the horizontal plane (seed 000 Fig. 3(a))")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(folder / "trajectory.png", dpi=110)
    plt.close(fig)

    t = r.signal.t_s
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 8))
    lo, hi, v, a, _ = r.study.joint_limits.arrays()
    for k, (vals, label, lims) in enumerate(((r.motion.q_rad, "position [deg]", (lo, hi)),
                                              (r.motion.dq_radps, "velocity [deg/s]", (-v, v)),
                                              (r.motion.ddq_radps2, "acceleration [deg/s²]", (-a, a)))):
        for j in range(6):
            (line,) = axes[k].plot(t, np.degrees(vals[:, j]), lw=1.0, label=f"A{j + 1}")
            for bound in lims:
                axes[k].axhline(np.degrees(bound[j]), color=line.get_color(), ls=":", lw=0.7)
        axes[k].set_ylabel(label)
        axes[k].grid(alpha=0.3)
    axes[0].legend(ncol=6, fontsize=7)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{r.study.name}: joints (dotted: limits)")
    fig.tight_layout()
    fig.savefig(folder / "joints.png", dpi=100)
    plt.close(fig)

    cue_grid(t, [(r.felt_cues, "felt (robot motion)", {"lw": 1.2}), (r.desired_cues, "desired (washout)", {"lw": 1.0, "ls": "--"})],
             f"{r.study.name}: cues at the head", folder / "cues.png")
