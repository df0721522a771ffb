"""One study through the whole chain.

vehicle motion -> cueing -> platform inverse kinematics (the actuator references, "the wish")
-> tracking (what the actuators can do; optional servo lag) -> forward kinematics (the motion
the platform really makes) -> evaluation (limits on that motion, cues the rider feels).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from workbench.cueing.base import CueingResult
from workbench.errors import InputError
from workbench.evaluation.fidelity import AxisFidelity, cue_fidelity
from workbench.evaluation.limits import LimitCheck, check_limits
from workbench.evaluation.perception import PerceptionResult, evaluate_perception
from workbench.platforms.base import Platform, PlatformTrajectory
from workbench.sources.motion import MotionSignal
from workbench.study import Study
from workbench.tracking.base import TrackedMotion
from workbench.tracking.ruckig_tracker import RuckigTracker
from workbench.tracking.servo import apply_servo

__all__ = ["PerceptionResult", "RunResult", "TrackingResult", "run_study"]


@dataclass(frozen=True, eq=False)
class TrackingResult:
    """What the tracker made of the references (present when the study's tracker is not ideal).

    tracked: tracker output over the run; actuated: after the servo lag (same as tracked without
    one). phases: the start (park -> start of the reference) and park (stop, then back to park)
    motions of the actuators, after the servo. reference_limits: the references checked against
    the limits (how feasible the wish was). cues: cues of the reference platform motion versus
    the cues felt on the tracked motion.
    """

    tracked: TrackedMotion
    actuated: TrackedMotion
    phases: dict[str, TrackedMotion]
    phase_limits: dict[str, LimitCheck]
    reference_limits: LimitCheck
    reference_cues: np.ndarray
    cues: tuple[AxisFidelity, ...]


@dataclass(frozen=True, eq=False)
class RunResult:
    """Everything one run computed.

    reference: platform motion commanded by the cueing (ideal actuators).
    trajectory: motion the platform makes (equals reference with the ideal tracker).
    desired_cues: (N, 6) scaled vehicle cues (fx, fy, fz [m/s^2], wx, wy, wz [rad/s]), vehicle frame.
    felt_cues: (N, 6) the cues at the platform centroid on ``trajectory``, platform frame.
    fidelity: felt versus desired (scaled) cues; vehicle_fidelity: felt versus the unscaled
    vehicle cues (what a tuning that also moves the scale factors must compare with).
    limits: ``trajectory``'s actuators against the limits over the run.
    """

    study: Study
    signal: MotionSignal
    cueing: CueingResult
    reference: PlatformTrajectory
    trajectory: PlatformTrajectory
    rest_actuator_m: np.ndarray
    actuator_names: tuple[str, ...]
    limits: LimitCheck
    desired_cues: np.ndarray
    felt_cues: np.ndarray
    fidelity: tuple[AxisFidelity, ...]
    vehicle_fidelity: tuple[AxisFidelity, ...]
    perception: PerceptionResult
    tracking: TrackingResult | None = field(default=None)

    @property
    def passed(self) -> bool:
        """True only if no actuator exceeds a limit in the run or in the start and park phases."""
        phases = self.tracking.phase_limits.values() if self.tracking else ()
        return self.limits.passed and all(c.passed for c in phases)


def _cues(traj: PlatformTrajectory, gravity_mps2: float) -> np.ndarray:
    return np.hstack([traj.felt_specific_force_mps2(gravity_mps2), traj.felt_angular_velocity_radps()])


def run_study(study: Study, signal: MotionSignal | None = None) -> RunResult:
    """Simulate ``study`` (on ``signal`` if given, else on the study's own input)."""
    signal = signal if signal is not None else study.load_signal()
    platform = study.make_platform()
    g = study.cueing.gravity_mps2
    rest = platform.rest_actuator_m
    try:
        tracker = study.make_tracker(rest, signal.period_s)
        cueing = study.make_cueing().run(signal)
        reference = platform.realise(cueing.motion)
    except InputError as exc:
        raise InputError(f"{study.path}: {exc}") from None
    names = platform.actuator_names

    def check(t, motion_p, motion_v, motion_a):
        return check_limits(t, names, rest, motion_p, motion_v, motion_a, study.limits)

    tracking = None
    trajectory = reference
    if isinstance(tracker, RuckigTracker):
        tracking, trajectory = _track(study, platform, tracker, reference, check, signal.period_s)
    limits = check(trajectory.t_s, trajectory.actuator_m, trajectory.actuator_mps, trajectory.actuator_mps2)
    desired = np.hstack([cueing.scaled_specific_force_mps2, cueing.scaled_angular_velocity_radps])
    felt = _cues(trajectory, g)
    fidelity = cue_fidelity(desired, felt, signal.period_s)
    vehicle = np.hstack([signal.specific_force_mps2, signal.angular_velocity_radps])
    vehicle_fidelity = cue_fidelity(vehicle, felt, signal.period_s)
    perception = evaluate_perception(study.perception, vehicle, felt, cueing.channels["tilt_euler_rate_radps"],
                                     signal.period_s)
    return RunResult(study, signal, cueing, reference, trajectory, rest, names, limits, desired, felt, fidelity,
                     vehicle_fidelity, perception, tracking)


def _track(study: Study, platform: Platform, tracker: RuckigTracker, reference: PlatformTrajectory, check, period_s):
    rest = platform.rest_actuator_m
    park = np.array(study.tracking.park_m) if study.tracking.park_m is not None else rest
    t = reference.t_s
    run = tracker.track(t, reference.actuator_m, reference.actuator_mps, reference.actuator_mps2)
    start = tracker.move(0.0, park, run.position_m[0])
    start = TrackedMotion(start.t_s - start.t_s[-1] + t[0], start.position_m, start.velocity_mps,
                          start.acceleration_mps2, start.jerk_mps3, start.braking)
    stop = tracker.stop(t[-1], run.position_m[-1], run.velocity_mps[-1], run.acceleration_mps2[-1])
    back = tracker.move(stop.t_s[-1], stop.position_m[-1], park)
    whole = start.concatenated(run).concatenated(stop).concatenated(back)
    if study.tracking.has_servo:
        whole = apply_servo(study.tracking.servo, whole, period_s)
    i0, i1 = len(start.t_s) - 1, len(start.t_s) - 1 + len(t)
    part = lambda a, b: TrackedMotion(*(x[a:b] for x in (whole.t_s, whole.position_m, whole.velocity_mps,
                                                          whole.acceleration_mps2, whole.jerk_mps3, whole.braking)))
    actuated = part(i0, i1)
    phases = {"start": part(0, i0 + 1), "park": part(i1 - 1, len(whole.t_s))}
    phase_limits = {k: check(m.t_s, m.position_m, m.velocity_mps, m.acceleration_mps2) for k, m in phases.items()}
    try:
        trajectory = platform.follow(t, actuated.position_m, actuated.velocity_mps, actuated.acceleration_mps2)
    except InputError as exc:
        raise InputError(f"{study.path}: {exc}") from None
    g = study.cueing.gravity_mps2
    reference_cues = _cues(reference, g)
    result = TrackingResult(
        run, actuated, phases, phase_limits,
        check(t, reference.actuator_m, reference.actuator_mps, reference.actuator_mps2),
        reference_cues, cue_fidelity(reference_cues, _cues(trajectory, g), period_s),
    )
    return result, trajectory
