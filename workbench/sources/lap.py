"""A flying lap: toppra speed profile -> driver + double-track car in closed loop -> head motion.

``simulate_lap`` integrates the closed loop with classical RK4 at ``period_s`` (default 1 ms)
iterated in CasADi (``run_steps``), starting ``run_in_m`` before the line on the profile's
speed so the lap itself starts settled, and returns a ``Lap``: the rider's MotionSignal
(specific force with gravity and body attitude, angular velocity, sprung-mass frame at the
head) and the lap's time, arc length, position and speed, one sample per period from the line
to the first sample past it (the end of the lap within one period). ``cached_lap`` keeps laps on
disk keyed by all their parameters.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from workbench.cache import cache_dir
from workbench.errors import InputError
from workbench.sources.car import CARS, CarParameters
from workbench.sources.driver import DRIVER_STATES, DriverParameters, driver_commands
from workbench.sources.motion import MotionSignal
from workbench.sources.speed_profile import SpeedProfile, speed_profile
from workbench.sources.tracks import Track, available_tracks, load_track
from workbench.sources.vehicle import STATES, chassis_dynamics, head_motion
from workbench.steps import run_steps

__all__ = ["Lap", "LapSpec", "cached_lap", "rk4_step", "simulate_lap"]

MODEL_VERSION = 1
"""Bump when the vehicle, driver or profile code changes results: it is part of the cache key."""

_DEFAULT_DRIVER = DriverParameters()   # frozen, so one shared default is safe


@dataclass(frozen=True, eq=False)
class Lap:
    """One simulated lap. Arrays (N,) unless noted, sample k at t_s[k] from the line."""

    track: str
    motion: MotionSignal          # at the head, sprung-mass frame
    s_m: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    speed_mps: np.ndarray
    lateral_offset_m: np.ndarray  # from the reference line, + left
    steer_rad: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    lap_time_s: float             # line to line, crossings interpolated
    profile: SpeedProfile
    profile_grip_share: float     # of the friction ellipses the driven profile used


@dataclass(frozen=True)
class LapSpec:
    """What a study's ``input.lap`` names: a database track and a named car."""

    track: str
    car: str = "f1_2019"
    line: str = "raceline"

    def lap(self) -> Lap:
        """The (cached) lap of this track and car."""
        return cached_lap(load_track(self.track, self.line), CARS[self.car])

    def __post_init__(self) -> None:
        if self.track not in available_tracks():
            raise InputError(f"lap: unknown track {self.track!r}; available: {', '.join(available_tracks())}")
        if self.car not in CARS:
            raise InputError(f"car: unknown car {self.car!r}; available: {', '.join(CARS)}")
        if self.line not in ("raceline", "centerline"):
            raise InputError(f"line: must be 'raceline' or 'centerline', got {self.line!r}")


def _lookup(name: str, s_grid, values):
    return ca.interpolant(name, "linear", [np.asarray(s_grid, float)], np.asarray(values, float))


def simulate_lap(track: Track, car: CarParameters = CARS["f1_2019"],
                 driver: DriverParameters = _DEFAULT_DRIVER, period_s: float = 1e-3,
                 run_in_m: float = 400.0, retries: int = 2) -> Lap:
    """Drive one flying lap of ``track`` (see the module docstring).

    A driver who leaves the line (more than 5 m off) tries again on a profile with 5 % less grip,
    up to ``retries`` times; ``Lap.profile_grip_share`` says what the lap used.
    """
    if not (math.isfinite(period_s) and 0 < period_s <= 5e-3):
        raise InputError(f"lap period_s must be in (0, 0.005] s for the RK4 integrator, got {period_s!r}")
    for attempt in range(retries + 1):
        try:
            return _drive(track, car, driver, period_s, run_in_m)
        except _OffTrack as exc:
            if attempt == retries:
                raise InputError(f"track {track.name}: {exc}") from None
            share = round(driver.profile_grip_share - 0.05, 6)
            if share <= 0:
                raise InputError(f"track {track.name}: {exc}") from None
            driver = dataclasses.replace(driver, profile_grip_share=share)
    raise AssertionError("unreachable")


def rk4_step(rhs: ca.Function, h: float) -> ca.Function:
    """One classical Runge-Kutta step x -> x(t + h) of the autonomous ODE x' = rhs(x)."""
    x = ca.SX.sym("x", rhs.size1_in(0))
    k1 = rhs(x)
    k2 = rhs(x + h / 2 * k1)
    k3 = rhs(x + h / 2 * k2)
    k4 = rhs(x + h * k3)
    return ca.Function("step", [x], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])


class _OffTrack(Exception):
    pass


