"""The classical washout's recursion, one sample, written once in CasADi (``washout_model``).

It is the washout's only definition: ``ClassicalWashout.run`` iterates it over the signal
(compiled, ``steps.StepLoop``), the compiled chain fuses it with a platform's kinematics and the
refinement's ``ChainModel`` differentiates it with respect to the parameters.

step(x_k, u_k, c) -> (x_k+1, y_k):
- u_k (14,): vehicle specific force f_k, f_k+1 [m/s^2], angular velocity w_k, w_k+1 [rad/s]
  (vehicle frame; the last sample is its own successor), then flags (first, last sample);
- c: ``coefficients(parameters)``, the parameter vector (``PARAMETERS``) followed by the
  filters' exact first-order-hold matrices (``filters.first_order_hold_sx``, a Taylor matrix
  exponential equal to scipy's to round-off), so one build serves every parameter set;
- x (40,): tilt low-pass (2 x 3: z, z', held input), rotational high-pass (3 x 3), the previous
  period's Euler-rate slope u' (3), translational high-pass (3 x 4), rate-limited tilt (2), then
  the tilt target's jets at this sample (roll, pitch: value, rate, acceleration) and the
  arcsines' arguments (2), which the previous step computed (each is evaluated once per sample;
  so is a2, the translational filter's held input);
- y (``OUTPUTS``, 38,): the desired motion (position, velocity, acceleration of the centroid,
  ZYX Euler angles, their rates and accelerations, base frame), the tilt as Euler angles (roll,
  pitch, yaw = 0) and their rates, the high-passed angles, the base-frame acceleration a2, the
  shaped cues f1, w1 and the arguments of the tilt's arcsines (|.| >= 1: no tilt reproduces that
  cue).

The equations are those of ``cueing.classical``'s docstring; the filters advance exactly for
inputs linear between samples, the loop through T(phi) is solved at each sample by fixed point
(an Euler guess and two passes: the map contracts by ~|omega| dt^2, round-off is reached), the
tilt-rate tracker x' = r tanh(K (target - x) / r) by one RK4 step with the target linear
between samples.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from workbench.cueing.filters import companion_sx, first_order_hold_sx
from workbench.ops import CasadiOps
from workbench.rotations import euler_rates_sx, rotation_zyx_sx
from workbench.steps import StepLoop, held_pairs

__all__ = ["N_INPUTS", "OUTPUTS", "PARAMETERS", "WashoutModel", "parameter_vector", "step_inputs",
           "tilt_jets", "washout_functions", "washout_model"]

PARAMETERS = (
    [f"specific_force.scale.{a}" for a in "xyz"] + [f"angular_velocity.scale.{a}" for a in "xyz"]
    + [f"specific_force.limit_mps2.{a}" for a in "xyz"] + [f"angular_velocity.limit_radps.{a}" for a in "xyz"]
    + [f"translational.{a}.{f}" for a in "xyz" for f in ("zeta", "omega_n_radps", "omega_b_radps")]
    + [f"tilt.{a}.{f}" for a in "xy" for f in ("zeta", "omega_n_radps")]
    + [f"rotational.{a}.{f}" for a in "xyz" for f in ("zeta", "omega_n_radps")]
    + ["tilt.max_angle_rad", "tilt.max_rate_radps", "tilt.rate_limit_bandwidth_radps", "gravity_mps2",
       "period_s"]
)
"""The parameter vector's entries: paths in ``ClassicalWashoutParams`` (as under [cueing]), then
the sample period [s]."""

OUTPUTS = {"position_m": slice(0, 3), "velocity_mps": slice(3, 6), "acceleration_mps2": slice(6, 9),
           "euler_rad": slice(9, 12), "euler_rate_radps": slice(12, 15), "euler_acc_radps2": slice(15, 18),
           "tilt_euler_rad": slice(18, 21), "tilt_euler_rate_radps": slice(21, 24),
           "high_pass_euler_rad": slice(24, 27), "base_frame_acceleration_mps2": slice(27, 30),
           "shaped_cues": slice(30, 36), "tilt_asin_arguments": slice(36, 38)}
N_INPUTS = 16
N_STATES = 40


def parameter_vector(params, period_s: float) -> np.ndarray:
    """``PARAMETERS`` of ``params`` (a ``ClassicalWashoutParams``) at ``period_s``."""
    def value(path):
        obj = params
        for part in path.split("."):
            obj = getattr(obj, part)
        return float(obj)

    return np.array([value(path) for path in PARAMETERS[:-1]] + [float(period_s)])


def step_inputs(f: np.ndarray, w: np.ndarray, i0: int = 0, i1: int | None = None) -> np.ndarray:
    """(i1 - i0, 16) step inputs of samples i0 .. i1 - 1 (default all) of a run of specific force
    f and angular velocity w (N, 3) each: row k holds sample k's (f, w, first-sample flag,
    last-sample flag) and then sample k + 1's (the run's last sample's repeated), as overlapping
    views of one table (``held_pairs``): a run in blocks steps through the same rows."""
    n = len(f)
    i1 = n if i1 is None else i1
    end = min(i1 + 1, n)   # the samples, and the next where the run goes on
    m = end - i0
    table = np.empty((m + 1, N_INPUTS // 2))
    table[:m, 0:3], table[:m, 3:6], table[:m, 6:] = f[i0:end], w[i0:end], 0.0
    if i0 == 0:
        table[0, 6] = 1.0
    if end == n:
        table[m - 1, 7] = 1.0
    return held_pairs(table)[:i1 - i0]


# -- the tilt coordination's jets: (value, first derivative, second derivative) of expressions --

_SOFT_KNEE = 0.8


def jet_soft_limit(j, limit: float, ops=CasadiOps):
    """C2 soft saturation: identity up to knee*limit, then tanh approach to +-limit."""
    u, du, ddu = j
    if _unlimited(limit):
        return j
    knee = _SOFT_KNEE * limit
    span = limit - knee
    a = ops.abs(u)
    over = a > knee
    th = ops.tanh(ops.where(over, a - knee, 0.0) / span)
    sech2 = 1.0 - th * th
    s = ops.sign(u)
    y = ops.where(over, s * (knee + span * th), u)
    d1 = ops.where(over, sech2, 1.0)
    d2 = ops.where(over, -2.0 * sech2 * th / span * s, 0.0)
    return y, d1 * du, d2 * du * du + d1 * ddu


def jet_asin(j, ops=CasadiOps):
    u, du, ddu = j
    c = ops.sqrt(1.0 - u * u)
    return ops.asin(u), du / c, ddu / c + u * du * du / c**3


def jet_div_by_cos(num, ang, ops=CasadiOps):
    """num / cos(ang) for jets."""
    n, dn, ddn = num
    b, db, ddb = ang
    c = ops.cos(b)
    dc = -ops.sin(b) * db
    ddc = -ops.cos(b) * db * db - ops.sin(b) * ddb
    w = n / c
    dw = (dn - w * dc) / c
    ddw = (ddn - 2 * dw * dc - w * ddc) / c
    return w, dw, ddw


def _unlimited(limit) -> bool:
    return isinstance(limit, (int, float)) and math.isinf(limit)


def tilt_jets(ux, uy, mode: str, max_angle_rad, ops=CasadiOps, check=None):
    """(roll, pitch) jets of the tilt coordination (``mode`` "exact" or "small_angle", the
    smooth angle limit ``max_angle_rad``, inf for none) from the jets of f_Lx / g and f_Ly / g;
    ``check(argument, "pitch" | "roll")`` sees the arcsines' arguments."""
    lim = max_angle_rad
    if mode == "small_angle":
        pitch = tuple(-v for v in jet_soft_limit(ux, lim, ops))
        roll = jet_soft_limit(uy, lim, ops)
        return roll, pitch
    sin_lim = lim if _unlimited(lim) else ops.sin(lim)
    sx = jet_soft_limit(ux, sin_lim, ops)
    if check:
        check(sx[0], "pitch")
    pitch = tuple(-v for v in jet_asin(sx, ops))
    sy = jet_soft_limit(jet_div_by_cos(uy, pitch, ops), sin_lim, ops)
    if check:
        check(sy[0], "roll")
    return jet_asin(sy, ops), pitch


