"""3-DOF heave/roll/pitch platform on three pneumatic legs (seed 001 §2).

Geometry (seed 001 §2, printed values): revolute base joints A_i in the base frame A, universal
joints B_i in the platform frame B. Each revolute joint keeps its leg in a vertical plane through
the base centre O and A_i (seed 001: q_1y = 0, q_2y = -(0.25/0.6) q_2x, q_3y = (0.25/0.6) q_3x);
with the horizontal plane normal n_i = e_z x A_i / |e_z x A_i| the constraints (eqs. 3-5) read

    n_i . (P + R B_i - A_i) = 0,   i = 1..3,    R = Rz(yaw) Ry(pitch) Rx(roll)  (eq. 6).

Given heave p_z, roll and pitch (the independent coordinates) they fix the dependent p_x, p_y and
yaw. The printed closed forms eqs. 7-9 were checked against these constraints and hold for the
printed geometry (tests/test_pneumatic_3dof.py); the solver here uses the constraints directly,
so any geometry works. Legs: s_i = P + R B_i - A_i, l_i = |s_i| (eqs. 10-13).

Velocities and accelerations of the dependent coordinates follow exactly from the first and
second time derivatives of the constraints; leg rates from l' = s^ . s' and
l'' = s^ . s'' + (|s'|^2 - l'^2) / l.

Independent coordinates used in this module's API: heave_m = p_z - rest_heave_m, roll_rad,
pitch_rad, stacked as (N, 3).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from workbench.config import build, check_positive, to_table
from workbench.cueing.base import PlatformMotion
from workbench.errors import InputError
from workbench.evaluation.limits import AxisLimits
from workbench.platforms.parallel import LegKinematics, ParallelPlatform, PlatformTrajectory
from workbench.rotations import rotation_zyx
from workbench.tracking.spec import TrackingSpec, parse_actuator_limits, parse_tracking

__all__ = ["Pneumatic3Dof", "Pneumatic3DofGeometry", "Pneumatic3DofSpec"]

Vec3 = tuple[float, float, float]
_EZ = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Pneumatic3DofGeometry:
    """Joint positions [m] and rest height of the platform centroid P above the base centroid O."""

    base_joints_m: tuple[Vec3, Vec3, Vec3] = ((0.6, 0.0, 0.0), (-0.6, 0.25, 0.0), (-0.6, -0.25, 0.0))
    """Revolute base joints A_1..A_3 [x, y, z] in the base frame A; leg i moves in the vertical plane
    through the base centre O and A_i."""
    platform_joints_m: tuple[Vec3, Vec3, Vec3] = ((0.5, 0.0, 0.0), (-0.5, 0.15, 0.0), (-0.5, -0.15, 0.0))
    """Universal joints B_1..B_3 [x, y, z] in the platform frame B."""
    rest_heave_m: float = 0.74
    """Height p_z of the platform centroid P above the base centroid O at rest (heave 0)."""

    def __post_init__(self) -> None:
        a = np.asarray(self.base_joints_m, dtype=float)
        b = np.asarray(self.platform_joints_m, dtype=float)
        if a.shape != (3, 3) or b.shape != (3, 3) or not (np.isfinite(a).all() and np.isfinite(b).all()):
            raise InputError("platform joints must be three finite [x, y, z] points each")
        if np.any(np.hypot(a[:, 0], a[:, 1]) < 1e-6):
            raise InputError("platform.base_joints_m: a base joint on the z axis leaves its leg plane "
                             "undefined")
        check_positive(self, "rest_heave_m")


class Pneumatic3Dof(LegKinematics):
    """Heave/roll/pitch parallel platform; actuators are the three leg lengths."""

    actuator_names = ("A1", "A2", "A3")
    realised_dofs = ("z", "roll", "pitch")
    notes = ("The 3-DOF platform drops the washout's surge, sway and yaw commands; the mechanism's dependent "
             "surge, sway and yaw are in the pose.",)

    def __init__(self, geometry: Pneumatic3DofGeometry | None = None):
        self.geometry = geometry or Pneumatic3DofGeometry()
        self._a = np.asarray(self.geometry.base_joints_m, dtype=float)
        self._b = np.asarray(self.geometry.platform_joints_m, dtype=float)
        n = np.cross(_EZ, self._a)
        self._n = n / np.linalg.norm(n, axis=1, keepdims=True)
        self._n_dot_a = np.einsum("ij,ij->i", self._n, self._a)
        rest = self.legs(np.zeros((1, 3)))
        self._rest = rest[0]

    @property
    def rest_actuator_m(self) -> np.ndarray:
        return self._rest.copy()

    @property
    def neutral_position_m(self) -> np.ndarray:
        """The centroid P at zero heave, roll and pitch (its dependent p_x, p_y need not be 0)."""
        return self.pose(np.zeros((1, 3)))[0][0]

    # -- position level ---------------------------------------------------------------------

    def dependent_coordinates(self, x: np.ndarray) -> np.ndarray:
        """(N, 3) independent (heave, roll, pitch) -> (N, 3) dependent (p_x, p_y, yaw) by Newton."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        pz = self.geometry.rest_heave_m + x[:, 0]
        d = np.zeros_like(x)
        for _ in range(30):
            r = self._joint_vectors(x, d[:, 2])
            res = self._constraints(d[:, 0], d[:, 1], pz, r)
            if np.max(np.abs(res)) < 1e-14:
                return d
            d -= np.linalg.solve(self._constraint_matrix(r), res[..., None])[..., 0]
        if np.max(np.abs(res)) < 1e-11:
            return d
        k = int(np.argmax(np.max(np.abs(res), axis=1)))
        raise InputError(f"3-DOF inverse kinematics: no solution for pose {x[k].tolist()} (sample {k})")

    def legs(self, x: np.ndarray) -> np.ndarray:
        """(N, 3) independent coordinates -> (N, 3) leg lengths [m] (eqs. 10-13)."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        d = self.dependent_coordinates(x)
        r = self._joint_vectors(x, d[:, 2])
        p = np.column_stack([d[:, 0], d[:, 1], self.geometry.rest_heave_m + x[:, 0]])
        return np.linalg.norm(p[:, None, :] + r - self._a, axis=2)

    def pose(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Full pose: centroid P (N, 3) in frame A and euler (N, 3) = (roll, pitch, yaw)."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        d = self.dependent_coordinates(x)
        p = np.column_stack([d[:, 0], d[:, 1], self.geometry.rest_heave_m + x[:, 0]])
        return p, np.column_stack([x[:, 1], x[:, 2], d[:, 2]])

    def _joint_vectors(self, x: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """r_i = R B_i in frame A, (N, 3 joints, 3)."""
        r = rotation_zyx(np.column_stack([x[:, 1], x[:, 2], yaw]))
        return np.einsum("nij,kj->nki", r, self._b)

    def _constraints(self, px, py, pz, r) -> np.ndarray:
        p = np.column_stack([px, py, pz])
        return np.einsum("kj,nj->nk", self._n, p) + np.einsum("kj,nkj->nk", self._n, r) - self._n_dot_a

    def _constraint_matrix(self, r: np.ndarray) -> np.ndarray:
        """d(constraints)/d(p_x, p_y, yaw), (N, 3, 3); row i = [n_ix, n_iy, n_i . (e_z x r_i)]."""
        m = np.empty(r.shape[:1] + (3, 3))
        m[:, :, 0] = self._n[:, 0]
        m[:, :, 1] = self._n[:, 1]
        m[:, :, 2] = self._n[:, 1] * r[:, :, 0] - self._n[:, 0] * r[:, :, 1]
        return m

    # -- velocity and acceleration level ----------------------------------------------------

    def trajectory(self, t_s: np.ndarray, x: np.ndarray, dx: np.ndarray,
                   ddx: np.ndarray) -> PlatformTrajectory:
        """Exact pose, twist and leg motion for independent coordinates and their derivatives.

        x, dx, ddx: (N, 3) (heave [m], roll, pitch [rad]) and first and second time derivatives.
        """
        x, dx, ddx = (np.atleast_2d(np.asarray(v, dtype=float)) for v in (x, dx, ddx))
        d = self.dependent_coordinates(x)
        alpha, beta, gamma = x[:, 1], x[:, 2], d[:, 2]
        r = self._joint_vectors(x, gamma)
        m = self._constraint_matrix(r)
        n = self._n
        sb, cb, sg, cg = np.sin(beta), np.cos(beta), np.sin(gamma), np.cos(gamma)
        zeros = np.zeros_like(beta)
        k1 = np.broadcast_to(_EZ, r.shape[:1] + (3,))
        k2 = np.column_stack([-sg, cg, zeros])
        k3 = np.column_stack([cg * cb, sg * cb, -sb])
        da, db, dz = dx[:, 1], dx[:, 2], dx[:, 0]
        dda, ddb, ddz = ddx[:, 1], ddx[:, 2], ddx[:, 0]

        def solve(rhs):
            return np.linalg.solve(m, rhs[..., None])[..., 0]

        # Velocity: n_i . (P' + omega x r_i) = 0, omega = yaw' k1 + pitch' k2 + roll' k3.
        w_known = db[:, None] * k2 + da[:, None] * k3
        rhs = -(n[:, 2] * dz[:, None] + np.einsum("kj,nkj->nk", n, np.cross(w_known[:, None, :], r)))
        vx, vy, dgamma = solve(rhs).T
        omega = w_known + dgamma[:, None] * k1
        # Acceleration: n_i . (P'' + omega' x r_i + omega x (omega x r_i)) = 0.
        dk2 = dgamma[:, None] * np.column_stack([-cg, -sg, zeros])
        dk3 = np.cross(dgamma[:, None] * k1 + db[:, None] * k2, k3)
        wdot_known = ddb[:, None] * k2 + db[:, None] * dk2 + dda[:, None] * k3 + da[:, None] * dk3
        w_x_r = np.cross(omega[:, None, :], r)
        centripetal = np.cross(omega[:, None, :], w_x_r)
        rhs = -(
            n[:, 2] * ddz[:, None]
            + np.einsum("kj,nkj->nk", n, np.cross(wdot_known[:, None, :], r) + centripetal)
        )
        ax, ay, ddgamma = solve(rhs).T
        omega_dot = wdot_known + ddgamma[:, None] * k1

        p = np.column_stack([d[:, 0], d[:, 1], self.geometry.rest_heave_m + x[:, 0]])
        v = np.column_stack([vx, vy, dz])
        a = np.column_stack([ax, ay, ddz])
        s = p[:, None, :] + r - self._a
        ds = v[:, None, :] + w_x_r
        dds = a[:, None, :] + np.cross(omega_dot[:, None, :], r) + centripetal
        length = np.linalg.norm(s, axis=2)
        unit = s / length[..., None]
        rate = np.einsum("nkj,nkj->nk", unit, ds)
        acc = np.einsum("nkj,nkj->nk", unit, dds) + (np.einsum("nkj,nkj->nk", ds, ds) - rate**2) / length
        euler = np.column_stack([alpha, beta, gamma])
        t = np.asarray(t_s, dtype=float)
        return PlatformTrajectory(t, p, v, a, euler, omega, omega_dot, length, rate, acc)

    def leg_jacobian(self, x: np.ndarray) -> np.ndarray:
        """dl/dx, (N, 3 legs, 3 independent coordinates), from the exact velocity map."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        t = np.zeros(x.shape[0])
        cols = [self.trajectory(t, x, np.tile(e, (x.shape[0], 1)), np.zeros_like(x)).actuator_mps
                for e in np.eye(3)]
        return np.stack(cols, axis=2)

    # -- LegKinematics interface ------------------------------------------------------------

    def inverse_kinematics(self, motion: PlatformMotion) -> PlatformTrajectory:
        """Heave, roll and pitch of the command; its surge, sway and yaw are not independent DOFs here."""
        idx = lambda arr_pos, arr_ang: np.column_stack([arr_pos[:, 2], arr_ang[:, 0], arr_ang[:, 1]])
        return self.trajectory(
            motion.t_s,
            idx(motion.position_m, motion.euler_rad),
            idx(motion.velocity_mps, motion.euler_rate_radps),
            idx(motion.acceleration_mps2, motion.euler_acc_radps2),
        )

    def follow(self, t_s, actuator_m, actuator_mps, actuator_mps2) -> PlatformTrajectory:
        """x = FK(l); x' = J^-1 l'; x'' = J^-1 (l'' - J' x'), where J' x' = l''(x, x', x'' = 0)."""
        x = self.forward_kinematics(actuator_m)
        jac = self.leg_jacobian(x)
        dx = np.linalg.solve(jac, np.asarray(actuator_mps, dtype=float)[..., None])[..., 0]
        zero = np.zeros_like(x)
        velocity_term = self.trajectory(t_s, x, dx, zero).actuator_mps2
        rhs = np.asarray(actuator_mps2, dtype=float) - velocity_term
        ddx = np.linalg.solve(jac, rhs[..., None])[..., 0]
        return self.trajectory(t_s, x, dx, ddx)

    def forward_kinematics(self, actuator_m: np.ndarray, tol_m: float = 1e-12) -> np.ndarray:
        """Leg lengths (N, 3) -> (heave, roll, pitch) (N, 3) by Newton with the exact Jacobian."""
        target = np.atleast_2d(np.asarray(actuator_m, dtype=float))
        x = np.zeros_like(target)
        for _ in range(50):
            res = self.legs(x) - target
            if np.max(np.abs(res)) <= tol_m:
                return x
            step = np.linalg.solve(self.leg_jacobian(x), res[..., None])[..., 0]
            x -= np.clip(step, -0.2, 0.2)  # damp far-off starts; Newton is quadratic near the solution
        k = int(np.argmax(np.max(np.abs(res), axis=1)))
        raise InputError(f"3-DOF forward kinematics: leg lengths {target[k].tolist()} are not reachable "
                         f"(sample {k})")


