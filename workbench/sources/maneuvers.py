"""A library of test maneuvers: pure functions returning a MotionSignal.

Each builds one vehicle cue axis (``fx, fy, fz`` specific force [m/s^2], ``wx, wy, wz``
angular velocity [rad/s]) on top of the rest cue f = (0, 0, g), omega = 0, sampled every
``period_s`` from t = 0 to ``duration_s``; ``compose`` adds the deviations of several.
Seed 000 §II-C's lateral step is ``step("fy", 4.0, 20.0, 0.004)``; car-like drives are
``sources.drive``.
"""

from __future__ import annotations

import math

import numpy as np

from workbench.errors import InputError
from workbench.evaluation.fidelity import AXES
from workbench.sources.motion import GRAVITY_MPS2, MotionSignal

__all__ = ["compose", "pulse", "ramp", "rest", "sine_sweep", "sinusoid", "step"]


def _grid(duration_s: float, period_s: float) -> np.ndarray:
    if not (math.isfinite(duration_s) and math.isfinite(period_s) and 0 < period_s < duration_s):
        raise InputError(f"maneuver: need 0 < period_s < duration_s, got {period_s!r}, {duration_s!r}")
    return np.arange(int(math.floor(duration_s / period_s + 1e-9)) + 1) * period_s


def _signal(axis: str, t: np.ndarray, values: np.ndarray, gravity_mps2: float) -> MotionSignal:
    if axis not in AXES:
        raise InputError(f"maneuver: unknown axis {axis!r} (axes: {', '.join(AXES)})")
    f = np.zeros((t.size, 3))
    f[:, 2] = gravity_mps2
    w = np.zeros((t.size, 3))
    j = AXES.index(axis)
    (f if j < 3 else w)[:, j % 3] += values
    return MotionSignal(t, f, w)


def rest(duration_s: float, period_s: float, gravity_mps2: float = GRAVITY_MPS2) -> MotionSignal:
    t = _grid(duration_s, period_s)
    return _signal("fx", t, np.zeros_like(t), gravity_mps2)


def step(axis: str, amplitude: float, duration_s: float, period_s: float, start_s: float = 0.0,
         gravity_mps2: float = GRAVITY_MPS2) -> MotionSignal:
    """amplitude from ``start_s`` on (held from the first sample when start_s = 0)."""
    t = _grid(duration_s, period_s)
    return _signal(axis, t, np.where(t >= start_s, amplitude, 0.0), gravity_mps2)


def ramp(axis: str, amplitude: float, ramp_s: float, duration_s: float, period_s: float, start_s: float = 0.0,
         gravity_mps2: float = GRAVITY_MPS2) -> MotionSignal:
    """Linear rise from 0 at ``start_s`` to ``amplitude`` after ``ramp_s``, then held."""
    t = _grid(duration_s, period_s)
    return _signal(axis, t, amplitude * np.clip((t - start_s) / ramp_s, 0.0, 1.0), gravity_mps2)


def sinusoid(axis: str, amplitude: float, frequency_hz: float, duration_s: float, period_s: float,
             phase_rad: float = 0.0, gravity_mps2: float = GRAVITY_MPS2) -> MotionSignal:
    t = _grid(duration_s, period_s)
    return _signal(axis, t, amplitude * np.sin(2 * math.pi * frequency_hz * t + phase_rad), gravity_mps2)


def sine_sweep(axis: str, amplitude: float, f0_hz: float, f1_hz: float, duration_s: float, period_s: float,
               gravity_mps2: float = GRAVITY_MPS2) -> MotionSignal:
    """Linear chirp from f0 to f1 over the duration: phase 2 pi (f0 t + (f1 - f0) t^2 / (2 T))."""
    t = _grid(duration_s, period_s)
    phase = 2 * math.pi * (f0_hz * t + (f1_hz - f0_hz) * t * t / (2 * duration_s))
    return _signal(axis, t, amplitude * np.sin(phase), gravity_mps2)


def pulse(axis: str, amplitude: float, width_s: float, duration_s: float, period_s: float,
          start_s: float = 0.0, gravity_mps2: float = GRAVITY_MPS2) -> MotionSignal:
    """A raised-cosine pulse of peak ``amplitude`` and total width ``width_s`` from ``start_s``."""
    t = _grid(duration_s, period_s)
    tau = (t - start_s) / width_s
    values = np.where((tau > 0) & (tau < 1), 0.5 * amplitude * (1 - np.cos(2 * math.pi * tau)), 0.0)
    return _signal(axis, t, values, gravity_mps2)


def compose(*signals: MotionSignal, gravity_mps2: float = GRAVITY_MPS2) -> MotionSignal:
    """Sum of the signals' deviations from rest (all on the same time grid)."""
    if not signals:
        raise InputError("compose: give at least one signal")
    t = signals[0].t_s
    for s in signals[1:]:
        if s.t_s.shape != t.shape or not np.allclose(s.t_s, t):
            raise InputError("compose: the signals must share one time grid")
    g = np.array([0.0, 0.0, gravity_mps2])
    f = g + sum(s.specific_force_mps2 - g for s in signals)
    w = sum(s.angular_velocity_radps for s in signals)
    return MotionSignal(t, f, w)
