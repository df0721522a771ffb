"""Stewart 6-DOF hexapod: six legs of variable length between base joints and top joints.

Frames: base frame A with its origin in the base joints' plane, z up, x forward; top frame B at
the top's reference point, the origin of the top joint coordinates. In the neutral pose B is at
(0, 0, neutral_height_m) in A with no rotation. A pose is the reference point P (surge, sway,
neutral height + heave) and R = Rz(yaw) Ry(pitch) Rx(roll); leg i is

    s_i = P + R b_i - a_i,   l_i = |s_i|,

a_i the base joints (frame A), b_i the top joints (frame B). With the top's angular velocity
omega and angular acceleration alpha in A (from the Euler angles and their rates), the legs'
rates and accelerations are exact (the J and J-dot terms, no differencing):

    s_i' = v + omega x r_i,   s_i'' = a + alpha x r_i + omega x (omega x r_i),   r_i = R b_i,
    l_i' = u_i . s_i',        l_i'' = u_i . s_i'' + (|s_i'|^2 - l_i'^2) / l_i,   u_i = s_i / l_i.

These formulas are written once (``leg_jets``) over an ``ops`` namespace, so the numpy run and
the CasADi model of the chain (``tuning.casadi_model``, compiled for long runs) evaluate the same
arithmetic. Forward kinematics (legs -> pose) is Newton's method on the six pose coordinates with
the exact Jacobian dl/dq (q = surge, sway, heave, roll, pitch, yaw); its convergence is checked
per sample and reported.

Geometry by the parameters hobby rig software asks for: three pairs of base joints on a circle of
``base_radius_m``, pairs centred at 0, 120 and 240 deg (x forward), the two joints of a pair
``base_pair_spacing_m`` apart (a chord); three pairs of top joints likewise, centred at 60, 180 and
300 deg; each leg joins a base joint to the nearest top joint of the neighbouring top pair. Or as
explicit ``base_joints_m`` and ``top_joints_m`` (6 x 3 each, in that leg order).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from workbench.cueing.base import PlatformMotion
from workbench.errors import InputError
from workbench.ops import CasadiOps, NumpyOps
from workbench.platforms.parallel import (
    LegKinematics,
    ParallelPlatformSpec,
    PlatformTrajectory,
    check_joints,
    check_sizes,
)
from workbench.rotations import rotation_zyx, rotation_zyx_sx

__all__ = ["ForwardKinematics", "Stewart6Dof", "Stewart6DofGeometry", "Stewart6DofSpec", "leg_jets"]

Vec3 = tuple[float, float, float]
_EXPLICIT = ("base_joints_m", "top_joints_m")
_PARAMETRIC = ("base_radius_m", "top_radius_m", "base_pair_spacing_m", "top_pair_spacing_m")
MAX_NEUTRAL_CONDITION = 100.0
"""The leg Jacobian's condition number above which a neutral pose counts as (near) singular: the
legs would lose two orders of magnitude of stiffness and resolution along some direction."""


@dataclass(frozen=True)
class Stewart6DofGeometry:
    """Joint layout of a hexapod: by circle radii and pair spacings, or by explicit joints.

    Defaults: a hobby rig for six 100 mm-travel actuators (dimensions assumed, docs/reference.md §5).
    """

    base_radius_m: float = 0.40
    """Radius of the circle of the base joints [m]."""
    top_radius_m: float = 0.30
    """Radius of the circle of the top joints [m]."""
    base_pair_spacing_m: float = 0.16
    """Distance between the two base joints of a pair [m] (a chord of the base circle)."""
    top_pair_spacing_m: float = 0.10
    """Distance between the two top joints of a pair [m] (a chord of the top circle)."""
    neutral_height_m: float = 0.50
    """Height of the top's reference point (the top joint frame's origin) above the base frame's
    origin in the neutral pose [m]."""
    base_joints_m: tuple[Vec3, ...] | None = None
    """Six base joints [x, y, z] in the base frame, leg order; replaces the base radius and spacing."""
    top_joints_m: tuple[Vec3, ...] | None = None
    """Six top joints [x, y, z] in the top frame (origin: the reference point), leg order;
    replaces the top radius and spacing."""

    def __post_init__(self) -> None:
        check_sizes(self, "neutral_height_m", *_PARAMETRIC)
        for side in ("base", "top"):
            radius, spacing = getattr(self, f"{side}_radius_m"), getattr(self, f"{side}_pair_spacing_m")
            if getattr(self, f"{side}_joints_m") is None and spacing >= math.sqrt(3.0) * radius:
                raise InputError(f"{side}_pair_spacing_m: {spacing} m is not less than sqrt(3) x "
                                 f"{side}_radius_m = {math.sqrt(3.0) * radius:.4f} m: pairs would overlap")
        for name in _EXPLICIT:
            value = getattr(self, name)
            if value is not None:
                check_joints(name, value, 6)

    def joints(self) -> tuple[np.ndarray, np.ndarray]:
        """(base (6, 3) in frame A, top (6, 3) in frame B) [m], in leg order."""
        return self._side("base"), self._side("top")

    def _side(self, side: str) -> np.ndarray:
        explicit = getattr(self, f"{side}_joints_m")
        if explicit is not None:
            return np.asarray(explicit, dtype=float)
        radius = getattr(self, f"{side}_radius_m")
        half = math.asin(getattr(self, f"{side}_pair_spacing_m") / (2.0 * radius))
        # Leg 2k+1 runs from base angle 120k - half to top angle 120k - 60 + half, leg 2k+2 from
        # base 120k + half to top 120k + 60 - half [deg].
        inward = 0.0 if side == "base" else math.pi / 3 - 2 * half
        angles = [2 * math.pi / 3 * k + s * (half + inward) for k in range(3) for s in (-1, 1)]
        return np.array([[radius * math.cos(a), radius * math.sin(a), 0.0] for a in angles])


# --- the leg formulas, written once for numpy arrays (N,) and CasADi scalars ----------------


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _add(*vs):
    return tuple(sum(c) for c in zip(*vs))


def angular_jets(euler, rate, acc, ops=NumpyOps):
    """(omega, alpha) in frame A from the Euler angles, rates and accelerations (3-tuples):
    omega = yaw' k1 + pitch' k2 + roll' k3, k1 = e_z, k2 = Rz e_y, k3 = Rz Ry e_x; alpha its
    derivative."""
    sb, cb = ops.sin(euler[1]), ops.cos(euler[1])
    sg, cg = ops.sin(euler[2]), ops.cos(euler[2])
    zero = 0.0 * sb
    k2 = (-sg, cg, zero)
    k3 = (cg * cb, sg * cb, -sb)
    da, db, dg = rate
    omega = (db * k2[0] + da * k3[0], db * k2[1] + da * k3[1], dg + da * k3[2])
    dk2 = (-cg * dg, -sg * dg, zero)
    dk3 = (-sg * dg * cb - cg * sb * db, cg * dg * cb - sg * sb * db, -cb * db)
    alpha = tuple(acc[1] * k2[i] + db * dk2[i] + acc[0] * k3[i] + da * dk3[i] for i in range(3))
    alpha = (alpha[0], alpha[1], alpha[2] + acc[2])
    return omega, alpha


def leg_jets(position, velocity, acceleration, euler, euler_rate, euler_acc, base_m, top_m, ops=NumpyOps):
    """Leg lengths, rates and accelerations of a hexapod pose and its derivatives.

    position, velocity, acceleration: 3-tuples of the reference point's components in frame A
    [m, m/s, m/s^2]; euler, euler_rate, euler_acc: 3-tuples (roll, pitch, yaw) [rad, rad/s,
    rad/s^2]; components are numpy arrays (N,) (ops = NumpyOps) or CasADi scalars (CasadiOps).
    base_m, top_m: (6, 3) joints. Returns (lengths, rates, accelerations, omega, alpha): lists of
    six, and the top's angular velocity and acceleration in A as 3-tuples.
    """
    rot = ops.rotation(euler)
    omega, alpha = angular_jets(euler, euler_rate, euler_acc, ops)
    lengths, rates, accs = [], [], []
    for a_i, b_i in zip(base_m, top_m):
        r = tuple(rot[k][0] * b_i[0] + rot[k][1] * b_i[1] + rot[k][2] * b_i[2] for k in range(3))
        s = tuple(position[k] + r[k] - a_i[k] for k in range(3))
        w_x_r = _cross(omega, r)
        ds = _add(velocity, w_x_r)
        dds = _add(acceleration, _cross(alpha, r), _cross(omega, w_x_r))
        length = ops.sqrt(_dot(s, s))
        rate = _dot(s, ds) / length
        lengths.append(length)
        rates.append(rate)
        accs.append(_dot(s, dds) / length + (_dot(ds, ds) - rate * rate) / length)
    return lengths, rates, accs, omega, alpha


def _solve(jac: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """x with jac x = rhs for (N, 6, 6) and (N, 6); least squares where jac is singular."""
    try:
        return np.linalg.solve(jac, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:
        return np.einsum("nij,nj->ni", np.linalg.pinv(jac), rhs)


def _columns(arr: np.ndarray) -> tuple:
    return tuple(arr[:, k] for k in range(arr.shape[1]))


@dataclass(frozen=True, eq=False)
class ForwardKinematics:
    """Newton's solution of legs -> pose: pose (N, 6) = (surge, sway, heave, roll, pitch, yaw)
    [m, rad] about the neutral pose; iterations (N,) it took; residual_m (N,) the largest leg
    length error left [m]; converged (N,) residual below the tolerance."""

    pose: np.ndarray
    iterations: np.ndarray
    residual_m: np.ndarray
    converged: np.ndarray


class Stewart6Dof(LegKinematics):
    """Stewart platform; the actuators are the six leg lengths, every degree of freedom realised."""

    actuator_names = ("L1", "L2", "L3", "L4", "L5", "L6")

    def __init__(self, geometry: Stewart6DofGeometry | None = None):
        self.geometry = geometry or Stewart6DofGeometry()
        self.base_m, self.top_m = self.geometry.joints()
        self._neutral = np.array([0.0, 0.0, self.geometry.neutral_height_m])
        self._rest = self.legs(np.zeros((1, 6)))[0]
        # Angular columns of the leg Jacobian are scaled by this length for its condition number.
        self.characteristic_length_m = float(np.mean(np.linalg.norm(self.top_m[:, :2], axis=1)))

    @property
    def rest_actuator_m(self) -> np.ndarray:
        return self._rest.copy()

    @property
    def neutral_position_m(self) -> np.ndarray:
        return self._neutral.copy()

    # -- position level ---------------------------------------------------------------------

    def _jets(self, q, dq, ddq):
        q, dq, ddq = (np.atleast_2d(np.asarray(v, dtype=float)) for v in (q, dq, ddq))
        p = q[:, :3] + self._neutral
        return leg_jets(_columns(p), _columns(dq[:, :3]), _columns(ddq[:, :3]), _columns(q[:, 3:]),
                        _columns(dq[:, 3:]), _columns(ddq[:, 3:]), self.base_m, self.top_m)

    def legs(self, q: np.ndarray) -> np.ndarray:
        """(N, 6) pose about neutral (surge, sway, heave [m], roll, pitch, yaw [rad]) -> (N, 6)
        leg lengths [m]."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        zero = np.zeros_like(q)
        return np.column_stack(self._jets(q, zero, zero)[0])

    def twist_jacobian(self, q: np.ndarray) -> np.ndarray:
        """dl/d(v, omega) (N, 6 legs, 6): each leg's unit vector u and r x u (r the top joint
        from the reference point, frame A), the leg rate l' = u . (v + omega x r) = u . v +
        (r x u) . omega of ``leg_jets``."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        r = np.matmul(rotation_zyx(q[:, 3:]), self.top_m.T).transpose(0, 2, 1)   # (N, 6 joints, 3)
        s = (q[:, None, :3] + self._neutral) + r - self.base_m
        u = s / np.linalg.norm(s, axis=2, keepdims=True)
        return np.concatenate([u, np.cross(r, u)], axis=2)

    def leg_jacobian(self, q: np.ndarray) -> np.ndarray:
        """dl/dq (N, 6 legs, 6 pose coordinates): the twist Jacobian times d(v, omega)/dq, whose
        angular block's columns are omega for a unit rate of each Euler angle (``angular_jets``)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        jac = self.twist_jacobian(q)
        euler, zero = _columns(q[:, 3:]), (0.0, 0.0, 0.0)
        rates = np.stack([np.column_stack(angular_jets(euler, e, zero)[0]) for e in np.eye(3)], axis=2)
        jac[:, :, 3:] = np.matmul(jac[:, :, 3:], rates)
        return jac

    def condition_number(self, q: np.ndarray) -> np.ndarray:
        """(N,) condition number of the leg Jacobian dl/d(v, omega L) (the twist Jacobian, its
        angular columns divided by the top joints' mean radius L to make it dimensionless):
        1 is isotropic, infinite is singular (a pose the legs cannot hold or control)."""
        jac = self.twist_jacobian(q)
        jac[:, :, 3:] /= self.characteristic_length_m
        return np.linalg.cond(jac)

    def forward(self, actuator_m: np.ndarray, tol_m: float = 1e-13,
                max_iterations: int = 30) -> ForwardKinematics:
        """Legs (N, 6) [m] -> pose by Newton from the neutral pose, steps damped to 0.1 m /
        0.1 rad; samples that do not converge keep their last iterate."""
        target = np.atleast_2d(np.asarray(actuator_m, dtype=float))
        n = len(target)
        q = np.zeros((n, 6))
        iterations = np.zeros(n, dtype=int)
        residual = np.full(n, np.inf)
        active = np.arange(n)
        for it in range(max_iterations + 1):
            res = self.legs(q[active]) - target[active]
            err = np.max(np.abs(res), axis=1)
            residual[active] = np.where(np.isfinite(err), err, np.inf)
            done = ~(err > tol_m)
            active, res = active[~done], res[~done]
            if active.size == 0 or it == max_iterations:
                break
            iterations[active] += 1
            step = _solve(self.leg_jacobian(q[active]), res)
            scale = np.maximum(1.0, np.max(np.abs(step), axis=1) / 0.1)
            q[active] -= step / scale[:, None]
        return ForwardKinematics(q, iterations, residual, residual <= tol_m)

    def symbolic(self, position, velocity, acceleration, euler, euler_rate, euler_acc, gravity_mps2: float):
        """CasADi model of one sample (``LegKinematics.symbolic``): the command's jets (3-vectors
        about neutral) -> (leg lengths, rates, accelerations (18,), felt cues (6,)), by
        ``leg_jets`` itself."""
        import casadi as ca

        split = lambda v: tuple(v[k] for k in range(3))
        p = tuple(position[k] + self._neutral[k] for k in range(3))
        lengths, rates, accs, omega, _ = leg_jets(
            p, split(velocity), split(acceleration), split(euler), split(euler_rate), split(euler_acc),
            self.base_m, self.top_m, CasadiOps)
        rt = rotation_zyx_sx(euler[0], euler[1], euler[2]).T
        felt = ca.vertcat(ca.mtimes(rt, acceleration + ca.DM([0.0, 0.0, gravity_mps2])),
                          ca.mtimes(rt, ca.vertcat(*omega)))
        return ca.vertcat(*lengths, *rates, *accs), felt

    # -- LegKinematics interface ------------------------------------------------------------

    def forward_kinematics(self, actuator_m: np.ndarray) -> np.ndarray:
        return self.forward(actuator_m).pose

    def trajectory(self, t_s, q, dq, ddq, diagnostics: dict | None = None) -> PlatformTrajectory:
        """Exact pose, twist and leg motion of the pose q (N, 6) about neutral and its first and
        second time derivatives (Euler-angle rates and accelerations for the angles)."""
        q, dq, ddq = (np.atleast_2d(np.asarray(v, dtype=float)) for v in (q, dq, ddq))
        lengths, rates, accs, omega, alpha = self._jets(q, dq, ddq)
        return PlatformTrajectory(
            np.asarray(t_s, dtype=float), q[:, :3] + self._neutral, dq[:, :3], ddq[:, :3], q[:, 3:],
            np.column_stack(omega), np.column_stack(alpha), np.column_stack(lengths), np.column_stack(rates),
            np.column_stack(accs), diagnostics or {})

    code_path = "leg formulas vectorised over the run (numpy)"

    def inverse_kinematics(self, motion: PlatformMotion, diagnose: bool = True) -> PlatformTrajectory:
        q = np.hstack([motion.position_m, motion.euler_rad])
        dq = np.hstack([motion.velocity_mps, motion.euler_rate_radps])
        ddq = np.hstack([motion.acceleration_mps2, motion.euler_acc_radps2])
        return self.trajectory(motion.t_s, q, dq, ddq, self._conditioning(motion.t_s, q) if diagnose else {})

    def follow(self, t_s, actuator_m, actuator_mps, actuator_mps2) -> PlatformTrajectory:
        """q = FK(l); q' = J^-1 l'; q'' = J^-1 (l'' - J' q'), where J' q' = l''(q, q', q'' = 0)."""
        fk = self.forward(actuator_m)
        q = fk.pose
        jac = self.leg_jacobian(q)
        dq = _solve(jac, np.asarray(actuator_mps, dtype=float))
        velocity_term = self.trajectory(t_s, q, dq, np.zeros_like(q)).actuator_mps2
        ddq = _solve(jac, np.asarray(actuator_mps2, dtype=float) - velocity_term)
        worst = int(np.argmax(fk.residual_m))
        diagnostics = {"forward_kinematics": {
            "method": "Newton, exact leg Jacobian, from the neutral pose",
            "max_iterations": int(fk.iterations.max()),
            "mean_iterations": float(fk.iterations.mean()),
            "max_residual_m": float(fk.residual_m[worst]),
            "unconverged_samples": int((~fk.converged).sum()),
            "worst_at_s": float(np.asarray(t_s)[worst])}}
        diagnostics.update(self._conditioning(t_s, q))
        return self.trajectory(t_s, q, dq, ddq, diagnostics)

    def merged_diagnostics(self, parts: list[dict]) -> dict:
        """The worst conditioning over the blocks, at the first time it is reached."""
        if not any(parts):
            return {}
        worst = max(range(len(parts)), key=lambda i: (parts[i]["leg_jacobian_condition"]["max"], -i))
        return parts[worst]

    def _conditioning(self, t_s, q) -> dict:
        cond = self.condition_number(q)
        worst = int(np.argmax(cond))
        return {"leg_jacobian_condition": {
            "definition": "condition number of dl/d(v, omega L), L = mean top joint radius "
                          f"{self.characteristic_length_m:.4f} m; 1 isotropic, large near a singularity",
            "neutral": float(self.condition_number(np.zeros((1, 6)))[0]),
            "max": float(cond[worst]), "at_s": float(np.asarray(t_s)[worst])}}


