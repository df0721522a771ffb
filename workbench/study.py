"""Study files: one TOML file names the input, the cueing parameters, the platform and its limits.

Layout (every key is checked; unknown keys are errors)::

    name = "my_study"                    # optional, defaults to the file name
    description = "..."                  # optional

    [input]                              # exactly one of csv / drive
    csv = "drive.csv"                    # path relative to this file (t_s, fx_mps2, ... columns)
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
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from workbench.config import build
from workbench.cueing.classical import ClassicalWashout, ClassicalWashoutParams
from workbench.errors import InputError
from workbench.evaluation.limits import ActuatorLimits
from workbench.platforms.pneumatic_3dof import Pneumatic3Dof, Pneumatic3DofGeometry
from workbench.sources.drive import DriveSpec, synthesize_drive
from workbench.sources.motion import MotionSignal, read_motion_csv

__all__ = ["InputSpec", "Study", "load_study"]


@dataclass(frozen=True)
class InputSpec:
    """Where the vehicle motion comes from: a CSV file or a synthetic drive."""

    csv: str | None = None
    drive: DriveSpec | None = None
    sample_rate_hz: float | None = None

    def __post_init__(self) -> None:
        if (self.csv is None) == (self.drive is None):
            raise InputError("give exactly one of 'csv' or 'drive'")
        if self.sample_rate_hz is not None and not (math.isfinite(self.sample_rate_hz) and self.sample_rate_hz > 0):
            raise InputError(f"sample_rate_hz must be > 0, got {self.sample_rate_hz!r}")
        if self.drive is not None and self.sample_rate_hz is None:
            raise InputError("a drive needs 'sample_rate_hz'")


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

    @property
    def base_dir(self) -> Path:
        return self.path.parent

    def make_cueing(self) -> ClassicalWashout:
        return ClassicalWashout(self.cueing)

    def make_platform(self) -> Pneumatic3Dof:
        return Pneumatic3Dof(self.platform)

    def load_signal(self) -> MotionSignal:
        """The study's vehicle motion, uniformly sampled (raises InputError naming the file)."""
        spec = self.input
        if spec.drive is not None:
            try:
                return synthesize_drive(spec.drive, 1.0 / spec.sample_rate_hz)
            except InputError as exc:
                raise InputError(f"{self.path}: input.drive: {exc}") from None
        signal = read_motion_csv(self.base_dir / spec.csv)
        if spec.sample_rate_hz is not None:
            return signal.resampled(1.0 / spec.sample_rate_hz)
        if not signal.is_uniform:
            raise InputError(
                f"{self.base_dir / spec.csv}: sample times are not uniform; set input.sample_rate_hz in {self.path}"
            )
        return signal


_TOP_KEYS = ("name", "description", "input", "cueing", "platform", "limits")
_LIMIT_KEYS = ("stroke_m", "velocity_mps", "acceleration_mps2")


def load_study(path: str | Path) -> Study:
    """Read and validate a study file; every problem raises one ``InputError`` naming file and key."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"{path}: cannot read study file ({exc.strerror})") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: invalid TOML: {exc}") from None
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

    cueing_table = dict(_table(doc, "cueing", where))
    algorithm = cueing_table.pop("algorithm", "classical")
    if algorithm != "classical":
        raise InputError(f"{where}: cueing.algorithm: unknown algorithm {algorithm!r} (available: 'classical')")
    cueing = build(ClassicalWashoutParams, cueing_table, f"{where}: cueing")

    platform_table = dict(_table(doc, "platform", where))
    kind = platform_table.pop("type", None)
    if kind != "pneumatic_3dof":
        raise InputError(f"{where}: platform.type: expected 'pneumatic_3dof', got {kind!r}")
    geometry = build(Pneumatic3DofGeometry, platform_table, f"{where}: platform")
    try:
        rest = Pneumatic3Dof(geometry).rest_actuator_m
    except InputError as exc:
        raise InputError(f"{where}: platform: {exc}") from None

    limits = _parse_limits(doc.get("limits", {}), len(rest), f"{where}: limits")
    for i, (lim, l0) in enumerate(zip(limits, rest)):
        if lim.stroke_m >= l0:
            raise InputError(
                f"{where}: limits.stroke_m: {lim.stroke_m} m for actuator {i + 1} is not less than its "
                f"rest length {l0:.4f} m; the leg cannot shorten that far"
            )
    return Study(name, description, path, input_spec, cueing, geometry, limits)


def _table(doc: dict, key: str, where: str) -> dict:
    value = doc[key]
    if not isinstance(value, dict):
        raise InputError(f"{where}: {key}: expected a table")
    return value


def _parse_limits(table, n: int, where: str) -> tuple[ActuatorLimits, ...]:
    if not isinstance(table, dict):
        raise InputError(f"{where}: expected a table")
    per_axis: list[dict] = [{} for _ in range(n)]
    for key, value in table.items():
        if key not in _LIMIT_KEYS:
            raise InputError(f"{where}: unknown key '{key}' (allowed: {', '.join(_LIMIT_KEYS)})")
        values = value if isinstance(value, list) else [value] * n
        if len(values) != n:
            raise InputError(f"{where}.{key}: expected a number or an array of {n}, got {len(values)} values")
        for axis, v in zip(per_axis, values):
            axis[key] = v
    return tuple(build(ActuatorLimits, axis, where) for axis in per_axis)
