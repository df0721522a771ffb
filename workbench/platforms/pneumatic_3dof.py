"""3-DOF heave/roll/pitch platform on three pneumatic legs (seed 001 §2).

Geometry (seed 001 §2, printed values): revolute base joints A_i in the base frame A, universal
joints B_i in the platform frame B. Each revolute joint keeps its leg in a vertical plane through
the base centre O and A_i (seed 001: q_1y = 0, q_2y = -(0.25/0.6) q_2x, q_3y = (0.25/0.6) q_3x);
with the horizontal plane normal n_i = e_z x A_i / |e_z x A_i| the constraints (eqs. 3-5) read

    n_i . (P + R B_i - A_i) = 0,   i = 1..3,    R = Rz(yaw) Ry(pitch) Rx(roll)  (eq. 6).

Given heave p_z, roll and pitch (the independent coordinates) they fix the dependent p_x, p_y and
yaw. The printed closed forms eqs. 7-9 were checked against these constraints and hold for the
printed geometry (tests/test_pneumatic_3dof.py); the solution here (``_dependent``) is closed
too, for any geometry: with v_i = Ry(pitch) Rx(roll) B_i the constraints are linear in
(p_x, p_y, cos yaw, sin yaw), and the combination w of them that cancels p_x and p_y leaves
a cos(yaw) + b sin(yaw) = c, solved for the yaw nearest 0. Legs: s_i = P + R B_i - A_i,
l_i = |s_i| (eqs. 10-13).

Velocities and accelerations of the dependent coordinates follow exactly from the first and
second time derivatives of the constraints; leg rates from l' = s^ . s' and
l'' = s^ . s'' + (|s'|^2 - l'^2) / l.

Independent coordinates used in this module's API: heave_m = p_z - rest_heave_m, roll_rad,
pitch_rad, stacked as (N, 3).
"""

from __future__ import annotations

