"""Telemetry import: any CSV with a column mapping, units and frame conventions -> MotionSignal.

Study layout::

    [input.telemetry]
    file = "data/example_telemetry.csv"   # relative to the study file
    time_column = "time_ms"               # or file_sample_rate_hz = 100.0 (no time column)
    time_unit = "ms"                      # "s" or "ms"
    acceleration_unit = "g"               # "mps2" or "g" (9.80665 m/s^2)
    angular_unit = "degps"                # "radps" or "degps"
    frame = "z_down_y_right"              # or "z_up_y_left" (workbench's own)
    includes_gravity = true               # true: accelerometer (specific force); false: kinematic
                                          # acceleration of a level vehicle (gravity is added)
    lowpass_hz = 10.0                     # optional zero-phase 2nd-order Butterworth low-pass
    [input.telemetry.columns]             # fx, fy required; fz defaults to 1 g, w* to 0
    fx = "ax"
    fy = "ay"
    wz = "yaw_rate"

``[input] sample_rate_hz`` then resamples the imported signal as for any input.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from scipy import signal as sps

from workbench.config import GRAVITY_RANGE_MPS2, check_positive, check_range
from workbench.errors import InputError
from workbench.sources.motion import MAX_TIME_S, MotionSignal, read_numeric_columns

__all__ = ["STANDARD_GRAVITY_MPS2", "TelemetryColumns", "TelemetrySpec", "import_telemetry"]

STANDARD_GRAVITY_MPS2 = 9.80665
"""The g of telemetry units (acceleration_unit = "g")."""


@dataclass(frozen=True)
class TelemetryColumns:
    fx: str                 # column of the x (forward) acceleration, in acceleration_unit
    fy: str                 # column of the y (lateral) acceleration
    fz: str | None = None   # column of the z (vertical) acceleration (none: f_z = gravity_mps2, level road)
    wx: str | None = None   # column of the x (roll) rate, in angular_unit (none: 0)
    wy: str | None = None   # column of the y (pitch) rate (none: 0)
    wz: str | None = None   # column of the z (yaw) rate (none: 0)

    def __post_init__(self) -> None:
        cue_of: dict[str, str] = {}   # column -> the cue mapped to it: one logged signal is no two cues
        for name in ("fx", "fy", "fz", "wx", "wy", "wz"):
            value = getattr(self, name)
            if value is None:
                continue
            if not value.strip():
                raise InputError(f"{name}: expected a column name, got an empty one")
            if value.strip() in cue_of:
                raise InputError(f"{cue_of[value.strip()]} and {name}: both the column {value!r}; each cue "
                                 "needs its own")
            cue_of[value.strip()] = name


@dataclass(frozen=True)
class TelemetrySpec:
    file: str                               # the logger CSV, relative to the study file
    columns: TelemetryColumns               # the file's column of each cue (fx, fy required)
    time_column: str | None = None          # column of the sample times (else give file_sample_rate_hz)
    time_unit: Literal["s", "ms"] = "s"     # unit of time_column
    file_sample_rate_hz: float | None = None   # sample rate of a file without time_column (times from t = 0)
    acceleration_unit: Literal["mps2", "g"] = "mps2"   # unit of fx, fy, fz; "g" is 9.80665 m/s^2
    angular_unit: Literal["radps", "degps"] = "radps"   # unit of wx, wy, wz
    frame: Literal["z_up_y_left", "z_down_y_right"] = "z_up_y_left"   # the file's axes (x forward in both)
    includes_gravity: bool = True           # true: accelerometer specific force; false: acceleration, g added
    gravity_mps2: float = 9.81              # f_z without an fz column; added to f_z if not includes_gravity
    lowpass_hz: float | None = None         # cut-off of an optional zero-phase 2nd-order Butterworth low-pass

    def __post_init__(self) -> None:
        if (self.time_column is None) == (self.file_sample_rate_hz is None):
            raise InputError("give exactly one of 'time_column' or 'file_sample_rate_hz'")
        given = [n for n in ("file_sample_rate_hz", "lowpass_hz") if getattr(self, n) is not None]
        check_positive(self, *given)
        check_range(self, "gravity_mps2", *GRAVITY_RANGE_MPS2)


def import_telemetry(spec: TelemetrySpec, base_dir: Path) -> MotionSignal:
    """Read, convert to SI and workbench's frame (x forward, y left, z up), optionally low-pass."""
    path = base_dir / spec.file
    cols = spec.columns
    mapping = {k: getattr(cols, k) for k in ("fx", "fy", "fz", "wx", "wy", "wz") if getattr(cols, k)}
    wanted = list(dict.fromkeys(([spec.time_column] if spec.time_column else []) + list(mapping.values())))
    values, lines = read_numeric_columns(path, wanted, "telemetry file")
    data = {c: values[:, i] for i, c in enumerate(wanted)}
    n = values.shape[0]
    if spec.time_column:
        t = data[spec.time_column] * (1e-3 if spec.time_unit == "ms" else 1.0)
        far = np.abs(t) > MAX_TIME_S
        if far.any():
            k = int(np.argmax(far))
            raise InputError(f"{path} line {lines[k]}: column {spec.time_column}: {float(t[k])!r} s is "
                             f"beyond ±{MAX_TIME_S:g} s")
        bad = t[1:] <= t[:-1]
        if bad.any():
            k = int(np.argmax(bad)) + 1
            raise InputError(f"{path} line {lines[k]}: column {spec.time_column}: time does not increase "
                             f"({float(t[k - 1])!r} s -> {float(t[k])!r} s)")
    else:
        t = np.arange(n) / spec.file_sample_rate_hz
    acc = STANDARD_GRAVITY_MPS2 if spec.acceleration_unit == "g" else 1.0
    ang = math.pi / 180 if spec.angular_unit == "degps" else 1.0
    sign = np.array([1.0, -1.0, -1.0]) if spec.frame == "z_down_y_right" else np.ones(3)
    f = np.zeros((n, 3))
    w = np.zeros((n, 3))
    with np.errstate(over="ignore"):   # 1e308 g is finite in the file, not in m/s^2: refused below
        for j, axis in enumerate("xyz"):
            if f"f{axis}" in mapping:
                f[:, j] = sign[j] * acc * data[mapping[f"f{axis}"]]
            if f"w{axis}" in mapping:
                w[:, j] = sign[j] * ang * data[mapping[f"w{axis}"]]
        if "fz" not in mapping:  # level road: the vertical cue is gravity alone
            f[:, 2] = spec.gravity_mps2 if spec.includes_gravity else 0.0
        if not spec.includes_gravity:
            f[:, 2] += spec.gravity_mps2  # f = a - g with g = (0, 0, -g), vehicle level
    finite = np.isfinite(f).all(axis=1) & np.isfinite(w).all(axis=1)
    if not finite.all():
        raise InputError(f"{path} line {lines[int(np.argmin(finite))]}: a value is too large to convert to "
                         "SI units (check the column mapping and units)")
    if spec.lowpass_hz is not None:
        fs = (n - 1) / (t[-1] - t[0])
        if spec.lowpass_hz >= fs / 2:
            raise InputError(f"{path}: lowpass_hz = {spec.lowpass_hz} is not below half the sample rate "
                             f"({fs / 2:.3g} Hz)")
        slowest = max(1.0 / (t[-1] - t[0]), 1e-5 * fs)   # below 1e-6 of Nyquist filtfilt's numerics fail
        if spec.lowpass_hz < slowest:
            raise InputError(f"{path}: lowpass_hz = {spec.lowpass_hz:g} is below {slowest:.3g} Hz, the "
                             f"slowest cut-off of a {t[-1] - t[0]:g} s record at {fs:.3g} Hz (1 / its "
                             "duration, and 1e-5 of its rate for the filter's numerics)")
        sos = sps.butter(2, spec.lowpass_hz, fs=fs, output="sos")
        if n <= 3 * (2 * sos.shape[0] + 1):
            raise InputError(f"{path}: too few samples ({n}) to low-pass")
        f, w = sps.sosfiltfilt(sos, f, axis=0), sps.sosfiltfilt(sos, w, axis=0)
    try:
        return MotionSignal(t, f, w)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None
