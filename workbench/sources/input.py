"""Where a study's vehicle motion comes from: the ``[input]`` section.

Exactly one of: ``csv`` (a motion CSV), ``telemetry`` (any logger CSV, see ``telemetry``),
``drive`` (a synthetic drive, see ``drive``), ``step`` (constant cues from t = 0) or ``lap``
(a simulated flying lap of a database track, see ``lap``); ``sample_rate_hz`` resamples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from workbench.budget import check_samples
from workbench.config import check_positive
from workbench.errors import InputError
from workbench.sources.car import CARS
from workbench.sources.drive import DriveSpec, synthesize_drive
from workbench.sources.motion import GRAVITY_MPS2, MotionSignal, read_motion_csv
from workbench.sources.telemetry import TelemetrySpec, import_telemetry
from workbench.sources.tracks import available_tracks

__all__ = ["MAX_ANGULAR_VELOCITY_RADPS", "MAX_SAMPLE_RATE_HZ", "MAX_SPECIFIC_FORCE_MPS2",
           "MIN_SAMPLE_RATE_HZ", "InputSpec", "StepInput", "check_cues"]

MAX_SPECIFIC_FORCE_MPS2 = 1000.0
"""The largest specific force a vehicle input may carry (about 100 g; a crash pulse reaches it)."""
MAX_ANGULAR_VELOCITY_RADPS = 100.0
"""The largest angular velocity a vehicle input may carry (about 16 revolutions per second)."""
MAX_SAMPLE_RATE_HZ = 100e3
"""The fastest an input may be sampled: 100x the fastest motion platform's control loop and
vehicle logger (1 kHz). Faster times are taken for a time column in another unit than seconds."""
MIN_SAMPLE_RATE_HZ = 1.0
"""The slowest: the washout's filters act at 0.1-1 Hz and a rider feels changes within 0.1 s."""
_RATES = f"{MIN_SAMPLE_RATE_HZ:g} Hz .. {MAX_SAMPLE_RATE_HZ / 1e3:g} kHz"


def check_cues(signal: MotionSignal, where: str) -> None:
    """InputError naming ``where``, the sample time and the axis if a cue is not finite or beyond
    ``MAX_SPECIFIC_FORCE_MPS2`` / ``MAX_ANGULAR_VELOCITY_RADPS`` (a unit mistake, or garbage)."""
    cues = ((signal.specific_force_mps2, MAX_SPECIFIC_FORCE_MPS2, "f", "m/s^2"),
            (signal.angular_velocity_radps, MAX_ANGULAR_VELOCITY_RADPS, "w", "rad/s"))
    for values, limit, symbol, unit in cues:
        bad = ~(np.abs(values) <= limit)
        if bad.any():
            k, j = np.argwhere(bad)[0]
            name = f"{symbol}{'xyz'[j]}"
            raise InputError(f"{where}: {name} = {values[k, j]:g} {unit} at t = {signal.t_s[k]:g} s is "
                             f"beyond {limit:g} {unit}, more than any vehicle gives (a unit mistake?)")


@dataclass(frozen=True)
class StepInput:
    """A step from rest at t = 0 to constant vehicle cues (e.g. seed 000 §II-C).

    The sample at t = 0 is the vehicle at rest (specific force (0, 0, g), no rotation), every later
    one the step's value, so that every part of the chain starts from the same rest: the washout's
    filters and the perception models, which take the first sample as the state held before it.
    duration_s: length of the input (samples from t = 0 to duration_s).
    specific_force_mps2: the constant specific force f = a - g in the vehicle frame (x forward,
    y left, z up); the default (0, 0, 9.81) is the vehicle at rest.
    angular_velocity_radps: the constant angular velocity in the vehicle frame.
    """

    duration_s: float
    specific_force_mps2: tuple[float, float, float] = (0.0, 0.0, 9.81)
    angular_velocity_radps: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        check_positive(self, "duration_s")

    def signal(self, period_s: float) -> MotionSignal:
        t = np.arange(int(math.floor(self.duration_s / period_s + 1e-9)) + 1) * period_s
        force = np.tile(self.specific_force_mps2, (t.size, 1))
        rate = np.tile(self.angular_velocity_radps, (t.size, 1))
        force[0], rate[0] = (0.0, 0.0, GRAVITY_MPS2), 0.0
        return MotionSignal(t, force, rate)