@dataclass(frozen=True)
class _Parameters:
    """``PARAMETERS`` as CasADi expressions, grouped."""

    kf: ca.SX
    kw: ca.SX
    f_limit: ca.SX
    w_limit: ca.SX
    trans: list   # [(zeta, omega_n, omega_b)] x, y, z
    tilt: list    # [(zeta, omega_n)] x, y
    rot: list     # [(zeta, omega_n)] x, y, z
    max_angle: ca.SX
    max_rate: ca.SX
    bandwidth: ca.SX
    gravity: ca.SX
    dt: ca.SX

    @classmethod
    def of(cls, p) -> _Parameters:
        trio = lambda i: [tuple(p[i + 3 * j + k] for k in range(3)) for j in range(3)]
        pair = lambda i, n: [(p[i + 2 * j], p[i + 2 * j + 1]) for j in range(n)]
        return cls(p[0:3], p[3:6], p[6:9], p[9:12], trio(12), pair(21, 2), pair(25, 3),
                   *(p[31 + i] for i in range(5)))

    @staticmethod
    def translational_denominators(trans) -> list:
        """HP3 / s^2's denominator (s^2 + 2 zeta w s + w^2)(s + w_b) per axis, highest power first."""
        return [[1.0, 2 * z * w + wb, w * w + 2 * z * w * wb, w * w * wb] for z, w, wb in trans]


