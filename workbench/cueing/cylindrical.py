"""Cylindrical washout with tilt coordination and inertial compensation (seed 000 §II, Fig. 2).

Frames (seed 000 §II-A): F_0 fixed to the robot base (Z_0 up); the pilot's head frame F_P
(forward/left/up); the washout frame F_W, rotated about Z_0 by the head's azimuth alpha. The
head's position in cylindrical coordinates is xi = (R, alpha, z). eta = (roll, pitch, yaw) are
ZYX Euler angles of F_P relative to F_W (W_R_P = Rz(yaw) Ry(pitch) Rx(roll) maps P-vectors to W).

Per sample::

    P_a   = f + P_g,  P_g = (0, 0, -g)       vehicle acceleration without gravity (level vehicle frame)
    P_aS  = clip(k_a * P_a, +-limit)        scaled and limited
    W_aS  = W_R_P(eta_HP) P_aS              (translation_frame "untilted"; "cabin": W_R_P(eta_W))
    xi''  = C(xi) W_aS = (a_x, a_y / R, a_z)                      eq. 1
    xi_HP = double integral of HP_A(s) xi'',  HP_A = s^2/(s^2 + 2 zeta w_n s + w_n^2) * s/(s + w_b)
    P_aLP = LP(s) P_aS,  LP = 1 - HP_A                             (same zeta, w_n, w_b per axis)
    W_aIN = (-R alpha'^2, 2 R' alpha', 0),  P_aIN = P_R_W W_aIN      inertial compensation
    P_aT  = P_aLP - P_aIN
    eta_T = (asin(aTy / (g cos theta_T)), -asin(aTx / g), 0)          tilt coordination
    eta_HP = integral of HP_w(s) (T(eta) * k_w * omega)
    eta_W = eta_T + eta_HP,  eta_d = eta_W + (0, 0, alpha)

The seed prints the Coriolis term as 2 R theta'; it is 2 R' alpha'.

The seed expresses P_aS in F_W through the whole cabin orientation eta_W, tilt included
(``translation_frame = "cabin"``, reproduces its Fig. 3). The sustained input then leaves a
sustained component along the tilted axes: on its §II-C step (4 m/s^2 lateral, roll 0.42 rad) a
vertical 4 sin(0.42) = 1.6 m/s^2 that HP_A turns into a 1 m rise of the head, which takes the
wrist up to 0.46 m beyond a KR 500's reach for 4.7 s. The default ("untilted") rotates P_aS only
by the high-pass angles eta_HP: the tilt reproduces the sustained part through gravity, so the
translation need not follow it. The felt cues of the desired motion stay as close to P_a
(lateral 3.99..4.09 m/s^2, forward 0 on that step) and the head stays at its height.

The HP_A states are advanced
exactly for inputs linear between samples; the loop through C(xi), W_R_P(eta) and the
compensation is solved implicitly per sample by fixed-point passes; one period is a CasADi
function, compiled over the signal (``steps.StepLoop``). Tilt-angle rates and accelerations are central
differences (second order in the sample period).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from typing import Literal

import casadi
import numpy as np

from workbench.config import GRAVITY_RANGE_MPS2, MAX_SIZE_M, check_positive, check_range
from workbench.cueing.base import CueingAlgorithm, CueingResult, PlatformMotion
from workbench.cueing.classical import AngularVelocityShaping, Axes, RotationalChannel, check_scale_and_limit
from workbench.cueing.filters import FirstOrderHold, HighPass3, block_diag_companion
from workbench.errors import InputError
from workbench.rotations import euler_rates_sx, rotation_zyx, rotation_zyx_sx, world_omega_from_euler_rates
from workbench.sources.motion import GRAVITY_MPS2, MotionSignal
from workbench.steps import StepLoop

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
    """Parameters of the cylindrical washout (defaults: seed 000 §IV-B, lap tuning).

    start_radius_m, start_height_m: the head's neutral position in cylindrical coordinates
    [m]; None: the platform's neutral position (``build``).
    """

    gravity_mps2: float = GRAVITY_MPS2   # g of P_g = (0, 0, -g) and of the tilt coordination eta_T
    start_radius_m: float | None = None
    start_height_m: float | None = None
    acceleration: AccelerationShaping = field(default_factory=AccelerationShaping)
    angular_velocity: AngularVelocityShaping = field(default_factory=AngularVelocityShaping)
    translational: CylindricalChannels = field(default_factory=CylindricalChannels)
    rotational: RotationalChannel = field(default_factory=RotationalChannel)
    inertial_compensation: bool = True   # tilt input P_aT = P_aLP - P_aIN (false: P_aIN = 0)
    translation_frame: Literal["untilted", "cabin"] = "untilted"   # P_aS -> F_W: by eta_HP, or eta_W (seed)

    algorithm = "cylindrical"

    def __post_init__(self) -> None:
        check_range(self, "gravity_mps2", *GRAVITY_RANGE_MPS2)
        if self.start_radius_m is not None:
            check_positive(self, "start_radius_m")
            check_range(self, "start_radius_m", 0.0, MAX_SIZE_M)
        if self.start_height_m is not None:
            check_range(self, "start_height_m", -MAX_SIZE_M, MAX_SIZE_M)

    def resolved(self, neutral_position_m=(2.5, 0.0, 0.0)) -> CylindricalWashoutParams:
        """The parameters with the start position taken from ``neutral_position_m`` (3,) in F_0
        where not given (InputError if the neutral position is on the base's vertical axis)."""
        radius = self.start_radius_m
        if radius is None:
            radius = float(math.hypot(neutral_position_m[0], neutral_position_m[1]))
            if not radius > 1e-6:
                raise InputError("cueing: the cylindrical washout needs the rider off the base's vertical "
                                 "axis (the platform's neutral position has radius 0); give "
                                 "cueing.start_radius_m")
        height = float(neutral_position_m[2]) if self.start_height_m is None else self.start_height_m
        return dataclasses.replace(self, start_radius_m=radius, start_height_m=height)

    def build(self, platform=None, study=None) -> CylindricalWashout:
        """The washout about ``platform``'s neutral position (default R = 2.5 m, z = 0)."""
        if platform is None:
            return CylindricalWashout(self.resolved())
        return CylindricalWashout(self.resolved(platform.neutral_position_m))

    def slowest_decay_radps(self) -> float:
        """The slowest decay rate of the washout's filters [1/s] (how long transients last)."""
        dens = [f.denominator for f in (self.translational.x, self.translational.y, self.translational.z,
                                         self.rotational.x, self.rotational.y, self.rotational.z)]
        return min(float(np.min(-np.roots(d).real)) for d in dens)


_OUTPUTS = ("xi", "xi_dot", "xi_ddot", "eta_t", "eta_hp", "eta_hp_rate", "a_lp", "a_in_p", "a_t")


def _coefficients(p: CylindricalWashoutParams, dt: float) -> np.ndarray:
    """The step's coefficients c (``_cylindrical_step``): g, start radius and height, the HP_A
    denominators' (a0, a1, a2) per component (9), the rotational high-pass's 2 zeta w_n and w_n^2
    (3 each), the period, then the exact first-order-hold matrices Phi (12 x 12), Gamma (12 x 3)
    of HP_A / s^2 (and LP) and Phi (9 x 9), Gamma (9 x 3) of the rotational high-pass (column
    by column)."""
    hps = (p.translational.x, p.translational.y, p.translational.z)
    dens = [hp.denominator for hp in hps]
    hp_a = FirstOrderHold(*block_diag_companion(dens)[:2], dt)
    rps = (p.rotational.x, p.rotational.y, p.rotational.z)
    rot = FirstOrderHold(*block_diag_companion([r.denominator for r in rps])[:2], dt)
    head = [p.gravity_mps2, p.start_radius_m, p.start_height_m, *np.concatenate([d[:0:-1] for d in dens]),
            *[2 * r.zeta * r.omega_n_radps for r in rps], *[r.omega_n_radps**2 for r in rps], dt]
    return np.concatenate([head] + [m.ravel(order="F") for m in (hp_a.phi, hp_a.gamma, rot.phi, rot.gamma)])


@functools.lru_cache(maxsize=4)
def _cylindrical_step(inertial_compensation: bool, tilted_translation: bool) -> casadi.Function:
    """One period of the washout, (state_k, (a_S[k], a_S[k+1], omega1[k], omega1[k+1]), c) ->
    (state_k+1, outputs at k: the 9 triples of ``_OUTPUTS``), its coefficients c
    (``_coefficients``) inputs, so one build serves every parameter set; ``steps.StepLoop``
    iterates it over the signal.

    State (33): HP_A / s^2 per cylindrical component (12: companion states, then the held
    input xi''), LP per P axis (12, same layout, input a_S), rotational HP (9, input eta').
    The inputs at k depend on the states at k through C(xi), W_R_P(eta_W) and the compensation
    (three passes for eta_T); the inputs at k+1 on the states at k+1 (three fixed-point passes).
    """
    c = casadi.SX.sym("c", 19 + 144 + 36 + 81 + 27)
    g, start = c[0], casadi.vertcat(c[1], 0.0, c[2])
    coef = [c[3 + 3 * i:6 + 3 * i] for i in range(3)]   # (a0, a1, a2) per component
    two_zw, w2, dt = c[12:15], c[15:18], c[18]
    phi3 = casadi.reshape(c[19:163], 12, 12)
    gam3 = casadi.reshape(c[163:199], 12, 3)
    phi2 = casadi.reshape(c[199:280], 9, 9)
    gam2 = casadi.reshape(c[280:307], 9, 3)

    def companion(x):   # (z, z', z'') per component, from a 12-state
        return [x[3 * i:3 * i + 3] for i in range(3)]

    def lp_out(x):   # LP output a2 z'' + a1 z' + a0 z
        return casadi.vertcat(*[casadi.dot(k, z) for k, z in zip(coef, companion(x))])

    def hp_out(x, u):   # (xi_HP, xi'_HP, xi''_HP)
        zs = companion(x)
        return (casadi.vertcat(*[z[1] for z in zs]), casadi.vertcat(*[z[2] for z in zs]),
                u - casadi.vertcat(*[casadi.dot(k, z) for k, z in zip(coef, zs)]))

    def tilt(a_t):   # (roll, pitch, 0) orienting gravity so that F_P's x, y see -a_T (§II-B)
        pitch = -casadi.asin(casadi.fmin(casadi.fmax(a_t[0] / g, -1.0), 1.0))
        roll = casadi.asin(casadi.fmin(casadi.fmax(a_t[1] / (g * casadi.cos(pitch)), -1.0), 1.0))
        return casadi.vertcat(roll, pitch, 0.0)

    def inputs(x_cyl, x_lp, x_rot, a_s, w1):
        """Inputs (xi'', eta') and outputs at one sample from its states."""
        eta_hp = x_rot[1:6:2]
        xi_hp, xi_dot, _ = hp_out(x_cyl, x_cyl[9:])
        xi = start + xi_hp
        a_lp = lp_out(x_lp)
        w_in = casadi.vertcat(-xi[0] * xi_dot[1] ** 2, 2 * xi_dot[0] * xi_dot[1], 0.0)
        eta_t = casadi.DM.zeros(3)
        a_in = casadi.DM.zeros(3)
        for _ in range(3):   # eta_T depends on P_R_W(eta_W) through the compensation term
            if inertial_compensation:
                a_in = rotation_zyx_sx(*casadi.vertsplit(eta_t + eta_hp)).T @ w_in
            eta_t = tilt(a_lp - a_in)
        eta_w = eta_t + eta_hp
        w_as = rotation_zyx_sx(*casadi.vertsplit(eta_w if tilted_translation else eta_hp)) @ a_s
        u_cyl = casadi.vertcat(w_as[0], w_as[1] / xi[0], w_as[2])
        return u_cyl, euler_rates_sx(eta_w[0], eta_w[1], w1), eta_t, a_lp, a_in

    def held(x, u, n):   # the state with its held-input slots set to u
        return casadi.vertcat(x[:n], u)

    state, io = casadi.SX.sym("x", 33), casadi.SX.sym("u", 12)
    x_cyl, x_lp, x_rot = state[:12], state[12:24], state[24:]
    a_k, a_n, w_k, w_n = io[:3], io[3:6], io[6:9], io[9:]
    u_cyl, u_rot, eta_t, a_lp, a_in = inputs(x_cyl, x_lp, x_rot, a_k, w_k)
    x_cyl, x_rot = held(x_cyl, u_cyl, 9), held(x_rot, u_rot, 6)
    xi_hp, xi_d, xi_dd = hp_out(x_cyl, u_cyl)
    rate = u_rot - two_zw * x_rot[1:6:2] - w2 * x_rot[0:6:2]
    outputs = casadi.vertcat(start + xi_hp, xi_d, xi_dd, eta_t, x_rot[1:6:2], rate, a_lp, a_in, a_lp - a_in)
    # Advance: the inputs at k+1 depend on the states at k+1 (fixed point).
    x_lp_next = held(phi3 @ x_lp + gam3 @ ((a_n - a_k) / dt), a_n, 9)
    u_cyl_n, u_rot_n = u_cyl, u_rot
    for _ in range(3):
        xc = phi3 @ x_cyl + gam3 @ ((u_cyl_n - u_cyl) / dt)
        xr = phi2 @ x_rot + gam2 @ ((u_rot_n - u_rot) / dt)
        u_cyl_n, u_rot_n, *_ = inputs(xc, x_lp_next, xr, a_n, w_n)
    x_cyl_next = phi3 @ x_cyl + gam3 @ ((u_cyl_n - u_cyl) / dt)
    x_rot_next = phi2 @ x_rot + gam2 @ ((u_rot_n - u_rot) / dt)
    name = f"cylindrical_step_{int(inertial_compensation)}{int(tilted_translation)}"
    return casadi.Function(name, [state, io, c],
                           [casadi.vertcat(x_cyl_next, x_lp_next, x_rot_next), casadi.densify(outputs)])


@functools.lru_cache(maxsize=4)
def _loop(inertial_compensation: bool, tilted_translation: bool) -> StepLoop:
    return StepLoop(_cylindrical_step(inertial_compensation, tilted_translation))


class CylindricalWashout(CueingAlgorithm):
    """Seed 000's motion cueing. ``run`` gives the desired head motion relative to its start.

    The result's ``channels`` hold the head position in F_0, (R, alpha, z) and rates, the tilt
    angles eta_T, the high-pass (actual head) and low-pass accelerations in F_P, the inertial term
    and the acceleration sent to tilt coordination, for plots and tests.
    """

    code_path = "not run yet"
    """Which implementation ran the recursion (``steps.StepLoop.code_path``), for the report."""

    def __init__(self, params: CylindricalWashoutParams | None = None):
        self.params = (params or CylindricalWashoutParams()).resolved()

    def _filter_outputs(self, a_s: np.ndarray, w1: np.ndarray, dt: float) -> dict[str, np.ndarray]:
        """The filters' recursion over the shaped inputs a_S, omega1 (N, 3): each of ``_OUTPUTS``
        as (N, 3), by ``_cylindrical_step`` compiled over the signal (``steps.StepLoop``)."""
        # State at sample 0: every filter at rest holding its first input (the held-input slots
        # of the HP_A / s^2 and rotational states are set by the step itself).
        x0 = np.concatenate([np.zeros(12), np.zeros(9), a_s[0], np.zeros(9)])
        nxt = lambda arr: np.vstack([arr[1:], arr[-1:]])   # the last sample's successor is unused
        inputs = np.hstack([a_s, nxt(a_s), w1, nxt(w1)])
        loop = _loop(self.params.inertial_compensation, self.params.translation_frame == "cabin")
        self.code_path = loop.code_path
        _, outputs = loop.run(x0, inputs, _coefficients(self.params, dt))
        return {name: outputs[:, 3 * i:3 * i + 3] for i, name in enumerate(_OUTPUTS)}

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

        out = self._filter_outputs(a_s, w1, dt)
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
        # The cues of the desired head motion, head frame: what the rider should feel.
        desired = np.hstack([np.einsum("nji,nj->ni", r_0p, acc + [0.0, 0.0, g]),
                             np.einsum("nji,nj->ni", r_0p, world_omega_from_euler_rates(euler, euler_rate))])
        return CueingResult(motion, desired, channels, {"R_m": xi[:, 0], "alpha_rad": xi[:, 1]},
                            {"cueing": f"cylindrical washout step, {self.code_path}"})
