"""Parallel platforms: legs between a base and a moving top, one actuator per leg.

The chain of every parallel platform is the same: inverse kinematics of the command (the
actuator references, "the wish") -> tracking (what the actuators can do, with an optional servo
lag; with tracker = "ideal" the legs follow their references exactly) -> forward kinematics of
the actuators' motion (the motion the top really makes) -> the cues felt at the top's reference
point. A parallel platform module supplies ``LegKinematics``; ``ParallelPlatform`` is the rest.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from workbench.config import MAX_SIZE_M, build, check_positive, to_table
from workbench.cueing.base import PlatformMotion
from workbench.errors import InputError
from workbench.evaluation.limits import Axis, AxisLimits
from workbench.platforms.base import (
    AxisMotion,
    Deviation,
    Platform,
    Pose,
    Realisation,
    commanded_pose,
    felt_cues,
)
from workbench.rotations import rotation_zyx
from workbench.tracking.base import TrackedMotion
from workbench.tracking.ruckig_tracker import RuckigTracker
from workbench.tracking.servo import apply_servo
from workbench.tracking.spec import TrackingSpec, parse_actuator_limits, parse_tracking

__all__ = ["LegKinematics", "ParallelPlatform", "ParallelPlatformSpec", "PlatformTrajectory",
           "check_joints", "check_sizes"]


def check_joints(name: str, points, count: int) -> np.ndarray:
    """``points`` as a (count, 3) array [m], or one ``InputError`` naming ``name``: not ``count``
    finite [x, y, z] points, one beyond ``MAX_SIZE_M``, or two joints within 1 mm."""
    arr = np.asarray(points, dtype=float)
    if arr.shape != (count, 3) or not np.isfinite(arr).all():
        raise InputError(f"{name}: expected {count} finite [x, y, z] points")
    far = np.abs(arr).max(axis=1)
    if far.max() > MAX_SIZE_M:
        raise InputError(f"{name}: joint {int(np.argmax(far)) + 1} is {far.max():g} m out, beyond "
                         f"{MAX_SIZE_M:g} m (a unit other than metres?)")
    gaps = np.linalg.norm(arr[:, None] - arr[None], axis=2) + np.eye(count)
    if gaps.min() < 1e-3:
        i, j = np.unravel_index(np.argmin(gaps), gaps.shape)
        raise InputError(f"{name}: joints {i + 1} and {j + 1} coincide (less than 1 mm apart)")
    return arr


def check_sizes(geometry, *names: str) -> None:
    """Each of ``geometry``'s fields ``names`` a length in (0, ``MAX_SIZE_M``] [m]."""
    check_positive(geometry, *names)
    for name in names:
        if getattr(geometry, name) > MAX_SIZE_M:
            raise InputError(f"{name}: {getattr(geometry, name):g} m is beyond {MAX_SIZE_M:g} m (a unit "
                             "other than metres?)")


@dataclass(frozen=True, eq=False)
class PlatformTrajectory:
    """The motion a parallel platform's top makes.

    t_s: (N,) [s]. Pose of the top frame B at its reference point in the base frame A:
    position_m, velocity_mps, acceleration_mps2 (N, 3); euler_rad (N, 3) roll, pitch, yaw (ZYX);
    angular_velocity_radps, angular_acceleration_radps2 (N, 3) in frame A.
    Actuators: actuator_m, actuator_mps, actuator_mps2 (N, n_actuators), leg lengths.
    diagnostics: the kinematics' own figures for the report (e.g. forward-kinematics convergence,
    distance from singularity), JSON-ready.
    body_frame: where the kinematics computed them, (P'', omega, e_z) in frame B (N, 3) each, from
    which the felt cues follow without rotating again.
    """

    t_s: np.ndarray
    position_m: np.ndarray
    velocity_mps: np.ndarray
    acceleration_mps2: np.ndarray
    euler_rad: np.ndarray
    angular_velocity_radps: np.ndarray
    angular_acceleration_radps2: np.ndarray
    actuator_m: np.ndarray
    actuator_mps: np.ndarray
    actuator_mps2: np.ndarray
    diagnostics: dict = field(default_factory=dict)
    body_frame: tuple | None = None

    def felt_cues(self, gravity_mps2: float) -> np.ndarray:
        """(N, 6) specific force f = R^T (a + g e_z) and angular velocity at the reference point,
        frame B."""
        if self.body_frame is not None:
            acc_b, omega_b, ez_b = self.body_frame
            cues = np.empty((len(acc_b), 6), order="F")   # each cue one contiguous series
            np.multiply(ez_b, gravity_mps2, out=cues[:, :3])
            cues[:, :3] += acc_b
            cues[:, 3:] = omega_b
            return cues
        return felt_cues(rotation_zyx(self.euler_rad), self.acceleration_mps2, self.angular_velocity_radps,
                         gravity_mps2)


