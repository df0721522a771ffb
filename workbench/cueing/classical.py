"""Classical washout (Reid & Nahon), as laid out in seed 001 §3, Figs. 3-4.

Inputs (vehicle frame, x forward, y left, z up): specific force f [m/s^2], angular velocity
omega [rad/s]. Output: desired motion of the platform centroid in the base frame A.

Translational channel (Fig. 3)::

    f1 = g_rest + clip(k_f * (f - g_rest), +-limit)       scaled about the 1-g rest cue
    a1 = f1 + g1,   g1 = R^T (0, 0, -g)                    eq. 14
    a2 = R a1                                              to frame A
    a  = HP3(s) a2,  HP3 = s^2/(s^2 + 2 zeta w_n s + w_n^2) * s/(s + w_b), per axis
    P  = double integral of a

The scaling acts on the deviation from the rest cue g_rest = (0, 0, g): scaling the whole of
f_z would ask the platform for a sustained (k - 1) g of heave acceleration at rest.

Rotational channel (Fig. 4)::

    tilt:  f_L = LP2(s) f1_xy;  pitch_L = -asin(f_Lx / g),  roll_L = asin(f_Ly / (g cos pitch_L))
           (small-angle form, eqs. 16-18: pitch_L = -f_Lx / g, roll_L = f_Ly / g, yaw_L = 0),
           optional smooth tilt-angle limit and tilt-rate limit
    omega1 = clip(k_w * omega, +-limit)
    phi1'  = T(phi) omega1                                 eq. 19, phi = current platform angles
    phi_H  = integral of HP2(s) phi1',  HP2 = s^2/(s^2 + 2 zeta w_n s + w_n^2)
    phi    = phi_L + phi_H                                 eq. 20

Tilt limits are smooth so that the commanded motion keeps finite, continuous acceleration (a
hard clip would hide an infinite acceleration from the limit check): the angle limit is a
C2 soft saturation, linear up to 80 % of the limit and approaching the limit as a tanh; the rate
limit is a saturated first-order tracker  x' = r tanh(K (target - x) / r)  with bandwidth K.

Discretisation: every linear part is advanced exactly for inputs linear between samples
(``filters.FirstOrderHold``); the nonlinear loop through T(phi) is solved implicitly at each
sample. Results converge as the sample period shrinks (tests/test_classical.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import casadi
import numpy as np

from workbench.config import GRAVITY_RANGE_MPS2, check_positive, check_range
from workbench.cueing.base import CueingAlgorithm, CueingResult, PlatformMotion
from workbench.cueing.filters import FirstOrderHold, HighPass2, HighPass3, LowPass2, block_diag_companion
from workbench.errors import InputError
from workbench.ops import NumpyOps
from workbench.rotations import euler_rates_from_body_rates, euler_rates_sx, rotation_zyx
from workbench.sources.motion import GRAVITY_MPS2, MotionSignal
from workbench.steps import run_steps

__all__ = [
    "AngularVelocityShaping",
    "Axes",
    "ClassicalWashout",
    "ClassicalWashoutParams",
    "RotationalChannel",
    "SpecificForceShaping",
    "TiltCoordination",
    "TranslationalChannel",
]

_SOFT_KNEE = 0.8


@dataclass(frozen=True)
class Axes:
    """One number per vehicle axis (x forward, y left, z up)."""

    x: float = 1.0   # x axis (forward)
    y: float = 1.0   # y axis (left)
    z: float = 1.0   # z axis (up)

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.z], dtype=float)


_NO_LIMIT = Axes(math.inf, math.inf, math.inf)


def check_scale_and_limit(owner: str, scale: Axes, limit: Axes, limit_name: str) -> None:
    for axis in "xyz":
        k, lim = getattr(scale, axis), getattr(limit, axis)
        if not (math.isfinite(k) and k >= 0):
            raise InputError(f"{owner}.scale.{axis} must be a finite number >= 0, got {k!r}")
        if not lim > 0:
            raise InputError(f"{owner}.{limit_name}.{axis} must be > 0, got {lim!r}")


@dataclass(frozen=True)
class SpecificForceShaping:
    """Per-axis scale of the specific-force deviation from the rest cue, then a symmetric limit."""

    scale: Axes = Axes(1.0, 1.0, 1.0)
    limit_mps2: Axes = _NO_LIMIT

    def __post_init__(self) -> None:
        check_scale_and_limit("specific_force", self.scale, self.limit_mps2, "limit_mps2")


@dataclass(frozen=True)
class AngularVelocityShaping:
    """Per-axis scale of the angular velocity, then a symmetric limit."""

    scale: Axes = Axes(1.0, 1.0, 1.0)
    limit_radps: Axes = _NO_LIMIT

    def __post_init__(self) -> None:
        check_scale_and_limit("angular_velocity", self.scale, self.limit_radps, "limit_radps")


@dataclass(frozen=True)
class TranslationalChannel:
    """Third-order high-pass per base-frame axis (seed 001: 3rd order translational HP)."""

    x: HighPass3 = HighPass3(1.0, 2.5, 1.0)
    y: HighPass3 = HighPass3(1.0, 2.5, 1.0)
    z: HighPass3 = HighPass3(1.0, 4.0, 1.0)


@dataclass(frozen=True)
class RotationalChannel:
    """Second-order high-pass per Euler-angle rate: x roll, y pitch, z yaw."""

    x: HighPass2 = HighPass2(1.0, 1.0)
    y: HighPass2 = HighPass2(1.0, 1.0)
    z: HighPass2 = HighPass2(1.0, 1.0)


@dataclass(frozen=True)
class TiltCoordination:
    """Low-frequency specific force reproduced by tilting the platform.

    x: low-pass of scaled f_x (drives pitch); y: low-pass of scaled f_y (drives roll).
    mode: "exact" (arcsin) or "small_angle" (seed 001 eqs. 16-18).
    max_angle_rad: smooth limit on |roll_L| and |pitch_L| (inf: none).
    max_rate_radps: tilt-rate limit (inf: none), realised by a tracker of bandwidth
    rate_limit_bandwidth_radps. rate_limit_bandwidth_radps: bandwidth K of the tilt-rate tracker
    x' = r tanh(K (target - x) / r), r = max_rate_radps (used only when max_rate_radps is finite).
    """

    mode: Literal["exact", "small_angle"] = "exact"
    x: LowPass2 = LowPass2(1.0, 5.0)
    y: LowPass2 = LowPass2(1.0, 5.0)
    max_angle_rad: float = math.inf
    max_rate_radps: float = math.inf
    rate_limit_bandwidth_radps: float = 20.0

    def __post_init__(self) -> None:
        angle = self.max_angle_rad
        if not angle > 0 or (math.isfinite(angle) and angle >= math.pi / 2):
            raise InputError(f"tilt.max_angle_rad must be in (0, pi/2) or inf, got {self.max_angle_rad!r}")
        if not self.max_rate_radps > 0:
            raise InputError(f"tilt.max_rate_radps must be > 0 (inf for none), got {self.max_rate_radps!r}")
        check_positive(self, "rate_limit_bandwidth_radps")


@dataclass(frozen=True)
class ClassicalWashoutParams:
    """All parameters of the classical washout, per axis, SI units."""

    gravity_mps2: float = GRAVITY_MPS2   # g of the rest cue (0, 0, g), of g1 (eq. 14) and of the tilt angles
    specific_force: SpecificForceShaping = field(default_factory=SpecificForceShaping)
    angular_velocity: AngularVelocityShaping = field(default_factory=AngularVelocityShaping)
    translational: TranslationalChannel = field(default_factory=TranslationalChannel)
    tilt: TiltCoordination = field(default_factory=TiltCoordination)
    rotational: RotationalChannel = field(default_factory=RotationalChannel)

    algorithm = "classical"

    def __post_init__(self) -> None:
        check_range(self, "gravity_mps2", *GRAVITY_RANGE_MPS2)

    def build(self, platform=None) -> ClassicalWashout:
        """The washout for any platform (its command is relative to the neutral pose)."""
        return ClassicalWashout(self)

    def slowest_decay_radps(self) -> float:
        """The slowest decay rate of the washout's filters [1/s] (how long transients last)."""
        dens = [f.denominator for f in (self.translational.x, self.translational.y, self.translational.z,
                                         self.rotational.x, self.rotational.y, self.rotational.z,
                                         self.tilt.x, self.tilt.y)]
        return min(float(np.min(-np.roots(d).real)) for d in dens)

    def linear_response(self, cue_in: str, cue_out: str, omega_radps: float,
                        realised: tuple[str, ...]) -> complex:
        """Frequency response of the linearised washout (small angles, no limiting, ideal axes)
        from vehicle cue ``cue_in`` to felt cue ``cue_out`` (fx .. wz) at ``omega_radps`` on a
        platform realising the DOFs ``realised`` (of x, y, z, roll, pitch, yaw). With k_f, k_w
        the scale factors:
          surge/sway -> itself:  k_f LP2 + k_f HP3 (1 - LP2) if that translation is realised (the
              translational channel gets the specific force less what the tilt reproduces)
          heave -> itself:       k_f HP3 if realised
          pitch/roll/yaw -> itself:    k_w HP2 if that rotation is realised
          pitch -> surge:  -g k_w HP2 / s     roll -> sway:  g k_w HP2 / s   (gravity tilt)
          surge -> pitch:  -(k_f / g) s LP2   sway -> roll:  (k_f / g) s LP2 (tilt rate)
        Other pairs: 0."""
        g = self.gravity_mps2
        kf, kw = self.specific_force.scale.as_array(), self.angular_velocity.scale.as_array()
        trans = {"fx": (self.translational.x, "x"), "fy": (self.translational.y, "y"),
                 "fz": (self.translational.z, "z")}
        rot = {"wx": (self.rotational.x, "roll", 0), "wy": (self.rotational.y, "pitch", 1),
               "wz": (self.rotational.z, "yaw", 2)}
        tilt = {"fx": self.tilt.x, "fy": self.tilt.y}
        s = 1j * omega_radps
        h = lambda f: _freqresp(*f.transfer_function(), omega_radps)
        if cue_in == cue_out and cue_in in trans:
            hp, dof = trans[cue_in]
            j = "xyz".index(dof)
            low = h(tilt[cue_in]) if cue_in in tilt else 0.0
            return kf[j] * (low + (h(hp) * (1.0 - low) if dof in realised else 0.0))
        if cue_in == cue_out:
            hp, dof, j = rot[cue_in]
            return kw[j] * h(hp) if dof in realised else 0j
        pairs = {("wy", "fx"): -1.0, ("wx", "fy"): 1.0, ("fx", "wy"): -1.0, ("fy", "wx"): 1.0}
        if (cue_in, cue_out) not in pairs:
            return 0j
        sign = pairs[(cue_in, cue_out)]
        if cue_in in rot:   # rotation -> specific force through the tilted gravity vector
            hp, dof, j = rot[cue_in]
            return sign * g * kw[j] * h(hp) / s if dof in realised else 0j
        j = "xyz".index(cue_in[1])   # specific force -> tilt rate
        return sign * kf[j] / g * s * h(tilt[cue_in])


