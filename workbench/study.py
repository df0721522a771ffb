"""Study files: one TOML file names the input, the cueing parameters, the platform and its limits.

Layout (every key is checked; unknown keys are errors)::

    name = "my_study"                    # optional, defaults to the file name
    description = "..."                  # optional

    [input]                              # exactly one of csv / telemetry / drive / step / lap
    csv = "drive.csv"                    # path relative to this file (t_s, fx_mps2, ... columns)
    # lap = "Monza"  car = "f1_2019"     # or a simulated flying lap (workbench.sources.lap)
    sample_rate_hz = 100.0               # resample to this rate (required for drive)
    [input.drive]                        # or a synthetic drive (workbench.sources.drive)
    initial_speed_mps = 20.0
    [[input.drive.maneuvers]]
    kind = "brake"
    duration_s = 4.0
    peak_mps2 = 6.0

    [cueing]
    algorithm = "classical"              # fields of ClassicalWashoutParams below it
    [cueing.translational.x]
    zeta = 1.0
    omega_n_radps = 2.5
    omega_b_radps = 1.0

    [platform]
    type = "pneumatic_3dof"              # fields of Pneumatic3DofGeometry below it
    rest_heave_m = 0.74

    [limits]                             # a number for every actuator, or an array of one each
    stroke_m = 0.1
    velocity_mps = 0.2
    acceleration_mps2 = 2.0

    [tracking]                           # optional; default tracker = "ideal" (no actuator dynamics)
    tracker = "ruckig"                   # jerk-limited tracking at the study's sample period
    preview_s = 0.01                     # reference taken this far ahead (>= one period)
    jerk_mps3 = 20.0                     # per actuator or one for all
    # velocity_mps, acceleration_mps2, stroke_m: tracker limits, default [limits]
    # park_m: park position of every actuator, default its rest position
    [tracking.servo]                     # optional servo lag after the tracker, per actuator
    kind = "first_order"                 # "none", "first_order" (time_constant_s),
    time_constant_s = 0.05               # "second_order" (omega_n_radps, zeta)

    [perception]                         # optional; defaults REFERENCE.md §2
    canal.x.t_l_s = 6.1                  # fields of evaluation.perception.PerceptionModel
    threshold_specific_force_mps2 = { x = 0.17, y = 0.17, z = 0.28 }
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from workbench.config import build
from workbench.cueing.classical import ClassicalWashout, ClassicalWashoutParams
from workbench.errors import InputError
from workbench.evaluation.limits import ActuatorLimits
from workbench.evaluation.perception import PerceptionModel
from workbench.platforms.pneumatic_3dof import Pneumatic3Dof, Pneumatic3DofGeometry
from workbench.sources.car import CARS
from workbench.sources.drive import DriveSpec, synthesize_drive
from workbench.sources.motion import MotionSignal, read_motion_csv
from workbench.sources.telemetry import TelemetrySpec, import_telemetry
from workbench.sources.tracks import available_tracks
from workbench.tracking.base import AxisLimits, IdealTracker, Tracker
from workbench.tracking.ruckig_tracker import RuckigTracker
from workbench.tracking.servo import ServoLag

__all__ = ["InputSpec", "Study", "TrackingSpec", "load_study", "parse_study", "read_study_document"]

DEFAULT_JERK_MPS3 = 20.0
"""Actuator jerk limit when a study gives none. Seed 001 publishes no jerk limit; 20 m/s^3 is ten
times its 2 m/s^2 acceleration limit per second (unverified, configurable)."""


@dataclass(frozen=True)
class StepInput:
    """Constant vehicle cues from t = 0 (a step from rest at t = 0, e.g. seed 000 §II-C)."""

    duration_s: float
    specific_force_mps2: tuple[float, float, float] = (0.0, 0.0, 9.81)
    angular_velocity_radps: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise InputError(f"step.duration_s must be > 0, got {self.duration_s!r}")

    def signal(self, period_s: float) -> MotionSignal:
        t = np.arange(int(math.floor(self.duration_s / period_s + 1e-9)) + 1) * period_s
        return MotionSignal(t, np.tile(self.specific_force_mps2, (t.size, 1)), np.tile(self.angular_velocity_radps, (t.size, 1)))


@dataclass(frozen=True)
class InputSpec:
    """Where the vehicle motion comes from: a CSV file, telemetry, a synthetic drive, a constant
    step, or a simulated flying lap of a database track (``lap = "Monza"``, ``car = "f1_2019"``;
    simulated at 1 kHz, cached, then resampled to ``sample_rate_hz`` if given)."""

    csv: str | None = None
    drive: DriveSpec | None = None
    step: StepInput | None = None
    telemetry: TelemetrySpec | None = None
    lap: str | None = None
    car: str | None = None
    sample_rate_hz: float | None = None

    def __post_init__(self) -> None:
        if sum(x is not None for x in (self.csv, self.drive, self.step, self.telemetry, self.lap)) != 1:
            raise InputError("give exactly one of 'csv', 'drive', 'step', 'telemetry' or 'lap'")
        if self.car is not None and self.lap is None:
            raise InputError("'car' goes with 'lap'")
        if self.lap is not None and self.lap not in available_tracks():
            raise InputError(f"lap: unknown track {self.lap!r}; available: {', '.join(available_tracks())}")
        if self.car is not None and self.car not in CARS:
            raise InputError(f"car: unknown car {self.car!r}; available: {', '.join(CARS)}")
        if self.sample_rate_hz is not None and not (math.isfinite(self.sample_rate_hz) and self.sample_rate_hz > 0):
            raise InputError(f"sample_rate_hz must be > 0, got {self.sample_rate_hz!r}")
        if (self.drive is not None or self.step is not None) and self.sample_rate_hz is None:
            raise InputError("a drive or step input needs 'sample_rate_hz'")

    def load(self, study_path: Path) -> MotionSignal:
        """The uniformly sampled signal (InputError naming the study or CSV file)."""
        if self.lap is not None:
            from workbench.sources.lap import (
                LapSpec,  # CasADi and toppra only when a lap is used
            )

            signal = LapSpec(self.lap, self.car or "f1_2019").lap().motion
            return signal if self.sample_rate_hz is None else signal.resampled(1.0 / self.sample_rate_hz)
        if self.step is not None:
            return self.step.signal(1.0 / self.sample_rate_hz)
        if self.drive is not None:
            try:
                return synthesize_drive(self.drive, 1.0 / self.sample_rate_hz)
            except InputError as exc:
                raise InputError(f"{study_path}: input.drive: {exc}") from None
        if self.telemetry is not None:
            source = study_path.parent / self.telemetry.file
            signal = import_telemetry(self.telemetry, study_path.parent)
        else:
            source = study_path.parent / self.csv
            signal = read_motion_csv(source)
        if self.sample_rate_hz is not None:
            return signal.resampled(1.0 / self.sample_rate_hz)
        if not signal.is_uniform:
            raise InputError(f"{source}: sample times are not uniform; set input.sample_rate_hz in {study_path}")
        return signal


@dataclass(frozen=True)
class TrackingSpec:
    """How the actuators follow their references (per-actuator tuples, one entry each).

    tracker: "ideal" (exactly, today's behaviour) or "ruckig" (jerk-limited, position-safe).
    limits: the tracker's limits per actuator (position range about the park-independent rest).
    park_m: park position per actuator (None: the rest position). servo: lag after the tracker.
    """

    tracker: str = "ideal"
    preview_s: float | None = None
    limits: tuple[ActuatorLimits, ...] = ()
    jerk_mps3: tuple[float, ...] = ()
    park_m: tuple[float, ...] | None = None
    servo: tuple[ServoLag, ...] = ()

    @property
    def has_servo(self) -> bool:
        return any(lag.kind != "none" for lag in self.servo)


@dataclass(frozen=True)
class Study:
    """A parsed, validated study. ``base_dir`` resolves relative paths (the study file's folder)."""

    name: str
    description: str
    path: Path
    input: InputSpec
    cueing: ClassicalWashoutParams
    platform: Pneumatic3DofGeometry
    limits: tuple[ActuatorLimits, ...]
    tracking: TrackingSpec = TrackingSpec()
    perception: PerceptionModel = PerceptionModel()

    @property
    def base_dir(self) -> Path:
        return self.path.parent

    def make_cueing(self) -> ClassicalWashout:
        return ClassicalWashout(self.cueing)

    def make_platform(self) -> Pneumatic3Dof:
        return Pneumatic3Dof(self.platform)

    def make_tracker(self, rest_m, period_s: float) -> Tracker:
        """The study's tracker for actuators resting at ``rest_m``, updated every ``period_s``."""
        spec = self.tracking
        if spec.tracker == "ideal":
            return IdealTracker()
        axes = tuple(
            AxisLimits(l0 - lim.stroke_m, l0 + lim.stroke_m, lim.velocity_mps, lim.acceleration_mps2, jerk)
            for l0, lim, jerk in zip(rest_m, spec.limits, spec.jerk_mps3)
        )
        return RuckigTracker(axes, period_s, spec.preview_s)

    def load_signal(self) -> MotionSignal:
        """The study's vehicle motion, uniformly sampled (raises InputError naming the file)."""
        return self.input.load(self.path)


_TOP_KEYS = ("name", "description", "input", "cueing", "platform", "limits", "tracking", "perception", "tune")
_LIMIT_KEYS = ("stroke_m", "velocity_mps", "acceleration_mps2")
_TRACKING_KEYS = ("tracker", "preview_s", "jerk_mps3", "park_m", "servo") + _LIMIT_KEYS
_SERVO_KEYS = ("kind", "time_constant_s", "omega_n_radps", "zeta")


def read_study_document(path: str | Path) -> dict:
    """The raw TOML document of a study file (InputError if unreadable or not TOML)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"{path}: cannot read study file ({exc.strerror})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: invalid TOML: {exc}") from None


def load_study(path: str | Path) -> Study:
    """Read and validate a study file; every problem raises one ``InputError`` naming file and key."""
    return parse_study(read_study_document(path), Path(path))


def parse_study(doc: dict, path: Path) -> Study:
    """Validate a study document; ``path`` names it in messages and anchors relative paths.

    A ``[tune]`` section is allowed and ignored here (``workbench.tuning`` reads it).
    """
    where = str(path)
    for key in doc:
        if key not in _TOP_KEYS:
            raise InputError(f"{where}: unknown key '{key}' (allowed: {', '.join(_TOP_KEYS)})")
    for key in ("input", "cueing", "platform"):
        if key not in doc:
            raise InputError(f"{where}: missing section [{key}]")

    name = doc.get("name", path.stem)
    description = doc.get("description", "")
    for key, value in (("name", name), ("description", description)):
        if not isinstance(value, str):
            raise InputError(f"{where}: {key}: expected a string, got {value!r}")
    if not name or any(c in name for c in "/\\") or name in (".", ".."):
        raise InputError(f"{where}: name: {name!r} is not usable as a folder name")

    input_spec = build(InputSpec, doc["input"], f"{where}: input")
    if input_spec.csv is not None and not (path.parent / input_spec.csv).is_file():
        raise InputError(f"{where}: input.csv: file not found: {path.parent / input_spec.csv}")
    if input_spec.telemetry is not None and not (path.parent / input_spec.telemetry.file).is_file():
        raise InputError(f"{where}: input.telemetry.file: file not found: {path.parent / input_spec.telemetry.file}")

    platform_table = dict(_table(doc, "platform", where))
    kind = platform_table.pop("type", None)
    cueing_table = dict(_table(doc, "cueing", where))
    if kind == "serial_robot":
        from workbench.cms import parse_cms_study

        return parse_cms_study(doc, path, name, description, input_spec, cueing_table, platform_table)
    if kind != "pneumatic_3dof":
        raise InputError(f"{where}: platform.type: expected 'pneumatic_3dof' or 'serial_robot', got {kind!r}")
    algorithm = cueing_table.pop("algorithm", "classical")
    if algorithm != "classical":
        raise InputError(f"{where}: cueing.algorithm: unknown algorithm {algorithm!r} for the 3-DOF platform (available: 'classical')")
    cueing = build(ClassicalWashoutParams, cueing_table, f"{where}: cueing")

    geometry = build(Pneumatic3DofGeometry, platform_table, f"{where}: platform")
    try:
        rest = Pneumatic3Dof(geometry).rest_actuator_m
    except InputError as exc:
        raise InputError(f"{where}: platform: {exc}") from None

    limits = _parse_limits(doc.get("limits", {}), rest, f"{where}: limits", {})
    tracking = _parse_tracking(doc.get("tracking", {}), rest, limits, f"{where}: tracking")
    perception = build(PerceptionModel, doc.get("perception", {}), f"{where}: perception")
    return Study(name, description, path, input_spec, cueing, geometry, limits, tracking, perception)


def _table(doc: dict, key: str, where: str) -> dict:
    value = doc[key]
    if not isinstance(value, dict):
        raise InputError(f"{where}: {key}: expected a table")
    return value


def _per_actuator(table: dict, keys: tuple[str, ...], n: int, where: str) -> list[dict]:
    """Split {key: number or array of n} into n dicts; unknown keys are errors."""
    if not isinstance(table, dict):
        raise InputError(f"{where}: expected a table")
    per_axis: list[dict] = [{} for _ in range(n)]
    for key, value in table.items():
        if key not in keys:
            raise InputError(f"{where}: unknown key '{key}' (allowed: {', '.join(keys)})")
        values = value if isinstance(value, list) else [value] * n
        if len(values) != n:
            raise InputError(f"{where}.{key}: expected a number or an array of {n}, got {len(values)} values")
        for axis, v in zip(per_axis, values):
            axis[key] = v
    return per_axis


def _parse_limits(table, rest, where: str, defaults: dict) -> tuple[ActuatorLimits, ...]:
    per_axis = _per_actuator(table, _LIMIT_KEYS, len(rest), where)
    limits = tuple(build(ActuatorLimits, {**defaults.get(i, {}), **axis}, where) for i, axis in enumerate(per_axis))
    for i, (lim, l0) in enumerate(zip(limits, rest)):
        if lim.stroke_m >= l0:
            raise InputError(
                f"{where}.stroke_m: {lim.stroke_m} m for actuator {i + 1} is not less than its "
                f"rest length {l0:.4f} m; the leg cannot shorten that far"
            )
    return limits


def _parse_tracking(table, rest, limits, where: str) -> TrackingSpec:
    if not isinstance(table, dict):
        raise InputError(f"{where}: expected a table")
    table = dict(table)
    tracker = table.pop("tracker", "ideal")
    if tracker not in ("ideal", "ruckig"):
        raise InputError(f"{where}.tracker: expected 'ideal' or 'ruckig', got {tracker!r}")
    preview = table.pop("preview_s", None)
    if preview is not None and (isinstance(preview, bool) or not isinstance(preview, (int, float)) or not preview > 0):
        raise InputError(f"{where}.preview_s: expected a positive number of seconds, got {preview!r}")
    servo_table = table.pop("servo", {})
    n = len(rest)
    per_axis = _per_actuator(table, _TRACKING_KEYS, n, where)
    jerk, park = [], []
    for axis in per_axis:
        j = axis.pop("jerk_mps3", DEFAULT_JERK_MPS3)
        if isinstance(j, bool) or not isinstance(j, (int, float)) or not (math.isfinite(j) and j > 0):
            raise InputError(f"{where}.jerk_mps3: expected a positive number, got {j!r}")
        jerk.append(float(j))
        park.append(axis.pop("park_m", None))
    defaults = {i: {k: getattr(lim, k) for k in _LIMIT_KEYS} for i, lim in enumerate(limits)}
    tracker_limits = _parse_limits({k: [a[k] for a in per_axis] for k in _LIMIT_KEYS if k in per_axis[0]},
                                   rest, where, defaults)
    park_m = None
    if any(p is not None for p in park):
        park_m = []
        for i, (p, l0, lim) in enumerate(zip(park, rest, tracker_limits)):
            p = l0 if p is None else p
            if isinstance(p, bool) or not isinstance(p, (int, float)) or not abs(p - l0) <= lim.stroke_m:
                raise InputError(
                    f"{where}.park_m: {p!r} for actuator {i + 1} is outside its range "
                    f"{l0 - lim.stroke_m:.4f} .. {l0 + lim.stroke_m:.4f} m"
                )
            park_m.append(float(p))
        park_m = tuple(park_m)
    servo = tuple(build(ServoLag, axis, f"{where}.servo") for axis in _per_actuator(servo_table, _SERVO_KEYS, n, f"{where}.servo"))
    if tracker == "ideal" and (preview is not None or any(lag.kind != "none" for lag in servo)):
        raise InputError(f"{where}: preview_s and servo need tracker = 'ruckig'")
    return TrackingSpec(tracker, None if preview is None else float(preview), tracker_limits, tuple(jerk), park_m, servo)