class LegKinematics(ABC):
    """Kinematics of a parallel platform: actuator (leg) space with exact derivatives.

    Contract (tests/test_contracts.py): the neutral command puts every leg at its rest length with
    zero rate; forward kinematics inverts inverse kinematics; leg rates and accelerations agree
    with finite differences.
    """

    actuator_names: tuple[str, ...]
    realised_dofs: tuple[str, ...] = ("x", "y", "z", "roll", "pitch", "yaw")
    notes: tuple[str, ...] = ()
    """Sentences for the report, e.g. which commanded degrees of freedom the mechanism drops."""

    @property
    @abstractmethod
    def rest_actuator_m(self) -> np.ndarray:
        """(n_actuators,) leg lengths in the neutral pose [m]."""

    @property
    @abstractmethod
    def neutral_position_m(self) -> np.ndarray:
        """(3,) the top's reference point in the neutral pose, base frame [m]."""

    @abstractmethod
    def inverse_kinematics(self, motion: PlatformMotion, diagnose: bool = True) -> PlatformTrajectory:
        """The top's motion for the command (the degrees of freedom it can produce; dependent
        motion included) and the legs' lengths, rates and accelerations, exactly; ``diagnose``:
        with the kinematics' figures of that pose in ``diagnostics`` (False where the report
        gives another pose's: behind a tracker, the pose the legs make)."""

    def merged_diagnostics(self, parts: list[dict]) -> dict:
        """``inverse_kinematics``' figures (``diagnostics``) of a run from those of its blocks,
        in time order (a run in blocks); kinematics that give none give none."""
        if any(parts):
            raise NotImplementedError(f"{type(self).__name__} does not merge its figures over blocks")
        return {}

    @abstractmethod
    def forward_kinematics(self, actuator_m: np.ndarray) -> np.ndarray:
        """(N, n_actuators) leg lengths -> (N, n_dof) independent coordinates."""

    # Optional: ``symbolic(position, velocity, acceleration, euler, euler_rate, euler_acc,
    # gravity_mps2) -> (legs (3 n,), felt (6,))``, the CasADi model of one sample (command jets as
    # 3-vectors about neutral -> leg lengths, rates, accelerations and the felt cues), which puts
    # the platform in the CasADi model of the chain (``tuning.casadi_model``: refinement, the
    # compiled path).

    @abstractmethod
    def follow(self, t_s: np.ndarray, actuator_m: np.ndarray, actuator_mps: np.ndarray,
               actuator_mps2: np.ndarray) -> PlatformTrajectory:
        """The trajectory the top makes when the legs move as given (pose by forward
        kinematics, twist and its derivative exactly)."""


def _axes_motion(m: TrackedMotion) -> AxisMotion:
    return AxisMotion(m.t_s, m.position_m, m.velocity_mps, m.acceleration_mps2)