def _freqresp(num, den, omega: float) -> complex:
    s = 1j * omega
    return complex(np.polyval(num, s) / np.polyval(den, s))


# --- small helpers: a "jet" is (value, first derivative, second derivative) of (N,) arrays ---
# They take an ``ops`` namespace (``workbench.ops``, numpy by default) so that the CasADi model of
# the washout (workbench.tuning.casadi_model) evaluates the very same formulas on symbols.


def jet_soft_limit(j, limit: float, ops=NumpyOps):
    """C2 soft saturation: identity up to knee*limit, then tanh approach to +-limit."""
    u, du, ddu = j
    if math.isinf(limit):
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


def jet_asin(j, ops=NumpyOps):
    u, du, ddu = j
    c = ops.sqrt(1.0 - u * u)
    return ops.asin(u), du / c, ddu / c + u * du * du / c**3


def _check_asin(u: np.ndarray, where: str) -> None:
    if np.any(np.abs(u) >= 1.0):
        k = int(np.argmax(np.abs(u) >= 1.0))
        raise InputError(
            f"tilt coordination: {where} needs asin({u[k]:.3f}) at sample {k}, i.e. a sustained cue "
            "beyond 1 g; lower the specific-force scale or set cueing.tilt.max_angle_rad"
        )


def jet_div_by_cos(num, ang, ops=NumpyOps):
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


