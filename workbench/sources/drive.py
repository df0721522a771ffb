"""Synthetic car drives built from smooth, documented maneuvers.

A drive is a sequence of maneuvers on level road, each a smooth pulse of longitudinal, lateral
or vertical acceleration (raised-cosine rise and fall, so jerk stays finite). The car body rolls
and pitches quasi-statically on its suspension (roll and pitch gradients), which gives the driver
angular velocity in all three axes. Everything is an analytic function of time, so the same drive
sampled at 100 Hz and at 1 kHz is the same continuous motion.

Frames and signs (vehicle frame x forward, y left, z up): a left turn has lateral acceleration
a_y > 0 and yaw rate a_y / v > 0; the body rolls to the right (roll angle > 0 about x) by
``roll_gradient * a_y``; braking (a_x < 0) dives the nose (pitch angle > 0 about y) by
``-pitch_gradient * a_x``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from workbench.config import GRAVITY_RANGE_MPS2, check_positive, check_range
from workbench.errors import InputError
from workbench.sources.motion import GRAVITY_MPS2, MotionSignal

__all__ = ["MIN_SAMPLES", "DriveSpec", "Maneuver", "synthesize_drive"]

ManeuverKind = Literal["cruise", "accelerate", "brake", "turn_left", "turn_right", "bump"]
_MIN_SPEED_MPS = 1.0


@dataclass(frozen=True)
class Maneuver:
    """One maneuver of a drive.

    kind: ``cruise`` (no acceleration), ``accelerate``/``brake`` (longitudinal +/- peak),
    ``turn_left``/``turn_right`` (lateral +/- peak), ``bump`` (one period of vertical
    acceleration peak * sin(2 pi tau / duration), as from a road hump).
    duration_s: length of the maneuver [s]; ramp_s: raised-cosine rise and fall time [s] of an
    accelerate, brake or turn (default 1 s; a bump or cruise has none, and refuses one).
    peak_mps2: magnitude of the acceleration plateau [m/s^2] (ignored for ``cruise``).
    """

    kind: ManeuverKind
    duration_s: float
    peak_mps2: float = 0.0
    ramp_s: float | None = None

    def __post_init__(self) -> None:
        check_positive(self, "duration_s")
        if not (math.isfinite(self.peak_mps2) and self.peak_mps2 >= 0):
            raise InputError("maneuver peak_mps2 must be >= 0 (direction comes from kind), "
                             f"got {self.peak_mps2!r}")
        if self.kind in ("bump", "cruise"):
            if self.ramp_s is not None:
                shape = "one sine period over duration_s" if self.kind == "bump" else "no acceleration"
                raise InputError(f"maneuver ramp_s: a {self.kind} has no ramp (its shape: {shape}); leave "
                                 "ramp_s out")
            return
        if self.ramp_s is None:
            object.__setattr__(self, "ramp_s", 1.0)
        if not (0 < self.ramp_s <= self.duration_s / 2):
            raise InputError(
                f"maneuver ramp_s must be in (0, duration_s / 2] = (0, {self.duration_s / 2}], "
                f"got {self.ramp_s!r}"
            )


@dataclass(frozen=True)
class DriveSpec:
    """A drive: initial speed, maneuvers in order, body attitude gradients.

    initial_speed_mps: speed at t = 0; the speed must stay >= 1 m/s (a turn's yaw rate is a_y / speed).
    gravity_mps2: g added to the vertical acceleration in the specific force f = a - g.
    roll_gradient_rad_per_mps2: body roll per lateral acceleration (0.0036 ~ 2 deg/g, a firm road car).
    pitch_gradient_rad_per_mps2: body pitch per longitudinal acceleration (0.0018 ~ 1 deg/g).
    """

    initial_speed_mps: float
    maneuvers: tuple[Maneuver, ...]
    roll_gradient_rad_per_mps2: float = 0.0036
    pitch_gradient_rad_per_mps2: float = 0.0018
    gravity_mps2: float = GRAVITY_MPS2

    def __post_init__(self) -> None:
        if not self.maneuvers:
            raise InputError("drive needs at least one maneuver")
        if not (math.isfinite(self.initial_speed_mps) and self.initial_speed_mps >= _MIN_SPEED_MPS):
            raise InputError(f"drive initial_speed_mps must be >= {_MIN_SPEED_MPS}, "
                             f"got {self.initial_speed_mps!r}")
        check_range(self, "gravity_mps2", *GRAVITY_RANGE_MPS2)
        object.__setattr__(self, "maneuvers", tuple(self.maneuvers))

    @property
    def duration_s(self) -> float:
        return float(sum(m.duration_s for m in self.maneuvers))


def _smooth_pulse(tau: np.ndarray, duration: float, ramp: float):
    """Unit plateau pulse on [0, duration] with raised-cosine edges: value, d/dt, integral."""
    p = np.zeros_like(tau)
    dp = np.zeros_like(tau)
    ip = np.zeros_like(tau)
    w = math.pi / ramp
    rise = (tau > 0) & (tau < ramp)
    hold = (tau >= ramp) & (tau <= duration - ramp)
    fall = (tau > duration - ramp) & (tau < duration)
    after = tau >= duration
    r = tau[rise]
    p[rise] = 0.5 * (1 - np.cos(w * r))
    dp[rise] = 0.5 * w * np.sin(w * r)
    ip[rise] = 0.5 * (r - np.sin(w * r) / w)
    p[hold] = 1.0
    ip[hold] = 0.5 * ramp + (tau[hold] - ramp)
    q = duration - tau[fall]  # time left
    p[fall] = 0.5 * (1 - np.cos(w * q))
    dp[fall] = -0.5 * w * np.sin(w * q)
    ip[fall] = (duration - ramp) - 0.5 * (q - np.sin(w * q) / w)
    ip[after] = duration - ramp
    return p, dp, ip


MIN_SAMPLES = 4
"""The fewest samples a maneuver other than a cruise may span (a bump of two samples is zero at both)."""


def synthesize_drive(spec: DriveSpec, period_s: float) -> MotionSignal:
    """Sample the drive every ``period_s`` seconds from t = 0 to its end (inclusive)."""
    if not (math.isfinite(period_s) and 0 < period_s <= spec.duration_s / 2):
        raise InputError(f"drive sample period must be in (0, {spec.duration_s / 2}] s, got {period_s!r}")
    n = int(math.floor(spec.duration_s / period_s + 1e-9)) + 1
    t = np.arange(n) * period_s
    ax, dax, ay, day, az = (np.zeros(n) for _ in range(5))
    speed = np.full(n, spec.initial_speed_mps)
    start = 0.0
    for i, m in enumerate(spec.maneuvers):
        if m.kind != "cruise" and m.duration_s < MIN_SAMPLES * period_s:   # a 0.02 s bump at 100 Hz: zero
            raise InputError(f"maneuvers[{i}] ({m.kind}): {m.duration_s:g} s is fewer than {MIN_SAMPLES} "
                             f"samples {period_s:g} s apart, too short to show; lengthen it or raise "
                             "sample_rate_hz")
        tau = t - start
        if m.kind == "bump":
            inside = (tau > 0) & (tau < m.duration_s)
            az[inside] += m.peak_mps2 * np.sin(2 * math.pi * tau[inside] / m.duration_s)
        elif m.kind != "cruise":
            p, dp, ip = _smooth_pulse(tau, m.duration_s, m.ramp_s)
            sign = -1.0 if m.kind in ("brake", "turn_right") else 1.0
            a = sign * m.peak_mps2
            if m.kind in ("accelerate", "brake"):
                ax += a * p
                dax += a * dp
                speed += a * ip
            else:
                ay += a * p
                day += a * dp
        start += m.duration_s
    slow = speed < _MIN_SPEED_MPS
    if slow.any():
        k = int(np.argmax(slow))
        raise InputError(
            f"drive: speed falls to {speed[k]:.2f} m/s at t = {t[k]:.2f} s (minimum {_MIN_SPEED_MPS} m/s); "
            "brake less or start faster"
        )
    yaw_rate = ay / speed
    roll = spec.roll_gradient_rad_per_mps2 * ay
    pitch = -spec.pitch_gradient_rad_per_mps2 * ax
    roll_rate = spec.roll_gradient_rad_per_mps2 * day
    pitch_rate = -spec.pitch_gradient_rad_per_mps2 * dax
    # Body rates from ZYX Euler rates (roll phi, pitch theta, yaw psi).
    sphi, cphi, sth, cth = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
    wx = roll_rate - sth * yaw_rate
    wy = cphi * pitch_rate + sphi * cth * yaw_rate
    wz = -sphi * pitch_rate + cphi * cth * yaw_rate
    # Specific force: heading-frame acceleration plus gravity, seen in the rolled/pitched body.
    hx, hy, hz = ax, ay, az + spec.gravity_mps2
    # f_body = Rx(phi)^T Ry(theta)^T h
    fx1 = cth * hx - sth * hz
    fz1 = sth * hx + cth * hz
    fx = fx1
    fy = cphi * hy + sphi * fz1
    fz = -sphi * hy + cphi * fz1
    return MotionSignal(t, np.column_stack([fx, fy, fz]), np.column_stack([wx, wy, wz]))
