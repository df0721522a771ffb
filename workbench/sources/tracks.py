"""Race tracks as smooth closed paths: the TUM FTM race-track database shipped in the package
(workbench/data/racetrack-database, LGPL-3.0, credit and licence beside the data), or a user CSV
in the same format (``x_m, y_m[, w_tr_right_m, w_tr_left_m]``, a ``#`` header line allowed).

A track is a periodic cubic spline through the points, re-sampled uniformly in arc length:
s [m], position x, y [m], heading psi [rad] (unwrapped) and curvature kappa [1/m] (positive to
the left).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from workbench.errors import InputError

__all__ = ["DATABASE", "Track", "available_tracks", "load_track", "load_track_csv"]

DATABASE = Path(__file__).resolve().parents[1] / "data" / "racetrack-database"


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


def _read_points(path: Path) -> np.ndarray:
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"{path}: cannot read track file ({exc.strerror})") from None
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#") or line[0].isalpha():
            continue
        try:
            values = [float(v) for v in line.split(",")[:2]]
        except ValueError:
            raise InputError(f"{path} line {lineno}: expected numbers x_m, y_m, got {line!r}") from None
        if len(values) < 2 or not all(math.isfinite(v) for v in values):
            raise InputError(f"{path} line {lineno}: expected finite x_m, y_m, got {line!r}")
        rows.append(values)
    if len(rows) < 4:
        raise InputError(f"{path}: a closed track needs at least 4 points, found {len(rows)}")
    pts = np.array(rows)
    if np.linalg.norm(pts[0] - pts[-1]) < 1e-9:
        pts = pts[:-1]  # the loop may be closed explicitly
    return pts


def polyline_length_m(points: np.ndarray) -> float:
    """Length of the closed polygon through the points."""
    closed = np.vstack([points, points[:1]])
    return float(np.sum(np.linalg.norm(np.diff(closed, axis=0), axis=1)))


def _build(name: str, pts: np.ndarray, spacing_m: float) -> Track:
    closed = np.vstack([pts, pts[:1]])
    chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    if np.any(np.diff(chord) <= 0):
        raise InputError(f"track {name}: two consecutive points coincide")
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
    curvature = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.linalg.norm(d1, axis=1) ** 3
    return Track(name, length, s, p[:, 0], p[:, 1], heading, curvature)


def load_track(name: str, line: str = "raceline", spacing_m: float = 1.0) -> Track:
    """A track of the database by name; ``line`` is "raceline" or "centerline"."""
    if line not in ("raceline", "centerline"):
        raise InputError(f"track line must be 'raceline' or 'centerline', got {line!r}")
    if name not in available_tracks():
        raise InputError(f"unknown track {name!r}; available: {', '.join(available_tracks())}")
    folder = "racelines" if line == "raceline" else "tracks"
    return _build(name, _read_points(DATABASE / folder / f"{name}.csv"), spacing_m)


def load_track_csv(path: str | Path, spacing_m: float = 1.0) -> Track:
    """A user track in the database's CSV format."""
    path = Path(path)
    return _build(path.stem, _read_points(path), spacing_m)
