"""One study through the whole chain, for every platform and cueing algorithm.

vehicle motion -> cueing (the desired platform motion) -> platform (the axes' motion: inverse
kinematics, tracking or closed-loop IK, forward kinematics; the cues felt on it) -> evaluation
(every axis against its limits, the felt cues against the desired and the vehicle's, the
perceived cues) -> ``RunResult``.
"""

from __future__ import annotations

import functools
import weakref
from dataclasses import dataclass

import numpy as np

from workbench.budget import check_samples
from workbench.cueing.base import CueingResult
from workbench.errors import InputError
from workbench.evaluation.fidelity import AxisFidelity, ReproducedTransforms, cue_fidelity
from workbench.evaluation.limits import LimitCheck, check_axes
from workbench.evaluation.perception import (
    PerceptionResult,
    evaluate_perception,
    perceive,
    perception_code_path,
)
from workbench.platforms.base import DOFS, AxisMotion, Deviation, Platform, Realisation
from workbench.sources.motion import MotionSignal
from workbench.study import Study

__all__ = ["DeviationCheck", "RunFigures", "RunResult", "Verdict", "at_control_period", "check_command",
           "check_realisation", "pose_ranges", "run_study"]


@dataclass(frozen=True)
class DeviationCheck:
    """A deviation of the motion made from the motion commanded against its tolerance: peak
    |deviation| and tolerance [unit], and the first sample time beyond it (None: never)."""

    name: str
    unit: str
    peak: float
    tolerance: float
    first_exceeded_s: float | None

    @property
    def passed(self) -> bool:
        return self.first_exceeded_s is None


@dataclass(frozen=True)
class RunFigures:
    """The figures of a run's arrays that its report gives: ``pose_ranges`` {"commanded" and
    "made": {DOF: [lowest, highest]}} [m, rad]; ``deviations`` {name: {"unit", "peak", "rms",
    "tolerance"}}; ``braking_share`` {axis: share of samples the safety filter braked} or None;
    ``phase_durations_s`` {phase: duration [s]}."""

    pose_ranges: dict
    deviations: dict
    braking_share: dict | None
    phase_durations_s: dict


def pose_ranges(pose) -> dict[str, list[float]]:
    """{DOF: [lowest, highest]} of a ``Pose`` (its position [m] and Euler angles [rad])."""
    columns = [*pose.position_m.T, *pose.euler_rad.T]
    return {d: [float(c.min()), float(c.max())] for d, c in zip(DOFS, columns, strict=True)}


class Verdict:
    """PASS and its parts, from ``limits``, ``phase_limits`` and ``tolerances``."""

    @property
    def limits_passed(self) -> bool:
        """True only if no axis exceeds a limit on any sample of the run and of its phases."""
        return self.limits.passed and all(c.passed for c in self.phase_limits.values())

    @property
    def tolerances_passed(self) -> bool:
        """True only if the motion made stays within every tolerance of the motion commanded."""
        return all(c.passed for c in self.tolerances)

    @property
    def passed(self) -> bool:
        """The verdict: every limit held and the motion is the one asked for within tolerance."""
        return self.limits_passed and self.tolerances_passed


