"""Plots of one run (PNG), the same for every platform. They only draw a ``RunResult``.

Figures are matplotlib ``Figure`` objects written straight to files (``figure()``): no pyplot,
so no back end is chosen and a program that imports workbench keeps its own.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from workbench.evaluation.fidelity import AXES, UNITS

if TYPE_CHECKING:
    from workbench.chain import RunResult

__all__ = ["cue_grid", "figure", "plot_names", "save", "thinned", "write_plots"]

_SOLID = {"lw": 1.2}
MAX_POINTS = 4000
"""A line keeps at most about this many points: far more than a figure's pixels across; the
minimum and maximum of every bucket are kept, so no peak is lost (``thinned``)."""


def thinned(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) reduced to the first and last sample and each bucket's minimum and maximum, in time
    order, when longer than ``max_points``."""
    n = len(t)
    if n <= max_points:
        return t, y
    size = -(-n // (max_points // 2))                 # samples per bucket
    whole = (n // size) * size
    blocks = y[:whole].reshape(-1, size)
    starts = np.arange(0, whole, size)
    rest = y[whole:]
    tail = [whole + int(np.argmin(rest)), whole + int(np.argmax(rest))] if rest.size else []
    keep = np.concatenate([[0], starts + np.argmin(blocks, axis=1), starts + np.argmax(blocks, axis=1),
                           tail, [n - 1]]).astype(int)
    keep = np.unique(keep)
    return t[keep], y[keep]


def _line(ax, t, y, *args, **style):
    return ax.plot(*thinned(t, y), *args, **style)
_DASHED = {"lw": 1.0, "ls": "--"}


def figure(nrows: int = 1, ncols: int = 1, figsize=None, **kwargs):
    """(figure, axes) like ``plt.subplots``, for files only (no back end, nothing to close)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    return fig, fig.subplots(nrows, ncols, **kwargs)


def save(fig, path: Path, dpi: int = 110) -> None:
    """Lay out ``fig`` and write it to ``path`` (PNG). A figure's title sits 0.1 in below the top
    edge (matplotlib's default, 2 % of the height, put it 0.5 in down a 25 in figure, into the
    first row's axis titles, which ``tight_layout`` then does not clear)."""
    title = fig.get_suptitle()
    if title:
        fig.suptitle(title, y=1.0 - 0.1 / fig.get_figheight())
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)


def _drawers(result: RunResult) -> dict:
    """Every plot of ``result``: file name -> function drawing it into a path."""
    real, name = result.realisation, result.study.name
    drawers = {
        "pose.png": lambda path: _pose(result, path),
        "path.png": lambda path: _path(result, path),
        f"{result.platform.axis_kind}s.png": lambda path: _axes(result, path),
        "cues.png": lambda path: cue_grid(result.t_s, [(result.desired_cues, "desired", _SOLID),
                                                       (real.felt_cues, "felt", _DASHED)],
                                          f"{name}: specific force and angular velocity", path),
        "perception.png": lambda path: _perception(result, path),
    }
    if real.reference is not None:
        drawers["tracking.png"] = lambda path: _tracking(result, path)
    if real.commanded_cues is not None:
        drawers["commanded_cues.png"] = lambda path: cue_grid(
            result.t_s, [(real.felt_cues, "felt (motion made)", _SOLID),
                         (real.commanded_cues, "commanded (ideal axes)", _DASHED)],
            f"{name}: cues felt on the motion made", path)
    return drawers


def plot_names(result: RunResult) -> tuple[str, ...]:
    """Names of the PNG files ``write_plots`` writes for ``result``."""
    return tuple(_drawers(result))


def write_plots(result: RunResult, folder: Path) -> None:
    """Write every file of ``plot_names(result)`` into ``folder``."""
    for file, draw in _drawers(result).items():
        draw(folder / file)


def _pose(result: RunResult, path: Path) -> None:
    """Position and orientation of the rider's reference point, commanded and made."""
    real = result.realisation
    t = result.t_s
    fig, axes = figure(3, 2, sharex=True, figsize=(11, 7))
    labels = ("x [m]", "y [m]", "z [m]", "roll [deg]", "pitch [deg]", "yaw [deg]")
    for j, label in enumerate(labels):
        ax = axes[j % 3, j // 3]
        for pose, name, style in ((real.commanded_pose, "commanded", _DASHED), (real.pose, "made", _SOLID)):
            values = pose.position_m[:, j] if j < 3 else np.degrees(pose.euler_rad[:, j - 3])
            _line(ax, t, values, label=name, **style)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(f"{result.study.name}: pose of the rider's reference point (base frame)")
    save(fig, path)


def _path(result: RunResult, path: Path) -> None:
    """The reference point's path in the horizontal plane (as seed 000 Fig. 3(a))."""
    real = result.realisation
    fig, ax = figure(figsize=(6, 6))
    for pose, style, label in ((real.commanded_pose, "--", "commanded"), (real.pose, "-", "made")):
        step = max(1, len(pose.position_m) // MAX_POINTS)   # a path: every step-th point
        ax.plot(pose.position_m[::step, 0], pose.position_m[::step, 1], style, label=label)
    ax.plot([0], [0], "k+", ms=12)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m] (base frame)")
    ax.set_ylabel("y [m] (base frame)")
    ax.set_title(f"{result.study.name}: path in the horizontal plane")
    ax.legend()
    ax.grid(alpha=0.3)
    save(fig, path)


def _shown(values, unit: str):
    return np.degrees(values) if unit == "rad" else values


def _axes(result: RunResult, path: Path) -> None:
    """Every axis' excursion from neutral, velocity and acceleration with its limits (as seed
    001 Figs. 12-14)."""
    real, platform = result.realisation, result.platform
    t = result.t_s
    unit = platform.axes[0].unit
    shown = "deg" if unit == "rad" else unit
    rest = np.array([a.rest for a in platform.axes])
    fig, axes = figure(3, 1, sharex=True, figsize=(9, 8))
    rows = ((real.motion.position - rest, "position", f"from neutral [{shown}]"),
            (real.motion.velocity, "velocity", f"velocity [{shown}/s]"),
            (real.motion.acceleration, "acceleration", f"acceleration [{shown}/s²]"))
    for ax, (values, kind, label) in zip(axes, rows):
        for j, axis in enumerate(platform.axes):
            (line,) = _line(ax, t, _shown(values[:, j], unit), lw=1.0, label=axis.name)
            lim = axis.limits
            bounds = ((lim.min_position - axis.rest, lim.max_position - axis.rest) if kind == "position"
                      else (-lim.limit(kind), lim.limit(kind)))
            for bound in bounds:
                ax.axhline(_shown(bound, unit), color=line.get_color(), ls=":", lw=0.8)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8, ncol=len(platform.axes))
    axes[-1].set_xlabel("time [s]")
    verdict = "PASS" if result.passed else "FAIL: limit exceeded"
    fig.suptitle(f"{result.study.name}: {platform.axis_kind}s (dotted: limits) — {verdict}")
    save(fig, path)


def cue_grid(t: np.ndarray, series, title: str, path: Path, ylabel_suffix=("", ""), band=None) -> None:
    """Six panels (fx, fy, fz | wx, wy, wz), one line per (values (N, 6), label, style) of series
    (a fourth element: the series' own times, where they are not ``t``); ``band`` = (centre (N,
    6), half width (6,), label) shades centre +- half width."""
    fig, axes = figure(3, 2, sharex=True, figsize=(11, 7))
    for j, axis in enumerate(AXES):
        ax = axes[j % 3, j // 3]
        if band is not None:
            centre, half, name = band
            step = max(1, len(t) // MAX_POINTS)
            ax.fill_between(t[::step], centre[::step, j] - half[j], centre[::step, j] + half[j], color="0.85",
                            lw=0, label=name)
        for values, label, style, *own_t in series:
            _line(ax, own_t[0] if own_t else t, values[:, j], label=label, **style)
        ax.set_ylabel(f"{axis} [{UNITS[axis].replace('^2', '²')}]" + ylabel_suffix[j // 3])
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(title)
    save(fig, path)


def _tracking(result: RunResult, path: Path) -> None:
    """Reference versus actual position per axis, and the tracker's gap behind the reference."""
    real, platform = result.realisation, result.platform
    t = result.t_s
    n = len(platform.axes)
    fig, axes = figure(n + 1, 1, sharex=True, figsize=(9, 2.2 * (n + 1)))
    for j, axis in enumerate(platform.axes):
        ax = axes[j]
        _line(ax, t, real.reference.position[:, j] - axis.rest, lw=1.0, ls="--", label="reference")
        _line(ax, t, real.motion.position[:, j] - axis.rest, lw=1.2, label=platform.axis_kind)
        for bound in (axis.limits.min_position, axis.limits.max_position):
            ax.axhline(bound - axis.rest, color="k", ls=":", lw=0.8)
        ax.set_ylabel(f"{axis.name} [{axis.unit}]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    for name, d in real.deviations.items():
        _line(axes[-1], t, d.series, lw=1.0, label=name)
    units = sorted({d.unit for d in real.deviations.values()})
    axes[-1].set_ylabel(f"behind reference [{', '.join(units)}]")
    axes[-1].legend(loc="upper right", fontsize=8, ncol=n)
    axes[-1].grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{result.study.name}: references and tracked {platform.axis_kind}s")
    save(fig, path)


def _perception(result: RunResult, path: Path) -> None:
    """Perceived cues of the vehicle's occupant and of the rider (specific force less the rest cue)."""
    pv, ps = result.perception.vehicle, result.perception.simulator
    rest = lambda p: p - np.concatenate([p[0, :3], np.zeros(3)])
    thresholds = result.study.perception.thresholds
    cue_grid(result.t_s, [(rest(pv), "vehicle (perceived)", _SOLID),
                          (rest(ps), "simulator (perceived)", _DASHED)],
             f"{result.study.name}: perceived cues (canal and otolith models)", path, (" − rest", ""),
             band=(rest(pv), thresholds, "vehicle ± perception threshold"))
