"""What every actuator tracker takes and returns.

A tracker turns the actuator references that inverse kinematics asks for (the wish) into the
motion the actuators can really make. Coordinates are whatever the platform's actuators are (leg
lengths [m] for the pneumatic platform); units below say m for brevity.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

__all__ = ["TrackedMotion", "Tracker"]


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