def tilt_jets(ux, uy, tilt: TiltCoordination, ops=NumpyOps, check=None):
    """(roll, pitch) jets of the tilt coordination from the jets of f_Lx / g and f_Ly / g."""
    lim = tilt.max_angle_rad
    if tilt.mode == "small_angle":
        pitch = tuple(-v for v in jet_soft_limit(ux, lim, ops))
        roll = jet_soft_limit(uy, lim, ops)
        return roll, pitch
    sin_lim = math.sin(lim) if math.isfinite(lim) else math.inf
    sx = jet_soft_limit(ux, sin_lim, ops)
    if check:
        check(sx[0], "pitch")
    pitch = tuple(-v for v in jet_asin(sx, ops))
    sy = jet_soft_limit(jet_div_by_cos(uy, pitch, ops), sin_lim, ops)
    if check:
        check(sy[0], "roll")
    return jet_asin(sy, ops), pitch


def _rate_limited(target, rate: float, bandwidth: float, dt: float):
    """Track a jet with x' = rate * tanh(K (target - x) / rate), RK4 with linear target."""
    y, dy, _ = target
    n = y.size
    x = np.empty(n)
    dx = np.empty(n)
    ddx = np.empty(n)
    k_over_r = bandwidth / rate
    f = lambda xx, tt: rate * math.tanh(k_over_r * (tt - xx))
    xi = float(y[0])
    for k in range(n):
        x[k] = xi
        th = math.tanh(k_over_r * (y[k] - xi))
        dx[k] = rate * th
        ddx[k] = bandwidth * (1.0 - th * th) * (dy[k] - dx[k])
        if k + 1 < n:
            t0, t1 = float(y[k]), float(y[k + 1])
            tm = 0.5 * (t0 + t1)
            k1 = f(xi, t0)
            k2 = f(xi + 0.5 * dt * k1, tm)
            k3 = f(xi + 0.5 * dt * k2, tm)
            k4 = f(xi + dt * k3, t1)
            xi += dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x, dx, ddx


