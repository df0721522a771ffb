"""Race tracks as smooth closed paths: the TUM FTM race-track database shipped in the package
(workbench/data/racetrack-database, LGPL-3.0, credit and licence beside the data), or a user CSV
in the same format (``x_m, y_m[, w_tr_right_m, w_tr_left_m]``, ``#`` comment lines, a header line
allowed before the first point; the text as ``workbench.text`` reads it).

A track is a periodic cubic spline through the points, re-sampled uniformly in arc length:
s [m], position x, y [m], heading psi [rad] (unwrapped) and curvature kappa [1/m] (positive to
the left).

A file must describe a closed loop a car can drive; anything else is one ``InputError`` naming
the file, and the line for a fault of one point:

- ``MIN_POINTS`` (4) to ``MAX_POINTS`` (100,000) points, the file at most ``MAX_TRACK_BYTES``
  (8 MB); coordinates finite numbers within ``MAX_COORDINATE_M`` (1e8 m: room for UTM);
- no point within ``MIN_SPACING_M`` (1 mm) of the one before it (a last point equal to the first
  closes the loop explicitly and is dropped);
- closed: the format joins the last point back to the first, and that gap may be at most
  ``CLOSING_GAP_FACTOR`` (5) times the median point spacing or the longest other segment, whichever
  is longer (an open path is refused, not closed by a straight line across);
- ``MIN_LENGTH_M`` (100 m) to ``MAX_LENGTH_M`` (100 km) long (the Nordschleife is 21 km);
- a radius of curvature of at least ``MIN_RADIUS_M`` (5 m) everywhere along the spline, from its
  curvature and from the heading change between samples, which also sees a cusp (the database's
  tightest, a centre-line hairpin, is 5.7 m; a collinear "track" doubles back with radius 0).
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from workbench import text
from workbench.errors import InputError

__all__ = ["DATABASE", "MIN_RADIUS_M", "Track", "available_tracks", "load_track", "load_track_csv"]

DATABASE = Path(__file__).resolve().parents[1] / "data" / "racetrack-database"

MIN_POINTS = 4
MAX_POINTS = 100_000
MAX_TRACK_BYTES = 8_000_000
MAX_COORDINATE_M = 1e8
MIN_SPACING_M = 1e-3
CLOSING_GAP_FACTOR = 5.0
MIN_LENGTH_M = 100.0
MAX_LENGTH_M = 100_000.0
MIN_RADIUS_M = 5.0


@dataclass(frozen=True, eq=False)
class Track:
    """A closed path sampled every ``spacing_m`` of arc length (the last sample precedes s = length)."""

    name: str
    length_m: float
    s_m: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    heading_rad: np.ndarray
    curvature_1pm: np.ndarray

    def at(self, s_m, name: str) -> np.ndarray:
        """Field ``name`` (x_m, y_m, heading_rad or curvature_1pm) at arc lengths ``s_m`` taken
        round the closed lap (any real s), linear between samples."""
        values = getattr(self, name)
        turning = 2 * math.pi * round((self.heading_rad[-1] - self.heading_rad[0]) / (2 * math.pi))
        end = values[0] + (turning if name == "heading_rad" else 0.0)   # heading runs on across the line
        return np.interp(np.mod(s_m, self.length_m), np.append(self.s_m, self.length_m),
                         np.append(values, end))


def available_tracks() -> tuple[str, ...]:
    return tuple(sorted(p.stem for p in (DATABASE / "tracks").glob("*.csv")))


def _number(cell: str) -> float:
    cell = cell.strip()
    if "_" in cell or not cell.isascii():   # float() takes 1_000 and other scripts' digits
        raise ValueError(cell)
    return float(cell)


def _is_float(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _read_points_lines(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The points (N, 2) of a track file and the line of each; every check but the curvature's."""
    rows: list[list[float]] = []
    numbers: list[int] = []
    header = False
    lines_of_text = io.StringIO(text.read_text(path, "track file", MAX_TRACK_BYTES), newline="\n")
    for lineno, raw in enumerate(lines_of_text, start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if not rows and not header and line[0].isalpha() and not _is_float(line.split(",")[0]):
            header = True   # a header line before the points ("nan, 0" is a point, and refused)
            continue
        try:
            values = [_number(v) for v in line.split(",")[:2]]
        except ValueError:
            raise InputError(f"{path} line {lineno}: expected numbers x_m, y_m, got {line[:80]!r}") from None
        if len(values) < 2 or not all(math.isfinite(v) and abs(v) <= MAX_COORDINATE_M for v in values):
            raise InputError(f"{path} line {lineno}: expected finite x_m, y_m within ±{MAX_COORDINATE_M:g} "
                             f"m, got {line[:80]!r}")
        if rows and math.dist(rows[-1], values) < MIN_SPACING_M:
            raise InputError(f"{path} line {lineno}: the same point as line {numbers[-1]} (closer than "
                             f"{MIN_SPACING_M * 1e3:g} mm); remove one")
        rows.append(values)
        numbers.append(lineno)
        if len(rows) > MAX_POINTS:
            raise InputError(f"{path} line {lineno}: more than {MAX_POINTS:,} points")
    if len(rows) > MIN_POINTS and math.dist(rows[0], rows[-1]) < MIN_SPACING_M:
        rows, numbers = rows[:-1], numbers[:-1]   # the loop closed explicitly
    if len(rows) < MIN_POINTS:
        raise InputError(f"{path}: a closed track needs at least {MIN_POINTS} points, found {len(rows)}")
    pts, lines = np.array(rows), np.array(numbers)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    gap = float(np.linalg.norm(pts[0] - pts[-1]))
    if gap < MIN_SPACING_M:
        raise InputError(f"{path} line {lines[-1]}: the same point as line {lines[0]}, the first (closer "
                         f"than {MIN_SPACING_M * 1e3:g} mm); remove one")
    spacing = float(np.median(seg))
    if gap > max(CLOSING_GAP_FACTOR * spacing, float(seg.max())):
        raise InputError(f"{path}: not a closed loop: the last point (line {lines[-1]}) is {gap:.4g} m from "
                         f"the first (line {lines[0]}), the points otherwise {spacing:.3g} m apart; the "
                         "format joins the last point to the first, so add points along that stretch")
    length = float(seg.sum()) + gap
    if not MIN_LENGTH_M <= length <= MAX_LENGTH_M:
        raise InputError(f"{path}: the track is {length:.4g} m long; a track is {MIN_LENGTH_M:g} m to "
                         f"{MAX_LENGTH_M / 1e3:g} km long")
    return pts, lines


def _read_points(path: Path) -> np.ndarray:
    """The points (N, 2) of a track file (checked as ``_read_points_lines`` does)."""
    return _read_points_lines(path)[0]


def polyline_length_m(points: np.ndarray) -> float:
    """Length of the closed polygon through the points."""
    closed = np.vstack([points, points[:1]])
    return float(np.sum(np.linalg.norm(np.diff(closed, axis=0), axis=1)))


def _build(name: str, pts: np.ndarray, spacing_m: float, where: str | None = None,
           lines: np.ndarray | None = None) -> Track:
    """The track through ``pts``; ``where`` names it in messages, ``lines`` are the points' lines."""
    where = where or f"track {name}"
    closed = np.vstack([pts, pts[:1]])
    chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    if np.any(np.diff(chord) <= 0):
        raise InputError(f"{where}: two consecutive points coincide")
    spline = CubicSpline(chord, closed, bc_type="periodic")
    # Arc length of the spline by fine quadrature, then uniform samples in arc length.
    u = np.linspace(0.0, chord[-1], 20 * len(closed) + 1)
    speed = np.linalg.norm(spline(u, 1), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(u))])
    length = float(arc[-1])
    n = max(int(round(length / spacing_m)), 8)
    s = np.arange(n) * (length / n)
    us = np.interp(s, arc, u)
    p, d1, d2 = spline(us), spline(us, 1), spline(us, 2)
    heading = np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]))
    with np.errstate(divide="ignore", invalid="ignore"):   # a cusp: radius 0, refused below
        curvature = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.linalg.norm(d1, axis=1) ** 3
    _check_radius(where, p, curvature, heading, length / n, pts, lines)
    return Track(name, length, s, p[:, 0], p[:, 1], heading, curvature)


