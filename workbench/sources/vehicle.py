"""Double-track race-car model in CasADi: planar chassis, Pacejka tyres, aero, sprung roll/pitch.

Frames and signs: chassis frame x forward, y left, z up, origin on the ground below the CoG;
roll positive with the left side up, pitch positive nose down (ISO 8855). Position is kept in
curvilinear coordinates of a reference line: s [m] along it, n [m] to its left, xi [rad]
chassis heading minus line heading.

What the model keeps (10 states, ``STATES``): s, n, xi; chassis velocities vx, vy and yaw rate
r; sprung-mass roll and pitch with their rates, each a rotation about a ground-level axis below
the CoG on a linear spring and damper. Four wheels at (+-l, +-track/2) with Pacejka Magic
Formula tyres under combined slip (``car.combined_slip_forces_n``), each with its own load:
static + downforce (front/rear areas, grows with vx^2) + longitudinal transfer through the
pitch spring/damper + lateral transfer through the roll spring/damper (split by
``roll_stiffness_front_share``). Drag at CoG height.

What it drops (seed 000's model had 32 states): wheel spin (the driver and a slip controller
set each wheel's slip ratio; spin modes are milliseconds), suspension geometry (roll centres,
anti-dive, camber and toe), heave, steering compliance, tyre relaxation and temperature,
unsprung masses (all mass is sprung), road grade and banking.

``chassis_dynamics`` is the single definition; ``head_motion`` gives the rider's specific force
and angular velocity from a state and its derivative.
"""

from __future__ import annotations

import casadi as ca

from workbench.sources.car import CarParameters, combined_slip_forces_n
from workbench.sources.motion import GRAVITY_MPS2

__all__ = ["STATES", "chassis_dynamics", "head_motion", "wheel_loads_n", "wheel_slip_angles"]

STATES = ("s_m", "n_m", "xi_rad", "vx_mps", "vy_mps", "r_radps",
          "roll_rad", "roll_rate_radps", "pitch_rad", "pitch_rate_radps")


def _roll_pitch(car: CarParameters):
    """(I_roll, c_roll, I_pitch, c_pitch) about the ground-level axes."""
    m, h = car.mass_kg, car.cog_height_m
    i_roll = car.roll_inertia_kgm2 + m * h * h
    i_pitch = car.pitch_inertia_kgm2 + m * h * h
    c_roll = 2 * car.roll_damping_ratio * ca.sqrt(car.roll_stiffness_nmprad * i_roll)
    c_pitch = 2 * car.pitch_damping_ratio * ca.sqrt(car.pitch_stiffness_nmprad * i_pitch)
    return i_roll, float(c_roll), i_pitch, float(c_pitch)


def wheel_loads_n(car: CarParameters, x):
    """Vertical loads (FL, FR, RL, RR) [N] of state ``x``; never negative."""
    _, c_roll, _, c_pitch = _roll_pitch(car)
    vx = x[3]
    front, rear = car.axle_loads_n(vx * vx)
    m_pitch = car.pitch_stiffness_nmprad * x[8] + c_pitch * x[9]   # > 0 loads the front
    m_roll = car.roll_stiffness_nmprad * x[6] + c_roll * x[7]      # > 0 loads the right side
    d_long = m_pitch / (2 * car.wheelbase_m)
    lam = car.roll_stiffness_front_share
    d_front = lam * m_roll / car.track_width_m
    d_rear = (1 - lam) * m_roll / car.track_width_m
    loads = (0.5 * front + d_long - d_front, 0.5 * front + d_long + d_front,
             0.5 * rear - d_long - d_rear, 0.5 * rear - d_long + d_rear)
    return tuple(ca.fmax(f, 0.0) for f in loads)


def _wheel_positions(car: CarParameters):
    """(x, y) [m] of FL, FR, RL, RR from the CoG."""
    lf, lr, half = car.cog_to_front_axle_m, car.cog_to_rear_axle_m, 0.5 * car.track_width_m
    return ((lf, half), (lf, -half), (-lr, half), (-lr, -half))


def wheel_slip_angles(car: CarParameters, x, steer_rad):
    """Slip angles (FL, FR, RL, RR) [rad]: wheel heading minus the direction of its velocity."""
    vx, vy, r = x[3], x[4], x[5]
    angles = []
    for k, (px, py) in enumerate(_wheel_positions(car)):
        delta = steer_rad if k < 2 else 0.0
        wx, wy = vx - r * py, vy + r * px                      # wheel-centre velocity, chassis frame
        cd, sd = ca.cos(delta), ca.sin(delta)
        ux, uy = wx * cd + wy * sd, -wx * sd + wy * cd          # in the wheel frame
        angles.append(-ca.atan2(uy, ca.fmax(ux, 0.1)))
    return angles