@dataclass(frozen=True)
class InputSpec:
    """Where the vehicle motion comes from: a CSV file, telemetry, a synthetic drive, a constant
    step, or a simulated flying lap of a database track (``lap = "Monza"``, ``car = "f1_2019"``;
    simulated at 1 kHz, cached, then resampled to ``sample_rate_hz`` if given)."""

    csv: str | None = None                # motion CSV (t_s, fx_mps2 .. wz_radps), relative to the study file
    drive: DriveSpec | None = None
    step: StepInput | None = None
    telemetry: TelemetrySpec | None = None   # any logger CSV: column mapping, units, frame conventions
    lap: str | None = None                # database track of a simulated flying lap, e.g. "Monza"
    car: str | None = None                # car of the lap (workbench.sources.car.CARS; default "f1_2019")
    sample_rate_hz: float | None = None
    """Resample to this rate, 1 Hz .. 100 kHz (required by drive, step, non-uniform files); a file's own
    rate is held to the same range."""

    def __post_init__(self) -> None:
        if sum(x is not None for x in (self.csv, self.drive, self.step, self.telemetry, self.lap)) != 1:
            raise InputError("give exactly one of 'csv', 'drive', 'step', 'telemetry' or 'lap'")
        if self.car is not None and self.lap is None:
            raise InputError("'car' goes with 'lap'")
        if self.lap is not None and self.lap not in available_tracks():
            raise InputError(f"lap: unknown track {self.lap!r}; available: {', '.join(available_tracks())}")
        if self.car is not None and self.car not in CARS:
            raise InputError(f"car: unknown car {self.car!r}; available: {', '.join(CARS)}")
        if self.sample_rate_hz is not None:
            check_positive(self, "sample_rate_hz")
            if not MIN_SAMPLE_RATE_HZ <= self.sample_rate_hz <= MAX_SAMPLE_RATE_HZ:
                raise InputError(f"sample_rate_hz: {self.sample_rate_hz:g} Hz is outside {_RATES}: motion "
                                 "platforms and loggers run at up to 1 kHz, and below 1 Hz the washout's "
                                 "filters are not resolved")
        if (self.drive is not None or self.step is not None) and self.sample_rate_hz is None:
            raise InputError("a drive or step input needs 'sample_rate_hz'")

    def files(self, study_path: Path) -> tuple[Path, ...]:
        """The files this input reads (a motion or logger CSV), for a study at ``study_path``."""
        names = (self.csv, None if self.telemetry is None else self.telemetry.file)
        return tuple(study_path.parent / name for name in names if name is not None)

    def load(self, study_path: Path) -> MotionSignal:
        """The uniformly sampled signal (InputError naming the study or CSV file; also if it is
        too long to run in this machine's memory, ``budget``)."""
        signal = self._load(study_path)
        check_cues(signal, f"{study_path}: input")
        return signal

    def _load(self, study_path: Path) -> MotionSignal:
        rate = self.sample_rate_hz
        resample = lambda s: s if rate is None else self._resampled(s, study_path)
        if self.lap is not None:
            from workbench.sources.lap import (
                LapSpec,  # CasADi and toppra only when a lap is used
            )

            return resample(LapSpec(self.lap, self.car or "f1_2019").lap().motion)
        if self.step is not None or self.drive is not None:
            duration = (self.step or self.drive).duration_s
            self._check_rate(duration, study_path)
            check_samples(duration, 1.0 / rate, f"{study_path}: input.sample_rate_hz",
                          "lower input.sample_rate_hz or shorten the input")
        if self.step is not None:
            return self.step.signal(1.0 / rate)
        if self.drive is not None:
            try:
                return synthesize_drive(self.drive, 1.0 / rate)
            except InputError as exc:
                raise InputError(f"{study_path}: input.drive: {exc}") from None
        origin = ""   # where a file's duration comes from, where that may be the mistake
        if self.telemetry is not None:
            source = study_path.parent / self.telemetry.file
            signal = import_telemetry(self.telemetry, study_path.parent)
            file_rate = self.telemetry.file_sample_rate_hz
            if file_rate is not None:
                origin = (f" ({signal.n_samples} rows of {source} at "
                          f"input.telemetry.file_sample_rate_hz = {file_rate:g} Hz)")
        else:
            source = study_path.parent / self.csv
            signal = read_motion_csv(source)
        if rate is not None:
            return self._resampled(signal, study_path, origin)
        if not signal.is_uniform:
            raise InputError(f"{source}: sample times are not uniform; set input.sample_rate_hz in "
                             f"{study_path}")
        if signal.n_samples < 3:   # as a step or a drive at its rate (_check_rate)
            raise InputError(f"{source}: {signal.n_samples} samples{origin}; a run needs at least 3")
        rate = 1.0 / signal.period_s
        if not MIN_SAMPLE_RATE_HZ <= rate <= MAX_SAMPLE_RATE_HZ:
            raise InputError(f"{source}: samples {signal.period_s:g} s apart, {rate:g} Hz{origin}: outside "
                             f"{_RATES}; are its times in seconds? (input.sample_rate_hz resamples a file)")
        check_samples(signal.duration_s, signal.period_s, str(source), "run a shorter part of it")
        return signal

    def _check_rate(self, duration_s: float, study_path: Path, origin: str = "") -> None:
        """``origin``: where the input's duration comes from, for the message."""
        if not 1.0 / self.sample_rate_hz <= duration_s / 2:
            raise InputError(f"{study_path}: input.sample_rate_hz: {self.sample_rate_hz:g} Hz gives fewer "
                             f"than 3 samples over the input's {duration_s:g} s{origin}")

    def _resampled(self, signal: MotionSignal, study_path: Path, origin: str = "") -> MotionSignal:
        period = 1.0 / self.sample_rate_hz
        self._check_rate(signal.duration_s, study_path, origin)
        check_samples(signal.duration_s, period, f"{study_path}: input.sample_rate_hz",
                      "lower input.sample_rate_hz or shorten the input")
        return signal.resampled(period)