@dataclass(frozen=True, eq=False)
class RunResult(Verdict):
    """Everything one run computed.

    signal: the vehicle motion (resampled to the platform's control period if it has one).
    cueing, cueing_params: the cueing algorithm's output and its resolved parameters.
    realisation: what the platform made of the command (``platforms.base.Realisation``).
    limits: the axes' motion against their limits over the run; phase_limits: the same for the
    motions before and after the run; reference_limits: the axes' wish, where a tracker stands
    between (information: how feasible the wish was).
    tolerances: every deviation the platform bounds, against the study's tolerance for it.
    Computed when first read (a tuning trial reads only what its objectives need):
    fidelity: felt versus desired cues; vehicle_fidelity: felt versus the unscaled vehicle cues
    (what a tuning that also moves the scale factors compares with); commanded_fidelity: felt
    versus the cues of the commanded motion on ideal axes, where they differ; perception:
    vehicle and felt cues through the study's vestibular models.
    """

    study: Study
    signal: MotionSignal
    platform: Platform
    cueing: CueingResult
    cueing_params: object
    realisation: Realisation
    limits: LimitCheck
    phase_limits: dict[str, LimitCheck]
    reference_limits: LimitCheck | None
    tolerances: tuple[DeviationCheck, ...]

    @property
    def vehicle_cues(self) -> np.ndarray:
        """(N, 6) the unscaled vehicle cues (specific force, angular velocity)."""
        return self.signal.cues

    @functools.cached_property
    def fidelity(self) -> tuple[AxisFidelity, ...]:
        return cue_fidelity(self.desired_cues, self.felt_cues, self.signal.period_s, self._felt_transforms)

    @functools.cached_property
    def vehicle_fidelity(self) -> tuple[AxisFidelity, ...]:
        return cue_fidelity(self.vehicle_cues, self.felt_cues, self.signal.period_s, self._felt_transforms)

    @functools.cached_property
    def commanded_fidelity(self) -> tuple[AxisFidelity, ...] | None:
        commanded = self.realisation.commanded_cues
        return None if commanded is None else cue_fidelity(commanded, self.felt_cues, self.signal.period_s,
                                                           self._felt_transforms)

    @functools.cached_property
    def _felt_transforms(self) -> ReproducedTransforms:
        """The felt cues' transforms for the delays, shared by the three fidelities."""
        return ReproducedTransforms(self.felt_cues, self.signal.period_s)

    @functools.cached_property
    def perception(self) -> PerceptionResult:
        model, dt = self.study.perception, self.signal.period_s
        return evaluate_perception(model, self.vehicle_cues, self.felt_cues,
                                   self.cueing.channels["tilt_euler_rate_radps"], dt,
                                   _vehicle_perceived(self.signal, model, lambda: self.vehicle_cues))

    @property
    def t_s(self) -> np.ndarray:
        return self.signal.t_s

    @property
    def desired_cues(self) -> np.ndarray:
        """(N, 6) the cues the cueing means the rider to feel."""
        return self.cueing.desired_cues

    @property
    def felt_cues(self) -> np.ndarray:
        """(N, 6) the cues felt on the platform's motion (rider frame)."""
        return self.realisation.felt_cues

    @property
    def code_path(self) -> dict[str, str]:
        """Which implementation ran each part of the chain, for the report."""
        return {**self.cueing.code_path, **self.realisation.code_path,
                "perception": perception_code_path(self.study.perception, self.signal.period_s)}

    @property
    def notes(self) -> tuple[str, ...]:
        return self.realisation.notes

    @property
    def diagnostics(self) -> dict:
        return self.realisation.diagnostics

    @functools.cached_property
    def figures(self) -> RunFigures:
        real = self.realisation
        names = [a.name for a in self.platform.axes]
        return RunFigures(
            {"commanded": pose_ranges(real.commanded_pose), "made": pose_ranges(real.pose)},
            {name: {"unit": d.unit, "peak": float(np.max(np.abs(d.series))),
                    "rms": float(np.sqrt(np.mean(d.series ** 2))), "tolerance": d.tolerance}
             for name, d in real.deviations.items()},
            None if real.braking is None else {name: float(real.braking[:, j].mean())
                                               for j, name in enumerate(names)},
            {name: float(m.t_s[-1] - m.t_s[0]) for name, m in real.phases.items()})


def _check(platform: Platform, motion: AxisMotion) -> LimitCheck:
    return check_axes(motion.t_s, platform.axes, motion.position, motion.velocity, motion.acceleration)


