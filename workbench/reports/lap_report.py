"""Lap outputs: telemetry CSV, summary, and plots of a simulated ``Lap`` (seed 000 Fig. 9(a) style)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from workbench.reports.columns import write_columns
from workbench.reports.output import atomic_directory
from workbench.reports.plots import figure, save
from workbench.sources.lap import Lap
from workbench.sources.motion import CSV_COLUMNS, GRAVITY_MPS2

__all__ = ["lap_columns", "lap_summary", "write_lap"]


def lap_columns(lap: Lap, sample_rate_hz: float | None = None) -> dict[str, np.ndarray]:
    """MotionSignal columns plus s_m, x_m, y_m, speed_mps; at the lap's own rate or resampled
    (linear) to ``sample_rate_hz`` with rows 0, 1/rate, ... up to the lap's last sample."""
    t = lap.motion.t_s
    motion = lap.motion if sample_rate_hz is None else lap.motion.resampled(1.0 / sample_rate_hz)
    cols = motion.as_columns()
    for name in ("s_m", "x_m", "y_m", "speed_mps"):
        cols[name] = np.interp(motion.t_s, t, getattr(lap, name))
    return {name: cols[name] for name in (*CSV_COLUMNS, "s_m", "x_m", "y_m", "speed_mps")}


def lap_summary(lap: Lap) -> dict:
    """Lap time, speeds [km/h] and peak specific forces at the head [m/s^2 and g], and the period
    the lap was simulated at."""
    f = lap.motion.specific_force_mps2
    return {
        "track": lap.track,
        "lap_time_s": lap.lap_time_s,
        "speed_profile_lap_time_s": lap.profile.lap_time_s,
        "profile_grip_share": lap.profile_grip_share,
        "top_speed_kph": float(lap.speed_mps.max() * 3.6),
        "min_speed_kph": float(lap.speed_mps.min() * 3.6),
        "peak_traction_mps2": float(f[:, 0].max()),
        "peak_braking_mps2": float(f[:, 0].min()),
        "peak_lateral_mps2": float(np.abs(f[:, 1]).max()),
        "peak_lateral_offset_m": float(np.abs(lap.lateral_offset_m).max()),
        "simulation_period_s": float(lap.motion.period_s),
    }


def write_lap(lap: Lap, out: Path, sample_rate_hz: float | None = None, force: bool = False) -> dict:
    """Write lap.csv, lap.json, track.png and accelerations.png into ``out`` (atomically, only over
    a lap output or with ``force``: ``reports.output``); lap.json is ``lap_summary`` with the
    samples and period of lap.csv."""
    columns = lap_columns(lap, sample_rate_hz)
    t = columns["t_s"]
    summary = {**lap_summary(lap), "samples": int(t.size), "period_s": float((t[-1] - t[0]) / (t.size - 1))}
    with atomic_directory(out, "lap", None, force) as tmp:
        write_columns(tmp / "lap.csv", columns)
        (tmp / "lap.json").write_text(json.dumps(summary, indent=2) + "\n")
        _track_plot(lap, tmp / "track.png")
        _acceleration_plot(lap, tmp / "accelerations.png")
    return summary


def _track_plot(lap: Lap, path: Path) -> None:
    fig, ax = figure(figsize=(8, 7))
    points = ax.scatter(lap.x_m[::20], lap.y_m[::20], c=lap.speed_mps[::20] * 3.6, s=4, cmap="viridis")
    fig.colorbar(points, ax=ax, label="speed [km/h]")
    ax.plot(lap.x_m[0], lap.y_m[0], "k>", ms=9, label="start/finish")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"{lap.track}: lap {lap.lap_time_s:.2f} s")
    save(fig, path, dpi=110)


def _acceleration_plot(lap: Lap, path: Path) -> None:
    """Forward and lateral specific force at the head over time (as seed 000 Fig. 9(a))."""
    t, f = lap.motion.t_s, lap.motion.specific_force_mps2
    fig, axes = figure(3, 1, sharex=True, figsize=(10, 7))
    axes[0].plot(t, f[:, 0], lw=0.8, label="forward")
    axes[0].plot(t, f[:, 1], lw=0.8, label="lateral")
    axes[0].set_ylabel("specific force [m/s^2]")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].plot(t, f[:, 2] / GRAVITY_MPS2, lw=0.8, color="C2")
    axes[1].set_ylabel("vertical [g]")
    axes[2].plot(t, lap.speed_mps * 3.6, lw=0.9, color="C3")
    axes[2].set_ylabel("speed [km/h]")
    axes[2].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"{lap.track}: accelerations at the driver's head")
    save(fig, path, dpi=110)