def _filter_matrices(p: _Parameters) -> list:
    """(Phi, Gamma) of every filter: tilt x, y; rotational x, y, z; translational x, y, z."""
    second = lambda z, w: companion_sx([1.0, 2 * z * w, w * w])
    return ([first_order_hold_sx(*second(z, w), p.dt) for z, w in p.tilt]
            + [first_order_hold_sx(*second(z, w), p.dt) for z, w in p.rot]
            + [first_order_hold_sx(*companion_sx(d), p.dt) for d in p.translational_denominators(p.trans)])


def _flatten(matrices) -> ca.SX:
    return ca.vertcat(*[ca.vertcat(ca.vec(phi), gam) for phi, gam in matrices])


def _unflatten(c: ca.SX) -> list:
    out, i = [], 0
    for n in (3, 3, 3, 3, 3, 4, 4, 4):
        phi = ca.reshape(c[i:i + n * n], n, n)
        out.append((phi, c[i + n * n:i + n * n + n]))
        i += n * n + n
    return out


@dataclass(frozen=True, eq=False)
class WashoutModel:
    """The washout's recursion for one structure (tilt mode; angle and rate limits on or off):
    ``coefficients(parameters) -> c``, ``initial(f_0, w_0, c) -> x_0``, ``step(x, u, c) ->
    (x_next, y)`` (CasADi functions) and ``loop``, the step compiled over a run."""

    coefficients: ca.Function
    initial: ca.Function
    step: ca.Function
    loop: StepLoop

    def run(self, f: np.ndarray, w: np.ndarray, parameters: np.ndarray) -> np.ndarray:
        """(N, 38) outputs for vehicle cues f, w (N, 3) and a ``parameter_vector``."""
        return next(self.blocks(f, w, parameters, len(f)))

    def blocks(self, f: np.ndarray, w: np.ndarray, parameters: np.ndarray, size: int):
        """The outputs of ``run`` block by block, (size, 38) each (the last block shorter): the
        state carried from block to block, the same arithmetic, the same numbers."""
        c = np.asarray(self.coefficients(parameters)).ravel()
        x = np.asarray(self.initial(f[0], w[0], c)).ravel()
        for i0 in range(0, len(f), size):
            x, y = self.loop.run(x, step_inputs(f, w, i0, min(i0 + size, len(f))), c)
            yield y


@functools.lru_cache(maxsize=16)
def washout_model(mode: str, angle_limited: bool, rate_limited: bool) -> WashoutModel:
    """The washout's model for tilt ``mode`` ("exact" or "small_angle"), with or without the
    smooth tilt-angle limit and the tilt-rate limit (their values are parameters)."""
    coefficients, initial, step = washout_functions(mode, angle_limited, rate_limited)
    return WashoutModel(coefficients, initial, step, StepLoop(step))


