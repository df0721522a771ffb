"""Side-by-side report of several runs (typically: published versus tuned parameters)."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from workbench.evaluation.fidelity import AXES, UNITS  # noqa: E402
from workbench.cms import CmsResult  # noqa: E402
from workbench.pipeline import RunResult  # noqa: E402
from workbench.platforms.serial_robot import SerialRobot  # noqa: E402
from workbench.reports.cms_report import cms_report_dict  # noqa: E402
from workbench.reports.output import atomic_directory  # noqa: E402
from workbench.reports.plots import cue_grid  # noqa: E402
from workbench.reports.run_report import report_dict  # noqa: E402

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


def write_comparison(results: list[RunResult] | list[CmsResult], out_dir: str | Path) -> Path:
    """Runs of one platform type side by side: parameters, limits, fidelity, overlaid plots."""
    robot = isinstance(results[0], CmsResult)
    reports = [cms_report_dict(r) if robot else report_dict(r) for r in results]
    names = [r.study.name for r in results]
    with atomic_directory(out_dir) as tmp:
        params = [_flatten(rep["parameters"]) for rep in reports]
        keys = sorted(set().union(*params))
        differing = [k for k in keys if len({json.dumps(p.get(k)) for p in params}) > 1]
        comparison = {
            "studies": names,
            "pass": dict(zip(names, (rep["pass"] for rep in reports))),
            "differing_parameters": {k: dict(zip(names, (p.get(k) for p in params))) for k in differing},
            **({"joints": dict(zip(names, (rep["joints"] for rep in reports))),
                "head_tracking_error": dict(zip(names, (rep["task_tracking_error"] for rep in reports)))}
               if robot else {"actuators": dict(zip(names, (rep["actuators"] for rep in reports)))}),
            "fidelity": dict(zip(names, (rep["fidelity"] for rep in reports))),
            "vehicle_fidelity": dict(zip(names, (rep["vehicle_fidelity"] for rep in reports))),
            "perception": dict(zip(names, (rep["perception"]["axes"] for rep in reports))),
        }
        (tmp / "comparison.json").write_text(json.dumps(comparison, indent=2, allow_nan=False) + "\n")
        (tmp / "report.md").write_text(_markdown(results, reports, comparison, len(keys), robot))
        _overlay(results, tmp)
    return Path(out_dir)


def _cell(x, digits=4) -> str:
    if x is None:
        return "—"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def _markdown(results, reports, comparison, n_params, robot: bool) -> str:
    names = comparison["studies"]
    head = "| | " + " | ".join(names) + " |"
    sep = "|---|" + "---|" * len(names)
    lines = [f"# Comparison: {' vs '.join(names)}", "", head, sep,
             "| result | " + " | ".join("PASS" if comparison["pass"][n] else "FAIL" for n in names) + " |",
             "| study file | " + " | ".join(f"`{r.study.path}`" for r in results) + " |", "",
             f"## Parameters that differ ({len(comparison['differing_parameters'])} of {n_params})", "", head, sep]
    for k, vals in comparison["differing_parameters"].items():
        lines.append(f"| `{k}` | " + " | ".join(_cell(vals[n], 5) for n in names) + " |")
    lines += _robot_limits(reports, comparison, head, sep) if robot else _actuator_limits(reports, head, sep)
    for group, title in (("vehicle_fidelity", "Felt versus unscaled vehicle cues"), ("fidelity", "Felt versus scaled cues"),
                         ("perception", "Perceived cues")):
        lines += ["", f"## {title}: RMS error / correlation / delay [s]", "", head, sep]
        for axis in AXES:
            cells = []
            for n in names:
                m = comparison[group][n][axis]
                cells.append(f"{m['rms_error']:.4g} / {_cell(m['correlation'], 3)} / {_cell(m['delay_s'], 3)}")
            lines.append(f"| {axis} [{UNITS[axis]}] | " + " | ".join(cells) + " |")
    lines += ["", "![cues](cues.png)", "", f"![{'joints' if robot else 'actuators'}]({'joints' if robot else 'actuators'}.png)", ""]
    return "\n".join(lines)


def _actuator_limits(reports, head, sep) -> list[str]:
    lines = ["", "## Actuator peaks and margins", "", head, sep]
    for j, a in enumerate(reports[0]["actuators"]):
        for field, label, margin in (("peak_stroke_m", "stroke [m]", "stroke_margin_pct"),
                                     ("peak_velocity_mps", "velocity [m/s]", "velocity_margin_pct"),
                                     ("peak_acceleration_mps2", "acceleration [m/s²]", "acceleration_margin_pct")):
            cells = [f"{rep['actuators'][j][field]:.4f} ({rep['actuators'][j][margin]:.1f} %)" for rep in reports]
            lines.append(f"| {a['name']} {label} (margin) | " + " | ".join(cells) + " |")
    return lines


def _robot_limits(reports, comparison, head, sep) -> list[str]:
    lines = ["", "## Joint peaks and margins", "", head, sep]
    for j, joint in enumerate(reports[0]["joints"]):
        for label, key, unit in (("position margin", "position_margin_pct", "%"),
                                 ("velocity margin", "velocity_margin_pct", "%"),
                                 ("acceleration margin", "acceleration_margin_pct", "%")):
            lines.append(f"| {joint['name']} {label} | " + " | ".join(
                _cell(rep["joints"][j].get(key), 3) + f" {unit}" for rep in reports) + " |")
    lines.append("| braking share (all joints) | " + " | ".join(
        f"{100 * max(rep['braking_share'].values()):.1f} %" for rep in reports) + " |")
    for key, label in (("peak_position_m", "head lag peak [m]"), ("peak_orientation_rad", "head lag peak [rad]")):
        lines.append(f"| {label} | " + " | ".join(
            _cell(e[key], 3) for e in comparison["head_tracking_error"].values()) + " |")
    return lines


def _overlay(results, folder: Path) -> None:
    ref = results[0]
    vehicle = np.hstack([ref.signal.specific_force_mps2, ref.signal.angular_velocity_radps])
    cue_grid(ref.signal.t_s, [(vehicle, "vehicle", {"lw": 1.0, "color": "0.6"})]
             + [(r.felt_cues, r.study.name, {"lw": 1.0}) for r in results], "felt cues", folder / "cues.png")
    if isinstance(ref, CmsResult):
        _joint_overlay(results, folder / "joints.png")
        return

    n = len(ref.actuator_names)
    fig, axes = plt.subplots(n, 1, sharex=True, figsize=(9, 2.4 * n), squeeze=False)
    for j, name in enumerate(ref.actuator_names):
        ax = axes[j, 0]
        for r in results:
            ax.plot(r.trajectory.t_s, r.trajectory.actuator_m[:, j] - r.rest_actuator_m[j], lw=1.0, label=r.study.name)
        lim = ref.study.limits[j].stroke_m
        ax.axhline(lim, color="k", ls=":", lw=0.8)
        ax.axhline(-lim, color="k", ls=":", lw=0.8)
        ax.set_ylabel(f"{name} stroke [m]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(folder / "actuators.png", dpi=110)
    plt.close(fig)


def _joint_overlay(results: list[CmsResult], path: Path) -> None:
    ref = results[0]
    lo, hi, *_ = ref.study.joint_limits.arrays()
    fig, axes = plt.subplots(6, 1, sharex=True, figsize=(9, 12), squeeze=False)
    for j, name in enumerate(SerialRobot.joint_names):
        ax = axes[j, 0]
        for r in results:
            ax.plot(r.signal.t_s, np.degrees(r.motion.q_rad[:, j]), lw=1.0, label=r.study.name)
        for bound in (lo[j], hi[j]):
            ax.axhline(np.degrees(bound), color="k", ls=":", lw=0.8)
        ax.set_ylabel(f"{name} [deg]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
