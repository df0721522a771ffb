"""Objective Motion Cueing Test (ICAO Doc 9625 Attachment F, structure in docs/reference.md §3).

Each of the 10 tests drives the whole chain of a study (cueing, kinematics, tracking, forward
kinematics: what the rider feels) with a sinusoid on one vehicle cue at each of 12 frequencies
w_k = 10^(k/5) rad/s, k = -5..6, and measures gain and phase of one felt cue against it.

Signals and units (choices, documented because the official amplitudes are not available here):
- rotational inputs are vehicle angular velocity A_w sin(w t) about one body axis, the vehicle's
  specific force held at its rest value (0, 0, g): a pure rotation without gravity re-alignment;
  A_w = 0.02 rad/s (1.1 deg/s).
- translational inputs are vehicle specific force (0, 0, g) + A_f sin(w t) e_axis; A_f = 0.1 m/s^2.
- outputs are the cues felt at the platform centroid: angular velocity [rad/s] or specific force
  deviation [m/s^2]. Gains are output/input amplitude in those units ((m/s^2)/(rad/s) for tests
  7-8, (rad/s)/(m/s^2) for 9-10); phase is output minus input [deg], wrapped to (-180, 180], NaN
  where there is no response.
Both amplitudes keep the default chains linear (tilts below 0.3 deg, leg motion in millimetres).

Gain and phase come from the fundamental: Fourier projection of input and output over whole
periods after the transient (at least 12 / sigma seconds, sigma the slowest decay rate of the
washout filters; at least 2 periods and 10 s of window).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from workbench.allocator import keep_freed_memory
from workbench.chain import run_study
from workbench.evaluation.fidelity import AXES
from workbench.sources.maneuvers import sinusoid
from workbench.sources.motion import MotionSignal
from workbench.study import Study
from workbench.workers import check_jobs, one_blas_thread

__all__ = ["OMCT_FREQUENCIES_RADPS", "OMCT_TESTS", "OmctPoint", "OmctTest", "analytic_omct", "run_omct"]

OMCT_FREQUENCIES_RADPS = tuple(float(10 ** (k / 5)) for k in range(-5, 7))
ROTATION_AMPLITUDE_RADPS = 0.02
SPECIFIC_FORCE_AMPLITUDE_MPS2 = 0.1
NO_RESPONSE = 1e-9
"""Gains below this are "no response" (a DOF the platform does not have); their phase is NaN."""


@dataclass(frozen=True)
class OmctTest:
    number: int
    name: str
    input: str   # vehicle cue axis, one of AXES
    output: str  # felt cue axis, one of AXES


OMCT_TESTS = (
    OmctTest(1, "pitch -> pitch", "wy", "wy"),
    OmctTest(2, "roll -> roll", "wx", "wx"),
    OmctTest(3, "yaw -> yaw", "wz", "wz"),
    OmctTest(4, "surge -> surge", "fx", "fx"),
    OmctTest(5, "sway -> sway", "fy", "fy"),
    OmctTest(6, "heave -> heave", "fz", "fz"),
    OmctTest(7, "pitch -> surge", "wy", "fx"),
    OmctTest(8, "roll -> sway", "wx", "fy"),
    OmctTest(9, "surge -> pitch", "fx", "wy"),
    OmctTest(10, "sway -> roll", "fy", "wx"),
)


@dataclass(frozen=True)
class OmctPoint:
    test: OmctTest
    frequency_radps: float
    gain: float
    phase_deg: float


def _window(omega: float, study: Study) -> tuple[float, float]:
    """(settle time, window length = whole periods) [s]."""
    period = 2 * math.pi / omega
    settle = 12.0 / study.cueing.slowest_decay_radps()
    n_periods = max(2, math.ceil(10.0 / period))
    return settle, n_periods * period


def _sine_signal(test: OmctTest, omega: float, duration_s: float, period_s: float, g: float) -> MotionSignal:
    amp = ROTATION_AMPLITUDE_RADPS if test.input.startswith("w") else SPECIFIC_FORCE_AMPLITUDE_MPS2
    return sinusoid(test.input, amp, omega / (2 * math.pi), duration_s + period_s, period_s, gravity_mps2=g)


def fundamental(t: np.ndarray, y: np.ndarray, omega: float, t0: float, length: float) -> complex:
    """Complex amplitude of y at omega over [t0, t0 + length] (trapezoidal Fourier projection)."""
    keep = (t >= t0 - 1e-9) & (t <= t0 + length + 1e-9)
    tt, yy = t[keep], y[keep]
    yy = yy - yy.mean()  # a constant (gravity in f_z) must not leak into the fundamental
    span = tt[-1] - tt[0]
    return 2.0 / span * np.trapezoid(yy * np.exp(-1j * omega * tt), tt)


def run_omct(study: Study, frequencies=OMCT_FREQUENCIES_RADPS, tests=OMCT_TESTS,
             progress: Callable[[int, int, str], None] | None = None, jobs: int = 1) -> tuple[OmctPoint, ...]:
    """Gain and phase of every test at every frequency through the study's whole chain (at the
    platform's control period if it has one, else at the study's sample rate); ``jobs`` worker
    processes share the points (each builds the platform once); the result is in test, then
    frequency order whatever the number of jobs."""
    check_jobs(jobs)
    platform = study.platform.build()
    period = platform.control_period_s
    if period is None:
        rate = study.input.sample_rate_hz
        period = 1.0 / rate if rate else study.load_signal().period_s
    work = [(test, omega, period) for test in tests for omega in frequencies]
    done: dict[int, OmctPoint] = {}

    def finished(k: int, point: OmctPoint) -> None:
        done[k] = point
        if progress:
            progress(len(done), len(work), f"test {point.test.number} ({point.test.name}) at "
                                           f"{point.frequency_radps:.3f} rad/s")

    if jobs == 1:
        for k, item in enumerate(work):
            finished(k, _point(study, platform, *item))
    else:
        import concurrent.futures
        import multiprocessing

        context = multiprocessing.get_context("spawn")
        with (one_blas_thread(),
              concurrent.futures.ProcessPoolExecutor(min(jobs, len(work)), context, initializer=_start_worker,
                                                     initargs=(study,)) as pool):
            futures = {pool.submit(_worker_point, item): k for k, item in enumerate(work)}
            for future in concurrent.futures.as_completed(futures):
                finished(futures[future], future.result())
    return tuple(done[k] for k in range(len(work)))


_WORKER: dict = {}


def _start_worker(study: Study) -> None:
    keep_freed_memory()
    _WORKER["study"], _WORKER["platform"] = study, study.platform.build()


def _worker_point(item) -> OmctPoint:
    return _point(_WORKER["study"], _WORKER["platform"], *item)


def _point(study: Study, platform, test: OmctTest, omega: float, period_s: float) -> OmctPoint:
    """One test at one frequency through the chain."""
    settle, length = _window(omega, study)
    signal = _sine_signal(test, omega, settle + length, period_s, study.cueing.gravity_mps2)
    result = run_study(study, signal, platform)
    t = result.t_s
    vehicle = signal.cues
    u = fundamental(t, vehicle[:, AXES.index(test.input)], omega, settle, length)
    y = fundamental(t, result.felt_cues[:, AXES.index(test.output)], omega, settle, length)
    ratio = y / u
    phase = _wrap_deg(math.degrees(np.angle(ratio))) if abs(ratio) > NO_RESPONSE else math.nan
    return OmctPoint(test, omega, float(abs(ratio)), phase)


def _wrap_deg(x: float) -> float:
    y = (x + 180.0) % 360.0 - 180.0
    return 180.0 if y == -180.0 else y


def analytic_omct(study: Study, frequencies=OMCT_FREQUENCIES_RADPS,
                  tests=OMCT_TESTS) -> tuple[OmctPoint, ...]:
    """The linearised twin of the OMCT (small angles, no limiting, ideal axes) where the study's
    cueing algorithm has one (``linear_response``), on the DOFs its platform realises; else ()."""
    linear = getattr(study.cueing, "linear_response", None)
    if linear is None:
        return ()
    realised = study.platform.build().realised_dofs
    out = []
    for test in tests:
        for omega in frequencies:
            h = linear(test.input, test.output, omega, realised)
            phase = _wrap_deg(math.degrees(np.angle(h))) if h != 0 else math.nan
            out.append(OmctPoint(test, omega, float(abs(h)), phase))
    return tuple(out)
