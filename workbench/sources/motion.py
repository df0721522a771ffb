"""Vehicle motion as the cueing algorithm sees it: specific force and angular velocity over time.

Frame: the vehicle/driver frame, x forward, y left, z up. Specific force f = a - g with
g = (0, 0, -9.81) m/s^2 in the world frame, expressed in the vehicle frame, so a car at rest on
level ground reads f = (0, 0, +9.81) m/s^2. Angular velocity is the body rate of the vehicle
frame, expressed in the vehicle frame [rad/s].
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from workbench.config import positive
from workbench.errors import InputError

__all__ = ["CSV_COLUMNS", "GRAVITY_MPS2", "MotionSignal", "read_motion_csv", "write_motion_csv"]

GRAVITY_MPS2 = 9.81
"""Standard gravity used throughout [m/s^2] (the value seed 001 and seed 000 use)."""

CSV_COLUMNS = ("t_s", "fx_mps2", "fy_mps2", "fz_mps2", "wx_radps", "wy_radps", "wz_radps")
"""Column names of a motion CSV, units in the names."""

_UNIFORM_RTOL = 1e-6


@dataclass(frozen=True, eq=False)
class MotionSignal:
    """Sampled vehicle motion.

    Attributes:
        t_s: (N,) strictly increasing sample times [s], N >= 2.
        specific_force_mps2: (N, 3) specific force f = a - g in the vehicle frame [m/s^2].
        angular_velocity_radps: (N, 3) body angular velocity in the vehicle frame [rad/s].

    Construction copies the arrays, makes them read-only and raises ``InputError`` naming the
    field and the first offending sample for wrong shapes, non-finite values or time that does
    not increase.
    """

    t_s: np.ndarray
    specific_force_mps2: np.ndarray
    angular_velocity_radps: np.ndarray

    def __post_init__(self) -> None:
        t = _as_float_array("t_s", self.t_s)
        f = _as_float_array("specific_force_mps2", self.specific_force_mps2)
        w = _as_float_array("angular_velocity_radps", self.angular_velocity_radps)
        if t.ndim != 1 or t.size < 2:
            raise InputError(f"MotionSignal.t_s: expected shape (N,) with N >= 2, got {t.shape}")
        for name, arr in (("specific_force_mps2", f), ("angular_velocity_radps", w)):
            if arr.shape != (t.size, 3):
                raise InputError(
                    f"MotionSignal.{name}: expected shape ({t.size}, 3) to match t_s, got {arr.shape}"
                )
        for name, arr in (("t_s", t), ("specific_force_mps2", f), ("angular_velocity_radps", w)):
            bad = ~np.isfinite(arr)
            if bad.any():
                k = int(np.argwhere(bad)[0][0])
                raise InputError(f"MotionSignal.{name}: non-finite value at sample {k} (t index {k})")
        dt = np.diff(t)
        if (dt <= 0).any():
            k = int(np.argmax(dt <= 0)) + 1
            raise InputError(
                f"MotionSignal.t_s: time does not increase at sample {k} "
                f"({t[k - 1]!r} s -> {t[k]!r} s)"
            )
        for name, arr in (("t_s", t), ("specific_force_mps2", f), ("angular_velocity_radps", w)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def n_samples(self) -> int:
        return int(self.t_s.size)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    @property
    def is_uniform(self) -> bool:
        """True when the sample period is constant (relative tolerance 1e-6)."""
        dt = np.diff(self.t_s)
        return bool(np.all(np.abs(dt - dt.mean()) <= _UNIFORM_RTOL * dt.mean()))

    @property
    def period_s(self) -> float:
        """Sample period [s]; raises ``InputError`` when the signal is not uniformly sampled."""
        if not self.is_uniform:
            raise InputError("MotionSignal: sample times are not uniform; resample it first")
        return float((self.t_s[-1] - self.t_s[0]) / (self.t_s.size - 1))

    @classmethod
    def at_rest(cls, duration_s: float, period_s: float, gravity_mps2: float = GRAVITY_MPS2):
        """A vehicle standing still on level ground: f = (0, 0, +g), omega = 0."""
        t = np.arange(int(round(duration_s / period_s)) + 1) * period_s
        f = np.zeros((t.size, 3))
        f[:, 2] = gravity_mps2
        return cls(t, f, np.zeros((t.size, 3)))

    def resampled(self, period_s: float) -> MotionSignal:
        """Linear interpolation onto t0, t0 + period, ... <= t_end."""
        positive(period_s, "resampling period [s]")
        n = int(math.floor(self.duration_s / period_s * (1 + 1e-12))) + 1
        if n < 2:
            raise InputError(
                f"resampling period {period_s} s is longer than the signal ({self.duration_s} s)"
            )
        t = self.t_s[0] + np.arange(n) * period_s
        interp = lambda x: np.column_stack([np.interp(t, self.t_s, x[:, i]) for i in range(3)])
        return MotionSignal(t, interp(self.specific_force_mps2), interp(self.angular_velocity_radps))

    def as_columns(self) -> dict[str, np.ndarray]:
        """The signal as named 1-D columns (names of ``CSV_COLUMNS``)."""
        cols = {"t_s": self.t_s}
        for i, axis in enumerate("xyz"):
            cols[f"f{axis}_mps2"] = self.specific_force_mps2[:, i]
        for i, axis in enumerate("xyz"):
            cols[f"w{axis}_radps"] = self.angular_velocity_radps[:, i]
        return cols


def _as_float_array(name: str, value) -> np.ndarray:
    try:
        return np.array(value, dtype=float, copy=True)
    except (TypeError, ValueError) as exc:
        raise InputError(f"MotionSignal.{name}: not numeric ({exc})") from None


def write_motion_csv(signal: MotionSignal, path: str | Path) -> None:
    """Write ``signal`` as CSV with the header ``CSV_COLUMNS`` (full float precision)."""
    cols = signal.as_columns()
    data = np.column_stack([cols[c] for c in CSV_COLUMNS])
    with open(path, "w", newline="") as fh:
        fh.write(",".join(CSV_COLUMNS) + "\n")
        np.savetxt(fh, data, delimiter=",", fmt="%.17g")


def read_numeric_columns(path: str | Path, wanted: list[str],
                         what: str = "CSV") -> tuple[np.ndarray, np.ndarray]:
    """Read the ``wanted`` columns of a CSV with a header line (any order, extra columns ignored,
    ``#`` lines are comments, blank lines skipped).

    Returns (values (rows, len(wanted)), file line number of each row). Raises ``InputError``
    naming the file and, where it applies, the line and column: unreadable or empty file,
    missing columns (listing what the file has), short rows, values that are not finite numbers,
    fewer than 2 rows.
    """
    path = Path(path)
    fast = _read_fast(path, wanted)
    if fast is not None:
        return fast
    try:
        fh = open(path, newline="")
    except OSError as exc:
        raise InputError(f"{path}: cannot open {what} ({exc.strerror})") from None
    with fh:
        reader = csv.reader(fh)
        lines = ((reader.line_num, row) for row in reader if row and not row[0].lstrip().startswith("#"))
        first = next(lines, None)
        if first is None:
            raise InputError(f"{path}: empty file, expected a header with {', '.join(wanted)}")
        header_line, header = first[0], [h.strip() for h in first[1]]
        missing = [c for c in wanted if c not in header]
        if missing:
            raise InputError(f"{path} line {header_line}: missing column(s) {', '.join(missing)} "
                             f"(the file has: {', '.join(header)})")
        index = [header.index(c) for c in wanted]
        rows: list[list[float]] = []
        numbers: list[int] = []
        for lineno, row in lines:
            if all(not cell.strip() for cell in row):
                continue
            if len(row) < len(header):
                raise InputError(f"{path} line {lineno}: {len(row)} fields, header has {len(header)}")
            values = []
            for col, i in zip(wanted, index):
                text = row[i].strip()
                try:
                    if "_" in text or not text.isascii():   # float() takes 1_000 and other scripts' digits
                        raise ValueError(text)
                    v = float(text)
                except ValueError:
                    raise InputError(f"{path} line {lineno}: column {col}: not a number ({text!r})") from None
                if not math.isfinite(v):
                    raise InputError(f"{path} line {lineno}: column {col}: not a finite number ({text!r})")
                values.append(v)
            rows.append(values)
            numbers.append(lineno)
    if len(rows) < 2:
        raise InputError(f"{path}: needs at least 2 data rows, found {len(rows)}")
    return np.array(rows), np.array(numbers)


def _read_fast(path: Path, wanted: list[str]) -> tuple[np.ndarray, np.ndarray] | None:
    """``read_numeric_columns`` for a well-formed file in one C pass (numpy's reader), or None
    when anything is off (the precise reader then finds and names it)."""
    kept, header, header_line = [], None, 0
    try:
        with open(path) as fh:   # one pass for the header, the data lines' numbers and their shape
            for number, line in enumerate(fh, start=1):
                text = line.strip()
                if not text or text.startswith("#"):
                    continue
                if header is None:
                    header, header_line = [h.strip() for h in text.split(",")], number
                    if any(c not in header for c in wanted):
                        return None
                    continue
                if '"' in text or "#" in text or text.count(",") < len(header) - 1:
                    return None
                kept.append(number)
        if len(kept) < 2:
            return None
        values = np.loadtxt(path, delimiter=",", comments="#", skiprows=header_line, ndmin=2,
                            usecols=[header.index(c) for c in wanted])
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    if values.shape[0] != len(kept) or not np.isfinite(values).all():
        return None
    return values, np.array(kept)


def read_motion_csv(path: str | Path) -> MotionSignal:
    """Read a motion CSV with the header ``CSV_COLUMNS`` (see ``read_numeric_columns``).

    Raises ``InputError`` naming the file, line and column, also when time does not increase.
    """
    data, lines = read_numeric_columns(path, list(CSV_COLUMNS), "motion CSV")
    bad = np.diff(data[:, 0]) <= 0
    if bad.any():
        k = int(np.argmax(bad)) + 1
        raise InputError(f"{path} line {lines[k]}: t_s = {float(data[k, 0])!r} does not increase "
                         f"(previous {float(data[k - 1, 0])!r})")
    return MotionSignal(data[:, 0], data[:, 1:4], data[:, 4:7])