class Stewart6DofSpec(ParallelPlatformSpec):
    """``[platform] type = "stewart_6dof"`` with its ``[limits]`` and ``[tracking]``."""

    type = "stewart_6dof"
    platform_tables: ClassVar[dict[str, type]] = {"": Stewart6DofGeometry}
    """The dataclass [platform] ("") is read into."""
    kinematics = Stewart6Dof
    n_actuators = len(Stewart6Dof.actuator_names)
    """How many actuators the per-actuator keys of [limits] and [tracking] take."""

    @classmethod
    def parse(cls, platform: dict, sections: dict, where: str) -> Stewart6DofSpec:
        """As every parallel platform's, the joints of each side given one way only."""
        for side in ("base", "top"):
            mixed = [k for k in (f"{side}_radius_m", f"{side}_pair_spacing_m") if k in platform]
            if f"{side}_joints_m" in platform and mixed:
                raise InputError(f"{where}: platform.{side}_joints_m: give either the joints or "
                                 f"{' and '.join(mixed)}, not both")
        return super().parse(platform, sections, where)

    @classmethod
    def check(cls, kinematics: Stewart6Dof, where: str) -> None:
        """The neutral pose is a working assembly (``_check_assembly``)."""
        _check_assembly(kinematics, where)

    def as_table(self) -> dict:
        """The parameters as report.json lists them, with the resolved joints and leg lengths."""
        kin = Stewart6Dof(self.geometry)
        table = {k: v for k, v in super().as_table().items() if v is not None}
        return table | {"base_joints_m": kin.base_m.tolist(), "top_joints_m": kin.top_m.tolist(),
                        "rest_lengths_m": kin.rest_actuator_m.tolist()}


