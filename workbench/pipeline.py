"""One study through the whole chain: vehicle motion -> cueing -> platform -> evaluation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.cueing.base import CueingResult
from workbench.errors import InputError
from workbench.evaluation.fidelity import AxisFidelity, cue_fidelity
from workbench.evaluation.limits import LimitCheck, check_limits
from workbench.platforms.base import PlatformTrajectory
from workbench.sources.motion import MotionSignal
from workbench.study import Study

__all__ = ["RunResult", "run_study"]


@dataclass(frozen=True, eq=False)
class RunResult:
    """Everything one run computed.

    desired_cues: (N, 6) scaled vehicle cues (fx, fy, fz [m/s^2], wx, wy, wz [rad/s]), vehicle frame.
    felt_cues: (N, 6) the same cues reproduced at the platform centroid, platform frame.
    """

    study: Study
    signal: MotionSignal
    cueing: CueingResult
    trajectory: PlatformTrajectory
    rest_actuator_m: np.ndarray
    actuator_names: tuple[str, ...]
    limits: LimitCheck
    desired_cues: np.ndarray
    felt_cues: np.ndarray
    fidelity: tuple[AxisFidelity, ...]

    @property
    def passed(self) -> bool:
        return self.limits.passed


def run_study(study: Study, signal: MotionSignal | None = None) -> RunResult:
    """Simulate ``study`` (on ``signal`` if given, else on the study's own input)."""
    signal = signal if signal is not None else study.load_signal()
    platform = study.make_platform()
    try:
        cueing = study.make_cueing().run(signal)
        traj = platform.realise(cueing.motion)
    except InputError as exc:
        raise InputError(f"{study.path}: {exc}") from None
    rest = platform.rest_actuator_m
    limits = check_limits(
        traj.t_s, platform.actuator_names, rest, traj.actuator_m, traj.actuator_mps, traj.actuator_mps2, study.limits
    )
    desired = np.hstack([cueing.scaled_specific_force_mps2, cueing.scaled_angular_velocity_radps])
    felt = np.hstack([traj.felt_specific_force_mps2(study.cueing.gravity_mps2), traj.felt_angular_velocity_radps()])
    return RunResult(
        study, signal, cueing, traj, rest, platform.actuator_names, limits, desired, felt, cue_fidelity(desired, felt)
    )
