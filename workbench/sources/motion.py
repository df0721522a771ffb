"""Vehicle motion as the cueing algorithm sees it: specific force and angular velocity over time.

Frame: the vehicle/driver frame, x forward, y left, z up. Specific force f = a - g with
g = (0, 0, -9.81) m/s^2 in the world frame, expressed in the vehicle frame, so a car at rest on
level ground reads f = (0, 0, +9.81) m/s^2. Angular velocity is the body rate of the vehicle
frame, expressed in the vehicle frame [rad/s].
"""

from __future__ import annotations

import csv
import functools
import hashlib
import io
import math
import os
from array import array
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from workbench import text
from workbench.config import positive
from workbench.errors import InputError, shown

__all__ = ["CSV_COLUMNS", "GRAVITY_MPS2", "MAX_ROWS", "MAX_TIME_S", "MotionSignal", "read_motion_csv",
           "read_numeric_columns", "write_motion_csv"]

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

    Construction copies the arrays (both cues into one column-major (N, 6) array, ``cues``, of
    which the two fields are views), makes them read-only and raises ``InputError`` naming the
    field and the first offending sample for wrong shapes, non-finite values or time that does
    not increase.
    """

    t_s: np.ndarray
    specific_force_mps2: np.ndarray
    angular_velocity_radps: np.ndarray

    def __post_init__(self) -> None:
        t = _as_float_array("t_s", self.t_s, copy=True)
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
        cues = np.empty((t.size, 6), order="F")   # each cue one contiguous series
        cues[:, :3], cues[:, 3:] = f, w
        for name, arr in (("t_s", t), ("_cues", cues), ("specific_force_mps2", cues[:, :3]),
                          ("angular_velocity_radps", cues[:, 3:])):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __reduce__(self):   # rebuilt (and checked) from its fields: the views stay views
        return MotionSignal, (self.t_s, self.specific_force_mps2, self.angular_velocity_radps)

    @property
    def cues(self) -> np.ndarray:
        """(N, 6) specific force [m/s^2] and angular velocity [rad/s] side by side: the vehicle
        cues, in ``evaluation.fidelity.AXES`` order (no copy)."""
        return self._cues

    @property
    def n_samples(self) -> int:
        return int(self.t_s.size)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    def head(self, n: int) -> MotionSignal:
        """The first ``n`` samples (n >= 2)."""
        return MotionSignal(self.t_s[:n], self.specific_force_mps2[:n], self.angular_velocity_radps[:n])

    @functools.cached_property
    def digest(self) -> str:
        """SHA-256 of the samples (times, then the cues), 32 hex digits: what a cache of results
        on this input is keyed by. Computed once (the arrays are read-only): a tuning's trials
        share one signal, and hashing a 1 kHz minute takes 2-3 ms."""
        hashed = hashlib.sha256(memoryview(self.t_s).cast("B"))
        hashed.update(memoryview(self._cues.T).cast("B"))   # (6, N) C-ordered: the cues' own buffer
        return hashed.hexdigest()[:32]

    @functools.cached_property
    def is_uniform(self) -> bool:
        """True when the sample period is constant (relative tolerance 1e-6; the arrays are
        read-only, so computed once)."""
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


def _as_float_array(name: str, value, copy: bool = False) -> np.ndarray:
    try:
        return np.array(value, dtype=float) if copy else np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"MotionSignal.{name}: not numeric ({exc})") from None


def write_motion_csv(signal: MotionSignal, path: str | Path) -> None:
    """Write ``signal`` as CSV with the header ``CSV_COLUMNS`` (full float precision)."""
    cols = signal.as_columns()
    data = np.column_stack([cols[c] for c in CSV_COLUMNS])
    with open(path, "w", newline="") as fh:
        fh.write(",".join(CSV_COLUMNS) + "\n")
        np.savetxt(fh, data, delimiter=",", fmt="%.17g")


MAX_ROWS = 20_000_000
"""The most data rows a CSV may have (5.6 h at 1 kHz; 160 MB per column read), so that reading
cannot exhaust memory; whether a run of them fits is ``workbench.budget``'s to say."""

MAX_TIME_S = 1e9
"""The largest |time| a CSV may give [s] (32 years; durations and sample counts stay finite)."""

_COMPRESSED = (".gz", ".bz2", ".xz", ".lzma", ".zip")   # numpy's reader would decompress these


