"""What every motion platform offers the chain, and what it returns.

A ``Platform`` realises a cueing algorithm's motion command (``PlatformMotion``, relative to the
neutral pose) as motion of its actuated axes (legs, joints), with everything that stands between
wish and motion inside it (inverse kinematics, tracking, a robot's closed-loop IK and its joint
safety step), and says what the rider feels on that motion. ``workbench.chain`` does the rest
(limits, fidelity, perception) the same way for every platform.

Contract (tests/test_contracts.py runs it over every registered platform): a neutral command
leaves every axis at rest in its neutral position and the rider feeling (0, 0, g); output shapes
and units as documented here; everything finite; a small command stays inside every limit.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from workbench.cueing.base import PlatformMotion
from workbench.evaluation.limits import Axis

__all__ = ["DOFS", "AxisMotion", "Deviation", "Platform", "Pose", "Realisation", "felt_cues"]

DOFS = ("x", "y", "z", "roll", "pitch", "yaw")
"""A pose's degrees of freedom: position (frame A) and Euler angles R = Rz(yaw) Ry(pitch) Rx(roll)."""


@dataclass(frozen=True, eq=False)
class AxisMotion:
    """Sampled motion of a platform's n axes: t_s (N,) [s]; position, velocity, acceleration
    (N, n) in each axis' unit u (m or rad) per s^0, s^1, s^2."""

    t_s: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


@dataclass(frozen=True, eq=False)
class Pose:
    """Pose of the rider's reference point in the base frame: position_m (N, 3); euler_rad (N, 3)
    roll, pitch, yaw with R = Rz(yaw) Ry(pitch) Rx(roll) mapping rider-frame vectors to the base."""

    position_m: np.ndarray
    euler_rad: np.ndarray


@dataclass(frozen=True, eq=False)
class Deviation:
    """How far the motion made is from the motion commanded, per sample: ``series`` (N,) in
    ``unit``; ``tolerance``: the study's [tolerances] key that bounds its peak (None: reported
    only)."""

    series: np.ndarray
    unit: str
    tolerance: str | None = None


@dataclass(frozen=True, eq=False)
class Realisation:
    """What a platform made of a motion command.

    motion: the axes' motion over the run, the one checked against the limits.
    felt_cues: (N, 6) specific force [m/s^2] and angular velocity [rad/s] at the rider's
        reference point on that motion, rider frame.
    pose, commanded_pose: the pose made and the pose commanded (neutral + command).
    phases: motions before and after the run (e.g. from and back to park), checked too.
    reference: the axes' own wish (inverse kinematics of the command) where a tracker stands
        between wish and motion; checked for information (how feasible the wish was).
    commanded_cues: (N, 6) cues of the commanded motion on ideal axes, where they differ from
        the felt ones by more than kinematics (a tracker).
    deviations: named gaps between motion made and commanded (the robot's head lag, a leg's gap
        behind its reference).
    braking: (N, n) samples in which a safety filter overrode an axis to stay in range.
    notes: sentences for the report (e.g. degrees of freedom the platform drops).
    code_path: which implementation ran each part (compiled or Python), for the report.
    diagnostics: the platform's own figures for the report (JSON-ready), e.g. how far from a
        singularity the motion came.
    """

    motion: AxisMotion
    felt_cues: np.ndarray
    pose: Pose
    commanded_pose: Pose
    phases: dict[str, AxisMotion] = field(default_factory=dict)
    reference: AxisMotion | None = None
    commanded_cues: np.ndarray | None = None
    deviations: dict[str, Deviation] = field(default_factory=dict)
    braking: np.ndarray | None = None
    notes: tuple[str, ...] = ()
    code_path: dict[str, str] = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)


def felt_cues(rotation: np.ndarray, acceleration_mps2: np.ndarray, angular_velocity_radps: np.ndarray,
              gravity_mps2: float) -> np.ndarray:
    """(N, 6) cues in the rider frame from its rotation (N, 3, 3) (rider -> base) and its linear
    acceleration and angular velocity (N, 3) in the base frame: f = R^T (a - (0, 0, -g)), R^T omega;
    column-major (each cue one contiguous series)."""
    cues = np.empty((len(rotation), 6), order="F")
    gravity = np.array([0.0, 0.0, gravity_mps2])
    np.einsum("nji,nj->ni", rotation, acceleration_mps2 + gravity, out=cues[:, :3])
    np.einsum("nji,nj->ni", rotation, angular_velocity_radps, out=cues[:, 3:])
    return cues


def commanded_pose(neutral_position_m: np.ndarray, motion: PlatformMotion) -> Pose:
    """The pose a command asks for: the neutral position plus the command's displacement."""
    return Pose(neutral_position_m + motion.position_m, motion.euler_rad)


class Platform(ABC):
    """A motion platform in the chain.

    axes: every actuated axis with its unit, neutral position and limits. axis_kind: what an axis
    is called in reports ("actuator", "joint"). control_period_s: the fixed period the platform
    runs at (the chain resamples the input to it), or None to run at the input's period.
    """

    axes: tuple[Axis, ...]
    axis_kind: str = "actuator"
    control_period_s: float | None = None
    realised_dofs: tuple[str, ...] = DOFS
    """The commanded degrees of freedom the platform realises (the others it drops)."""
    blockwise: bool = False
    """Whether ``realise`` of a command's blocks one after the other makes the whole command's
    motion, block by block (no state carried, no phases, references nor deviations; its figures
    over the run from the blocks' by ``merged_diagnostics``): a long run then goes in blocks
    (``workbench.blocks``)."""

    @property
    @abstractmethod
    def neutral_position_m(self) -> np.ndarray:
        """(3,) the rider's reference point in the neutral pose, base frame [m]."""

    @abstractmethod
    def realise(self, motion: PlatformMotion, gravity_mps2: float) -> Realisation:
        """Realise the command ``motion`` (relative to the neutral pose; sampled uniformly)."""

    def merged_diagnostics(self, parts: list[dict]) -> dict:
        """The ``Realisation.diagnostics`` of a run from those of its blocks, in time order
        (a blockwise platform's run in blocks)."""
        if any(parts):
            raise NotImplementedError(f"{type(self).__name__} does not merge its figures over blocks")
        return {}

    def realise_axes(self, motion: AxisMotion, gravity_mps2: float) -> Realisation:
        """Realise a motion planned in the axes themselves (a serial robot's joint-space optimum):
        the axes move as given, no inverse kinematics. Platforms planned in pose space (whose
        inverse kinematics is exact) do not take one."""
        raise NotImplementedError(f"{type(self).__name__} takes pose commands only")
