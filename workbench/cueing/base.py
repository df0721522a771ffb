"""What every motion cueing algorithm takes and returns."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from workbench.sources.motion import MotionSignal

if TYPE_CHECKING:
    from workbench.platforms.base import AxisMotion

__all__ = ["CueingAlgorithm", "CueingResult", "PlatformMotion"]


@dataclass(frozen=True, eq=False)
class PlatformMotion:
    """Desired motion of the platform reference point, relative to its neutral pose.

    All arrays are (N, 3). Position, velocity and acceleration are in the inertial base frame
    [m, m/s, m/s^2]; orientation is roll, pitch, yaw (R = Rz(yaw) Ry(pitch) Rx(roll)) [rad] with
    Euler-angle rates [rad/s] and accelerations [rad/s^2].
    """

    t_s: np.ndarray
    position_m: np.ndarray
    velocity_mps: np.ndarray
    acceleration_mps2: np.ndarray
    euler_rad: np.ndarray
    euler_rate_radps: np.ndarray
    euler_acc_radps2: np.ndarray

    def __post_init__(self) -> None:
        n = self.t_s.shape[0]
        for name in ("position_m", "velocity_mps", "acceleration_mps2", "euler_rad", "euler_rate_radps",
                     "euler_acc_radps2"):
            arr = getattr(self, name)
            if arr.shape != (n, 3):
                raise ValueError(f"PlatformMotion.{name}: expected shape ({n}, 3), got {arr.shape}")


@dataclass(frozen=True, eq=False)
class CueingResult:
    """Output of a cueing algorithm.

    motion: the desired platform motion.
    desired_cues: (N, 6) the cues the algorithm means the rider to feel (specific force [m/s^2],
        angular velocity [rad/s]), against which the felt cues' fidelity is judged.
    channels: named (N,) or (N, k) intermediate signals for plots and diagnostics; every
        algorithm gives "tilt_euler_rate_radps" (N, 3), the tilt coordination's Euler rates.
    columns: named (N,) signals for the run's timeseries.csv.
    code_path: which implementation ran the algorithm's recursion, for the report.
    axes: where the algorithm planned the platform's axes themselves (a serial robot's joint-space
        plan, whose ``motion`` is then the head path it makes): their motion, realised as it is
        (``Platform.realise_axes``, no inverse kinematics); None: ``motion`` is the command.
    """

    motion: PlatformMotion
    desired_cues: np.ndarray
    channels: dict[str, np.ndarray] = field(default_factory=dict)
    columns: dict[str, np.ndarray] = field(default_factory=dict)
    code_path: dict[str, str] = field(default_factory=dict)
    axes: AxisMotion | None = None


class CueingAlgorithm(ABC):
    """Turns vehicle motion into a desired platform motion.

    Contract (tests/test_contracts.py, over every registered algorithm): output shapes match
    the input, everything is finite, and a vehicle at rest gives a platform at rest in its
    neutral pose.
    """

    params: object
    """The algorithm's parameters, resolved (as the report lists them)."""

    @abstractmethod
    def run(self, signal: MotionSignal) -> CueingResult:
        """Cue a uniformly sampled signal (raises InputError if it is not uniform)."""

    def blocks(self, signal: MotionSignal, size: int) -> Iterator[CueingResult] | None:
        """``run``'s command block by block, of samples [0, size), [size, 2 size), ... (the last
        shorter), each carrying on from the one before: a long run in bounded memory
        (``workbench.blocks``). None where the algorithm cues only whole signals."""
        return None
