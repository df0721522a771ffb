"""Plots of one run (PNG). Computation lives elsewhere; these only draw a ``RunResult``."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from workbench.evaluation.fidelity import AXES, UNITS  # noqa: E402
from workbench.pipeline import RunResult  # noqa: E402

__all__ = ["plot_files", "write_plots"]


def plot_files(result: RunResult) -> tuple[str, ...]:
    """Names of the PNG files ``write_plots`` writes for ``result``."""
    base = ("pose.png", "actuators.png", "cues.png", "perception.png")
    return base + (("tracking_cues.png", "tracking_actuators.png") if result.tracking is not None else ())


def write_plots(result: RunResult, folder: Path) -> None:
    """Write every file of ``plot_files(result)`` into ``folder``."""
    _pose(result, folder / "pose.png")
    _actuators(result, folder / "actuators.png")
    _cues(result, folder / "cues.png")
    _perception(result, folder / "perception.png")
    if result.tracking is not None:
        _tracking_cues(result, folder / "tracking_cues.png")
        _tracking_actuators(result, folder / "tracking_actuators.png")


def _pose(result: RunResult, path: Path) -> None:
    """Heave, roll and pitch over time, commanded (as seed 001 Figs. 8-10)."""
    t = result.trajectory.t_s
    m = result.cueing.motion
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 7))
    series = (
        (m.position_m[:, 2] * 1e3, "heave [mm]"),
        (np.degrees(m.euler_rad[:, 0]), "roll [deg]"),
        (np.degrees(m.euler_rad[:, 1]), "pitch [deg]"),
    )
    tilt = result.cueing.channels.get("tilt_euler_rad")
    for k, (ax, (y, label)) in enumerate(zip(axes, series)):
        ax.plot(t, y, lw=1.2, label="platform")
        if tilt is not None and k > 0:
            ax.plot(t, np.degrees(tilt[:, k - 1]), lw=0.9, ls="--", label="tilt coordination part")
            ax.legend(loc="upper right", fontsize=8)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{result.study.name}: platform pose")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _actuators(result: RunResult, path: Path) -> None:
    """Per-actuator stroke, velocity, acceleration with limit lines (as seed 001 Figs. 12-14)."""
    t = result.trajectory.t_s
    tr = result.trajectory
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 8))
    rows = (
        (tr.actuator_m - result.rest_actuator_m, "stroke_m", "stroke [m]"),
        (tr.actuator_mps, "velocity_mps", "velocity [m/s]"),
        (tr.actuator_mps2, "acceleration_mps2", "acceleration [m/s²]"),
    )
    for ax, (values, field, label) in zip(axes, rows):
        for j, name in enumerate(result.actuator_names):
            (line,) = ax.plot(t, values[:, j], lw=1.0, label=name)
            lim = getattr(result.study.limits[j], field)
            ax.axhline(lim, color=line.get_color(), ls=":", lw=0.9)
            ax.axhline(-lim, color=line.get_color(), ls=":", lw=0.9)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8, ncol=len(result.actuator_names))
    axes[-1].set_xlabel("time [s]")
    verdict = "PASS" if result.passed else "FAIL: limit exceeded"
    fig.suptitle(f"{result.study.name}: actuators (dotted: limits) — {verdict}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def cue_grid(t: np.ndarray, series, title: str, path: Path, ylabel_suffix=("", "")) -> None:
    """Six panels (fx, fy, fz | wx, wy, wz), one line per (values (N, 6), label, style) of series."""
    fig, axes = plt.subplots(3, 2, sharex=True, figsize=(11, 7))
    for j, axis in enumerate(AXES):
        ax = axes[j % 3, j // 3]
        for values, label, style in series:
            ax.plot(t, values[:, j], label=label, **style)
        ax.set_ylabel(f"{axis} [{UNITS[axis]}]" + ylabel_suffix[j // 3])
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


_SOLID = {"lw": 1.2}
_DASHED = {"lw": 1.0, "ls": "--"}


def _cues(result: RunResult, path: Path) -> None:
    """Desired (scaled vehicle) versus reproduced cues per axis."""
    cue_grid(result.trajectory.t_s, [(result.desired_cues, "desired (scaled vehicle)", _SOLID),
                                     (result.felt_cues, "reproduced at centroid", _DASHED)],
             f"{result.study.name}: specific force and angular velocity", path)


def _tracking_cues(result: RunResult, path: Path) -> None:
    """Felt (tracked motion, solid) versus commanded (dashed) cues, as seed 000 Fig. 7."""
    cue_grid(result.trajectory.t_s, [(result.felt_cues, "felt (tracked motion)", _SOLID),
                                     (result.tracking.reference_cues, "commanded (ideal actuators)", _DASHED)],
             f"{result.study.name}: cues felt on the tracked motion", path)


def _tracking_actuators(result: RunResult, path: Path) -> None:
    """Reference versus tracked stroke per actuator, and the gap between them."""
    tr = result.tracking
    t = result.trajectory.t_s
    n = len(result.actuator_names)
    fig, axes = plt.subplots(n + 1, 1, sharex=True, figsize=(9, 2.2 * (n + 1)))
    rest = result.rest_actuator_m
    for j, name in enumerate(result.actuator_names):
        ax = axes[j]
        ax.plot(t, result.reference.actuator_m[:, j] - rest[j], lw=1.0, ls="--", label="reference")
        ax.plot(t, tr.actuated.position_m[:, j] - rest[j], lw=1.2, label="actuator")
        lim = result.study.limits[j].stroke_m
        ax.axhline(lim, color="k", ls=":", lw=0.8)
        ax.axhline(-lim, color="k", ls=":", lw=0.8)
        ax.set_ylabel(f"{name} stroke [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    for j, name in enumerate(result.actuator_names):
        axes[-1].plot(t, tr.tracked.position_m[:, j] - result.reference.actuator_m[:, j], lw=1.0, label=name)
    axes[-1].set_ylabel("tracked − ref. [m]")
    axes[-1].legend(loc="upper right", fontsize=8, ncol=n)
    axes[-1].grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{result.study.name}: references and tracked actuators")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _perception(result: RunResult, path: Path) -> None:
    """Perceived cues of the vehicle's occupant and of the rider (specific force less the rest cue)."""
    pv, ps = result.perception.vehicle, result.perception.simulator
    rest = lambda p: p - np.concatenate([p[0, :3], np.zeros(3)])
    cue_grid(result.trajectory.t_s, [(rest(pv), "vehicle (perceived)", _SOLID), (rest(ps), "simulator (perceived)", _DASHED)],
             f"{result.study.name}: perceived cues (canal and otolith models; thresholds in report.md)", path,
             (" − rest", ""))
