"""How well the platform reproduces the cues it was asked for: per-axis RMS error and correlation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["AXES", "AxisFidelity", "cue_fidelity"]

AXES = ("fx", "fy", "fz", "wx", "wy", "wz")
"""Cue axes: specific force x, y, z [m/s^2] and angular velocity x, y, z [rad/s], rider frame."""
UNITS = {"fx": "m/s^2", "fy": "m/s^2", "fz": "m/s^2", "wx": "rad/s", "wy": "rad/s", "wz": "rad/s"}


@dataclass(frozen=True)
class AxisFidelity:
    """RMS of (reproduced - desired) in the axis' SI unit; Pearson correlation (None when either
    signal is constant, where correlation is undefined)."""

    axis: str
    rms_error: float
    correlation: float | None

    def as_dict(self) -> dict:
        return {
            "axis": self.axis,
            "unit": UNITS[self.axis],
            "rms_error": self.rms_error,
            "correlation": self.correlation,
        }


def cue_fidelity(desired: np.ndarray, reproduced: np.ndarray) -> tuple[AxisFidelity, ...]:
    """Compare (N, 6) desired and reproduced cues (columns in ``AXES`` order)."""
    out = []
    for j, axis in enumerate(AXES):
        d, r = desired[:, j], reproduced[:, j]
        rms = float(np.sqrt(np.mean((r - d) ** 2)))
        dd, rr = d - d.mean(), r - r.mean()
        denom = float(np.sqrt(np.sum(dd * dd) * np.sum(rr * rr)))
        scale = max(float(np.max(np.abs(d))), float(np.max(np.abs(r))), 1e-300)
        corr = float(np.sum(dd * rr) / denom) if denom > (1e-12 * scale) ** 2 * d.size else None
        out.append(AxisFidelity(axis, rms, corr))
    return tuple(out)