@dataclass(frozen=True)
class Pneumatic3DofSpec:
    """``[platform] type = "pneumatic_3dof"`` with its ``[limits]`` and ``[tracking]``: the
    geometry, each leg's limits about its rest length (defaults seed 001 Table 1) and how the
    legs follow their references."""

    geometry: Pneumatic3DofGeometry
    limits: tuple[AxisLimits, ...]
    tracking: TrackingSpec

    type = "pneumatic_3dof"
    platform_tables: ClassVar[dict[str, type]] = {"": Pneumatic3DofGeometry}
    """The dataclass [platform] ("") is read into."""
    sections = ("limits", "tracking")
    """Top-level study sections this platform reads besides [platform]."""
    n_actuators = len(Pneumatic3Dof.actuator_names)
    """How many actuators the per-actuator keys of [limits] and [tracking] take."""
    default_cueing = "classical"
    tolerances: ClassVar[dict[str, float]] = {"max_gap_m": 0.01}
    """Tolerances of the deviations ([tolerances] keys, with defaults): how far a tracked leg may
    fall behind its reference [m] (default 10 % of seed 001's 0.1 m stroke, an assumption)."""

    @classmethod
    def parse(cls, platform: dict, sections: dict, where: str) -> Pneumatic3DofSpec:
        """Validate ``[platform]`` (without ``type``) and ``sections`` ({"limits": ..., "tracking": ...})."""
        geometry = build(cls.platform_tables[""], platform, f"{where}: platform")
        try:
            rest = Pneumatic3Dof(geometry).rest_actuator_m
        except InputError as exc:
            raise InputError(f"{where}: platform: {exc}") from None
        limits = parse_actuator_limits(sections.get("limits", {}), rest, f"{where}: limits")
        tracking = parse_tracking(sections.get("tracking", {}), rest, limits, f"{where}: tracking")
        return cls(geometry, limits, tracking)

    def build(self) -> ParallelPlatform:
        return ParallelPlatform(Pneumatic3Dof(self.geometry), self.limits, self.tracking)

    def as_table(self) -> dict:
        """The parameters as report.json lists them."""
        return {"type": self.type, **to_table(self.geometry),
                "limits": [to_table(lim) for lim in self.limits], "tracking": to_table(self.tracking)}