def _drive(track: Track, car: CarParameters, driver: DriverParameters, period_s: float,
           run_in_m: float) -> Lap:
    profile = speed_profile(track, car, margin=driver.profile_grip_share)
    length = track.length_m
    # References over [-run_in - 1 km, 2 L] by periodic extension of the lap.
    ds = 1.0
    s_ext = np.arange(-run_in_m - 1000.0, 2 * length + ds, ds)
    wrap = np.mod(s_ext, length)
    kappa = track.at(s_ext, "curvature_1pm")
    speed = np.interp(wrap, profile.s_m, profile.speed_mps)
    accel = np.interp(wrap, profile.s_m, profile.accel_mps2)
    drs = car.drs_open(kappa)
    kappa_f, speed_f, accel_f, drs_f = (_lookup(n, s_ext, v) for n, v in
                                        (("kappa", kappa), ("v_ref", speed), ("a_ref", accel), ("drs", drs)))

    nx = len(STATES) + len(DRIVER_STATES)
    x = ca.SX.sym("x", nx)

    def closed_loop(x):
        s, vx = x[0], x[3]
        s_preview = s + ca.fmax(vx, 0.0) * driver.preview_s
        drs_open = drs_f(s)
        steer, slips, driver_dot = driver_commands(car, driver, x, kappa_f(s_preview),
                                                   speed_f(s_preview), accel_f(s_preview), drs_open)
        xdot = chassis_dynamics(car, x[:10], steer, slips, kappa_f(s), drs_open)
        return ca.vertcat(xdot, driver_dot), steer

    h = period_s
    step = rk4_step(ca.Function("f", [x], [closed_loop(x)[0]]), h)

    xdot, steer = closed_loop(x)
    f_head, w_head = head_motion(car, x[:10], xdot[:10])
    outputs = ca.Function("outputs", [x], [ca.vertcat(f_head, w_head, steer)])

    v0 = float(np.interp(-run_in_m, s_ext, speed))
    x0 = np.zeros(nx)
    x0[0], x0[3] = -run_in_m, v0
    x0[5] = v0 * float(np.interp(-run_in_m, s_ext, kappa))
    x0[11] = car.mass_kg * float(np.interp(-run_in_m, s_ext, accel)) + car.drag_coefficient_kgpm() * v0**2
    n_steps = int(math.ceil(1.2 * (profile.lap_time_s + run_in_m / max(v0, 10.0)) / h))
    states = run_steps(step, x0, (), n_steps)[0].T
    states = np.vstack([x0, states])

    if not np.all(np.isfinite(states)):
        raise InputError(f"track {track.name}: the lap simulation diverged")
    s = states[:, 0]
    off = np.abs(states[:, 1])
    if off.max() > 5.0:
        k = int(np.argmax(off > 5.0))
        raise _OffTrack(f"the driver lost the line by {off.max():.1f} m (first beyond 5 m at "
                        f"s = {s[k]:.0f} m, profile at {driver.profile_grip_share:.0%} of the grip)")
    if s[-1] < length:
        raise InputError(f"track {track.name}: the car did not finish the lap (s = {s[-1]:.0f} m)")
    start = int(np.argmax(s >= 0.0))
    end = int(np.argmax(s >= length))
    t_start = (start - s[start] / (s[start] - s[start - 1])) * h
    t_end = (end - (s[end] - length) / (s[end] - s[end - 1])) * h
    lap = states[start:end + 1]
    out = np.array(outputs.map(lap.shape[0])(lap.T)).T
    t = np.arange(lap.shape[0]) * h
    motion = MotionSignal(t, out[:, 0:3], out[:, 3:6])

    heading = track.at(lap[:, 0], "heading_rad")
    px = track.at(lap[:, 0], "x_m") - lap[:, 1] * np.sin(heading)
    py = track.at(lap[:, 0], "y_m") + lap[:, 1] * np.cos(heading)
    speed_out = np.hypot(lap[:, 3], lap[:, 4])
    return Lap(track.name, motion, lap[:, 0], px, py, speed_out, lap[:, 1], out[:, 6],
               lap[:, 6], lap[:, 8], float(t_end - t_start), profile, driver.profile_grip_share)


def cached_lap(track: Track, car: CarParameters = CARS["f1_2019"],
               driver: DriverParameters = _DEFAULT_DRIVER, period_s: float = 1e-3) -> Lap:
    """``simulate_lap``, read from or written to the lap cache (``cache_dir('laps')``).

    The key hashes the track geometry, car, driver, period and ``MODEL_VERSION``; entries are
    written to a temporary file and renamed, so a damaged entry cannot be read back as a lap.
    """
    key_doc = {"version": MODEL_VERSION, "track": track.name,
               "geometry": hashlib.sha256(track.x_m.tobytes() + track.y_m.tobytes()).hexdigest(),
               "car": dataclasses.asdict(car), "driver": dataclasses.asdict(driver), "period_s": period_s}
    key = hashlib.sha256(json.dumps(key_doc, sort_keys=True).encode()).hexdigest()[:20]
    path = cache_dir("laps") / f"{track.name}-{key}.npz"
    if path.is_file():
        try:
            return _load(path, track.name)
        except (OSError, KeyError, ValueError):
            pass  # unreadable: recompute and overwrite
    lap = simulate_lap(track, car, driver, period_s)
    try:
        _save(lap, path)
    except OSError:
        pass  # a read-only cache only costs time
    return lap


_ARRAYS = ("s_m", "x_m", "y_m", "speed_mps", "lateral_offset_m", "steer_rad", "roll_rad", "pitch_rad")
_PROFILE = ("s_m", "speed_mps", "accel_mps2", "lateral_mps2", "time_s")


def _save(lap: Lap, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {name: getattr(lap, name) for name in _ARRAYS}
    data.update({"t_s": lap.motion.t_s, "f": lap.motion.specific_force_mps2,
                 "w": lap.motion.angular_velocity_radps, "lap_time_s": lap.lap_time_s,
                 "profile_iterations": lap.profile.iterations, "profile_lap_time_s": lap.profile.lap_time_s,
                 "profile_grip_share": lap.profile_grip_share})
    data.update({f"profile_{name}": getattr(lap.profile, name) for name in _PROFILE})
    tmp = path.with_suffix(f".tmp{os.getpid()}.npz")
    np.savez(tmp, **data)
    os.replace(tmp, path)


def _load(path: Path, track_name: str) -> Lap:
    with np.load(path) as d:
        profile = SpeedProfile(*(d[f"profile_{n}"] for n in _PROFILE),
                               float(d["profile_lap_time_s"]), int(d["profile_iterations"]))
        return Lap(track_name, MotionSignal(d["t_s"], d["f"], d["w"]), *(d[n] for n in _ARRAYS),
                   float(d["lap_time_s"]), profile, float(d["profile_grip_share"]))
