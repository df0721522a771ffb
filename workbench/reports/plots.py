"""Plots of one run (PNG), the same for every platform. They only draw a run's named series
(``Series``: timeseries.csv's columns) and its figures.

Figures are matplotlib ``Figure`` objects written straight to files (``figure()``): no pyplot,
so no back end is chosen and a program that imports workbench keeps its own.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.evaluation.fidelity import AXES, UNITS
from workbench.reports.columns import axis_names, cue_names, pose_names

__all__ = ["Series", "ThinnedSeries", "cue_grid", "figure", "plot_names", "save", "thinned", "write_plots"]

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
    keep = _kept(y, 0, n, -(-n // (max_points // 2)))
    return t[keep], y[keep]


def _kept(y: np.ndarray, i0: int, n: int, size: int) -> np.ndarray:
    """Indices into y (samples i0 .. of a run of n) of each bucket's minimum and maximum, buckets
    of ``size`` samples counted from the run's first and cut at y's ends, and of the run's first
    and last sample where y holds them; sorted."""
    m = len(y)
    head = min(-i0 % size, m)                  # y's samples before its first whole bucket
    whole = head + (m - head) // size * size   # and after its last
    keep = [[0]] if i0 == 0 else []
    if whole > head:
        buckets, starts = y[head:whole].reshape(-1, size), np.arange(head, whole, size)
        keep += [starts + np.argmin(buckets, axis=1), starts + np.argmax(buckets, axis=1)]
    keep += [[a + int(np.argmin(y[a:b])), a + int(np.argmax(y[a:b]))] for a, b in ((0, head), (whole, m))
             if b > a]
    if i0 + m == n:
        keep.append([m - 1])
    return np.unique(np.concatenate(keep).astype(int))


class Series:
    """The named series a run's plots draw (timeseries.csv's columns, and any others by name)
    over times ``t`` (N,): ``line(name)`` thinned for drawing, ``strided(name)`` every step-th
    sample (a path, a band: ``MAX_POINTS`` of them at most; "t_s": the times)."""

    def __init__(self, t: np.ndarray, columns: dict[str, np.ndarray]):
        self.t, self.columns = t, columns
        self.step = max(1, len(t) // MAX_POINTS)

    def line(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        return thinned(self.t, self.columns[name])

    def strided(self, name: str) -> np.ndarray:
        return (self.t if name == "t_s" else self.columns[name])[::self.step]


class ThinnedSeries:
    """``Series`` of a run of n samples given block by block (``add``: the next samples' columns),
    keeping per column the first and last sample and each bucket's minimum and maximum (buckets
    of ``thinned``'s size, cut at the blocks' ends) and every step-th sample: no peak is lost,
    and memory does not grow with the run."""

    def __init__(self, n: int):
        self.n, self.size = n, -(-n // (MAX_POINTS // 2)) if n > MAX_POINTS else 1
        self.step = max(1, n // MAX_POINTS)
        self._kept: dict[str, list] = {}
        self._strided: dict[str, list] = {}

    def add(self, i0: int, columns: dict[str, np.ndarray]) -> None:
        t = columns["t_s"]
        every = np.arange(-i0 % self.step, len(t), self.step)
        for name, values in columns.items():
            values = np.asarray(values, dtype=float)
            keep = _kept(values, i0, self.n, self.size)
            self._kept.setdefault(name, []).append((t[keep], values[keep]))
            self._strided.setdefault(name, []).append(values[every])

    def line(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        parts = self._kept[name]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def strided(self, name: str) -> np.ndarray:
        return np.concatenate(self._strided[name])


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


def _cues(series, tag: str) -> list[tuple[np.ndarray, np.ndarray]]:
    return [series.line(name) for name in cue_names(tag)]


def _drawers(result, series) -> dict:
    """Every plot of ``result`` (a ``chain.RunResult`` or a ``blocks.RunSummary``) from its
    ``series`` (``Series``): file name -> function drawing it into a path."""
    name = result.study.name
    drawers = {
        "pose.png": lambda path: _pose(result, series, path),
        "path.png": lambda path: _path(result, series, path),
        f"{result.platform.axis_kind}s.png": lambda path: _axes(result, series, path),
        "cues.png": lambda path: cue_grid(None, [(_cues(series, "des"), "desired", _SOLID),
                                                 (_cues(series, "sim"), "felt", _DASHED)],
                                          f"{name}: specific force and angular velocity", path),
        "perception.png": lambda path: _perception(result, series, path),
    }
    if result.reference_limits is not None:
        drawers["tracking.png"] = lambda path: _tracking(result, series, path)
    if result.commanded_fidelity is not None:
        drawers["commanded_cues.png"] = lambda path: cue_grid(
            None, [(_cues(series, "sim"), "felt (motion made)", _SOLID),
                   (_cues(series, "cmd"), "commanded (ideal axes)", _DASHED)],
            f"{name}: cues felt on the motion made", path)
    return drawers


def plot_names(result) -> tuple[str, ...]:
    """Names of the PNG files ``write_plots`` writes for ``result``."""
    return tuple(_drawers(result, None))


def write_plots(result, series, folder: Path) -> None:
    """Write every file of ``plot_names(result)`` into ``folder``, drawn from ``series``."""
    for file, draw in _drawers(result, series).items():
        draw(folder / file)


def _pose(result, series, path: Path) -> None:
    """Position and orientation of the rider's reference point, commanded and made."""
    fig, axes = figure(3, 2, sharex=True, figsize=(11, 7))
    labels = ("x [m]", "y [m]", "z [m]", "roll [deg]", "pitch [deg]", "yaw [deg]")
    for j, label in enumerate(labels):
        ax = axes[j % 3, j // 3]
        for tag, name, style in (("cmd", "commanded", _DASHED), ("", "made", _SOLID)):
            t, values = series.line(pose_names(tag)[j])
            ax.plot(t, values if j < 3 else np.degrees(values), label=name, **style)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(f"{result.study.name}: pose of the rider's reference point (base frame)")
    save(fig, path)


def _path(result, series, path: Path) -> None:
    """The reference point's path in the horizontal plane (as seed 000 Fig. 3(a))."""
    fig, ax = figure(figsize=(6, 6))
    for tag, style, label in (("cmd", "--", "commanded"), ("", "-", "made")):
        x, y, *_ = pose_names(tag)
        ax.plot(series.strided(x), series.strided(y), style, label=label)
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


def _axes(result, series, path: Path) -> None:
    """Every axis' excursion from neutral, velocity and acceleration with its limits (as seed
    001 Figs. 12-14)."""
    platform = result.platform
    unit = platform.axes[0].unit
    shown = "deg" if unit == "rad" else unit
    fig, axes = figure(3, 1, sharex=True, figsize=(9, 8))
    rows = (("position", f"from neutral [{shown}]"), ("velocity", f"velocity [{shown}/s]"),
            ("acceleration", f"acceleration [{shown}/s²]"))
    for k, (ax, (kind, label)) in enumerate(zip(axes, rows, strict=True)):
        for axis in platform.axes:
            t, values = series.line(axis_names(axis, "")[k])
            offset = axis.rest if kind == "position" else 0.0
            (line,) = ax.plot(t, _shown(values - offset, unit), lw=1.0, label=axis.name)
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


def cue_grid(t: np.ndarray | None, series, title: str, path: Path, ylabel_suffix=("", ""), band=None) -> None:
    """Six panels (fx, fy, fz | wx, wy, wz), one line per (values, label, style) of series:
    values (N, 6) at times ``t`` (a fourth element: the series' own times, where they are not
    ``t``), or six (times, values) pairs already thinned (``Series.line``); ``band`` = (times,
    centre (k, 6), half width (6,), label) shades centre +- half width."""
    fig, axes = figure(3, 2, sharex=True, figsize=(11, 7))
    for j, axis in enumerate(AXES):
        ax = axes[j % 3, j // 3]
        if band is not None:
            times, centre, half, name = band
            ax.fill_between(times, centre[:, j] - half[j], centre[:, j] + half[j], color="0.85", lw=0,
                            label=name)
        for values, label, style, *own_t in series:
            points = (thinned(own_t[0] if own_t else t, values[:, j]) if isinstance(values, np.ndarray)
                      else values[j])
            ax.plot(*points, label=label, **style)
        ax.set_ylabel(f"{axis} [{UNITS[axis].replace('^2', '²')}]" + ylabel_suffix[j // 3])
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(title)
    save(fig, path)


def _tracking(result, series, path: Path) -> None:
    """Reference versus actual position per axis, and the tracker's gap behind the reference."""
    platform = result.platform
    n = len(platform.axes)
    fig, axes = figure(n + 1, 1, sharex=True, figsize=(9, 2.2 * (n + 1)))
    for j, axis in enumerate(platform.axes):
        ax = axes[j]
        for tag, style, label in (("ref", {"lw": 1.0, "ls": "--"}, "reference"),
                                  ("", {"lw": 1.2}, platform.axis_kind)):
            t, values = series.line(axis_names(axis, tag)[0])
            ax.plot(t, values - axis.rest, label=label, **style)
        for bound in (axis.limits.min_position, axis.limits.max_position):
            ax.axhline(bound - axis.rest, color="k", ls=":", lw=0.8)
        ax.set_ylabel(f"{axis.name} [{axis.unit}]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    deviations = result.figures.deviations
    for name in deviations:
        axes[-1].plot(*series.line(f"deviation {name}"), lw=1.0, label=name)
    units = sorted({d["unit"] for d in deviations.values()})
    axes[-1].set_ylabel(f"behind reference [{', '.join(units)}]")
    axes[-1].legend(loc="upper right", fontsize=8, ncol=n)
    axes[-1].grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{result.study.name}: references and tracked {platform.axis_kind}s")
    save(fig, path)


def _perception(result, series, path: Path) -> None:
    """Perceived cues of the vehicle's occupant and of the rider (specific force less the rest cue)."""
    def less_rest(tag):
        lines = _cues(series, tag)
        return [(t, y - y[0] if j < 3 else y) for j, (t, y) in enumerate(lines)]

    vehicle = cue_names("veh_perceived")
    centre = np.column_stack([series.strided(name) for name in vehicle])
    centre[:, :3] -= centre[0, :3]
    thresholds = result.study.perception.thresholds
    cue_grid(None, [(less_rest("veh_perceived"), "vehicle (perceived)", _SOLID),
                    (less_rest("sim_perceived"), "simulator (perceived)", _DASHED)],
             f"{result.study.name}: perceived cues (canal and otolith models)", path, (" − rest", ""),
             band=(series.strided("t_s"), centre, thresholds, "vehicle ± perception threshold"))
