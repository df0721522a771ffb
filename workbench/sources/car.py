"""Race-car parameters and the force laws both the speed profile and the vehicle model use.

Frames: the chassis frame, x forward, y left, z up (ISO 8855), origin on the ground below the
centre of gravity. Roll is positive when the left side rises, pitch positive nose down.

The force laws (aerodynamics, load-sensitive friction, the Pacejka Magic Formula with combined
slip) are written once over an ``ops`` namespace (``numpy`` or ``casadi``) so the toppra speed
profile, the numpy checks and the CasADi vehicle model share one definition.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from workbench.config import check_positive
from workbench.errors import InputError
from workbench.sources.motion import GRAVITY_MPS2

__all__ = ["CARS", "CarParameters", "axle_grip_n", "magic_formula", "combined_slip_forces_n"]


@dataclass(frozen=True)
class CarParameters:
    """A rear-wheel-drive single-seater; defaults: the 2019-era F1 car of docs/reference.md §4
    (TUM FTM lap-time simulation) plus estimated inertias, suspension and head position.

    ``max_brake_force_n`` is not in the TUM set (which leaves braking to the tyres alone, ~8 g
    at 350 km/h): 30 kN (about 2.5 kNm per front disc with the rest at the rear) is an estimate.

    Tyre friction per wheel: mu = mu0 - mu_load_sensitivity_per_n * (F_z - mu_nominal_load_n).
    Pacejka: F = D sin(C atan(B s - E (B s - atan(B s)))), D = mu F_z (REFERENCE §4, unverified).
    """

    mass_kg: float = 733.0
    cog_to_front_axle_m: float = 1.968
    cog_to_rear_axle_m: float = 1.632
    cog_height_m: float = 0.335
    track_width_m: float = 1.6
    drag_area_m2: float = 1.56                  # c_w * A
    downforce_area_front_m2: float = 2.20       # c_z * A at the front axle
    downforce_area_rear_m2: float = 2.68
    air_density_kgpm3: float = 1.18
    engine_power_w: float = 575e3
    electric_power_w: float = 120e3
    max_brake_force_n: float = 30e3             # brake system, all wheels (estimate, see below)
    drs_drag_reduction: float = 0.17            # fraction of drag removed with DRS open
    drs_max_curvature_1pm: float = 1.0 / 2000.0  # DRS open where |kappa| is below (0: never)
    mu_x_front: float = 1.65
    mu_y_front: float = 1.85
    mu_x_rear: float = 1.95
    mu_y_rear: float = 2.15
    mu_nominal_load_n: float = 3000.0
    mu_load_sensitivity_per_n: float = 5e-5
    pacejka_b_x: float = 10.0
    pacejka_c_x: float = 1.65
    pacejka_e_x: float = 0.97
    pacejka_b_y: float = 10.0
    pacejka_c_y: float = 1.9
    pacejka_e_y: float = 0.97
    # Estimates (not published for this car): inertias about the CoG, suspension, head.
    roll_inertia_kgm2: float = 60.0
    pitch_inertia_kgm2: float = 800.0
    yaw_inertia_kgm2: float = 1000.0
    roll_stiffness_nmprad: float = 4.9e5        # ~0.28 deg/g roll gradient
    pitch_stiffness_nmprad: float = 8.2e5       # ~0.17 deg/g pitch gradient
    roll_damping_ratio: float = 0.6
    pitch_damping_ratio: float = 0.6
    roll_stiffness_front_share: float = 0.5
    max_steer_rad: float = 0.45
    head_from_cog_m: tuple[float, float, float] = (0.4, 0.0, 0.4)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            values = value if isinstance(value, tuple) else (value,)
            if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
                raise InputError(f"{f.name}: expected finite numbers, got {value!r}")
        positive = ("mass_kg", "cog_to_front_axle_m", "cog_to_rear_axle_m", "cog_height_m",
                    "track_width_m", "drag_area_m2", "air_density_kgpm3", "engine_power_w",
                    "max_brake_force_n", "mu_x_front", "mu_y_front", "mu_x_rear", "mu_y_rear",
                    "mu_nominal_load_n",
                    "pacejka_b_x", "pacejka_c_x", "pacejka_b_y", "pacejka_c_y",
                    "roll_inertia_kgm2", "pitch_inertia_kgm2", "yaw_inertia_kgm2",
                    "roll_stiffness_nmprad", "pitch_stiffness_nmprad", "max_steer_rad")
        check_positive(self, *positive)
        for name in ("downforce_area_front_m2", "downforce_area_rear_m2", "electric_power_w",
                     "mu_load_sensitivity_per_n", "drs_max_curvature_1pm",
                     "roll_damping_ratio", "pitch_damping_ratio"):
            if getattr(self, name) < 0:
                raise InputError(f"{name}: must be >= 0, got {getattr(self, name)!r}")
        for name in ("drs_drag_reduction", "roll_stiffness_front_share"):
            if not 0 <= getattr(self, name) <= 1:
                raise InputError(f"{name}: must be in [0, 1], got {getattr(self, name)!r}")
        for name in ("pacejka_c_x", "pacejka_c_y"):
            if not getattr(self, name) < 2:
                raise InputError(f"{name}: must be < 2 for a force that peaks, got {getattr(self, name)!r}")
        for name in ("pacejka_e_x", "pacejka_e_y"):
            if not getattr(self, name) < 1:
                raise InputError(f"{name}: must be < 1, got {getattr(self, name)!r}")
        if self.roll_stiffness_nmprad <= self.mass_kg * GRAVITY_MPS2 * self.cog_height_m:
            raise InputError("roll_stiffness_nmprad: must exceed m g h or the car rolls over")
        # Load-sensitive friction must keep the grip force rising with load up to 4x the weight.
        fz_max = 4 * self.mass_kg * GRAVITY_MPS2 / 2
        mu_min = min(self.mu_x_front, self.mu_y_front, self.mu_x_rear, self.mu_y_rear)
        if mu_min - self.mu_load_sensitivity_per_n * (2 * fz_max - self.mu_nominal_load_n) <= 0:
            raise InputError("mu_load_sensitivity_per_n: friction force would fall with load "
                             "below 4x the car's weight per axle")

    @property
    def wheelbase_m(self) -> float:
        return self.cog_to_front_axle_m + self.cog_to_rear_axle_m

    @property
    def drive_power_w(self) -> float:
        return self.engine_power_w + self.electric_power_w

    def drag_coefficient_kgpm(self, drs_open=0.0):
        """F_drag = k v^2 [N]; ``drs_open`` in [0, 1]."""
        return 0.5 * self.air_density_kgpm3 * self.drag_area_m2 * (1.0 - self.drs_drag_reduction * drs_open)

    def drs_open(self, curvature_1pm) -> np.ndarray:
        """1.0 where the line is straight enough for DRS (|kappa| < drs_max_curvature_1pm), else 0.0."""
        return (np.abs(curvature_1pm) < self.drs_max_curvature_1pm).astype(float)

    def axle_loads_n(self, speed_sq_m2ps2):
        """Static plus aerodynamic load on (front, rear) axle [N] at speed^2 [m^2/s^2]."""
        g, m, wb = GRAVITY_MPS2, self.mass_kg, self.wheelbase_m
        q = 0.5 * self.air_density_kgpm3 * speed_sq_m2ps2
        front = m * g * self.cog_to_rear_axle_m / wb + q * self.downforce_area_front_m2
        rear = m * g * self.cog_to_front_axle_m / wb + q * self.downforce_area_rear_m2
        return front, rear

    def friction(self, axle: str, direction: str, wheel_load_n):
        """Friction coefficient of one wheel of ``axle`` ('front'/'rear') in ``direction`` ('x'/'y')."""
        mu0 = getattr(self, f"mu_{direction}_{axle}")
        return mu0 - self.mu_load_sensitivity_per_n * (wheel_load_n - self.mu_nominal_load_n)


CARS = {"f1_2019": CarParameters()}
"""Named cars a study or ``workbench lap --car`` may use."""


def axle_grip_n(car: CarParameters, axle: str, direction: str, axle_load_n, transfer_n=0.0):
    """Peak force [N] of an axle's two wheels carrying axle_load_n / 2 -+ ``transfer_n``.

    With mu linear in load the transfer costs 2 k transfer^2 (k: ``mu_load_sensitivity_per_n``).
    """
    fz = 0.5 * axle_load_n
    return 2.0 * car.friction(axle, direction, fz) * fz - 2.0 * car.mu_load_sensitivity_per_n * transfer_n**2


def magic_formula(ops, slip, b, c, e, peak_n):
    """Pacejka Magic Formula F(slip) [N]; ``ops`` is numpy or casadi."""
    bs = b * slip
    return peak_n * ops.sin(c * ops.arctan(bs - e * (bs - ops.arctan(bs))))


def combined_slip_forces_n(ops, car: CarParameters, axle: str, slip_ratio, slip_angle_rad, wheel_load_n):
    """(F_x, F_y) [N] of one wheel in its own frame, combined slip by Pacejka's similarity method.

    Theoretical slips s_x = kappa / (1 + kappa), s_y = tan(alpha) / (1 + kappa); each direction's
    Magic Formula is evaluated at the combined slip |s| and shared in proportion s_x/|s|, s_y/|s|,
    so pure slip gives the pure curves and the resultant never exceeds the friction ellipse.
    Positive slip angle (wheel heading left of its velocity) gives positive (leftward) F_y.
    """
    sx = slip_ratio / (1.0 + slip_ratio)
    sy = ops.tan(slip_angle_rad) / (1.0 + slip_ratio)
    s = ops.sqrt(sx * sx + sy * sy + 1e-12)
    dx = car.friction(axle, "x", wheel_load_n) * wheel_load_n
    dy = car.friction(axle, "y", wheel_load_n) * wheel_load_n
    fx = magic_formula(ops, s, car.pacejka_b_x, car.pacejka_c_x, car.pacejka_e_x, dx) * sx / s
    fy = magic_formula(ops, s, car.pacejka_b_y, car.pacejka_c_y, car.pacejka_e_y, dy) * sy / s
    return fx, fy