def read_numeric_columns(path: str | Path, wanted: list[str],
                         what: str = "CSV") -> tuple[np.ndarray, np.ndarray]:
    """Read the ``wanted`` columns of a CSV with a header line (any order, extra columns ignored,
    ``#`` lines are comments, blank lines skipped; the text as ``workbench.text`` reads it).

    Returns (values (rows, len(wanted)), file line number of each row). Raises ``InputError``
    naming the file and, where it applies, the line and column: unreadable file, not UTF-8 text,
    empty file, missing columns (listing what the file has), short rows, values that are not finite
    numbers (``1_0``, other scripts' digits, ``nan``, ``1e400``), fewer than 2 or more than
    ``MAX_ROWS`` rows. Memory: the values and line numbers, 8 bytes each, and one block of text.
    """
    path = Path(path)
    fast = _read_fast(path, wanted)
    if fast is not None:
        return fast
    return _read_precise(path, wanted, what)


def _too_many(path: Path) -> InputError:
    return InputError(f"{path}: more than {MAX_ROWS:,} data rows; split the file or resample it to "
                      "a lower rate")


def _text_lines(path: Path, what: str):
    """The file's lines as text (universal line ends), streamed."""
    for _, block in text.utf8_blocks(path, what):
        yield from io.StringIO(block.decode("utf-8"), newline=None)


def _read_precise(path: Path, wanted: list[str], what: str) -> tuple[np.ndarray, np.ndarray]:
    """``read_numeric_columns`` cell by cell: accepts what it documents and names the first fault."""
    reader = csv.reader(_text_lines(path, what))
    try:
        lines = ((reader.line_num, row) for row in reader
                 if any(cell.strip() for cell in row) and not row[0].lstrip().startswith("#"))
        first = next(lines, None)
        if first is None:
            raise InputError(f"{path}: empty file, expected a header with {', '.join(wanted)}")
        header_line, header = first[0], [h.strip() for h in first[1]]
        missing = [c for c in wanted if c not in header]
        if missing:
            found = ", ".join(h if h.isprintable() else repr(h) for h in header)   # one line, always
            raise InputError(f"{path} line {header_line}: missing column(s) {', '.join(missing)} "
                             f"(the file has: {found})")
        repeated = [c for c in wanted if header.count(c) > 1]
        if repeated:
            raise InputError(f"{path} line {header_line}: column(s) {', '.join(repeated)} more than once; "
                             "which one is meant?")
        index = [header.index(c) for c in wanted]
        values, numbers = array("d"), array("q")
        for lineno, row in lines:
            if len(row) < len(header):
                raise InputError(f"{path} line {lineno}: {len(row)} fields, header has {len(header)}")
            if any(cell.strip() for cell in row[len(header):]):   # empty ones: trailing commas
                raise InputError(f"{path} line {lineno}: {len(row)} fields, header has {len(header)} "
                                 "(values are separated by ',' and decimals written with '.')")
            for col, i in zip(wanted, index):
                cell = row[i].strip()
                try:
                    if "_" in cell or not cell.isascii():   # float() takes 1_000 and other scripts' digits
                        raise ValueError(cell)
                    v = float(cell)
                except ValueError:
                    raise InputError(f"{path} line {lineno}: column {col}: not a number "
                                     f"({shown(cell)})") from None
                if not math.isfinite(v):
                    raise InputError(f"{path} line {lineno}: column {col}: not a finite number "
                                     f"({shown(cell)})")
                values.append(v)
            numbers.append(lineno)
            if len(numbers) > MAX_ROWS:
                raise _too_many(path)
    except csv.Error as exc:
        raise InputError(f"{path} line {reader.line_num}: {exc}") from None
    if len(numbers) < 2:
        raise InputError(f"{path}: needs at least 2 data rows, found {len(numbers)}")
    return np.frombuffer(values).reshape(-1, len(wanted)).copy(), np.frombuffer(numbers, np.int64).copy()