def chassis_dynamics(car: CarParameters, x, steer_rad, slip_ratios, path_curvature_1pm, drs_open=0.0):
    """State derivative (10,) of state ``x`` (``STATES``) under front steer angle [rad] and the
    four wheels' slip ratios (FL, FR, RL, RR)."""
    m, g, h = car.mass_kg, GRAVITY_MPS2, car.cog_height_m
    i_roll, c_roll, i_pitch, c_pitch = _roll_pitch(car)
    s, n, xi, vx, vy, r, roll, roll_rate, pitch, pitch_rate = (x[i] for i in range(10))
    loads = wheel_loads_n(car, x)
    fx_sum = fy_sum = mz_sum = 0
    for k, ((px, py), fz, alpha) in enumerate(zip(_wheel_positions(car), loads,
                                                  wheel_slip_angles(car, x, steer_rad))):
        axle = "front" if k < 2 else "rear"
        fxw, fyw = combined_slip_forces_n(ca, car, axle, slip_ratios[k], alpha, fz)
        delta = steer_rad if k < 2 else 0.0
        cd, sd = ca.cos(delta), ca.sin(delta)
        fx, fy = fxw * cd - fyw * sd, fxw * sd + fyw * cd
        fx_sum, fy_sum = fx_sum + fx, fy_sum + fy
        mz_sum = mz_sum + px * fy - py * fx
    drag = car.drag_coefficient_kgpm(drs_open) * vx * ca.fabs(vx)
    m_roll = car.roll_stiffness_nmprad * roll + c_roll * roll_rate
    m_pitch = car.pitch_stiffness_nmprad * pitch + c_pitch * pitch_rate
    s_dot = (vx * ca.cos(xi) - vy * ca.sin(xi)) / (1 - n * path_curvature_1pm)
    xdot = ca.vertcat(
        s_dot,
        vx * ca.sin(xi) + vy * ca.cos(xi),
        r - path_curvature_1pm * s_dot,
        (fx_sum - drag) / m + r * vy,
        fy_sum / m - r * vx,
        mz_sum / car.yaw_inertia_kgm2,
        roll_rate,
        (h * fy_sum + m * g * h * ca.sin(roll) - m_roll) / i_roll,
        pitch_rate,
        (-h * fx_sum + m * g * h * ca.sin(pitch) - m_pitch) / i_pitch,
    )
    return xdot


def _body_rates(x):
    """Angular velocity of the sprung mass in its own frame (ZYX Euler: yaw, pitch, roll)."""
    r, roll, roll_rate, pitch, pitch_rate = x[5], x[6], x[7], x[8], x[9]
    return ca.vertcat(
        roll_rate - r * ca.sin(pitch),
        pitch_rate * ca.cos(roll) + r * ca.cos(pitch) * ca.sin(roll),
        -pitch_rate * ca.sin(roll) + r * ca.cos(pitch) * ca.cos(roll),
    )


def head_motion(car: CarParameters, x, xdot):
    """(specific force f = a - g [m/s^2], angular velocity [rad/s]) at the driver's head, both
    in the sprung-mass frame, from state ``x`` (SX/MX, 10) and its derivative ``xdot``."""
    vx, vy, r, roll, pitch = x[3], x[4], x[5], x[6], x[8]
    omega = _body_rates(x)
    alpha = ca.jtimes(omega, x, xdot)
    a_pivot = ca.vertcat(xdot[3] - r * vy, xdot[4] + r * vx, GRAVITY_MPS2)   # a - g, yaw frame
    cr, sr, cp, sp = ca.cos(roll), ca.sin(roll), ca.cos(pitch), ca.sin(pitch)
    rot_x = ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, cr, -sr), ca.horzcat(0, sr, cr))
    rot_y = ca.vertcat(ca.horzcat(cp, 0, sp), ca.horzcat(0, 1, 0), ca.horzcat(-sp, 0, cp))
    hx, hy, hz = car.head_from_cog_m
    rho = ca.vertcat(hx, hy, car.cog_height_m + hz)
    f = (rot_y @ rot_x).T @ a_pivot + ca.cross(alpha, rho) + ca.cross(omega, ca.cross(omega, rho))
    return f, omega