def _check_radius(where: str, p: np.ndarray, curvature: np.ndarray, heading: np.ndarray, ds_m: float,
                  pts: np.ndarray, lines: np.ndarray | None) -> None:
    """InputError if the radius of curvature is below ``MIN_RADIUS_M`` anywhere: from the spline's
    curvature and from the heading change to the next sample (which sees a cusp the former misses)."""
    turning = 2 * math.pi * round((heading[-1] - heading[0]) / (2 * math.pi))
    step = np.abs(np.diff(np.append(heading, heading[0] + turning))) / ds_m
    bend = np.fmax(np.nan_to_num(np.abs(curvature), nan=np.inf), step)
    k = int(np.argmax(bend))
    if bend[k] * MIN_RADIUS_M <= 1.0:
        return
    nearest = int(np.argmin(np.linalg.norm(pts - p[k], axis=1)))
    at = f" line {lines[nearest]}" if lines is not None else ""
    raise InputError(f"{where}{at}: radius of curvature {1 / bend[k]:.2g} m near ({p[k, 0]:.1f}, "
                     f"{p[k, 1]:.1f}) m, below {MIN_RADIUS_M:g} m (a path that doubles back, points out of "
                     "order, a kink?)")


def load_track(name: str, line: str = "raceline", spacing_m: float = 1.0) -> Track:
    """A track of the database by name; ``line`` is "raceline" or "centerline"."""
    if line not in ("raceline", "centerline"):
        raise InputError(f"track line must be 'raceline' or 'centerline', got {line!r}")
    if name not in available_tracks():
        raise InputError(f"unknown track {name!r}; available: {', '.join(available_tracks())}")
    folder = "racelines" if line == "raceline" else "tracks"
    pts, lines = _read_points_lines(DATABASE / folder / f"{name}.csv")
    return _build(name, pts, spacing_m, lines=lines)


def load_track_csv(path: str | Path, spacing_m: float = 1.0) -> Track:
    """A user track in the database's CSV format (checked as the module docstring says)."""
    path = Path(path)
    pts, lines = _read_points_lines(path)
    return _build(path.stem, pts, spacing_m, str(path), lines)