def run_study(study: Study, signal: MotionSignal | None = None, platform: Platform | None = None,
              cueing: CueingResult | None = None, cueing_params: object = None) -> RunResult:
    """Simulate ``study`` on ``signal`` (default: the study's own input), on ``platform``
    (default: built from the study; pass one to reuse it over many signals). ``cueing``: a
    command computed elsewhere (e.g. the optimum) instead of the study's cueing algorithm's,
    made by ``cueing_params``. A command planned in the platform's axes (``CueingResult.axes``: a
    joint-space plan) is realised as it is (``Platform.realise_axes``)."""
    signal = study.load_signal() if signal is None else signal
    try:
        platform = study.platform.build() if platform is None else platform
        signal = at_control_period(signal, platform)
        if cueing is None:
            algorithm = study.cueing.build(platform, study)
            cueing, cueing_params = algorithm.run(signal), algorithm.params
        check_command(cueing)
        gravity = study.cueing.gravity_mps2
        real = (platform.realise(cueing.motion, gravity) if cueing.axes is None
                else platform.realise_axes(cueing.axes, gravity))
        check_realisation(real, platform)
    except InputError as exc:
        raise InputError(f"{study.path}: {exc}") from None
    tolerances = {**study.platform.tolerances, **study.tolerances}
    checks = tuple(_tolerance_check(name, d, tolerances[d.tolerance], signal.t_s)
                   for name, d in real.deviations.items() if d.tolerance is not None)
    return RunResult(
        study, signal, platform, cueing, cueing_params, real, _check(platform, real.motion),
        {name: _check(platform, m) for name, m in real.phases.items()},
        None if real.reference is None else _check(platform, real.reference), checks)


def at_control_period(signal: MotionSignal, platform: Platform) -> MotionSignal:
    """``signal`` resampled to the platform's control period, where it has one."""
    period = platform.control_period_s
    if period is None or abs(signal.period_s - period) <= 1e-9 * period:
        return signal
    if period > signal.duration_s:
        raise InputError(f"platform: its control period ({period:g} s) is longer than the input "
                         f"({signal.duration_s:g} s)")
    check_samples(signal.duration_s, period, "platform: at its control period",
                  "lengthen the platform's control period or shorten the input")
    return signal.resampled(period)


def check_command(cueing: CueingResult) -> None:
    """InputError where the cueing algorithm's command is not finite (``_check_finite``)."""
    m = cueing.motion
    _check_finite(m.t_s, (m.position_m, m.euler_rad, m.acceleration_mps2, m.euler_acc_radps2),
                  "the cueing algorithm's command")


def check_realisation(real: Realisation, platform: Platform) -> None:
    """InputError where the platform's motion or its felt cues are not finite."""
    _check_finite(real.motion.t_s, (real.motion.position, real.motion.acceleration, real.felt_cues),
                  f"the platform's motion ({platform.axis_kind}s and felt cues)")


def _check_finite(t_s: np.ndarray, arrays, what: str) -> None:
    """InputError if any of ``arrays`` (each (N, k)) is not finite: parameters beyond what the
    numerics can represent, said where it first happens instead of a garbage report (checked in
    place: no copy of the run's arrays)."""
    firsts = [int(np.argmax(~np.isfinite(a).all(axis=1))) for a in arrays if not np.isfinite(a).all()]
    if firsts:
        raise InputError(f"{what} is not finite from t = {t_s[min(firsts)]:g} s: a parameter is out of "
                         "the range the chain can compute (check the magnitudes of the cueing and platform "
                         "parameters)")


_VEHICLE_PERCEIVED: dict[int, tuple] = {}


def _vehicle_perceived(signal: MotionSignal, model, cues) -> np.ndarray:
    """The vehicle's perceived cues of ``signal`` through ``model`` (``cues()``: its cues), kept
    for the signal object while it lives: a tuning's trials share one signal and its occupant's
    perception (the simulator's differs per trial)."""
    key = id(signal)
    hit = _VEHICLE_PERCEIVED.get(key)
    if hit is not None and hit[0]() is signal and hit[1] == model:
        return hit[2]
    perceived = perceive(model, cues(), signal.period_s)
    perceived.setflags(write=False)
    if len(_VEHICLE_PERCEIVED) >= 8:
        _VEHICLE_PERCEIVED.clear()
    _VEHICLE_PERCEIVED[key] = (weakref.ref(signal), model, perceived)
    return perceived


def _tolerance_check(name: str, deviation: Deviation, tolerance: float, t_s: np.ndarray) -> DeviationCheck:
    size = np.abs(deviation.series)
    beyond = ~(size <= tolerance)   # NaN counts as beyond
    peak = float(np.max(size)) if np.isfinite(size).all() else float("inf")
    first = float(t_s[np.argmax(beyond)]) if beyond.any() else None
    return DeviationCheck(name, deviation.unit, peak, tolerance, first)
