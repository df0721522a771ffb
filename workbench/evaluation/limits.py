"""Actuator limits and the check of a trajectory against them.

The check is made on every sample of the trajectory; the report states the sample period. An
axis passes only if none of its samples exceeds a limit; the trajectory passes only if every
axis passes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workbench.errors import InputError

__all__ = ["ActuatorCheck", "ActuatorLimits", "LimitCheck", "RangeCheck", "check_limits", "check_ranges"]


@dataclass(frozen=True)
class ActuatorLimits:
    """Symmetric limits of one actuator: stroke from its rest position, rate and acceleration.

    Defaults are seed 001 Table 1 (0.1 m, 0.2 m/s, 2 m/s^2).
    """

    stroke_m: float = 0.1
    velocity_mps: float = 0.2
    acceleration_mps2: float = 2.0

    def __post_init__(self) -> None:
        for name in ("stroke_m", "velocity_mps", "acceleration_mps2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"limits.{name} must be a positive finite number, got {v!r}")


@dataclass(frozen=True)
class ActuatorCheck:
    """Peaks of one actuator against its limits.

    margin_pct = 100 (1 - peak / limit), negative when the limit is exceeded; violation_s is the
    time spent beyond each limit (samples beyond it times the period); first_violation_s is the
    earliest sample time beyond any of the three limits, or None.
    """

    name: str
    rest_m: float
    limits: ActuatorLimits
    peak_stroke_m: float
    peak_velocity_mps: float
    peak_acceleration_mps2: float
    stroke_violation_s: float
    velocity_violation_s: float
    acceleration_violation_s: float
    stroke_first_violation_s: float | None
    velocity_first_violation_s: float | None
    acceleration_first_violation_s: float | None

    @property
    def stroke_margin_pct(self) -> float:
        return 100.0 * (1.0 - self.peak_stroke_m / self.limits.stroke_m)

    @property
    def velocity_margin_pct(self) -> float:
        return 100.0 * (1.0 - self.peak_velocity_mps / self.limits.velocity_mps)

    @property
    def acceleration_margin_pct(self) -> float:
        return 100.0 * (1.0 - self.peak_acceleration_mps2 / self.limits.acceleration_mps2)

    @property
    def first_violation_s(self) -> float | None:
        times = [
            t
            for t in (self.stroke_first_violation_s, self.velocity_first_violation_s, self.acceleration_first_violation_s)
            if t is not None
        ]
        return min(times) if times else None

    @property
    def passed(self) -> bool:
        return self.first_violation_s is None

    def as_dict(self) -> dict:
        return {
            "name": self.name,
            "pass": self.passed,
            "rest_length_m": self.rest_m,
            "peak_stroke_m": self.peak_stroke_m,
            "peak_velocity_mps": self.peak_velocity_mps,
            "peak_acceleration_mps2": self.peak_acceleration_mps2,
            "stroke_limit_m": self.limits.stroke_m,
            "velocity_limit_mps": self.limits.velocity_mps,
            "acceleration_limit_mps2": self.limits.acceleration_mps2,
            "stroke_margin_pct": self.stroke_margin_pct,
            "velocity_margin_pct": self.velocity_margin_pct,
            "acceleration_margin_pct": self.acceleration_margin_pct,
            "stroke_violation_s": self.stroke_violation_s,
            "velocity_violation_s": self.velocity_violation_s,
            "acceleration_violation_s": self.acceleration_violation_s,
            "stroke_first_violation_s": self.stroke_first_violation_s,
            "velocity_first_violation_s": self.velocity_first_violation_s,
            "acceleration_first_violation_s": self.acceleration_first_violation_s,
            "first_violation_s": self.first_violation_s,
        }


@dataclass(frozen=True)
class LimitCheck:
    """Result of ``check_limits``: one ``ActuatorCheck`` per actuator."""

    period_s: float
    actuators: tuple[ActuatorCheck, ...]

    @property
    def passed(self) -> bool:
        return all(a.passed for a in self.actuators)


def check_limits(
    t_s: np.ndarray,
    names: tuple[str, ...],
    rest_m: np.ndarray,
    position_m: np.ndarray,
    velocity_mps: np.ndarray,
    acceleration_mps2: np.ndarray,
    limits: tuple[ActuatorLimits, ...],
) -> LimitCheck:
    """Check (N, n) actuator position, rate and acceleration samples against per-actuator limits.

    A sample beyond a limit, or a non-finite sample, counts as a violation.
    """
    t = np.asarray(t_s, dtype=float)
    period = float((t[-1] - t[0]) / (t.size - 1)) if t.size > 1 else 0.0
    checks = []
    for j, (name, lim) in enumerate(zip(names, limits)):
        series = (
            (np.abs(position_m[:, j] - rest_m[j]), lim.stroke_m),
            (np.abs(velocity_mps[:, j]), lim.velocity_mps),
            (np.abs(acceleration_mps2[:, j]), lim.acceleration_mps2),
        )
        peaks, seconds, first = [], [], []
        for values, limit in series:
            beyond = ~(values <= limit)  # NaN counts as beyond
            peaks.append(float(np.nanmax(values)) if np.isfinite(values).any() else math.inf)
            if not np.isfinite(values).all():
                peaks[-1] = math.inf
            seconds.append(float(np.count_nonzero(beyond) * period))
            first.append(float(t[np.argmax(beyond)]) if beyond.any() else None)
        checks.append(ActuatorCheck(name, float(rest_m[j]), lim, *peaks, *seconds, *first))
    return LimitCheck(period, tuple(checks))


@dataclass(frozen=True)
class RangeCheck:
    """One axis (e.g. a robot joint) against a position range and rate limits.

    position_margin_pct = 100 * (closest distance to a range end) / (half the range), negative
    when outside; rate margins as for actuators. Violation times and first violations per limit.
    """

    name: str
    min_position: float
    max_position: float
    max_velocity: float
    max_acceleration: float
    max_jerk: float
    peak_low: float
    peak_high: float
    peak_velocity: float
    peak_acceleration: float
    peak_jerk: float
    violation_s: dict
    first_violation_s: dict

    @property
    def position_margin_pct(self) -> float:
        half = 0.5 * (self.max_position - self.min_position)
        return 100.0 * min(self.max_position - self.peak_high, self.peak_low - self.min_position) / half

    @property
    def passed(self) -> bool:
        return all(v is None for v in self.first_violation_s.values())

    def as_dict(self, unit: str = "rad") -> dict:
        return {
            "name": self.name,
            "pass": self.passed,
            f"min_position_{unit}": self.min_position,
            f"max_position_{unit}": self.max_position,
            f"lowest_position_{unit}": self.peak_low,
            f"highest_position_{unit}": self.peak_high,
            f"peak_velocity_{unit}ps": self.peak_velocity,
            f"peak_acceleration_{unit}ps2": self.peak_acceleration,
            f"peak_jerk_{unit}ps3": self.peak_jerk,
            f"velocity_limit_{unit}ps": self.max_velocity,
            f"acceleration_limit_{unit}ps2": self.max_acceleration,
            f"jerk_limit_{unit}ps3": self.max_jerk,
            "position_margin_pct": self.position_margin_pct,
            "velocity_margin_pct": 100.0 * (1 - self.peak_velocity / self.max_velocity),
            "acceleration_margin_pct": 100.0 * (1 - self.peak_acceleration / self.max_acceleration),
            "jerk_margin_pct": 100.0 * (1 - self.peak_jerk / self.max_jerk),
            "violation_s": self.violation_s,
            "first_violation_s": self.first_violation_s,
        }


def check_ranges(t_s, names, position, velocity, acceleration, jerk, lo, hi, v_max, a_max, j_max) -> tuple[RangeCheck, ...]:
    """Check (N, n) samples of n axes against ranges [lo, hi] and symmetric rate limits.

    Jerk is the mean jerk over each period; it is reported (and counted) like the others.
    """
    t = np.asarray(t_s, dtype=float)
    period = float((t[-1] - t[0]) / (t.size - 1)) if t.size > 1 else 0.0
    out = []
    for j, name in enumerate(names):
        p = position[:, j]
        series = {
            "position": ~((p >= lo[j]) & (p <= hi[j])),
            "velocity": ~(np.abs(velocity[:, j]) <= v_max[j]),
            "acceleration": ~(np.abs(acceleration[:, j]) <= a_max[j]),
            # Mean jerk is a difference quotient of accelerations clipped to their bounds: allow
            # its round-off (1e-9 relative), far below any physical meaning.
            "jerk": ~(np.abs(jerk[:, j]) <= j_max[j] * (1 + 1e-9)),
        }
        seconds = {k: float(np.count_nonzero(b) * period) for k, b in series.items()}
        first = {k: (float(t[np.argmax(b)]) if b.any() else None) for k, b in series.items()}
        finite = lambda x: float(np.max(np.abs(x))) if np.isfinite(x).all() else math.inf
        out.append(RangeCheck(name, float(lo[j]), float(hi[j]), float(v_max[j]), float(a_max[j]), float(j_max[j]),
                              float(np.min(p)) if np.isfinite(p).all() else -math.inf,
                              float(np.max(p)) if np.isfinite(p).all() else math.inf,
                              finite(velocity[:, j]), finite(acceleration[:, j]), finite(jerk[:, j]), seconds, first))
    return tuple(out)
