"""Plain per-sample Python loops: a parallel platform's chain (classical washout -> inverse
kinematics with exact derivatives -> limit peaks) and the cylindrical washout's filter recursion. The
benchmark's baselines; tests/test_benchmarks.py checks that they give the library's numbers to 1e-9.

It uses the library's exact filter matrices (FirstOrderHold) and nothing vectorised over time:
every sample is processed on its own, as a straightforward simulator would.
"""

from __future__ import annotations

import math

import numpy as np

from workbench.cueing.base import PlatformMotion
from workbench.cueing.classical import ClassicalWashoutParams
from workbench.cueing.cylindrical import CylindricalWashout
from workbench.cueing.filters import FirstOrderHold, block_diag_companion
from workbench.platforms.parallel import LegKinematics
from workbench.rotations import euler_rates_from_body_rates, rotation_zyx
from workbench.sources.motion import MotionSignal


def _soft(u, du, ddu, limit, knee=0.8):
    if math.isinf(limit) or abs(u) <= knee * limit:
        return u, du, ddu
    span = limit - knee * limit
    th = math.tanh((abs(u) - knee * limit) / span)
    s = math.copysign(1.0, u)
    d1 = 1 - th * th
    d2 = -2 * d1 * th / span * s
    return s * (knee * limit + span * th), d1 * du, d2 * du * du + d1 * ddu


def _asin(u, du, ddu):
    c = math.sqrt(1 - u * u)
    return math.asin(u), du / c, ddu / c + u * du * du / c**3


def _rates(roll, pitch, w):
    sa, ca, cb = math.sin(roll), math.cos(roll), math.cos(pitch)
    tb = math.sin(pitch) / cb
    return np.array([w[0] + sa * tb * w[1] + ca * tb * w[2], ca * w[1] - sa * w[2],
                     (sa * w[1] + ca * w[2]) / cb])


