"""Cylindrical washout with tilt coordination and inertial compensation (seed 000 §II, Fig. 2).

Frames (seed 000 §II-A): F_0 fixed to the robot base (Z_0 up); the pilot's head frame F_P
(forward/left/up); the washout frame F_W, rotated about Z_0 by the head's azimuth alpha. The
head's position in cylindrical coordinates is xi = (R, alpha, z). eta = (roll, pitch, yaw) are
ZYX Euler angles of F_P relative to F_W (W_R_P = Rz(yaw) Ry(pitch) Rx(roll) maps P-vectors to W).

Per sample::

    P_a   = f + P_g,  P_g = (0, 0, -g)       vehicle acceleration without gravity (level vehicle frame)
    P_aS  = clip(k_a * P_a, +-limit)        scaled and limited
    W_aS  = W_R_P(eta_W) P_aS
    xi''  = C(xi) W_aS = (a_x, a_y / R, a_z)                      eq. 1
    xi_HP = double integral of HP_A(s) xi'',  HP_A = s^2/(s^2 + 2 zeta w_n s + w_n^2) * s/(s + w_b)
    P_aLP = LP(s) P_aS,  LP = 1 - HP_A                             (same zeta, w_n, w_b per axis)
    W_aIN = (-R alpha'^2, 2 R' alpha', 0),  P_aIN = P_R_W W_aIN      inertial compensation
    P_aT  = P_aLP - P_aIN
    eta_T = (asin(aTy / (g cos theta_T)), -asin(aTx / g), 0)          tilt coordination
    eta_HP = integral of HP_w(s) (T(eta) * k_w * omega)
    eta_W = eta_T + eta_HP,  eta_d = eta_W + (0, 0, alpha)

The seed prints the Coriolis term as 2 R theta'; it is 2 R' alpha'. The HP_A states are advanced
exactly for inputs linear between samples; the loop through C(xi), W_R_P(eta) and the
compensation is solved implicitly per sample by fixed-point passes. Tilt-angle rates and
accelerations are central differences (second order in the sample period).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from workbench.cueing.base import CueingAlgorithm, CueingResult, PlatformMotion
from workbench.cueing.classical import AngularVelocityShaping, Axes, RotationalChannel, check_scale_and_limit
from workbench.cueing.filters import FirstOrderHold, HighPass3, block_diag_companion
from workbench.errors import InputError
from workbench.rotations import euler_rates_from_body_rates, rotation_zyx
from workbench.sources.motion import GRAVITY_MPS2, MotionSignal

__all__ = ["CylindricalChannels", "CylindricalWashout", "CylindricalWashoutParams"]


@dataclass(frozen=True)
class AccelerationShaping:
    """Per-axis scale of the vehicle acceleration P_a, then a symmetric limit [m/s^2]."""

    scale: Axes = Axes(1.0, 1.0, 1.0)
    limit_mps2: Axes = Axes(math.inf, math.inf, math.inf)

    def __post_init__(self) -> None:
        check_scale_and_limit("acceleration", self.scale, self.limit_mps2, "limit_mps2")


@dataclass(frozen=True)
class CylindricalChannels:
    """HP_A per cylindrical component: x -> R (forward/radial), y -> alpha (lateral), z -> z."""

    x: HighPass3 = HighPass3(1.0, 0.6, 20.0)
    y: HighPass3 = HighPass3(1.0, 0.5, 1.2)
    z: HighPass3 = HighPass3(1.0, 0.6, 20.0)


@dataclass(frozen=True)
class CylindricalWashoutParams:
    """Parameters of the cylindrical washout (defaults: seed 000 §IV-B, lap tuning)."""

    gravity_mps2: float = GRAVITY_MPS2
    start_radius_m: float = 2.5
    start_height_m: float = 0.0
    acceleration: AccelerationShaping = field(default_factory=AccelerationShaping)
    angular_velocity: AngularVelocityShaping = field(default_factory=AngularVelocityShaping)
    translational: CylindricalChannels = field(default_factory=CylindricalChannels)
    rotational: RotationalChannel = field(default_factory=RotationalChannel)
    inertial_compensation: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start_radius_m) and self.start_radius_m > 0):
            raise InputError(f"start_radius_m must be > 0, got {self.start_radius_m!r}")


def _tilt(a_t: np.ndarray, g: float) -> np.ndarray:
    """(roll, pitch, 0) orienting gravity so that its x, y components in F_P equal -a_T (§II-B)."""
    ux = np.clip(a_t[0] / g, -1.0, 1.0)
    pitch = -math.asin(ux)
    uy = np.clip(a_t[1] / (g * math.cos(pitch)), -1.0, 1.0)
    return np.array([math.asin(uy), pitch, 0.0])


class CylindricalWashout(CueingAlgorithm):
    """Seed 000's motion cueing. ``run`` gives the desired head motion relative to its start.

    The result's ``channels`` hold the head position in F_0, (R, alpha, z) and rates, the tilt
    angles eta_T, the high-pass (actual head) and low-pass accelerations in F_P, the inertial term
    and the acceleration sent to tilt coordination, for plots and tests.
    """

    def __init__(self, params: CylindricalWashoutParams | None = None):
        self.params = params or CylindricalWashoutParams()

    def run(self, signal: MotionSignal) -> CueingResult:
        p = self.params
        dt = signal.period_s
        g = p.gravity_mps2
        n = signal.n_samples
        p_a = signal.specific_force_mps2 + np.array([0.0, 0.0, -g])
        lim = p.acceleration.limit_mps2.as_array()
        a_s = np.clip(p.acceleration.scale.as_array() * p_a, -lim, lim)
        lim_w = p.angular_velocity.limit_radps.as_array()
        w1 = np.clip(p.angular_velocity.scale.as_array() * signal.angular_velocity_radps, -lim_w, lim_w)

        hps = (p.translational.x, p.translational.y, p.translational.z)
        dens = [hp.denominator for hp in hps]
        a3, b3, _ = block_diag_companion(dens)
        cyl = FirstOrderHold(a3, b3, dt)          # HP_A / s^2 per component, input xi''
        lp = FirstOrderHold(a3, b3, dt)           # LP = 1 - HP_A per P axis, input a_S (same states)
        rps = (p.rotational.x, p.rotational.y, p.rotational.z)
        a2, b2, _ = block_diag_companion([r.denominator for r in rps])
        rot = FirstOrderHold(a2, b2, dt)
        two_zw = np.array([2 * r.zeta * r.omega_n_radps for r in rps])
        w2 = np.array([r.omega_n_radps**2 for r in rps])
        coef = np.array([d[:0:-1] for d in dens])  # (a0, a1, a2) per component

        def lp_out(x):  # LP output from its companion state: a2 z'' + a1 z' + a0 z
            z = x[:9].reshape(3, 3)
            return np.einsum("ij,ij->i", coef, z)

        def hp_out(x, u):  # (xi_HP, xi'_HP, xi''_HP) from the HP_A / s^2 state
            z = x[:9].reshape(3, 3)
            return z[:, 1], z[:, 2], u - np.einsum("ij,ij->i", coef, z)

        def compensation(xi0, xi_dot):
            radius, alpha_dot, radius_dot = xi0[0], xi_dot[1], xi_dot[0]
            return np.array([-radius * alpha_dot**2, 2 * radius_dot * alpha_dot, 0.0])

        start = np.array([p.start_radius_m, 0.0, p.start_height_m])
        out = {k: np.zeros((n, 3)) for k in ("xi", "xi_dot", "xi_ddot", "eta_t", "eta_hp", "eta_hp_rate", "a_lp",
                                             "a_in_p", "a_t")}
        # State at sample 0: every filter at rest holding its first input.
        x_cyl = np.zeros(12)
        x_lp = np.concatenate([np.zeros(9), a_s[0]])
        x_rot = np.zeros(9)

        def inputs(k, x_cyl_k, x_lp_k, x_rot_k):
            """Given the states at sample k, the implicit inputs and outputs at k."""
            dz = x_rot_k[1:6:2]
            eta_hp = dz
            xi_hp, xi_dot, _ = hp_out(x_cyl_k, x_cyl_k[9:])
            xi = start + xi_hp
            a_lp = lp_out(x_lp_k)
            eta_t = np.zeros(3)
            for _ in range(3):  # eta_T depends on P_R_W(eta_W) through the compensation term
                eta_w = eta_t + eta_hp
                r_wp = rotation_zyx(eta_w)
                a_in = r_wp.T @ compensation(xi, xi_dot) if p.inertial_compensation else np.zeros(3)
                eta_t = _tilt(a_lp - a_in, g)
            eta_w = eta_t + eta_hp
            w_as = rotation_zyx(eta_w) @ a_s[k]
            u_cyl = np.array([w_as[0], w_as[1] / xi[0], w_as[2]])
            u_rot = euler_rates_from_body_rates(eta_w, w1[k])
            return u_cyl, u_rot, eta_t, a_lp, a_in, xi, xi_dot

        u_cyl, u_rot, *_ = inputs(0, x_cyl, x_lp, x_rot)
        x_cyl[9:], x_rot[6:] = u_cyl, u_rot
        for k in range(n):
            u_cyl_k, u_rot_k, eta_t, a_lp, a_in, xi, xi_dot = inputs(k, x_cyl, x_lp, x_rot)
            x_cyl[9:], x_rot[6:] = u_cyl_k, u_rot_k
            xi_hp, xi_d, xi_dd = hp_out(x_cyl, u_cyl_k)
            rate = u_rot_k - two_zw * x_rot[1:6:2] - w2 * x_rot[0:6:2]
            out["xi"][k], out["xi_dot"][k], out["xi_ddot"][k] = start + xi_hp, xi_d, xi_dd
            out["eta_t"][k], out["eta_hp"][k], out["eta_hp_rate"][k] = eta_t, x_rot[1:6:2], rate
            out["a_lp"][k], out["a_in_p"][k], out["a_t"][k] = a_lp, a_in, a_lp - a_in
            if k + 1 == n:
                break
            # Advance all filters: the inputs at k+1 depend on the states at k+1 (fixed point).
            x_lp_next = lp.phi @ x_lp + lp.gamma @ ((a_s[k + 1] - a_s[k]) / dt)
            x_lp_next[9:] = a_s[k + 1]
            u_cyl_n, u_rot_n = u_cyl_k, u_rot_k
            for _ in range(3):
                xc = cyl.phi @ x_cyl + cyl.gamma @ ((u_cyl_n - u_cyl_k) / dt)
                xr = rot.phi @ x_rot + rot.gamma @ ((u_rot_n - u_rot_k) / dt)
                u_cyl_n, u_rot_n, *_ = inputs(k + 1, xc, x_lp_next, xr)
            x_cyl = cyl.phi @ x_cyl + cyl.gamma @ ((u_cyl_n - u_cyl_k) / dt)
            x_rot = rot.phi @ x_rot + rot.gamma @ ((u_rot_n - u_rot_k) / dt)
            x_lp = x_lp_next

        eta_t = out["eta_t"]
        eta_t_rate = np.gradient(eta_t, dt, axis=0)
        eta_t_acc = np.gradient(eta_t_rate, dt, axis=0)
        eta_hp_acc = np.gradient(out["eta_hp_rate"], dt, axis=0)
        xi, xd, xdd = out["xi"], out["xi_dot"], out["xi_ddot"]
        radius, alpha, zz = xi.T
        rd, ad, zd = xd.T
        rdd, add, zdd = xdd.T
        ca_, sa = np.cos(alpha), np.sin(alpha)
        pos = np.column_stack([radius * ca_, radius * sa, zz])
        vel = np.column_stack([rd * ca_ - radius * ad * sa, rd * sa + radius * ad * ca_, zd])
        radial = rdd - radius * ad**2
        tangential = radius * add + 2 * rd * ad
        acc = np.column_stack([radial * ca_ - tangential * sa, radial * sa + tangential * ca_, zdd])
        euler = eta_t + out["eta_hp"] + np.column_stack([np.zeros(n), np.zeros(n), alpha])
        euler_rate = eta_t_rate + out["eta_hp_rate"] + np.column_stack([np.zeros(n), np.zeros(n), ad])
        euler_acc = eta_t_acc + eta_hp_acc + np.column_stack([np.zeros(n), np.zeros(n), add])
        home = np.array([p.start_radius_m, 0.0, p.start_height_m])
        motion = PlatformMotion(signal.t_s, pos - home, vel, acc, euler, euler_rate, euler_acc)
        # High-pass acceleration of the head in F_P: the actual cylindrical acceleration.
        r_0p = rotation_zyx(euler)
        a_hp_p = np.einsum("nji,nj->ni", r_0p, acc)
        channels = {
            "head_position_m": pos, "cylindrical": xi, "cylindrical_rate": xd, "tilt_euler_rad": eta_t,
            "tilt_euler_rate_radps": eta_t_rate, "low_pass_acceleration_mps2": out["a_lp"],
            "high_pass_acceleration_mps2": a_hp_p, "inertial_mps2": out["a_in_p"],
            "tilt_acceleration_mps2": out["a_t"],
        }
        return CueingResult(motion, a_s, w1, channels)
