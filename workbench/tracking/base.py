"""What every actuator tracker takes and returns.

A tracker turns the actuator references that inverse kinematics asks for (the wish) into the
motion the actuators can really make. Coordinates are whatever the platform's actuators are (leg
lengths [m] for the pneumatic platform); units below say m for brevity.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from workbench.errors import InputError

__all__ = ["AxisLimits", "TrackedMotion", "Tracker"]


@dataclass(frozen=True)
class AxisLimits:
    """Kinematic limits of one tracked axis: position range and symmetric rate limits."""

    min_position_m: float
    max_position_m: float
    max_velocity_mps: float
    max_acceleration_mps2: float
    max_jerk_mps3: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.min_position_m) and math.isfinite(self.max_position_m)):
            raise InputError("tracking: position range must be finite")
        if not self.min_position_m < self.max_position_m:
            raise InputError(f"tracking: empty position range [{self.min_position_m}, {self.max_position_m}]")
        for name in ("max_velocity_mps", "max_acceleration_mps2", "max_jerk_mps3"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"tracking.{name.removeprefix('max_')} must be a positive finite number, got {v!r}")


@dataclass(frozen=True, eq=False)
class TrackedMotion:
    """Sampled motion of n axes: (N,) times and (N, n) position, velocity, acceleration, jerk.

    jerk_mps3[k] is the mean jerk over [t_k, t_k+1] ((a[k+1] - a[k]) / dt; 0 on the last sample).
    braking[k] marks samples where the safety filter overrode tracking to stay inside the range.
    """

    t_s: np.ndarray
    position_m: np.ndarray
    velocity_mps: np.ndarray
    acceleration_mps2: np.ndarray
    jerk_mps3: np.ndarray
    braking: np.ndarray

    def concatenated(self, other: TrackedMotion) -> TrackedMotion:
        """This motion followed by ``other`` (whose first sample repeats this one's last)."""
        cat = lambda a, b: np.concatenate([a, b[1:]])
        jerk = np.concatenate([self.jerk_mps3[:-1], other.jerk_mps3])
        return TrackedMotion(
            cat(self.t_s, other.t_s),
            cat(self.position_m, other.position_m),
            cat(self.velocity_mps, other.velocity_mps),
            cat(self.acceleration_mps2, other.acceleration_mps2),
            jerk,
            cat(self.braking, other.braking),
        )


def mean_jerk(acceleration_mps2: np.ndarray, period_s: float) -> np.ndarray:
    """(a[k+1] - a[k]) / dt per sample, 0 on the last one."""
    jerk = np.zeros_like(acceleration_mps2)
    jerk[:-1] = np.diff(acceleration_mps2, axis=0) / period_s
    return jerk


class Tracker(ABC):
    """Follows (N, n) actuator references sampled every ``period_s``.

    Contract (tests/test_tracking.py): output shapes equal the input's, output is finite, and a
    feasible smooth reference is followed closely.
    """

    @abstractmethod
    def track(
        self, t_s: np.ndarray, position_m: np.ndarray, velocity_mps: np.ndarray, acceleration_mps2: np.ndarray
    ) -> TrackedMotion:
        """Motion of the axes over the reference's timeline, starting in the reference's first state."""


class IdealTracker(Tracker):
    """No actuator dynamics: the actuators follow the reference exactly (limits only checked)."""

    def track(self, t_s, position_m, velocity_mps, acceleration_mps2) -> TrackedMotion:
        period = float((t_s[-1] - t_s[0]) / (len(t_s) - 1))
        return TrackedMotion(
            t_s, position_m, velocity_mps, acceleration_mps2, mean_jerk(acceleration_mps2, period),
            np.zeros(position_m.shape, dtype=bool),
        )
