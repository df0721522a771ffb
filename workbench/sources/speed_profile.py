"""Time-optimal speed along a race line with toppra, under the car's grip, power and drag.

The path parameter is the arc length s [m], so toppra's x = s_dot^2 is the speed squared v^2
[m^2/s^2] and u = s_ddot the tangential acceleration [m/s^2]. At each gridpoint the car must
satisfy, with F_x = m u + k_drag(s) v^2 the tyres' longitudinal force and F_y = m kappa v^2 the
lateral force (shared by the axles as l_r / L front, l_f / L rear for zero yaw moment):

* a friction ellipse per axle, (F_x,axle / G_x,axle)^2 + (F_y,axle / G_y,axle)^2 <= margin^2,
  written as an inscribed polygon; traction on the rear axle only, braking with ideal balance
  (each axle the same share of its grip); G = sum of mu(F_z) F_z over the axle's wheels with F_z = static +
  downforce (grows with v^2) -+ the steady lateral load transfer (split as the roll stiffness),
  load-sensitive mu (``car.axle_grip_n``);
* the power limit F_x <= P / v (engine plus electric) and the brake limit -F_x <= F_brake;
* drag reduced by DRS where the line is straight (``drs_max_curvature_1pm``).

toppra takes constraints linear in (u, x) only. The grip and power limits are not (mu(F_z) F_z
is quadratic in v^2, P / v is not polynomial), so they are linearised about the previous
solution's v^2 at every gridpoint and toppra is run again until v^2 changes by less than
``tol``: at the fixed point each constraint holds exactly at the solution's own speed. That
iteration is what had to be added to toppra.

A flying lap: the path is unrolled from ``lead_m`` before the line to ``tail_m`` beyond it,
starting slowly and ending at rest, so neither end reaches into the lap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import toppra
import toppra.algorithm
import toppra.constraint

from workbench.errors import InputError
from workbench.sources.car import CarParameters, axle_grip_n
from workbench.sources.tracks import Track

__all__ = ["SpeedProfile", "speed_profile"]

toppra.setup_logging("WARNING")


@dataclass(frozen=True, eq=False)
class SpeedProfile:
    """Speed over one lap at the gridpoints s_m (0 .. length, both ends included).

    Attributes: s_m (N,), speed_mps (N,), tangential accel_mps2 (N,) (last repeats the one
    before), lateral_mps2 = kappa v^2 (N,), time_s (N,) from the line, lap_time_s, iterations.
    """

    s_m: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    lateral_mps2: np.ndarray
    time_s: np.ndarray
    lap_time_s: float
    iterations: int


class _LinearisedCarConstraint(toppra.constraint.LinearConstraint):
    """Rows a u + b x + c <= 0 per gridpoint, linearised about ``x_hat`` (v^2 at gridpoints)."""

    def __init__(self, car: CarParameters, curvature, drs_open, x_hat, margin: float, sides: int,
                 max_speed_mps: float):
        super().__init__()
        self.max_speed_mps = max_speed_mps
        self.car, self.kappa, self.x_hat = car, curvature, x_hat
        self.k_drag = car.drag_coefficient_kgpm(drs_open)   # (N,) [kg/m]
        self.margin, self.sides = margin, sides
        self.identical = True

    def _rows(self, x):
        """(u-coefficients (R,), x-parts (N, R)) of the rows at speed^2 x (N,)."""
        car, m = self.car, self.car.mass_kg
        kappa, k_drag = np.abs(self.kappa), self.k_drag
        front_load, rear_load = car.axle_loads_n(x)
        wb = car.wheelbase_m
        angles = (np.arange(self.sides) + 0.5) * (math.pi / self.sides)   # no duplicate rows
        inner = math.cos(0.5 * math.pi / self.sides) * self.margin
        a_rows, x_rows = [], []
        gx_front = axle_grip_n(car, "front", "x", front_load)
        gx_rear = axle_grip_n(car, "rear", "x", rear_load)
        roll_moment = m * kappa * x * car.cog_height_m
        lam = car.roll_stiffness_front_share
        for axle, load, lateral_share, transfer in (
                ("front", front_load, car.cog_to_rear_axle_m / wb, lam * roll_moment / car.track_width_m),
                ("rear", rear_load, car.cog_to_front_axle_m / wb,
                 (1 - lam) * roll_moment / car.track_width_m)):
            gx = axle_grip_n(car, axle, "x", load, transfer)
            gy = axle_grip_n(car, axle, "y", load, transfer)
            fy = m * kappa * x * lateral_share
            for phi in angles:
                c, s = math.cos(phi), math.sin(phi)
                if c > 1e-12:
                    if axle == "front":
                        continue  # no traction force on the front axle
                    scale = gx                     # share of F_x on this axle: 1
                else:
                    scale = gx_front + gx_rear     # ideal brake balance: share gx / sum
                # c share F_x / gx + s |F_y| / gy <= inner, times scale = gx / share > 0:
                a_rows.append(c * m)
                x_rows.append(c * k_drag * x + scale * (s * fy / gy - inner))
        # Brakes: -(m u + k_drag x) <= F_brake.
        a_rows.append(-m)
        x_rows.append(-k_drag * x - car.max_brake_force_n)
        # Power: m u + k_drag x - P / sqrt(x) <= 0.
        a_rows.append(m)
        x_rows.append(k_drag * x - car.drive_power_w / np.sqrt(np.maximum(x, 1.0)))
        return np.array(a_rows) / m, np.column_stack(x_rows) / m   # rows in m/s^2

    def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
        x0 = self.x_hat
        a_rows, h0 = self._rows(x0)
        dx = 1e-4 * np.maximum(x0, 1.0)
        slope = (self._rows(x0 + dx)[1] - self._rows(x0 - dx)[1]) / (2 * dx[:, None])
        n = gridpoints.size
        a = np.tile(a_rows, (n, 1))
        b = slope
        c = h0 - slope * x0[:, None]
        rows = a_rows.size
        xbound = np.tile([0.0, self.max_speed_mps**2], (n, 1))
        return a, b, c, np.eye(rows), np.zeros(rows), None, xbound


def _cornering_limit(constraint: _LinearisedCarConstraint) -> np.ndarray:
    """Largest v^2 at each gridpoint with every row satisfied at u = 0 (bisection): the
    steady-cornering speed, where the linearisation starts."""
    lo = np.zeros(constraint.kappa.size)
    hi = np.full(constraint.kappa.size, constraint.max_speed_mps**2)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        ok = np.all(constraint._rows(mid)[1] <= 0.0, axis=1)
        lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
    return lo


def speed_profile(track: Track, car: CarParameters, spacing_m: float = 5.0, margin: float = 1.0,
                  max_speed_mps: float = 120.0, lead_m: float = 2000.0, tail_m: float = 1500.0,
                  sides: int = 16, tol: float = 1e-4, max_iterations: int = 40) -> SpeedProfile:
    """Minimum-time flying lap of ``track`` for ``car`` (see the module docstring).

    ``margin`` scales every friction ellipse (1: the full grip; a driver model needs a little in
    hand); ``sides`` is the number of polygon edges per half ellipse.
    """
    if not 0 < margin <= 1:
        raise InputError(f"speed profile margin must be in (0, 1], got {margin!r}")
    length = track.length_m
    n_lap = max(int(round(length / spacing_m)), 16)
    ds = length / n_lap
    n_lead, n_tail = int(math.ceil(lead_m / ds)), int(math.ceil(tail_m / ds))
    s = (np.arange(-n_lead, n_lap + n_tail + 1)) * ds
    kappa = track.at(s, "curvature_1pm")
    drs = car.drs_open(kappa)
    path = toppra.SplineInterpolator(s - s[0], np.column_stack([track.at(s, "x_m"), track.at(s, "y_m")]))
    grid = s - s[0]

    x_hat = _cornering_limit(_LinearisedCarConstraint(car, kappa, drs, None, margin, sides, max_speed_mps))
    for iteration in range(1, max_iterations + 1):
        constraint = _LinearisedCarConstraint(car, kappa, drs, x_hat, margin, sides, max_speed_mps)
        algorithm = toppra.algorithm.TOPPRA([constraint], path, gridpoints=grid, solver_wrapper="seidel")
        sdd, sd, _ = algorithm.compute_parameterization(10.0, 0.0)
        if sd is None:
            raise InputError(f"track {track.name}: toppra found no feasible speed profile "
                             f"(iteration {iteration})")
        x_new = sd**2
        change = float(np.max(np.abs(x_new - x_hat)) / np.max(x_new))
        x_hat = 0.5 * (x_hat + x_new) if iteration > 10 else x_new
        if change < tol:
            break
    else:
        raise InputError(f"track {track.name}: speed profile did not converge in "
                         f"{max_iterations} iterations (last change {change:.2e})")

    lap = slice(n_lead, n_lead + n_lap + 1)
    v = np.sqrt(x_new[lap])
    accel = np.append(sdd, sdd[-1])[lap]
    s_lap = s[lap]
    time = np.concatenate([[0.0], np.cumsum(2 * ds / (v[1:] + v[:-1]))])
    return SpeedProfile(s_lap, v, accel, kappa[lap] * v**2, time, float(time[-1]), iteration)
