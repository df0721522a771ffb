"""Driver model: follows a reference line and a speed profile with steering and wheel slip.

Lateral: feed-forward L * kappa(s + preview) + alpha_front - alpha_rear (the steady-state slip
angles each axle needs for the preview point's lateral acceleration), PID feedback on the offset
n scaled by L / v^2 (offset dynamics at ``lateral_bandwidth_radps``, ``lateral_damping_ratio``,
independent of speed) and a yaw-rate counter-steer; saturated at the steering lock.

Longitudinal: the profile's acceleration at the preview point, proportional feedback on the
speed error (no integral: it would wind up against the power limit) and a drag feed-forward
give a force, capped by engine power and the brake limit and applied through a first-order
pedal lag. Traction goes to the rear wheels, braking to all four with ideal balance (each wheel
the same share of its peak force). A slip controller (traction control / ABS) keeps each wheel
inside the friction ellipse its slip angle leaves and turns its force into a slip ratio by the
inverse pure-slip Magic Formula.

The offset integrator and the applied pedal force are states appended to the vehicle's
(``DRIVER_STATES``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import casadi as ca

from workbench.config import check_positive
from workbench.errors import InputError
from workbench.sources.car import CarParameters, axle_grip_n, magic_formula
from workbench.sources.vehicle import wheel_loads_n, wheel_slip_angles

__all__ = ["DRIVER_STATES", "DriverParameters", "driver_commands"]

DRIVER_STATES = ("offset_integral_ms", "longitudinal_force_n")


@dataclass(frozen=True)
class DriverParameters:
    lateral_bandwidth_radps: float = 4.0
    lateral_damping_ratio: float = 1.0
    lateral_integral_share: float = 0.05    # integral gain / bandwidth^3 (0.3 weaves at the limit)
    speed_gain_1ps: float = 5.0
    yaw_rate_gain_s: float = 0.05           # counter-steer per yaw-rate error [rad / (rad/s)]
    pedal_time_constant_s: float = 0.04     # throttle / brake application lag
    preview_s: float = 0.08                 # covers the pedal lag
    profile_grip_share: float = 0.90        # of the friction ellipse the speed profile uses
    max_force_share: float = 0.97           # slip controller: of each wheel's peak force

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise InputError(f"{f.name}: expected a finite number >= 0, got {v!r}")
        for name in ("profile_grip_share", "max_force_share"):
            if not 0 < getattr(self, name) <= 1:
                raise InputError(f"{name}: must be in (0, 1], got {getattr(self, name)!r}")
        check_positive(self, "lateral_bandwidth_radps", "speed_gain_1ps", "pedal_time_constant_s")


def _inverse_magic_formula(share, b: float, c: float, e: float):
    """Theoretical slip s giving ``share`` (in [-1, 1]) of the Magic Formula's peak force.

    sin(C atan(phi)) = share gives phi; (1 - E) z + E atan(z) = phi is solved for z = B s by
    Newton from z = phi (from the left, so the concave equation converges monotonically).
    """
    phi = ca.tan(ca.asin(ca.fabs(share)) / c)
    z = phi
    for _ in range(6):
        z = z - ((1 - e) * z + e * ca.atan(z) - phi) / ((1 - e) + e / (1 + z * z))
    return ca.sign(share) * z / b


def driver_commands(car: CarParameters, drv: DriverParameters, x, curvature_preview_1pm,
                    speed_ref_mps, accel_ref_mps2, drs_open=0.0):
    """(steer [rad], slip ratios (FL, FR, RL, RR), derivatives of ``DRIVER_STATES``).

    ``x`` holds the vehicle states then the driver states; references are taken at the preview
    point s + v * preview_s.
    """
    n, xi, vx, vy = x[1], x[2], x[3], x[4]
    e_n = x[10]
    v = ca.fmax(vx, 5.0)
    n_dot = vx * ca.sin(xi) + vy * ca.cos(xi)
    w, z = drv.lateral_bandwidth_radps, drv.lateral_damping_ratio
    wb = car.wheelbase_m
    lateral = w * w * n + 2 * z * w * n_dot + drv.lateral_integral_share * w**3 * e_n
    # Feed-forward: kinematic steer plus the slip angles the axles need for kappa v^2.
    lateral_force = car.mass_kg * curvature_preview_1pm * vx * vx
    axle_loads = car.axle_loads_n(vx * vx)
    slip_angles = []
    for axle, load, share_of_force in (("front", axle_loads[0], car.cog_to_rear_axle_m / wb),
                                       ("rear", axle_loads[1], car.cog_to_front_axle_m / wb)):
        share = share_of_force * lateral_force / axle_grip_n(car, axle, "y", load)
        share = ca.fmin(ca.fmax(share, -drv.max_force_share), drv.max_force_share)
        slip_angles.append(ca.atan(_inverse_magic_formula(share, car.pacejka_b_y, car.pacejka_c_y,
                                                          car.pacejka_e_y)))
    yaw_rate_error = vx * curvature_preview_1pm - x[5]
    steer = (wb * curvature_preview_1pm + slip_angles[0] - slip_angles[1] - wb / (v * v) * lateral
             + drv.yaw_rate_gain_s * yaw_rate_error)
    steer = ca.fmin(ca.fmax(steer, -car.max_steer_rad), car.max_steer_rad)

    speed_error = speed_ref_mps - vx
    accel = accel_ref_mps2 + drv.speed_gain_1ps * speed_error
    demand = car.mass_kg * accel + car.drag_coefficient_kgpm(drs_open) * vx * vx
    demand = ca.fmax(ca.fmin(demand, car.drive_power_w / v), -car.max_brake_force_n)
    force = x[11]   # pedals: the applied force lags the demand by pedal_time_constant_s
    force_dot = (demand - force) / drv.pedal_time_constant_s

    loads = wheel_loads_n(car, x)
    axles = ("front", "front", "rear", "rear")
    peaks = [car.friction(axle, "x", fz) * fz + 1.0 for axle, fz in zip(axles, loads)]
    braking = force < 0
    all_peaks, rear_peaks = sum(peaks), peaks[2] + peaks[3]
    slips = []
    alphas = wheel_slip_angles(car, x, steer)
    for k, _fz in enumerate(loads):
        axle = "front" if k < 2 else "rear"
        # Traction control / ABS: longitudinal share within the ellipse left by the lateral slip.
        lateral_share = ca.fabs(magic_formula(ca, ca.tan(alphas[k]), car.pacejka_b_y, car.pacejka_c_y,
                                              car.pacejka_e_y, 1.0))
        cap = ca.fmax(ca.sqrt(ca.fmax(drv.max_force_share**2 - lateral_share**2, 0.0)), 0.05)
        peak = peaks[k]
        if axle == "front":
            wheel_force = ca.if_else(braking, force * peak / all_peaks, 0.0)
        else:
            wheel_force = force * peak / ca.if_else(braking, all_peaks, rear_peaks)
        share = ca.fmin(ca.fmax(wheel_force / peak, -cap), cap)
        sx = _inverse_magic_formula(share, car.pacejka_b_x, car.pacejka_c_x, car.pacejka_e_x)
        slips.append(sx / (1 - sx))   # s_x = kappa / (1 + kappa)
    return steer, slips, ca.vertcat(n, force_dot)