class ParallelPlatform(Platform):
    """A parallel platform in the chain: ``kinematics``, per-leg ``limits`` (about the rest
    lengths) and the ``tracking`` of the legs."""

    axis_kind = "actuator"

    def __init__(self, kinematics: LegKinematics, limits: tuple[AxisLimits, ...], tracking: TrackingSpec):
        self.kinematics = kinematics
        self.tracking = tracking
        self.realised_dofs = kinematics.realised_dofs
        rest = kinematics.rest_actuator_m
        self.axes = tuple(Axis(name, f"l{j + 1}", "m", float(rest[j]), lim)
                          for j, (name, lim) in enumerate(zip(kinematics.actuator_names, limits)))

    @property
    def neutral_position_m(self) -> np.ndarray:
        return self.kinematics.neutral_position_m

    @property
    def blockwise(self) -> bool:
        """Ideal legs: no state from sample to sample."""
        return self.tracking.tracker == "ideal"

    def merged_diagnostics(self, parts: list[dict]) -> dict:
        return self.kinematics.merged_diagnostics(parts)

    def tracker(self, period_s: float) -> RuckigTracker | None:
        """The legs' tracker at ``period_s`` (None: ideal, the legs follow their references)."""
        spec = self.tracking
        return None if spec.tracker == "ideal" else RuckigTracker(spec.limits, period_s, spec.preview_s)

    def realise(self, motion: PlatformMotion, gravity_mps2: float) -> Realisation:
        kin = self.kinematics
        duration = float(motion.t_s[-1] - motion.t_s[0])
        period = duration / (len(motion.t_s) - 1)
        tracker = self.tracker(period)
        if tracker is not None and tracker.preview_s > duration:
            raise InputError(f"tracking.preview_s: {tracker.preview_s:g} s is longer than the input "
                             f"({duration:g} s): the legs would aim past its end")
        reference = kin.inverse_kinematics(motion, diagnose=tracker is None)
        wish = AxisMotion(reference.t_s, reference.actuator_m, reference.actuator_mps,
                          reference.actuator_mps2)
        common = {"commanded_pose": commanded_pose(kin.neutral_position_m, motion), "notes": kin.notes}
        kinematics = {"kinematics": kin.code_path} if hasattr(kin, "code_path") else {}
        if tracker is None:
            return Realisation(wish, reference.felt_cues(gravity_mps2),
                               Pose(reference.position_m, reference.euler_rad),
                               code_path={**kinematics, "tracking": "ideal (no actuator dynamics)"},
                               diagnostics=reference.diagnostics, **common)
        tracked, actuated, phases = self._track(tracker, reference, period)
        trajectory = kin.follow(reference.t_s, actuated.position_m, actuated.velocity_mps,
                                actuated.acceleration_mps2)
        # each leg as it moves (after the servo) behind its reference: a servo lag is a gap too
        gaps = {f"{a.name}.gap": Deviation(actuated.position_m[:, j] - reference.actuator_m[:, j], "m",
                                           "max_gap_m") for j, a in enumerate(self.axes)}
        # How well forward kinematics found the pose of the legs' lengths: the pose's own legs
        # against them.
        residual = np.max(np.abs(trajectory.actuator_m - actuated.position_m), axis=1)
        gaps["forward_kinematics.residual"] = Deviation(residual, "m", "max_fk_residual_m")
        native = "compiled (ruckig_filter.cpp)" if tracker.native else "Python"
        return Realisation(
            _axes_motion(actuated), trajectory.felt_cues(gravity_mps2),
            Pose(trajectory.position_m, trajectory.euler_rad),
            phases={k: _axes_motion(m) for k, m in phases.items()}, reference=wish,
            commanded_cues=reference.felt_cues(gravity_mps2), deviations=gaps, braking=tracked.braking,
            code_path={**kinematics, "tracking": f"Ruckig with safety filter, {native}"},
            diagnostics=trajectory.diagnostics, **common)

    def _track(self, tracker: RuckigTracker, reference: PlatformTrajectory, period_s: float):
        """(tracked, actuated, phases): the tracker's output over the run, the same after the
        servo lag, and the start (park -> start of the reference) and park (stop, then back to
        park) motions after the servo."""
        spec = self.tracking
        rest = self.kinematics.rest_actuator_m
        park = np.array(spec.park_m) if spec.park_m is not None else rest
        t = reference.t_s
        run = tracker.track(t, reference.actuator_m, reference.actuator_mps, reference.actuator_mps2)
        start = tracker.move(0.0, park, run.position_m[0])
        start = TrackedMotion(start.t_s - start.t_s[-1] + t[0], start.position_m, start.velocity_mps,
                              start.acceleration_mps2, start.jerk_mps3, start.braking)
        stop = tracker.stop(t[-1], run.position_m[-1], run.velocity_mps[-1], run.acceleration_mps2[-1])
        back = tracker.move(stop.t_s[-1], stop.position_m[-1], park)
        whole = start.concatenated(run).concatenated(stop).concatenated(back)
        if spec.has_servo:
            whole = apply_servo(spec.servo, whole, period_s)
        i0, i1 = len(start.t_s) - 1, len(start.t_s) - 1 + len(t)
        fields = ("t_s", "position_m", "velocity_mps", "acceleration_mps2", "jerk_mps3", "braking")
        part = lambda a, b: TrackedMotion(*(getattr(whole, f)[a:b] for f in fields))
        phases = {"start": part(0, i0 + 1), "park": part(i1 - 1, len(whole.t_s))}
        return run, part(i0, i1), phases