def washout_functions(mode: str, angle_limited: bool, rate_limited: bool):
    """(coefficients, initial, step) CasADi functions of ``washout_model``."""
    psym = ca.SX.sym("parameters", len(PARAMETERS))
    coefficients = ca.Function("washout_coefficients", [psym], [ca.vertcat(psym, _flatten(_filter_matrices(
        _Parameters.of(psym))))])
    n_c = coefficients.numel_out(0)
    c = ca.SX.sym("c", n_c)
    p = _Parameters.of(c[:len(PARAMETERS)])
    tilt_foh, rot_foh, trans_foh = (lambda m: (m[0:2], m[2:5], m[5:8]))(_unflatten(c[len(PARAMETERS):]))
    dt, g = p.dt, p.gravity
    g_rest = ca.vertcat(0.0, 0.0, g)
    max_angle = p.max_angle if angle_limited else math.inf

    def shaped(f, w):
        fs = g_rest + ca.fmin(ca.fmax(p.kf * (f - g_rest), -p.f_limit), p.f_limit)
        return fs, ca.fmin(ca.fmax(p.kw * w, -p.w_limit), p.w_limit)

    def tilt_target(states, fs):
        """(roll, pitch) jets of the tilt coordination from the low-pass states, and the
        arcsines' arguments."""
        jets = []
        for j, (z_, w_) in enumerate(p.tilt):
            z, dz = states[j][0], states[j][1]
            w2 = w_ * w_
            jets.append((w2 * z / g, w2 * dz / g, w2 * (fs[j] - 2 * z_ * w_ * dz - w2 * z) / g))
        args = []
        roll, pitch = tilt_jets(*jets, mode, max_angle, CasadiOps, check=lambda u, _: args.append(u))
        return roll, pitch, (ca.vertcat(*args) if args else ca.DM.zeros(2))

    def base_frame_acceleration(euler, fs):
        return ca.mtimes(rotation_zyx_sx(euler[0], euler[1], euler[2]), fs) - g_rest

    def carried(target):
        """The target's jets and arguments as the state holds them."""
        return ca.vertcat(*target[0], *target[1], target[2])

    def foh_next(foh, x, u_next, u_now):
        phi, gam = foh
        nxt = ca.mtimes(phi, x) + gam * ((u_next - u_now) / dt)
        return ca.vertcat(nxt[:-1], u_next)

    def tracked(target, xi):
        """The tracker's jet at xi for a target jet."""
        y, dy, _ = target
        th = ca.tanh(p.bandwidth / p.max_rate * (y - xi))
        dx = p.max_rate * th
        return xi, dx, p.bandwidth * (1.0 - th * th) * (dy - dx)

    def rk4(xi, t0, t1):
        f = lambda xx, tt: p.max_rate * ca.tanh(p.bandwidth / p.max_rate * (tt - xx))
        tm = 0.5 * (t0 + t1)
        k1 = f(xi, t0)
        k2 = f(xi + 0.5 * dt * k1, tm)
        k3 = f(xi + 0.5 * dt * k2, tm)
        k4 = f(xi + dt * k3, t1)
        return xi + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

    x = ca.SX.sym("x", N_STATES)
    xt = [x[0:3], x[3:6]]
    xr = [x[6:9], x[9:12], x[12:15]]
    vprev = x[15:18]
    xa = [x[18:22], x[22:26], x[26:30]]
    xi = x[30:32]
    target0 = ((x[32], x[33], x[34]), (x[35], x[36], x[37]), x[38:40])
    a2_0 = ca.vertcat(*[xa[j][3] for j in range(3)])
    u = ca.SX.sym("u", N_INPUTS)
    f0, w0, first, last, f1n, w1n = u[0:3], u[3:6], u[6], u[7], u[8:11], u[11:14]

    fs0, ws0 = shaped(f0, w0)
    fs1, ws1 = shaped(f1n, w1n)
    xt_next = [foh_next(tilt_foh[j], xt[j], fs1[j], fs0[j]) for j in range(2)]
    target1 = tilt_target(xt_next, fs1)
    if rate_limited:
        roll0, pitch0 = tracked(target0[0], xi[0]), tracked(target0[1], xi[1])
        xi_next = ca.vertcat(*[rk4(xi[j], target0[j][0][0], target1[j][0][0]) for j in range(2)])
    else:
        roll0, pitch0 = target0[0], target0[1]
        xi_next = ca.vertcat(target1[0][0], target1[1][0])
    tilt1 = xi_next

    # Rotational channel: phi_H = integral of HP2(T(phi) omega1), phi = tilt + phi_H at k + 1.
    dz = ca.vertcat(*[xr[j][1] for j in range(3)])
    u_now = ca.vertcat(*[xr[j][2] for j in range(3)])
    two_zw = ca.vertcat(*[2 * z_ * w_ for z_, w_ in p.rot])
    w2 = ca.vertcat(*[w_ * w_ for _, w_ in p.rot])
    rate = u_now - two_zw * dz - w2 * ca.vertcat(*[xr[j][0] for j in range(3)])
    guess = dz + dt * rate
    u_next = euler_rates_sx(tilt1[0] + guess[0], tilt1[1] + guess[1], ws1)
    for _ in range(2):
        trial = [foh_next(rot_foh[j], xr[j], u_next[j], u_now[j]) for j in range(3)]
        u_next = euler_rates_sx(tilt1[0] + trial[0][1], tilt1[1] + trial[1][1], ws1)
    v = (u_next - u_now) / dt
    xr_next = [foh_next(rot_foh[j], xr[j], u_next[j], u_now[j]) for j in range(3)]
    # u' jumps at samples (u is linear between them): the mean of its left and right limits.
    v_mid = ca.if_else(last > 0.5, vprev, ca.if_else(first > 0.5, v, 0.5 * (vprev + v)))
    acc_h = v_mid - w2 * dz - two_zw * rate

    euler = ca.vertcat(roll0[0] + dz[0], pitch0[0] + dz[1], dz[2])
    euler_rate = ca.vertcat(roll0[1] + rate[0], pitch0[1] + rate[1], rate[2])
    euler_acc = ca.vertcat(roll0[2] + acc_h[0], pitch0[2] + acc_h[1], acc_h[2])
    euler1 = ca.vertcat(tilt1[0] + xr_next[0][1], tilt1[1] + xr_next[1][1], xr_next[2][1])

    # Translational channel: a2 = R (f1 + g1) = R f1 - (0, 0, g), HP3 / s^2 per base-frame axis.
    a2_1 = base_frame_acceleration(euler1, fs1)
    dens = _Parameters.translational_denominators(p.trans)
    pos, vel, acc = [], [], []
    for j in range(3):
        s = xa[j]
        pos.append(s[1])
        vel.append(s[2])
        acc.append(a2_0[j] - (dens[j][3] * s[0] + dens[j][2] * s[1] + dens[j][1] * s[2]))
    xa_next = [foh_next(trans_foh[j], xa[j], a2_1[j], a2_0[j]) for j in range(3)]

    x_next = ca.vertcat(*xt_next, *xr_next, v, *xa_next, xi_next, carried(target1))
    tilt_euler = (roll0[0], pitch0[0], 0, roll0[1], pitch0[1], 0)   # channels of (N, 3) without a copy
    y = ca.vertcat(*pos, *vel, *acc, euler, euler_rate, euler_acc, *tilt_euler, dz, a2_0, fs0, ws0,
                   target0[2])
    step = ca.Function(f"washout_{mode}_{int(angle_limited)}{int(rate_limited)}", [x, u, c],
                       [x_next, ca.densify(y)])

    # Initial state: the filters at rest holding the first (shaped) inputs, as from FirstOrderHold.
    f_first, w_first = ca.SX.sym("f_first", 3), ca.SX.sym("w_first", 3)
    fs_init, ws_init = shaped(f_first, w_first)
    held = [ca.vertcat(0, 0, fs_init[j]) for j in range(2)]
    target_init = tilt_target(held, fs_init)
    roll_t, pitch_t = target_init[0][0], target_init[1][0]
    u_init = euler_rates_sx(roll_t, pitch_t, ws_init)
    a2_init = base_frame_acceleration(ca.vertcat(roll_t, pitch_t, 0.0), fs_init)   # no high-passed angle
    x0 = ca.vertcat(*held, *[ca.vertcat(0, 0, u_init[j]) for j in range(3)], ca.SX.zeros(3),
                    *[ca.vertcat(0, 0, 0, a2_init[j]) for j in range(3)], roll_t, pitch_t,
                    carried(target_init))
    initial = ca.Function("washout_initial", [f_first, w_first, c], [x0])
    return coefficients, initial, step