def _rotational_step(phi_mat, gam_mat, two_zw, w2, dt: float) -> casadi.Function:
    """One period of the rotational channel, (x_k, tilt_{k+1}, omega1_{k+1}) -> (x_{k+1}, u'_k).

    u_{k+1} = T(phi_L[k+1] + phi_H[k+1](u_{k+1})) omega1[k+1] is solved by fixed point: the map
    contracts by ~|omega| dt^2, so two passes after an Euler guess reach round-off. Compiled once
    per call of the washout and iterated over the signal in CasADi (``run_steps``, no Python per sample).
    """
    x, tilt, w = casadi.SX.sym("x", 9), casadi.SX.sym("tilt", 2), casadi.SX.sym("w", 3)
    phi_mat, gam_mat, two_zw, w2 = (casadi.DM(a) for a in (phi_mat, gam_mat, two_zw, w2))
    dz, u = x[1:6:2], x[6:]
    rate = u - two_zw * dz - w2 * x[0:6:2]
    guess = dz + dt * rate
    u_next = euler_rates_sx(tilt[0] + guess[0], tilt[1] + guess[1], w)
    for _ in range(2):
        x_next = phi_mat @ x + gam_mat @ ((u_next - u) / dt)
        u_next = euler_rates_sx(tilt[0] + x_next[1], tilt[1] + x_next[3], w)
    v = (u_next - u) / dt
    x_next = phi_mat @ x + gam_mat @ v
    return casadi.Function("rotational_step", [x, tilt, w], [casadi.vertcat(x_next[:6], u_next), v])


