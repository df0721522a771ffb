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

Discretisation (``cueing.classical_step``, the recursion's one definition, compiled): every
linear part is advanced exactly for inputs linear between samples (first-order hold); the
nonlinear loop through T(phi) is solved implicitly at each sample. Results converge as the
sample period shrinks (tests/test_classical.py).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from workbench.config import GRAVITY_RANGE_MPS2, check_positive, check_range
from workbench.cueing.base import CueingAlgorithm, CueingResult, PlatformMotion
from workbench.cueing.filters import MAX_NORM, HighPass2, HighPass3, LowPass2
from workbench.errors import InputError
from workbench.sources.motion import GRAVITY_MPS2, MotionSignal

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

    def build(self, platform=None, study=None) -> ClassicalWashout:
        """The washout for any platform (its command is relative to the neutral pose)."""
        return ClassicalWashout(self)

    def check_period(self, period_s: float) -> None:
        """InputError naming the first filter too fast for ``period_s``: one whose augmented matrix
        (``filters.first_order_hold_sx``: A, the input and its slope) times the period has an
        infinity norm, 1 + the sum of its monic denominator's other coefficients, beyond
        ``filters.MAX_NORM``, where the step's matrix exponential (a fixed number of squarings:
        the parameters are its inputs) no longer holds."""
        channels = [(f"translational.{a}", getattr(self.translational, a)) for a in "xyz"]
        channels += [(f"tilt.{a}", getattr(self.tilt, a)) for a in "xy"]
        channels += [(f"rotational.{a}", getattr(self.rotational, a)) for a in "xyz"]
        for name, f in channels:
            norm = period_s * (1.0 + float(np.sum(np.abs(f.denominator[1:]))))
            if not norm <= MAX_NORM:
                shown = ", ".join(f"{k} {v:g}" for k, v in vars(f).items())
                raise InputError(f"cueing.{name} ({shown}): too fast for the {period_s:g} s period (|A| "
                                 f"period = {norm:.3g}, above {MAX_NORM:g}, where the filter's exact "
                                 "discretisation no longer holds); lower them or sample faster")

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


def _check_asin(u: np.ndarray, i0: int, t_s: np.ndarray) -> None:
    """InputError at the first sample where the tilt's asin arguments u (n, 2: pitch, roll; the
    run's samples i0 .., at times t_s (n,)) reach 1 in size, with its time (where in the drive).
    Roll's is the lateral cue over g cos(pitch), so it reaches 1 where the forward and lateral
    cues together reach g: the message says so, as a forward cue alone may be the cause."""
    beyond = np.abs(u) >= 1.0
    if beyond.any():
        k, j = divmod(int(np.argmax(beyond.ravel())), 2)   # the first sample, pitch before roll
        raise InputError(
            f"tilt coordination: {('pitch', 'roll')[j]} needs asin({u[k, j]:.3f}) at sample {i0 + k} "
            f"(t = {t_s[k]:.3f} s): the sustained horizontal cue (forward and lateral together) is "
            "beyond 1 g; lower the specific-force scale or set cueing.tilt.max_angle_rad")


class ClassicalWashout(CueingAlgorithm):
    """Classical washout of seed 001 §3; ``run`` returns the desired centroid motion."""

    def __init__(self, params: ClassicalWashoutParams | None = None):
        self.params = params or ClassicalWashoutParams()

    def run(self, signal: MotionSignal) -> CueingResult:
        """The desired motion, through the washout's one definition (``classical_step``)."""
        return next(self.blocks(signal, signal.n_samples))

    def blocks(self, signal: MotionSignal, size: int) -> Iterator[CueingResult]:
        """``run``'s command in blocks of ``size`` samples, the step's state carried over."""
        from workbench.cueing import classical_step as cs

        p, tc = self.params, self.params.tilt
        p.check_period(signal.period_s)
        model = cs.washout_model(tc.mode, math.isfinite(tc.max_angle_rad), math.isfinite(tc.max_rate_radps))
        outputs = model.blocks(signal.specific_force_mps2, signal.angular_velocity_radps,
                               cs.parameter_vector(p, signal.period_s), size)
        code_path = {"cueing": f"classical washout step (classical_step.py), {model.loop.code_path}"}
        return (self._result(signal.t_s[i0:i0 + len(y)], y, i0, code_path)
                for i0, y in zip(range(0, signal.n_samples, size), outputs))

    def _result(self, t_s: np.ndarray, y: np.ndarray, i0: int, code_path: dict) -> CueingResult:
        """The command of samples i0 .. from the step's outputs y (n, 38) at times t_s (n,)."""
        from workbench.cueing import classical_step as cs

        out = {name: y[:, part] for name, part in cs.OUTPUTS.items()}
        if self.params.tilt.mode == "exact":
            _check_asin(out["tilt_asin_arguments"], i0, t_s)
        motion = PlatformMotion(t_s, *(out[k] for k in (
            "position_m", "velocity_mps", "acceleration_mps2", "euler_rad", "euler_rate_radps",
            "euler_acc_radps2")))
        channels = {k: out[k] for k in ("tilt_euler_rad", "tilt_euler_rate_radps", "high_pass_euler_rad",
                                        "base_frame_acceleration_mps2")}
        tilt = out["tilt_euler_rad"]
        columns = {"tilt_roll_rad": tilt[:, 0], "tilt_pitch_rad": tilt[:, 1]}
        return CueingResult(motion, out["shaped_cues"], channels, columns, code_path)