def _crossing(p0, p1, q0, q1) -> bool:
    """Whether the segments p0-p1 and q0-q1 cross in their projection on the base plane (strictly:
    touching at an end, as legs sharing a joint do, does not count)."""
    cross = lambda o, a, b: (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    d1, d2 = cross(q0, q1, p0), cross(q0, q1, p1)
    d3, d4 = cross(p0, p1, q0), cross(p0, p1, q1)
    return d1 * d2 < 0 and d3 * d4 < 0


def _check_assembly(kin: Stewart6Dof, where: str) -> None:
    """The neutral pose is a real assembly: every top joint above its base joint, no two legs
    crossing (seen from above: one leg would have to pass through the other, the sign of joints
    in the wrong order), the legs' Jacobian far from singular."""
    top = kin.top_m + kin.neutral_position_m
    rise = top[:, 2] - kin.base_m[:, 2]
    if np.any(rise <= 0):
        i = int(np.argmin(rise))
        raise InputError(f"{where}.neutral_height_m: top joint {i + 1} is not above its base joint in the "
                         "neutral pose; raise neutral_height_m or move the joints")
    for i in range(6):
        for j in range(i + 1, 6):
            if _crossing(kin.base_m[i], top[i], kin.base_m[j], top[j]):
                raise InputError(f"{where}: legs {i + 1} and {j + 1} cross (seen from above) in the neutral "
                                 "pose; check the order of the joints")
    cond = float(kin.condition_number(np.zeros((1, 6)))[0])
    if not cond < MAX_NEUTRAL_CONDITION:
        raise InputError(f"{where}: the legs are (near) singular in the neutral pose (leg Jacobian "
                         f"condition number {cond:.3g}, limit {MAX_NEUTRAL_CONDITION:g}): e.g. the top "
                         "too wide for the neutral height, or legs in one plane")