def _read_fast(path: Path, wanted: list[str]) -> tuple[np.ndarray, np.ndarray] | None:
    """``read_numeric_columns`` for a well-formed file: one vectorised pass over the text's blocks
    (header, comment and blank lines, line ends, field counts), then numpy's C reader for the
    numbers; None when anything is off (the precise reader then finds and names it)."""
    if path.suffix.lower() in _COMPRESSED:
        return None
    header, rows, skipped, last_line, too_many = None, 0, [], 0, False
    try:
        for first, block in text.utf8_blocks(path, "CSV"):
            if b'"' in block:
                return None
            start = 0
            if header is None:   # the header: the first line that is neither blank nor a comment
                found = _header_line(block)
                if found is None:
                    continue
                header_line = first + block.count(b"\n", 0, found[0])
                header = [h.strip() for h in found[1].decode("utf-8").split(",")]
                start = found[0] + len(found[1]) + 1
                if any(header.count(c) != 1 for c in wanted):   # the precise reader says why
                    return None
                index = [header.index(c) for c in wanted]
            body = block[start:]
            if not body:
                continue
            counted = _scan_body(body, first + block.count(b"\n", 0, start), len(header))
            if counted is None:
                return None
            rows += counted[0]
            skipped.extend(counted[1])
            last_line = first + block.count(b"\n", 0, start) + counted[2] - 1
            if rows > MAX_ROWS:
                too_many = True
                break
        if too_many or header is None or rows < 2:
            values = None
        else:
            values = np.loadtxt(os.path.abspath(path), delimiter=",", comments="#", skiprows=header_line,
                                usecols=index, ndmin=2, encoding=text.reading_codec(path, "CSV"))
    except (InputError, OSError, ValueError):
        return None   # e.g. not text: the precise reader says so, naming the file as the caller does
    if too_many:
        raise _too_many(path)
    if values is None:
        return None
    numbers = np.arange(header_line + 1, last_line + 1)
    if skipped:
        numbers = numbers[~np.isin(numbers, skipped)]
    if values.shape[0] != rows or numbers.size != rows or not np.isfinite(values).all():
        return None
    return values, numbers


def _header_line(block: bytes) -> tuple[int, bytes] | None:
    """(offset, text) of the first line of ``block`` that is neither blank nor a comment, or None."""
    pos = 0
    while pos < len(block):
        end = block.find(b"\n", pos)
        end = len(block) if end < 0 else end
        line = block[pos:end]
        if line.strip() and not line.lstrip().startswith(b"#"):
            return pos, line
        pos = end + 1
    return None


def _scan_body(body: bytes, first: int, fields: int) -> tuple[int, list[int], int] | None:
    """(data rows, numbers of the blank and comment lines, lines) of a block of lines after the header, or
    None if numpy's reader would read it otherwise than the precise reader: a bare carriage return,
    a comment after data or indented, a line of blanks, a row of other than the header's ``fields``
    (numpy reads what it uses of a longer row, and checks a shorter one only up to that)."""
    buf = np.frombuffer(body, np.uint8)
    ends = np.flatnonzero(buf == 10)
    if ends.size == 0 or ends[-1] != buf.size - 1:
        ends = np.append(ends, buf.size)   # the last line, without its line end
    if b"\r" in body:
        cr = np.flatnonzero(buf == 13)
        if cr[-1] == buf.size - 1 or (buf[cr + 1] != 10).any():
            return None   # a bare carriage return: numpy would end a line there
    heads = buf[np.concatenate(([0], ends[:-1] + 1))]
    if b"#" not in body and (heads > 35).all():   # no line starts with a blank, "#" or a control
        commas = np.searchsorted(np.flatnonzero(buf == 44), ends)
        if (np.diff(commas, prepend=0) != fields - 1).any():
            return None
        return ends.size, [], ends.size
    rows, skipped = 0, []
    lines = body.split(b"\n")
    if body.endswith(b"\n"):
        lines.pop()
    for k, line in enumerate(lines):
        line = line.removesuffix(b"\r")
        if not line or line.startswith(b"#"):
            skipped.append(first + k)
        elif not line.strip() or b"#" in line or line.count(b",") != fields - 1:
            return None
        else:
            rows += 1
    return rows, skipped, len(lines)


def read_motion_csv(path: str | Path) -> MotionSignal:
    """Read a motion CSV with the header ``CSV_COLUMNS`` (see ``read_numeric_columns``).

    Raises ``InputError`` naming the file, line and column, also when time does not increase.
    """
    data, lines = read_numeric_columns(path, list(CSV_COLUMNS), "motion CSV")
    far = np.abs(data[:, 0]) > MAX_TIME_S
    if far.any():
        k = int(np.argmax(far))
        raise InputError(f"{path} line {lines[k]}: column t_s: {float(data[k, 0])!r} s is beyond "
                         f"±{MAX_TIME_S:g} s")
    bad = data[1:, 0] <= data[:-1, 0]
    if bad.any():
        k = int(np.argmax(bad)) + 1
        raise InputError(f"{path} line {lines[k]}: t_s = {float(data[k, 0])!r} does not increase "
                         f"(previous {float(data[k - 1, 0])!r})")
    return MotionSignal(data[:, 0], data[:, 1:4], data[:, 4:7])