class ClassicalWashout(CueingAlgorithm):
    """Classical washout of seed 001 §3; ``run`` returns the desired centroid motion."""

    def __init__(self, params: ClassicalWashoutParams | None = None):
        self.params = params or ClassicalWashoutParams()

    def run(self, signal: MotionSignal) -> CueingResult:
        p = self.params
        dt = signal.period_s
        g = p.gravity_mps2
        g_rest = np.array([0.0, 0.0, g])

        f1 = g_rest + np.clip(
            p.specific_force.scale.as_array() * (signal.specific_force_mps2 - g_rest),
            -p.specific_force.limit_mps2.as_array(),
            p.specific_force.limit_mps2.as_array(),
        )
        w1 = np.clip(
            p.angular_velocity.scale.as_array() * signal.angular_velocity_radps,
            -p.angular_velocity.limit_radps.as_array(),
            p.angular_velocity.limit_radps.as_array(),
        )

        tilt = self._tilt(f1, dt)
        phi_h = self._rotational_high_pass(w1, tilt, dt)
        euler = tilt[0] + phi_h[0]
        euler_rate = tilt[1] + phi_h[1]
        euler_acc = tilt[2] + phi_h[2]

        # Translational channel: a2 = R (f1 + g1) = R f1 + (0, 0, -g), eqs. 14 and Fig. 3.
        a2 = np.einsum("nij,nj->ni", rotation_zyx(euler), f1) - g_rest
        pos, vel, acc = self._translational_high_pass(a2, dt)

        motion = PlatformMotion(signal.t_s, pos, vel, acc, euler, euler_rate, euler_acc)
        channels = {
            "tilt_euler_rad": tilt[0],
            "tilt_euler_rate_radps": tilt[1],
            "high_pass_euler_rad": phi_h[0],
            "base_frame_acceleration_mps2": a2,
        }
        columns = {"tilt_roll_rad": tilt[0][:, 0], "tilt_pitch_rad": tilt[0][:, 1]}
        return CueingResult(motion, np.hstack([f1, w1]), channels, columns)

    # -- channels ---------------------------------------------------------------------------

    def _tilt(self, f1: np.ndarray, dt: float):
        """Tilt angles (roll_L, pitch_L, yaw_L = 0) as (value, rate, acc), each (N, 3)."""
        tc = self.params.tilt
        g = self.params.gravity_mps2
        lps = (tc.x, tc.y)
        a, b, slices = block_diag_companion([lp.denominator for lp in lps])
        states = FirstOrderHold(a, b, dt).run(f1[:, :2])
        jets = []
        for j, (lp, sl) in enumerate(zip(lps, slices)):
            z, dz = states[:, sl][:, 0], states[:, sl][:, 1]
            w2 = lp.omega_n_radps**2
            ddz = f1[:, j] - 2 * lp.zeta * lp.omega_n_radps * dz - w2 * z
            jets.append((w2 * z / g, w2 * dz / g, w2 * ddz / g))  # f_L / g and derivatives
        roll, pitch = tilt_jets(*jets, tc, check=_check_asin)
        if math.isfinite(tc.max_rate_radps):
            roll = _rate_limited(roll, tc.max_rate_radps, tc.rate_limit_bandwidth_radps, dt)
            pitch = _rate_limited(pitch, tc.max_rate_radps, tc.rate_limit_bandwidth_radps, dt)
        zero = np.zeros_like(roll[0])
        return tuple(np.column_stack([r, q, zero]) for r, q in zip(roll, pitch))

    def _rotational_high_pass(self, w1: np.ndarray, tilt, dt: float):
        """phi_H = integral of HP2(T(phi) omega1), with phi = phi_L + phi_H solved per sample."""
        hps = (self.params.rotational.x, self.params.rotational.y, self.params.rotational.z)
        # Per axis: z'' + 2 zeta w z' + w^2 z = u (u = Euler rate), phi_H = z', phi_H' = z''.
        a, b, _ = block_diag_companion([hp.denominator for hp in hps])
        foh = FirstOrderHold(a, b, dt)
        phi_mat, gam_mat = foh.phi, foh.gamma
        two_zw = np.array([2 * hp.zeta * hp.omega_n_radps for hp in hps])
        w2 = np.array([hp.omega_n_radps**2 for hp in hps])
        tilt_angle = tilt[0]
        n = w1.shape[0]
        x0 = np.zeros(9)  # (z_r, z_r', z_p, z_p', z_y, z_y', u_r, u_p, u_y)
        x0[6:] = euler_rates_from_body_rates(tilt_angle[0], w1[0])
        states = np.empty((n, 9))
        states[0] = x0
        v_all = np.zeros((n, 3))  # u' on each period [k, k+1]
        if n > 1:
            x_all, v = run_steps(_rotational_step(phi_mat, gam_mat, two_zw, w2, dt), x0,
                                 (tilt_angle[1:, :2].T, w1[1:].T), n - 1)
            states[1:], v_all[:-1] = x_all.T, v.T
        out = states[:, 1:6:2]
        out_rate = states[:, 6:] - two_zw * out - w2 * states[:, 0:6:2]
        # phi_H'' = u' - 2 zeta w phi_H' - w^2 phi_H. u' jumps at samples (u is linear between
        # them); the sample value is the mean of its left and right limits, which converges as dt^2.
        v_mid = np.empty_like(v_all)
        v_mid[0] = v_all[0]
        v_mid[1:-1] = 0.5 * (v_all[:-2] + v_all[1:-1])
        v_mid[-1] = v_all[-2] if n > 1 else 0.0
        out_acc = v_mid - w2 * out - two_zw * out_rate
        return out, out_rate, out_acc

    def _translational_high_pass(self, a2: np.ndarray, dt: float):
        """Per axis z''' + a2 z'' + a1 z' + a0 z = u: P = z', P' = z'', P'' = z'''."""
        hps = (self.params.translational.x, self.params.translational.y, self.params.translational.z)
        dens = [hp.denominator for hp in hps]
        a, b, slices = block_diag_companion(dens)
        states = FirstOrderHold(a, b, dt).run(a2)
        pos, vel, acc = (np.empty_like(a2) for _ in range(3))
        for j, (den, sl) in enumerate(zip(dens, slices)):
            s = states[:, sl]
            pos[:, j] = s[:, 1]
            vel[:, j] = s[:, 2]
            acc[:, j] = a2[:, j] - s @ den[:0:-1]
        return pos, vel, acc