def run_chain(params: ClassicalWashoutParams, platform: LegKinematics, signal: MotionSignal):
    """Leg lengths, rates and accelerations (N, n) each, sample by sample (exact tilt mode only),
    and their peaks (|stroke from rest|, |rate|, |acceleration|, (n,) each). ``platform``: the
    kinematics (``ParallelPlatform.kinematics`` of a parallel platform's study)."""
    p, dt, g = params, signal.period_s, params.gravity_mps2
    n = signal.n_samples
    kf, kw = p.specific_force.scale.as_array(), p.angular_velocity.scale.as_array()
    # Filters: one FirstOrderHold per section, stepped by hand.
    lp = (p.tilt.x, p.tilt.y)
    hp2 = (p.rotational.x, p.rotational.y, p.rotational.z)
    hp3 = (p.translational.x, p.translational.y, p.translational.z)
    tilt_f = [FirstOrderHold(*block_diag_companion([f.denominator])[:2], dt) for f in lp]
    rot_f = FirstOrderHold(*block_diag_companion([f.denominator for f in hp2])[:2], dt)
    tr_f = [FirstOrderHold(*block_diag_companion([f.denominator])[:2], dt) for f in hp3]
    two_zw = np.array([2 * f.zeta * f.omega_n_radps for f in hp2])
    w2 = np.array([f.omega_n_radps**2 for f in hp2])
    lim = p.tilt.max_angle_rad
    sin_lim = math.sin(lim) if math.isfinite(lim) else math.inf
    g_rest = np.array([0.0, 0.0, g])

    f1 = np.empty((n, 3))
    w1 = np.empty((n, 3))
    for k in range(n):
        f1[k] = g_rest + kf * (signal.specific_force_mps2[k] - g_rest)
        w1[k] = kw * signal.angular_velocity_radps[k]

    # Tilt (per sample).
    tilt = np.zeros((n, 3, 3))  # sample, (value, rate, acc), (roll, pitch, yaw)
    xs = [np.array([0.0, 0.0, f1[0, j]]) for j in range(2)]
    for k in range(n):
        jets = []
        for j in range(2):
            z, dz = xs[j][0], xs[j][1]
            ww = lp[j].omega_n_radps
            ddz = f1[k, j] - 2 * lp[j].zeta * ww * dz - ww * ww * z
            jets.append((ww * ww * z / g, ww * ww * dz / g, ww * ww * ddz / g))
            if k + 1 < n:
                v = (f1[k + 1, j] - f1[k, j]) / dt
                xs[j] = tilt_f[j].phi @ xs[j] + tilt_f[j].gamma[:, 0] * v
                xs[j][2] = f1[k + 1, j]
        sx = _soft(*jets[0], sin_lim)
        pitch = tuple(-x for x in _asin(*sx))
        b, db, ddb = pitch
        c, dc, ddc = math.cos(b), -math.sin(b) * db, -math.cos(b) * db * db - math.sin(b) * ddb
        u, du, ddu = jets[1]
        wv = u / c
        dwv = (du - wv * dc) / c
        ddwv = (ddu - 2 * dwv * dc - wv * ddc) / c
        roll = _asin(*_soft(wv, dwv, ddwv, sin_lim))
        tilt[k, :, 0], tilt[k, :, 1] = roll, pitch

    # Rotational high-pass (per sample, implicit in T(phi)).
    phi_h = np.zeros((n, 3, 3))
    v_all = np.zeros((n, 3))
    x = np.zeros(9)
    x[6:] = _rates(tilt[0, 0, 0], tilt[0, 0, 1], w1[0])
    for k in range(n):
        dz, u = x[1:6:2].copy(), x[6:].copy()
        rate = u - two_zw * dz - w2 * x[0:6:2]
        phi_h[k, 0], phi_h[k, 1] = dz, rate
        if k + 1 == n:
            break
        guess = dz + dt * rate
        u_next = _rates(tilt[k + 1, 0, 0] + guess[0], tilt[k + 1, 0, 1] + guess[1], w1[k + 1])
        for _ in range(2):
            xn = rot_f.phi @ x + rot_f.gamma @ ((u_next - u) / dt)
            u_next = _rates(tilt[k + 1, 0, 0] + xn[1], tilt[k + 1, 0, 1] + xn[3], w1[k + 1])
        v_all[k] = (u_next - u) / dt
        x = rot_f.phi @ x + rot_f.gamma @ v_all[k]
        x[6:] = u_next
    for k in range(n):
        vm = v_all[0] if k == 0 else (v_all[k - 2] if k == n - 1 else 0.5 * (v_all[k - 1] + v_all[k]))
        phi_h[k, 2] = vm - w2 * phi_h[k, 0] - two_zw * phi_h[k, 1]

    # Translational high-pass and the platform, per sample.
    euler = tilt + phi_h
    legs, legs_v, legs_a = (np.empty((n, len(platform.actuator_names))) for _ in range(3))
    a2 = np.empty((n, 3))
    for k in range(n):
        a2[k] = rotation_zyx(euler[k, 0]) @ f1[k] - g_rest
    xt = [np.array([0.0, 0.0, 0.0, a2[0, j]]) for j in range(3)]
    t0 = np.zeros(1)
    for k in range(n):
        pos = np.array([[xt[j][1] for j in range(3)]])
        vel = np.array([[xt[j][2] for j in range(3)]])
        dens = [hp3[j].denominator for j in range(3)]
        acc = np.array([[a2[k, j] - (d[3] * xt[j][0] + d[2] * xt[j][1] + d[1] * xt[j][2])
                         for j, d in enumerate(dens)]])
        one = PlatformMotion(t0, pos, vel, acc, euler[k, 0][None], euler[k, 1][None], euler[k, 2][None])
        tr = platform.inverse_kinematics(one)
        legs[k], legs_v[k], legs_a[k] = tr.actuator_m[0], tr.actuator_mps[0], tr.actuator_mps2[0]
        if k + 1 < n:
            for j in range(3):
                v = (a2[k + 1, j] - a2[k, j]) / dt
                xt[j] = tr_f[j].phi @ xt[j] + tr_f[j].gamma[:, 0] * v
                xt[j][3] = a2[k + 1, j]
    rest = platform.rest_actuator_m
    peaks = (np.abs(legs - rest).max(axis=0), np.abs(legs_v).max(axis=0), np.abs(legs_a).max(axis=0))
    return legs, legs_v, legs_a, peaks


