"""One limits model for every actuated axis (a leg [m], a joint [rad]) and its check.

Every platform describes its axes as ``Axis`` (name, unit, neutral position, ``AxisLimits``);
the tracker, the C++ tables, the reports and the tuning constraints all read the same type, and
``check_axes`` is the one check. The check is made on every sample; an axis passes only if none
of its samples is beyond a limit, the run only if every axis passes. A sample counts as beyond
when it exceeds the limit by more than ``ROUND_OFF`` of it (of the half range for position):
motion planned right up to a limit meets it to floating-point round-off, far below any physical
meaning. A non-finite sample is always beyond.

Jerk is the mean jerk over each sample period, (a[k+1] - a[k]) / dt on sample k (0 on the last),
for every platform (``mean_jerk``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workbench.config import check_positive
from workbench.errors import InputError

__all__ = ["KINDS", "ROUND_OFF", "Axis", "AxisCheck", "AxisLimits", "LimitCheck", "RunningLimits",
           "check_axes", "mean_jerk"]

ROUND_OFF = 1e-9
KINDS = ("position", "velocity", "acceleration", "jerk")


@dataclass(frozen=True)
class AxisLimits:
    """Limits of one axis in its unit u (m or rad): position range [u], symmetric velocity
    [u/s], acceleration [u/s^2] and jerk [u/s^3] limits; ``max_jerk`` None: jerk not limited."""

    min_position: float
    max_position: float
    max_velocity: float
    max_acceleration: float
    max_jerk: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.min_position) and math.isfinite(self.max_position)):
            raise InputError(f"position range must be finite, got [{self.min_position}, {self.max_position}]")
        if not self.min_position < self.max_position:
            raise InputError(f"empty position range [{self.min_position}, {self.max_position}]")
        jerk = () if self.max_jerk is None else ("max_jerk",)
        check_positive(self, "max_velocity", "max_acceleration", *jerk)

    @classmethod
    def about(cls, rest: float, stroke: float, velocity: float, acceleration: float,
              jerk: float | None = None) -> AxisLimits:
        """Symmetric range ``rest`` +- ``stroke`` (an actuator's stroke from its rest position)."""
        return cls(rest - stroke, rest + stroke, velocity, acceleration, jerk)

    @property
    def half_range(self) -> float:
        return 0.5 * (self.max_position - self.min_position)

    def limit(self, kind: str) -> float | None:
        """The rate limit of ``kind`` (velocity, acceleration, jerk), or the half range (position)."""
        return self.half_range if kind == "position" else getattr(self, f"max_{kind}")

    def row(self) -> tuple[float, float, float, float, float]:
        """(p_min, p_max, v_max, a_max, j_max) as the C++ loops take them (j_max inf: none)."""
        jerk = math.inf if self.max_jerk is None else self.max_jerk
        return (self.min_position, self.max_position, self.max_velocity, self.max_acceleration, jerk)


@dataclass(frozen=True)
class Axis:
    """One actuated axis of a platform: ``name`` (e.g. "A1"), ``symbol`` for timeseries columns
    (e.g. "l1", "q1"), ``unit`` ("m" or "rad"), neutral position ``rest`` [unit] and limits."""

    name: str
    symbol: str
    unit: str
    rest: float
    limits: AxisLimits


@dataclass(frozen=True)
class AxisCheck:
    """One axis' motion against its limits.

    lowest, highest: position extremes [unit] (-inf / inf if a sample is not finite); peaks: the
    largest |velocity|, |acceleration|, |jerk| (inf if not finite); violation_s: time beyond each
    limit (samples beyond times the period); first_violation_s: the first sample time beyond
    each limit, or None. Jerk entries are None where jerk is not limited.
    """

    axis: Axis
    lowest: float
    highest: float
    peaks: dict[str, float]
    violation_s: dict[str, float | None]
    first_violation_s: dict[str, float | None]

    @property
    def name(self) -> str:
        return self.axis.name

    @property
    def peak_excursion(self) -> float:
        """Largest distance from the neutral position [unit] (an actuator's peak stroke)."""
        return max(self.highest - self.axis.rest, self.axis.rest - self.lowest)

    def excess(self, kind: str) -> float | None:
        """How far beyond its limit the axis went, as a fraction of the limit (<= 0: inside):
        position: max(highest - max, min - lowest) / half range; rates: peak / limit - 1; both less
        the round-off allowance. None for a jerk that is not limited. The tuning's constraints."""
        lim = self.axis.limits
        if kind == "position":
            beyond = max(self.highest - lim.max_position, lim.min_position - self.lowest)
            return beyond / lim.half_range - ROUND_OFF
        limit = lim.limit(kind)
        return None if limit is None else self.peaks[kind] / (limit * (1 + ROUND_OFF)) - 1.0

    def margin_pct(self, kind: str) -> float | None:
        """100 x (1 - peak / limit) for rates; for position the distance of the closest range end
        from the reached positions as a share of the half range. Negative when violated."""
        lim = self.axis.limits
        if kind == "position":
            closest = min(lim.max_position - self.highest, self.lowest - lim.min_position)
            return 100.0 * closest / lim.half_range
        limit = lim.limit(kind)
        return None if limit is None else 100.0 * (1.0 - self.peaks[kind] / limit)

    @property
    def first_violation(self) -> float | None:
        times = [t for t in self.first_violation_s.values() if t is not None]
        return min(times) if times else None

    @property
    def passed(self) -> bool:
        return self.first_violation is None

    def as_dict(self) -> dict:
        """The axis in report.json (non-finite numbers as None)."""
        lim = self.axis.limits
        return _finite({
            "name": self.name,
            "unit": self.axis.unit,
            "pass": self.passed,
            "rest": self.axis.rest,
            "limits": {"min_position": lim.min_position, "max_position": lim.max_position,
                       "velocity": lim.max_velocity, "acceleration": lim.max_acceleration,
                       "jerk": lim.max_jerk},
            "lowest": self.lowest,
            "highest": self.highest,
            "peak_excursion": self.peak_excursion,
            "peaks": dict(self.peaks),
            "margin_pct": {k: self.margin_pct(k) for k in KINDS},
            "violation_s": dict(self.violation_s),
            "first_violation_s": dict(self.first_violation_s),
            "first_violation": self.first_violation,
        })


def _finite(x):
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    return None if isinstance(x, float) and not math.isfinite(x) else x


@dataclass(frozen=True)
class LimitCheck:
    """``check_axes``' result: the sample period [s] and one ``AxisCheck`` per axis."""

    period_s: float
    axes: tuple[AxisCheck, ...]

    @property
    def passed(self) -> bool:
        return all(a.passed for a in self.axes)


def mean_jerk(acceleration: np.ndarray, period_s: float, following: np.ndarray | None = None) -> np.ndarray:
    """(N, n) accelerations -> (N, n) mean jerk over each period, (a[k+1] - a[k]) / dt; on the
    last sample towards ``following`` (n,), the next sample's acceleration, else 0."""
    jerk = np.zeros_like(acceleration)
    jerk[:-1] = np.diff(acceleration, axis=0) / period_s
    if following is not None:
        jerk[-1] = (following - acceleration[-1]) / period_s
    return jerk


def check_axes(t_s: np.ndarray, axes: tuple[Axis, ...], position: np.ndarray, velocity: np.ndarray,
               acceleration: np.ndarray) -> LimitCheck:
    """Check (N, n) samples of n axes (positions, velocities, accelerations; jerk from them,
    ``mean_jerk``) against every axis' limits, on every sample at times ``t_s`` (N,)."""
    t = np.asarray(t_s, dtype=float)
    period = float((t[-1] - t[0]) / (t.size - 1)) if t.size > 1 else 0.0
    running = RunningLimits(axes, period)
    running.add(t, position, velocity, acceleration)
    return running.result()


class RunningLimits:
    """``check_axes`` over a run given block by block (``add``, in time order): each block's
    samples but its last are checked as they come, the last with the next block's first
    acceleration (its jerk), or with jerk 0 at the run's end (``result``, which ends the run:
    nothing is added after it). ``period_s``: the run's sample period (0: a single sample, no
    jerk)."""

    def __init__(self, axes: tuple[Axis, ...], period_s: float):
        self.axes, self.period_s = axes, period_s
        self._parts: list[list[tuple]] = [[] for _ in axes]
        self._held = None   # the last sample (t, p, v, a), its jerk not yet known

    def add(self, t_s: np.ndarray, position: np.ndarray, velocity: np.ndarray,
            acceleration: np.ndarray) -> None:
        """(n,) times and (n, n_axes) positions, velocities, accelerations of the next samples."""
        t, acceleration = np.asarray(t_s, dtype=float), np.asarray(acceleration, dtype=float)
        if self._held is not None:
            self._check(*self._held, acceleration[0])
        self._check(t[:-1], position[:-1], velocity[:-1], acceleration[:-1], acceleration[-1])
        self._held = (t[-1:], position[-1:], velocity[-1:], acceleration[-1:])

    def result(self) -> LimitCheck:
        if self._held is not None:
            self._check(*self._held, None)
            self._held = None
        return LimitCheck(self.period_s, tuple(_merged(axis, parts, self.period_s)
                                             for axis, parts in zip(self.axes, self._parts, strict=True)))

    def _check(self, t, position, velocity, acceleration, following) -> None:
        """Samples (k,) followed by a sample of acceleration ``following`` (None: jerk 0)."""
        if not len(t):
            return
        jerk = (np.zeros_like(acceleration) if self.period_s <= 0
                else mean_jerk(acceleration, self.period_s, following))
        for j, axis in enumerate(self.axes):
            lim = axis.limits
            p = position[:, j]
            finite_p = np.isfinite(p).all()
            tol = ROUND_OFF * lim.half_range
            beyond = {"position": ~((p >= lim.min_position - tol) & (p <= lim.max_position + tol))}
            peaks = {}
            for kind, values in (("velocity", velocity[:, j]), ("acceleration", acceleration[:, j]),
                                 ("jerk", jerk[:, j])):
                size = np.abs(values)
                peaks[kind] = float(np.max(size)) if np.isfinite(size).all() else math.inf
                limit = lim.limit(kind)
                if limit is not None:
                    beyond[kind] = ~(size <= limit * (1 + ROUND_OFF))   # NaN counts as beyond
            counts = {k: int(np.count_nonzero(b)) for k, b in beyond.items()}
            first = {k: float(t[np.argmax(b)]) for k, b in beyond.items() if counts[k]}
            self._parts[j].append((float(np.min(p)) if finite_p else -math.inf,
                                   float(np.max(p)) if finite_p else math.inf, peaks, counts, first))


def _merged(axis: Axis, parts: list[tuple], period_s: float) -> AxisCheck:
    """One ``AxisCheck`` of the checks of consecutive parts of a run: (lowest, highest, peaks,
    samples beyond, first time beyond) each."""
    kinds = [k for k in KINDS if k == "position" or axis.limits.limit(k) is not None]
    peaks = {k: max(part[2][k] for part in parts) for k in KINDS[1:]}
    seconds = {k: float(sum(part[3][k] for part in parts) * period_s) if k in kinds else None for k in KINDS}
    first = {k: next((part[4][k] for part in parts if k in part[4]), None) for k in KINDS}
    return AxisCheck(axis, min(part[0] for part in parts), max(part[1] for part in parts), peaks, seconds,
                     first)