@dataclass(frozen=True)
class ParallelPlatformSpec:
    """The spec of a parallel platform (``registry.PLATFORMS``): ``[platform]`` read into the
    geometry dataclass ``platform_tables[""]``, each leg's ``[limits]`` about its neutral length
    and the ``[tracking]`` of the legs. A platform module subclasses it with ``type``,
    ``platform_tables``, ``kinematics`` (its ``LegKinematics`` class, built from the geometry) and
    ``n_actuators``, and may add ``check`` (geometry checks beyond the dataclass's own)."""

    geometry: object
    limits: tuple[AxisLimits, ...]
    tracking: TrackingSpec

    type: ClassVar[str]
    platform_tables: ClassVar[dict[str, type]]
    kinematics: ClassVar[type]
    n_actuators: ClassVar[int]
    sections: ClassVar[tuple[str, ...]] = ("limits", "tracking")
    """Top-level study sections this platform reads besides [platform]."""
    default_cueing: ClassVar[str] = "classical"
    tolerances: ClassVar[dict[str, float]] = {"max_gap_m": 0.01, "max_fk_residual_m": 1e-9}
    """Tolerances of the deviations ([tolerances] keys, with defaults): max_gap_m, how far a
    tracked leg, as it moves (after its servo lag), may fall behind its reference [m] (10 % of a
    0.1 m stroke, an assumption);
    max_fk_residual_m, the largest leg-length error of the pose forward kinematics finds for the
    tracked legs [m]."""

    @classmethod
    def check(cls, kinematics: LegKinematics, where: str) -> None:
        """Checks of the built kinematics beyond the geometry dataclass's own (InputError
        naming ``where`` and the key)."""

    @classmethod
    def parse(cls, platform: dict, sections: dict, where: str):
        """Validate ``[platform]`` (without ``type``) and ``sections`` ({"limits": ..., "tracking": ...})."""
        geometry = build(cls.platform_tables[""], platform, f"{where}: platform")
        try:
            kinematics = cls.kinematics(geometry)
        except InputError as exc:
            raise InputError(f"{where}: platform: {exc}") from None
        cls.check(kinematics, f"{where}: platform")
        rest = kinematics.rest_actuator_m
        limits = parse_actuator_limits(sections.get("limits", {}), rest, f"{where}: limits")
        tracking = parse_tracking(sections.get("tracking", {}), rest, limits, f"{where}: tracking")
        return cls(geometry, limits, tracking)

    def build(self) -> ParallelPlatform:
        return ParallelPlatform(self.kinematics(self.geometry), self.limits, self.tracking)

    def as_table(self) -> dict:
        """The parameters as report.json lists them."""
        return {"type": self.type, **to_table(self.geometry),
                "limits": [to_table(lim) for lim in self.limits], "tracking": to_table(self.tracking)}