class PerSampleCylindricalWashout(CylindricalWashout):
    """The cylindrical washout with its filter recursion as a per-sample numpy loop (the
    library compiles one CasADi step over the signal); tests/test_benchmarks.py holds both equal."""

    code_path = "per-sample Python loop (benchmarks/baseline.py)"

    def _filter_outputs(self, a_s, w1, dt):
        p = self.params
        g = p.gravity_mps2
        n = len(a_s)
        hps = (p.translational.x, p.translational.y, p.translational.z)
        dens = [hp.denominator for hp in hps]
        a3, b3, _ = block_diag_companion(dens)
        cyl = FirstOrderHold(a3, b3, dt)
        rps = (p.rotational.x, p.rotational.y, p.rotational.z)
        a2, b2, _ = block_diag_companion([r.denominator for r in rps])
        rot = FirstOrderHold(a2, b2, dt)
        two_zw = np.array([2 * r.zeta * r.omega_n_radps for r in rps])
        w2 = np.array([r.omega_n_radps**2 for r in rps])
        coef = np.array([d[:0:-1] for d in dens])
        start = np.array([p.start_radius_m, 0.0, p.start_height_m])

        def lp_out(x):
            return np.einsum("ij,ij->i", coef, x[:9].reshape(3, 3))

        def hp_out(x, u):
            z = x[:9].reshape(3, 3)
            return z[:, 1], z[:, 2], u - np.einsum("ij,ij->i", coef, z)

        def tilt(a_t):
            pitch = -math.asin(min(max(a_t[0] / g, -1.0), 1.0))
            return np.array([math.asin(min(max(a_t[1] / (g * math.cos(pitch)), -1.0), 1.0)), pitch, 0.0])

        def inputs(k, x_cyl_k, x_lp_k, x_rot_k):
            eta_hp = x_rot_k[1:6:2]
            xi_hp, xi_dot, _ = hp_out(x_cyl_k, x_cyl_k[9:])
            xi = start + xi_hp
            a_lp = lp_out(x_lp_k)
            w_in = np.array([-xi[0] * xi_dot[1] ** 2, 2 * xi_dot[0] * xi_dot[1], 0.0])
            eta_t, a_in = np.zeros(3), np.zeros(3)
            for _ in range(3):
                if p.inertial_compensation:
                    a_in = rotation_zyx(eta_t + eta_hp).T @ w_in
                eta_t = tilt(a_lp - a_in)
            eta_w = eta_t + eta_hp
            w_as = rotation_zyx(eta_w if p.translation_frame == "cabin" else eta_hp) @ a_s[k]
            u_cyl = np.array([w_as[0], w_as[1] / xi[0], w_as[2]])
            return u_cyl, euler_rates_from_body_rates(eta_w, w1[k]), eta_t, a_lp, a_in

        out = {k: np.zeros((n, 3)) for k in ("xi", "xi_dot", "xi_ddot", "eta_t", "eta_hp", "eta_hp_rate",
                                             "a_lp", "a_in_p", "a_t")}
        x_cyl, x_lp, x_rot = np.zeros(12), np.concatenate([np.zeros(9), a_s[0]]), np.zeros(9)
        for k in range(n):
            u_cyl_k, u_rot_k, eta_t, a_lp, a_in = inputs(k, x_cyl, x_lp, x_rot)
            x_cyl[9:], x_rot[6:] = u_cyl_k, u_rot_k
            xi_hp, xi_d, xi_dd = hp_out(x_cyl, u_cyl_k)
            rate = u_rot_k - two_zw * x_rot[1:6:2] - w2 * x_rot[0:6:2]
            out["xi"][k], out["xi_dot"][k], out["xi_ddot"][k] = start + xi_hp, xi_d, xi_dd
            out["eta_t"][k], out["eta_hp"][k], out["eta_hp_rate"][k] = eta_t, x_rot[1:6:2], rate
            out["a_lp"][k], out["a_in_p"][k], out["a_t"][k] = a_lp, a_in, a_lp - a_in
            if k + 1 == n:
                break
            x_lp_next = cyl.phi @ x_lp + cyl.gamma @ ((a_s[k + 1] - a_s[k]) / dt)
            x_lp_next[9:] = a_s[k + 1]
            u_cyl_n, u_rot_n = u_cyl_k, u_rot_k
            for _ in range(3):
                xc = cyl.phi @ x_cyl + cyl.gamma @ ((u_cyl_n - u_cyl_k) / dt)
                xr = rot.phi @ x_rot + rot.gamma @ ((u_rot_n - u_rot_k) / dt)
                u_cyl_n, u_rot_n, *_ = inputs(k + 1, xc, x_lp_next, xr)
            x_cyl = cyl.phi @ x_cyl + cyl.gamma @ ((u_cyl_n - u_cyl_k) / dt)
            x_rot = rot.phi @ x_rot + rot.gamma @ ((u_rot_n - u_rot_k) / dt)
            x_lp = x_lp_next
        return out