import functools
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
        a = check_joints("base_joints_m", self.base_joints_m, 3)
        check_joints("platform_joints_m", self.platform_joints_m, 3)
        if np.any(np.hypot(a[:, 0], a[:, 1]) < 1e-6):
            raise InputError("base_joints_m: a base joint on the z axis leaves its leg plane "
                             "undefined")
        check_sizes(self, "rest_heave_m")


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
        # The constraints' combination free of p_x and p_y (w . n_x = w . n_y = 0), and the
        # solve of (p_x, p_y) from the three (consistent) constraints once yaw is known.
        self._w = np.cross(self._n[:, 0], self._n[:, 1])
        self._n_xy_pinv = np.linalg.pinv(self._n[:, :2])
        rest = np.zeros((1, 3))
        try:
            r = self._joint_vectors(rest, self.dependent_coordinates(rest)[:, 2])
            fixed = abs(np.linalg.det(self._constraint_matrix(r)[0])) >= 1e-9
        except InputError:   # no pose at rest at all
            fixed = False
        if not fixed:
            raise InputError("base_joints_m: the three leg planes do not fix the platform's surge, "
                             "sway and yaw (two of them are parallel)")
        self._rest = self.legs(rest)[0]

    @property
    def rest_actuator_m(self) -> np.ndarray:
        return self._rest.copy()

    @property
    def neutral_position_m(self) -> np.ndarray:
        """The centroid P at zero heave, roll and pitch (its dependent p_x, p_y need not be 0)."""
        return self.pose(np.zeros((1, 3)))[0][0]

    # -- position level ---------------------------------------------------------------------

    def dependent_coordinates(self, x: np.ndarray) -> np.ndarray:
        """(N, 3) independent (heave, roll, pitch) -> (N, 3) dependent (p_x, p_y, yaw)
        (``_dependent``); InputError for a pose the mechanism cannot take."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        d = np.column_stack(self._dependent((x[:, 0], x[:, 1], x[:, 2]), NumpyOps))
        r = self._joint_vectors(x, d[:, 2])
        res = np.abs(self._constraints(d[:, 0], d[:, 1], self.geometry.rest_heave_m + x[:, 0], r))
        bad = ~(np.max(res, axis=1) <= 1e-11)
        if bad.any():
            k = int(np.argmax(bad))
            raise InputError(f"3-DOF inverse kinematics: no solution for pose {x[k].tolist()} (sample {k})")
        return d

    def _dependent(self, x, ops):
        """(p_x, p_y, yaw) of independent (heave, roll, pitch) x, closed form (module docstring),
        on numpy arrays (N,) or CasADi scalars (``ops``). No real solution (|c| > sqrt(a^2 + b^2))
        leaves the constraints unmet, which their residual shows."""
        tilt = ops.rotation((x[1], x[2], 0.0 * x[1]))   # Ry(pitch) Rx(roll)
        pz = self.geometry.rest_heave_m + x[0]
        # Constraint i: n_ix p_x + n_iy p_y + p_i cos(yaw) + q_i sin(yaw) + k_i = 0.
        p, q, k = [], [], []
        for i in range(3):
            (nx, ny, nz), b = self._n[i], self._b[i]
            v = [tilt[j][0] * b[0] + tilt[j][1] * b[1] + tilt[j][2] * b[2] for j in range(3)]
            p.append(nx * v[0] + ny * v[1])
            q.append(ny * v[0] - nx * v[1])
            k.append(nz * pz + nz * v[2] - self._n_dot_a[i])
        w = self._w
        a, b = (w[0] * e[0] + w[1] * e[1] + w[2] * e[2] for e in (p, q))
        c = -(w[0] * k[0] + w[1] * k[1] + w[2] * k[2])
        h = ops.sqrt(ops.fmax(a * a + b * b - c * c, 0.0))
        s = ops.where(b >= 0, 1.0, -1.0)   # of the two roots, the one with the larger cos(yaw)
        yaw = ops.atan2(c * b - s * a * h, c * a + s * b * h)
        cy, sy = ops.cos(yaw), ops.sin(yaw)
        rhs = [-(p[i] * cy + q[i] * sy + k[i]) for i in range(3)]
        m = self._n_xy_pinv
        px, py = (m[j, 0] * rhs[0] + m[j, 1] * rhs[1] + m[j, 2] * rhs[2] for j in range(2))
        return px, py, yaw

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
        Evaluated sample by sample by ``sample_model`` (compiled, ``steps.StepLoop``).
        """
        x, dx, ddx = (np.atleast_2d(np.asarray(v, dtype=float)) for v in (x, dx, ddx))
        return self._trajectory(t_s, np.hstack([x, dx, ddx]))

    def _trajectory(self, t_s: np.ndarray, jets: np.ndarray) -> PlatformTrajectory:
        """``trajectory`` of the jets (x, dx, ddx) side by side, (N, 9)."""
        _, y = _sample_loop(self.geometry).run(np.zeros(0), jets, np.zeros(0))
        bad = ~(y[:, 36] <= 1e-11)
        if bad.any():
            k = int(np.argmax(bad))
            raise InputError(f"3-DOF inverse kinematics: no solution for pose {jets[k, :3].tolist()} "
                             f"(sample {k})")
        cols = [y[:, i:i + 3] for i in range(0, 36, 3)]
        return PlatformTrajectory(np.asarray(t_s, dtype=float), *cols[:9], body_frame=tuple(cols[9:]))

    def leg_jacobian(self, x: np.ndarray) -> np.ndarray:
        """dl/dx, (N, 3 legs, 3 independent coordinates), from the exact velocity map."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        t = np.zeros(x.shape[0])
        cols = [self.trajectory(t, x, np.tile(e, (x.shape[0], 1)), np.zeros_like(x)).actuator_mps
                for e in np.eye(3)]
        return np.stack(cols, axis=2)

    def _sample(self, x, dx, ddx):
        """One sample, CasADi expressions: independent coordinates (heave, roll, pitch) x and their
        derivatives dx, ddx (3 each) -> (P, P', P'', euler (roll, pitch, yaw), omega, omega', leg
        lengths, rates, accelerations: 3 each, frame A; P'', omega and e_z in frame B), the
        constraints' residual [m] (``trajectory`` refuses a pose it leaves above 1e-11 m). The
        dependent (p_x, p_y, yaw) in closed form (``_dependent``)."""
        import casadi as ca

        return self._motion_sx(x, ca.vertcat(*self._dependent((x[0], x[1], x[2]), CasadiOps)), dx, ddx)

    def _joints_sx(self, x, yaw):
        """r_i = R B_i in frame A (three 3-vectors) for independent x and yaw, CasADi."""
        import casadi as ca

        rot = rotation_zyx_sx(x[1], x[2], yaw)
        return [ca.mtimes(rot, ca.DM(self._b[i])) for i in range(3)]

    def _constraint_matrix_sx(self, r):
        """d(constraints)/d(p_x, p_y, yaw); row i = [n_ix, n_iy, n_i . (e_z x r_i)]."""
        import casadi as ca

        nrm = self._n
        return ca.vertcat(*[ca.horzcat(nrm[i, 0], nrm[i, 1], nrm[i, 1] * r[i][0] - nrm[i, 0] * r[i][1])
                            for i in range(3)])

    def _constraints_sx(self, x, d, r):
        """n_i . (P + r_i - A_i), i = 1..3 [m]: zero on the mechanism."""
        import casadi as ca

        nrm, pz = self._n, self.geometry.rest_heave_m + x[0]
        return ca.vertcat(*[nrm[i, 0] * d[0] + nrm[i, 1] * d[1] + nrm[i, 2] * pz
                            + ca.dot(ca.DM(nrm[i]), r[i]) - self._n_dot_a[i] for i in range(3)])

    def _legs_sx(self, x, d, r):
        """Leg vectors s_i = P + r_i - A_i (three 3-vectors), frame A."""
        import casadi as ca

        p = ca.vertcat(d[0], d[1], self.geometry.rest_heave_m + x[0])
        return [p + r[i] - ca.DM(self._a[i]) for i in range(3)]

    def _motion_sx(self, x, d, dx, ddx):
        """``_sample`` given the dependent coordinates d = (p_x, p_y, yaw) of x."""
        import casadi as ca

        a, b = x[1], x[2]
        dh, da, db = dx[0], dx[1], dx[2]
        ddh, dda, ddb = ddx[0], ddx[1], ddx[2]
        nrm = self._n
        ez = ca.DM([0.0, 0.0, 1.0])
        gamma = d[2]
        r = self._joints_sx(x, gamma)
        residual = ca.mmax(ca.fabs(self._constraints_sx(x, d, r)))
        m = self._constraint_matrix_sx(r)
        sb, cb, sg, cg = ca.sin(b), ca.cos(b), ca.sin(gamma), ca.cos(gamma)
        k2 = ca.vertcat(-sg, cg, 0)
        k3 = ca.vertcat(cg * cb, sg * cb, -sb)
        # Velocity: n_i . (P' + omega x r_i) = 0, omega = yaw' k1 + pitch' k2 + roll' k3.
        w_known = db * k2 + da * k3
        rhs = -ca.vertcat(*[nrm[i, 2] * dh + ca.dot(ca.DM(nrm[i]), ca.cross(w_known, r[i]))
                            for i in range(3)])
        vx, vy, dgamma = ca.vertsplit(ca.solve(m, rhs))
        omega = w_known + dgamma * ez
        # Acceleration: n_i . (P'' + omega' x r_i + omega x (omega x r_i)) = 0.
        dk2 = dgamma * ca.vertcat(-cg, -sg, 0)
        dk3 = ca.cross(dgamma * ez + db * k2, k3)
        wdot_known = ddb * k2 + db * dk2 + dda * k3 + da * dk3
        wxr = [ca.cross(omega, r[i]) for i in range(3)]
        cen = [ca.cross(omega, wxr[i]) for i in range(3)]
        rhs = -ca.vertcat(*[nrm[i, 2] * ddh + ca.dot(ca.DM(nrm[i]), ca.cross(wdot_known, r[i]) + cen[i])
                            for i in range(3)])
        ax, ay, ddgamma = ca.vertsplit(ca.solve(m, rhs))
        omega_dot = wdot_known + ddgamma * ez
        p = ca.vertcat(d[0], d[1], self.geometry.rest_heave_m + x[0])
        v = ca.vertcat(vx, vy, dh)
        acc = ca.vertcat(ax, ay, ddh)
        lengths, rates, accs = [], [], []
        for i, s in enumerate(self._legs_sx(x, d, r)):
            ds = v + wxr[i]
            dds = acc + ca.cross(omega_dot, r[i]) + cen[i]
            length = ca.norm_2(s)
            rate = ca.dot(s, ds) / length
            lengths.append(length)
            rates.append(rate)
            accs.append(ca.dot(s, dds) / length + (ca.dot(ds, ds) - rate**2) / length)
        rt = rotation_zyx_sx(a, b, gamma).T   # frame A -> frame B
        pose = (p, v, acc, ca.vertcat(a, b, gamma), omega, omega_dot,
                ca.vertcat(*lengths), ca.vertcat(*rates), ca.vertcat(*accs),
                ca.mtimes(rt, acc), ca.mtimes(rt, omega), rt[:, 2])
        return pose, residual

    FOLLOW_NEWTON_STEPS = 3
    """Newton steps per sample of ``follow_model``, from the previous sample's pose: at 1 kHz the
    legs move at most 0.2 mm per sample (0.2 m/s), which 2 steps resolve to round-off."""

    FOLLOW_MIN_RUN = 64
    """Samples of ``follow``'s shortest run of the compiled loop after a fresh start."""

    def follow_model(self):
        """The pose of the legs' motion, one sample, for ``steps.StepLoop``: (state z = (heave,
        roll, pitch, p_x, p_y, yaw) of the previous sample (6,), legs' lengths, rates and
        accelerations (9,), no coefficients) -> (z, the twelve 3-vectors of ``_sample`` of the
        pose with its constraints' residual and the largest leg-length error [m] (38,)).
        Forward kinematics by Newton on the three legs over (heave, roll, pitch), the dependent
        coordinates in closed form inside (``_dependent``: 1.6x faster than Newton on the legs and
        the constraints together, the same pose to 4e-15); then the exact velocity and acceleration
        maps of ``_motion_sx`` solved for x' and x''."""
        import casadi as ca

        z0, q = ca.SX.sym("z", 6), ca.SX.sym("q", 9)
        target, rates, accs = q[0:3], q[3:6], q[6:9]

        def dependent(x):
            return ca.vertcat(*self._dependent((x[0], x[1], x[2]), CasadiOps))

        def lengths(x, d):
            return ca.vertcat(*[ca.norm_2(s) for s in self._legs_sx(x, d, self._joints_sx(x, d[2]))])

        xs, ls = ca.SX.sym("xs", 3), ca.SX.sym("ls", 3)
        e = lengths(xs, dependent(xs)) - ls
        newton = ca.Function("newton", [xs, ls], [xs - ca.solve(ca.jacobian(e, xs), e)])
        x = z0[0:3]
        for _ in range(self.FOLLOW_NEWTON_STEPS):
            x = newton(x, target)
        d = dependent(x)
        dx_s, ddx_s = ca.SX.sym("dx", 3), ca.SX.sym("ddx", 3)
        (*_, legs_mps, legs_mps2, _, _, _), _ = self._motion_sx(x, d, dx_s, ddx_s)
        jac = ca.jacobian(legs_mps, dx_s)   # dl/dx: l' and l'' are linear in x' and x'' respectively
        dx = ca.solve(jac, rates)
        zero = ca.DM.zeros(3)
        velocity_term = ca.substitute(legs_mps2, ca.vertcat(dx_s, ddx_s), ca.vertcat(dx, zero))
        ddx = ca.solve(ca.substitute(jac, dx_s, dx), accs - velocity_term)
        pose, residual = self._motion_sx(x, d, dx, ddx)
        length_error = ca.mmax(ca.fabs(lengths(x, d) - target))
        return ca.Function("pneumatic_3dof_follow", [z0, q, ca.SX.sym("c", 0)],
                           [ca.vertcat(x, d), ca.densify(ca.vertcat(*pose, residual, length_error))])

    @property
    def code_path(self) -> str:
        """Which implementation evaluates the sample model."""
        return f"3-DOF sample model and forward kinematics, {_sample_loop(self.geometry).code_path}"

    def sample_model(self):
        """``_sample`` as a step function for ``steps.StepLoop``: (no state, x dx ddx (9,), no
        coefficients) -> (no state, the twelve 3-vectors and the residual (37,))."""
        import casadi as ca

        q = ca.SX.sym("q", 9)
        pose, residual = self._sample(q[0:3], q[3:6], q[6:9])
        return ca.Function("pneumatic_3dof_sample", [ca.SX.sym("x", 0), q, ca.SX.sym("c", 0)],
                           [ca.SX.zeros(0), ca.densify(ca.vertcat(*pose, residual))])

    def symbolic(self, position, velocity, acceleration, euler, euler_rate, euler_acc, gravity_mps2: float):
        """CasADi model of one sample (``LegKinematics.symbolic``): the command's heave, roll and
        pitch jets -> (leg lengths, rates, accelerations (9,), felt cues (6,)), by ``_sample``,
        the model ``trajectory`` evaluates."""
        import casadi as ca

        pick = lambda lin, ang: ca.vertcat(lin[2], ang[0], ang[1])
        (*_, lengths, rates, accs, acc_b, omega_b, ez_b), _ = self._sample(
            pick(position, euler), pick(velocity, euler_rate), pick(acceleration, euler_acc))
        return ca.vertcat(lengths, rates, accs), ca.vertcat(acc_b + gravity_mps2 * ez_b, omega_b)

    # -- LegKinematics interface ------------------------------------------------------------

    def inverse_kinematics(self, motion: PlatformMotion, diagnose: bool = True) -> PlatformTrajectory:
        """Heave, roll and pitch of the command; its surge, sway and yaw are not independent DOFs
        here (no figures to diagnose)."""
        m = motion
        jets = np.empty((len(m.t_s), 9))                   # (heave, roll, pitch) and derivatives
        pairs = ((m.position_m, m.euler_rad), (m.velocity_mps, m.euler_rate_radps),
                 (m.acceleration_mps2, m.euler_acc_radps2))
        for k, (linear, angular) in enumerate(pairs):
            jets[:, 3 * k], jets[:, 3 * k + 1:3 * k + 3] = linear[:, 2], angular[:, :2]
        return self._trajectory(m.t_s, jets)

    def follow(self, t_s, actuator_m, actuator_mps, actuator_mps2) -> PlatformTrajectory:
        """The pose, twist and leg motion of the legs' motion (N, 3 each): ``follow_model``
        sample by sample (compiled, ``steps.StepLoop``), each sample's Newton started from the
        previous sample's pose; the first sample's, and any sample's whose Newton leaves the
        legs more than 1e-11 m off, from ``forward_kinematics`` (which refuses lengths that no
        pose has). A run after a fresh start covers at most twice the samples the run before kept
        (at least ``FOLLOW_MIN_RUN``), so the work stays linear in N however often the legs jump."""
        q = np.hstack([np.atleast_2d(np.asarray(v, dtype=float)) for v in (actuator_m, actuator_mps,
                                                                          actuator_mps2)])
        loop = _follow_loop(self.geometry)
        parts, k, span = [], 0, len(q)
        while k < len(q):
            x = self.forward_kinematics(q[k:k + 1, 0:3])
            _, y = loop.run(np.hstack([x[0], self.dependent_coordinates(x)[0]]), q[k:k + span],
                            np.zeros(0))
            bad = ~((y[:, 36] <= 1e-11) & (y[:, 37] <= 1e-11))
            n_kept = max(int(np.argmax(bad)) if bad.any() else len(y), 1)
            parts.append(y[:n_kept])
            k += n_kept
            span = max(2 * n_kept, self.FOLLOW_MIN_RUN)
        y = np.vstack(parts) if len(parts) > 1 else parts[0]
        cols = [y[:, i:i + 3] for i in range(0, 36, 3)]
        return PlatformTrajectory(np.asarray(t_s, dtype=float), *cols[:9], body_frame=tuple(cols[9:]))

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


@functools.lru_cache(maxsize=8)
def _follow_loop(geometry: Pneumatic3DofGeometry):
    """The compiled ``follow_model`` of ``geometry``, built once per process."""
    from workbench.steps import StepLoop

    return StepLoop(Pneumatic3Dof(geometry).follow_model())


@functools.lru_cache(maxsize=8)
def _sample_loop(geometry: Pneumatic3DofGeometry):
    """The compiled sample model of ``geometry``, built once per process (a tuning's trials build
    a platform each, with the same geometry)."""
    from workbench.steps import StepLoop

    return StepLoop(Pneumatic3Dof(geometry).sample_model())


class Pneumatic3DofSpec(ParallelPlatformSpec):
    """``[platform] type = "pneumatic_3dof"`` with its ``[limits]`` (defaults seed 001 Table 1)
    and ``[tracking]``."""

    type = "pneumatic_3dof"
    platform_tables: ClassVar[dict[str, type]] = {"": Pneumatic3DofGeometry}
    """The dataclass [platform] ("") is read into."""
    kinematics = Pneumatic3Dof
    n_actuators = len(Pneumatic3Dof.actuator_names)
    """How many actuators the per-actuator keys of [limits] and [tracking] take."""
