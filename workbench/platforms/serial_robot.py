"""KR 500-class 6-axis serial robot carrying a cabin (the MPI CyberMotion Simulator, seed 000).

Kinematic model (product of exponentials, docs/reference.md §1 lengths): in the zero pose the arm is
stretched horizontally along +x of the base frame F_0 (z up):
  A1 about +z through the origin; A2 about +y through (a1, 0, h2); A3 about +y through
  (a1 + a2, 0, h2); A4 about +x through the forearm (z = h2 + a3); A5 about +y at the wrist
  centre (a1 + a2 + d4, 0, h2 + a3); A6 about +x; flange at the wrist centre + (d6, 0, 0),
  flange frame axes = F_0 axes.
with h2 = 1.045 m (axis 2 above the floor), a1 = 0.5, a2 = 1.3, a3 = 0.055, d4 = 1.025,
d6 = 0.29 m. Signs follow KUKA's for A2 and A3: A2 = -90 deg raises the upper arm vertical,
A3 = +90 deg then turns the forearm horizontal, so the data-sheet ranges apply as they are.

The cabin: the pilot's head frame F_P relative to the flange frame is ``head_rotation_rad``
(roll, pitch, yaw) and ``head_offset_m`` (in the flange frame). The default hangs the head
1.25 m below and 0.6 m ahead of the flange in the home pose, where the flange points 20.25 deg
down: ``home_q`` (A1 = A4 = A6 = 0, A2 = -83.3 deg, A3 = +68.6 deg, A5 = +35 deg, inside every
limit) puts the head at R = 2.5 m, 1.3 m above the floor, level and facing +x. A5 = 35 deg keeps
the wrist away from its singular pose (A5 = 0, where A4 and A6 align), which the tilt needs.

Forward kinematics gives the head pose, its twist and its acceleration from (q, q', q''), so
the specific force and angular velocity felt at the head follow from joint motion.

Continuity. The IK's joint motion must be a continuous function of its input, or results hang
on round-off. Two choices make it so: task gains critically damped at 3 rad/s (at 10 rad/s the
saturated loop is chaotic), and every wish strictly inside the acceleration and velocity limits,
so that the safety filter reaches it exactly instead of falling back on a zero-acceleration
target on round-off. 1e-12 relative noise on the Monza lap's input moved the reference tuned
set's objective by 0.9-2.1 % before, by about 1e-6 of itself now.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import ClassVar

import casadi as ca
import numpy as np
from scipy.spatial.transform import Rotation

from workbench.config import MAX_SIZE_M, build, check_positive, check_range, to_table
from workbench.cueing.base import PlatformMotion
from workbench.errors import InputError
from workbench.evaluation.limits import Axis, AxisLimits
from workbench.platforms import ik_native
from workbench.platforms.base import AxisMotion, Deviation, Platform, Pose, Realisation, commanded_pose
from workbench.platforms.base import felt_cues as rider_frame_cues
from workbench.platforms.box_qp import BoxSolver
from workbench.rotations import (
    euler_rates_from_body_rates,
    rotation_zyx,
    rotation_zyx_sx,
    world_omega_from_euler_rates,
)
from workbench.steps import InPlaceCall, StepLoop
from workbench.tracking.ruckig_tracker import RuckigTracker

__all__ = ["HeadState", "IkParams", "JointLimits", "JointMotion", "JointSpace", "SerialRobot",
           "SerialRobotGeometry", "best_feasible_motion"]

Vec3 = tuple[float, float, float]
Vec6 = tuple[float, float, float, float, float, float]


MAX_IK_PERIOD_S = 0.1
"""The longest control period of the robot's IK loop [s] (KUKA's RSI: 4 or 12 ms)."""
MIN_ARM_M = 0.05
"""The shortest upper arm (a2) and forearm (d4) [m]: shorter, the arm has no workspace for a cabin."""


@dataclass(frozen=True)
class SerialRobotGeometry:
    """Link lengths [m] (docs/reference.md §1) and the flange-to-head transform of the cabin."""

    axis2_height_m: float = 1.045                # h2: height of axis A2 above the floor (z in F_0)
    a1_m: float = 0.500                          # a1: x offset of axis A2 from A1 (zero pose: arm along +x)
    a2_m: float = 1.300                          # a2: x offset of axis A3 from A2 (upper arm)
    a3_m: float = 0.055                          # a3: height of the forearm axis A4 above A2 and A3
    d4_m: float = 1.025                          # d4: x offset of the wrist centre (A5) from A3
    d6_m: float = 0.290                          # d6: x offset of the flange from the wrist centre
    head_offset_m: Vec3 = (0.9956, 0.0, -0.9651)  # in the flange frame
    head_rotation_rad: Vec3 = (0.0, -0.35344, 0.0)  # roll, pitch, yaw of F_P in the flange frame
    home_head_height_m: float = 1.3              # head height above the floor in the home pose

    def __post_init__(self) -> None:
        check_positive(self, "axis2_height_m", "a1_m", "a2_m", "d4_m", "d6_m")
        for name in ("axis2_height_m", "a1_m", "a2_m", "a3_m", "d4_m", "d6_m", "home_head_height_m"):
            check_range(self, name, -MAX_SIZE_M, MAX_SIZE_M)
        for name in ("a2_m", "d4_m"):   # the upper arm and the forearm carry the reach
            check_range(self, name, MIN_ARM_M, MAX_SIZE_M)


# Joint limits (docs/reference.md §1): position ranges of the CMS MPC code where given, else the data
# sheet; velocity and acceleration of the MPC code; jerk not published: 8x the acceleration
# limit per second (unverified, configurable).
_POS_LO = (-math.radians(185), -2.1447, -0.7540, -3.0159, -0.8727, -3.0159)
_POS_HI = (math.radians(185), -0.8727, 1.5415, 3.0159, 0.8727, 3.0159)
_VEL = (1.1802, 0.9749, 1.1802, 1.2999, 1.2999, 2.0525)
_ACC = (1.6762, 1.1973, 2.1893, 0.5644, 1.6249, 1.3170)


@dataclass(frozen=True)
class JointLimits:
    """Per-axis joint limits [rad, rad/s, rad/s^2, rad/s^3]."""

    min_position_rad: Vec6 = _POS_LO       # lower end of each joint's range, A1..A6
    max_position_rad: Vec6 = _POS_HI       # upper end of each joint's range, A1..A6
    max_velocity_radps: Vec6 = _VEL        # each joint's velocity limit (symmetric)
    max_acceleration_radps2: Vec6 = _ACC   # each joint's acceleration limit (symmetric)
    max_jerk_radps3: Vec6 = tuple(8.0 * a for a in _ACC)   # jerk limit (default: 8 x acceleration limit / s)

    def __post_init__(self) -> None:
        lo, hi = np.array(self.min_position_rad), np.array(self.max_position_rad)
        if not np.all(lo < hi):
            raise InputError("robot joint limits: every min_position_rad must be below max_position_rad")
        if not np.all(np.abs(np.concatenate([lo, hi])) <= 2 * math.pi):
            raise InputError("robot joint limits: min_position_rad and max_position_rad must lie within "
                             "+-2 pi rad (one turn each way)")
        check_positive(self, "max_velocity_radps", "max_acceleration_radps2",
                       "max_jerk_radps3")

    def axis_limits(self) -> tuple[AxisLimits, ...]:
        """Joint j's limits as ``AxisLimits`` [rad, rad/s, rad/s^2, rad/s^3]."""
        return tuple(AxisLimits(*row) for row in zip(self.min_position_rad, self.max_position_rad,
                                                     self.max_velocity_radps, self.max_acceleration_radps2,
                                                     self.max_jerk_radps3))


@dataclass(frozen=True, eq=False)
class HeadState:
    """Head pose in F_0: position (3,), rotation (3, 3) (F_P -> F_0), linear velocity and
    acceleration (3,), angular velocity and acceleration (3,), all in F_0; Jacobian (6, 6) and
    the bias J' q' (6,) mapping joint rates/accelerations to (v, omega) and (a, omega')."""

    position_m: np.ndarray
    rotation: np.ndarray
    velocity_mps: np.ndarray
    acceleration_mps2: np.ndarray
    angular_velocity_radps: np.ndarray
    angular_acceleration_radps2: np.ndarray
    jacobian: np.ndarray
    bias: np.ndarray

    def felt_specific_force_mps2(self, gravity_mps2: float) -> np.ndarray:
        """f = R^T (a - (0, 0, -g)) in the head frame."""
        return self.rotation.T @ (self.acceleration_mps2 + np.array([0.0, 0.0, gravity_mps2]))

    def felt_angular_velocity_radps(self) -> np.ndarray:
        return self.rotation.T @ self.angular_velocity_radps


def _rot(axis: np.ndarray, angle):
    """Rotation by ``angle`` (CasADi SX) about the unit ``axis`` (Rodrigues)."""
    x, y, z = axis
    k = ca.DM([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return ca.SX.eye(3) + ca.sin(angle) * k + (1 - ca.cos(angle)) * (k @ k)


class SerialRobot:
    """Kinematics of the 6R arm with its cabin; joint vectors are (6,) [rad]."""

    joint_names = ("A1", "A2", "A3", "A4", "A5", "A6")

    def __init__(self, geometry: SerialRobotGeometry | None = None, limits: JointLimits | None = None):
        self.geometry = g = geometry or SerialRobotGeometry()
        self.limits = limits or JointLimits()
        self.axis_limits = self.limits.axis_limits()
        h, x2 = g.axis2_height_m, g.a1_m
        x3 = x2 + g.a2_m
        xw = x3 + g.d4_m
        zf = h + g.a3_m
        ex, ey, ez = np.eye(3)
        self._axes = np.array([ez, ey, ey, ex, ey, ex])
        self._points = np.array([[0, 0, 0], [x2, 0, h], [x3, 0, h], [x3, 0, zf], [xw, 0, zf], [xw, 0, zf]],
                                dtype=float)
        self._flange0 = np.array([xw + g.d6_m, 0.0, zf])
        self._head_rot = rotation_zyx(np.array(g.head_rotation_rad))
        self._head_off = np.array(g.head_offset_m)
        self._head_fn = self._kinematics()
        self._head_call = InPlaceCall(self._head_fn)
        self.home_q = self._find_home()

    # -- forward kinematics -----------------------------------------------------------------

    def _kinematics(self) -> ca.Function:
        """(q, dq, ddq) -> head position, rotation, velocity, acceleration, angular velocity and
        acceleration (F_0), Jacobian and bias J' q' (exact, by CasADi's forward derivative)."""
        q, dq, ddq = (ca.SX.sym(n, 6) for n in ("q", "dq", "ddq"))
        rot, trans = ca.SX.eye(3), ca.SX.zeros(3)
        axes, points = [], []
        for i in range(6):
            axes.append(rot @ self._axes[i])
            points.append(rot @ self._points[i] + trans)
            r_i = _rot(self._axes[i], q[i])   # rotation about the zero-pose axis through p_i
            trans = rot @ ((ca.SX.eye(3) - r_i) @ self._points[i]) + trans
            rot = rot @ r_i
        head_pos = rot @ (self._flange0 + self._head_off) + trans
        linear = ca.horzcat(*[ca.cross(a, head_pos - p) for a, p in zip(axes, points)])
        jac = ca.vertcat(linear, ca.horzcat(*axes))
        twist = jac @ dq
        bias = ca.jtimes(twist, q, dq)
        acc = jac @ ddq + bias
        return ca.Function("head", [q, dq, ddq], [head_pos, rot @ self._head_rot, twist[:3], acc[:3],
                                                  twist[3:], acc[3:], jac, bias])

    def head(self, q, dq=None, ddq=None) -> HeadState:
        """Head pose, twist and acceleration for joints q (and rates dq, accelerations ddq)."""
        call = self._head_call
        for buffer, x in zip(call.inputs, (q, dq, ddq)):
            buffer[:] = 0.0 if x is None else x
        call()
        return HeadState(*(x.copy() for x in call.outputs))

    def head_path(self, q, dq, ddq) -> tuple[np.ndarray, ...]:
        """For (N, 6) joint trajectories: the head's positions (N, 3), rotations (N, 3, 3),
        velocities, accelerations and angular velocities (N, 3), all in F_0."""
        y = self._path_loop.run(np.zeros(0), np.hstack([q, dq, ddq]), np.zeros(0))[1]
        rot = y[:, 3:12].reshape(-1, 3, 3)
        return y[:, 0:3], rot, y[:, 12:15], y[:, 15:18], y[:, 18:21]

    @functools.cached_property
    def _path_loop(self) -> StepLoop:
        """``_head_fn`` sample by sample for ``steps.StepLoop`` (compiled where a compiler is
        found): (no state, (q, q', q'') (18,), no coefficients) -> (no state, head position,
        rotation row by row, velocity, acceleration, angular velocity (21,))."""
        u = ca.SX.sym("u", 18)
        pos, rot, vel, acc, w, *_ = self._head_fn(u[:6], u[6:12], u[12:])
        return StepLoop(ca.Function("head_path", [ca.SX.sym("x", 0), u, ca.SX.sym("c", 0)],
                                    [ca.SX.zeros(0), ca.vertcat(pos, ca.vec(rot.T), vel, acc, w)]))

    def felt_cues(self, q, dq, ddq, gravity_mps2: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For (N, 6) joint trajectories: head positions (N, 3) and rotations (N, 3, 3) in F_0, and
        the felt specific force and angular velocity (N, 6) in the head frame."""
        pos, rot, _, acc, w = self.head_path(q, dq, ddq)
        return pos, rot, rider_frame_cues(rot, acc, w, gravity_mps2)

    def reach_excess_m(self, head_position_m: np.ndarray, head_rotation: np.ndarray) -> np.ndarray:
        """How far (N,) head poses (positions (N, 3), rotations (N, 3, 3), F_0) put the wrist
        centre outside the shell the upper arm and forearm can reach from axis A2 (radii
        |a2 - L| .. a2 + L, L = hypot(d4, a3), A1 turned toward the wrist or away from it) [m];
        <= 0 inside. Joint ranges aside: a pose outside cannot be reached by any joints."""
        g = self.geometry
        r_flange = head_rotation @ self._head_rot.T
        wrist = head_position_m - np.einsum("nij,j->ni", r_flange, np.array([g.d6_m, 0, 0]) + self._head_off)
        outer = g.a2_m + math.hypot(g.d4_m, g.a3_m)
        inner = abs(g.a2_m - math.hypot(g.d4_m, g.a3_m))
        horizontal, up = np.hypot(wrist[:, 0], wrist[:, 1]), wrist[:, 2] - g.axis2_height_m
        excess = [np.maximum(d - outer, inner - d) for d in
                  (np.hypot(horizontal - g.a1_m, up), np.hypot(horizontal + g.a1_m, up))]
        return np.minimum(*excess)

    def _find_home(self) -> np.ndarray:
        """Joints that put the head at R = 2.5 m and the home height, level and facing +x."""
        q = np.radians([0.0, -83.0, 69.0, 0.0, 35.0, 0.0])
        for _ in range(100):  # A2, A3 set the head's radius and height; A5 keeps the head level
            st = self.head(q)
            pitch = -math.asin(np.clip(st.rotation[2, 0], -1, 1))
            height = st.position_m[2] - self.geometry.home_head_height_m
            err = np.array([st.position_m[0] - 2.5, height, pitch])
            if np.max(np.abs(err)) < 1e-13:
                return q
            jac = np.vstack([st.jacobian[0, [1, 2, 4]], st.jacobian[2, [1, 2, 4]], st.jacobian[4, [1, 2, 4]]])
            q[[1, 2, 4]] -= np.clip(np.linalg.solve(jac, err), -0.2, 0.2)
        raise RuntimeError("serial robot: no home pose with the head at R = 2.5 m")


# -- inverse kinematics that realises the best feasible motion ------------------------------


@dataclass(frozen=True)
class IkParams:
    """Differential inverse kinematics at a fixed control period.

    Each period the joint accelerations minimise ||W (J q'' + J' q' - a_cmd)||^2 + damping ||q''||^2
    (a bounded least-squares problem, i.e. a QP with box constraints, solved exactly by a primal
    active set, ``box_qp``; scipy's BVLS should that not settle within 50 changes), with
    a_cmd = a_ref + kd (v_ref - v) + kp (x_ref - x) for the head's position and orientation, a_ref
    the reference's acceleration at the period's end, where the joints reach q''. The
    boxes keep every joint inside its acceleration limit, its velocity limit at the end of the
    period, and a position from which it can still brake to a stop inside its range (stopping
    distance v^2 / (2 a_max) + v (dt + a_max / j_max)). Jerk limits are honoured whenever that
    is compatible with the safety boxes; position, velocity and acceleration limits always win
    (the number of periods where jerk had to yield is reported).
    """

    period_s: float = 0.004   # control period (at most 0.1 s): one bounded least-squares problem per period
    kp_1ps2: float = 9.0    # with kd: critically damped task error at 3 rad/s (at 10 rad/s, kp 100 and
    kd_1ps: float = 6.0     # kd 20, the saturated loop is chaotic: module docstring, "Continuity")
    position_weight: float = 1.0        # weight in W of the head's position error
    orientation_weight_m: float = 1.0   # orientation errors count like position errors of 1 m * rad
    damping: float = 1e-4               # weight of the damping term ||q''||^2 of the least squares

    def __post_init__(self) -> None:
        check_positive(self, "period_s", "kp_1ps2", "kd_1ps", "position_weight",
                       "orientation_weight_m", "damping")
        if self.period_s > MAX_IK_PERIOD_S:   # 1 s resampled a 3 s input to 4 samples, unsaid
            raise InputError(f"period_s: {self.period_s:g} s is longer than {MAX_IK_PERIOD_S:g} s: an IK "
                             "loop that slow controls nothing (a robot's runs at 1-12 ms)")


@dataclass(frozen=True, eq=False)
class JointMotion:
    """(N,) times, (N, 6) joint positions, rates and accelerations, (N, 6) head task error
    (position [m], orientation [rad] in F_0), (N, 6) periods where a joint braked, and whether
    the compiled loop computed it."""

    t_s: np.ndarray
    q_rad: np.ndarray
    dq_radps: np.ndarray
    ddq_radps2: np.ndarray
    task_error: np.ndarray
    braked: np.ndarray
    compiled: bool


def _braking_bounds(q, v, lo, hi, a_max, j_max, dt):
    """Bounds (x_lo, x_hi) on q'' that keep a stop inside [lo, hi] possible after one period
    (CasADi expressions, per joint).

    Stopping distance from velocity v1 > 0 at full deceleration a: taken as
    S(v1) = v1^2 / (2 a) + c v1 with c = dt + a / j (one period for the last, partial step and the
    time the jerk limit needs to swing the acceleration round). Requiring q1 + S(v1) <= hi with
    q1 = q + (v + v1) dt / 2 gives v1^2 / (2 a) + (c + dt / 2) v1 + (q + v dt / 2 - hi) <= 0.
    Braking keeps it true: one period at -a lowers the left side by c a dt, so a safe state
    always has a safe successor.
    """
    c = ca.DM(dt + a_max / j_max + 0.5 * dt)
    a_max = ca.DM(a_max)

    def v1_max(gap):  # largest v1 with v1^2/(2a) + c v1 - gap <= 0, where gap = hi - q - v dt / 2
        disc = c * c + 2.0 * gap / a_max
        return ca.if_else(disc < 0, -ca.inf, a_max * (-c + ca.sqrt(ca.fmax(disc, 0.0))))

    x_hi = (v1_max(ca.DM(hi) - q - 0.5 * v * dt) - v) / dt
    x_lo = -(v1_max(q + 0.5 * v * dt - ca.DM(lo)) + v) / dt
    return x_lo, x_hi


def _rotation_vector(r):
    """Axis * angle [rad] of a rotation matrix (log map), CasADi expressions, any angle to pi.

    Below ~172 deg from the antisymmetric part (a series near 0); nearer pi from the quaternion
    (Shepperd: the largest of its vector components first, scalar part >= 0)."""
    cos = 0.5 * (r[0, 0] + r[1, 1] + r[2, 2] - 1.0)
    # sin(angle) * unit axis:
    axis = 0.5 * ca.vertcat(r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1])
    sin = ca.norm_2(axis)
    angle = ca.atan2(sin, cos)
    small = ca.if_else(angle < 1e-3, 1.0 + angle * angle / 6.0 + 7.0 * angle**4 / 360.0, angle / sin) * axis
    d0, d1, d2 = r[0, 0], r[1, 1], r[2, 2]
    qx = 0.5 * ca.sqrt(ca.fmax(1 + d0 - d1 - d2, 0.0))
    qy = 0.5 * ca.sqrt(ca.fmax(1 - d0 + d1 - d2, 0.0))
    qz = 0.5 * ca.sqrt(ca.fmax(1 - d0 - d1 + d2, 0.0))
    quat_x = ca.vertcat(qx, (r[0, 1] + r[1, 0]) / (4 * qx), (r[0, 2] + r[2, 0]) / (4 * qx),
                        (r[2, 1] - r[1, 2]) / (4 * qx))
    quat_y = ca.vertcat((r[0, 1] + r[1, 0]) / (4 * qy), qy, (r[1, 2] + r[2, 1]) / (4 * qy),
                        (r[0, 2] - r[2, 0]) / (4 * qy))
    quat_z = ca.vertcat((r[0, 2] + r[2, 0]) / (4 * qz), (r[1, 2] + r[2, 1]) / (4 * qz), qz,
                        (r[1, 0] - r[0, 1]) / (4 * qz))
    quat = ca.if_else(ca.logic_and(d0 >= d1, d0 >= d2), quat_x, ca.if_else(d1 >= d2, quat_y, quat_z))
    quat = ca.if_else(quat[3] < 0, -quat, quat)
    vec = quat[:3]
    near_pi = 2.0 * ca.atan2(ca.norm_2(vec), quat[3]) * vec / ca.norm_2(vec)
    return ca.if_else(cos > -0.99, small, near_pi)


@functools.lru_cache(maxsize=16)
def _ik_period(robot: SerialRobot, p: IkParams) -> ca.Function:
    """One period's problem of ``best_feasible_motion``, as one CasADi function:
    (q, q', q''_prev (6 each), reference (18: head position, ZYX Euler angles, velocity, angular
    velocity, acceleration, angular acceleration, F_0)) -> (H (6, 6), g (6), x_lo, x_hi (6),
    task error (6: position, rotation vector), A (12, 6), b (12)): the bounded least squares
    min ||A q'' - b||^2 = 0.5 q''H q'' - g'q'' + const over x_lo <= q'' <= x_hi. Built once per
    robot and IK parameters (a tuning's trials share them)."""
    dt = p.period_s
    lo, hi, v_max, a_max, j_max = _limit_arrays(robot)
    q, dq, ddq_prev = ca.SX.sym("q", 6), ca.SX.sym("dq", 6), ca.SX.sym("ddq_prev", 6)
    ref = ca.SX.sym("ref", 18)
    pos, rot, vel, _, omega, _, jac, bias = robot._head_fn(q, dq, ca.SX.zeros(6))
    e_pos = ref[0:3] - pos
    e_rot = _rotation_vector(rotation_zyx_sx(ref[3], ref[4], ref[5]) @ rot.T)
    cmd = ca.vertcat(ref[12:15] + p.kd_1ps * (ref[6:9] - vel) + p.kp_1ps2 * e_pos,
                     ref[15:18] + p.kd_1ps * (ref[9:12] - omega) + p.kp_1ps2 * e_rot)
    b_lo, b_hi = _braking_bounds(q, dq, lo, hi, a_max, j_max, dt)
    step_jerk = ca.DM(j_max * dt * (1 - 1e-6))  # strictly inside, so the target below is exactly reachable
    inside = 1 - 1e-6
    x_lo = ca.fmax(ca.fmax(ca.DM(-a_max * inside), (ca.DM(-v_max * inside) - dq) / dt),
                   ca.fmax(b_lo, ddq_prev - step_jerk))
    x_hi = ca.fmin(ca.fmin(ca.DM(a_max * inside), (ca.DM(v_max * inside) - dq) / dt),
                   ca.fmin(b_hi, ddq_prev + step_jerk))
    x_lo, x_hi = ca.fmin(x_lo, x_hi), ca.fmax(x_lo, x_hi + 1e-15)  # the step after the solve keeps it safe
    w = ca.DM(np.diag([p.position_weight] * 3 + [p.orientation_weight_m] * 3))
    a_mat = ca.vertcat(w @ jac, math.sqrt(p.damping) * ca.DM.eye(6))
    b_vec = ca.vertcat(w @ (cmd - bias), ca.DM.zeros(6))
    return ca.Function("ik_period", [q, dq, ddq_prev, ref],
                       [a_mat.T @ a_mat, a_mat.T @ b_vec, x_lo, x_hi, ca.vertcat(e_pos, e_rot), a_mat, b_vec])


def best_feasible_motion(robot: SerialRobot, t_s, head_position_m, head_euler_rad, head_velocity_mps,
                         head_angular_velocity_radps, head_acceleration_mps2,
                         head_angular_acceleration_radps2, params: IkParams | None = None, q0=None,
                         compiled: bool | None = None) -> JointMotion:
    """Joint motion tracking a head reference (all arrays (N, 3) in F_0, sampled every
    ``params.period_s``) as closely as the joint limits allow, from rest at ``q0`` (default home).

    ``compiled``: run the loop compiled (``ik_native``; True: required, None: when it can be
    built, False: the Python loop below, which computes the same motion)."""
    from scipy.optimize import lsq_linear

    p = params or IkParams()
    dt = p.period_s
    n = len(t_s)
    q = (robot.home_q if q0 is None else np.asarray(q0, dtype=float)).copy()
    dq = np.zeros(6)
    ddq_prev = np.zeros(6)
    out_q, out_dq, out_ddq = np.empty((n, 6)), np.empty((n, 6)), np.empty((n, 6))
    err = np.empty((n, 6))
    braked = np.zeros((n, 6), dtype=bool)
    reference = (head_position_m, head_euler_rad, head_velocity_mps, head_angular_velocity_radps,
                 head_acceleration_mps2, head_angular_acceleration_radps2)
    refs = np.hstack([np.asarray(x, dtype=float) for x in reference])
    # The wish is the acceleration at the period's end: feed forward the reference's there (the
    # last sample's own). On a smooth reference this cuts the settled lag five times.
    refs[:-1, 12:] = refs[1:, 12:]
    period_fn = _ik_period(robot, p)
    lib = ik_native.load(period_fn) if compiled is not False else None
    if compiled and lib is None:
        raise RuntimeError("the compiled IK loop cannot be built here (needs g++ and the ruckig wheel's "
                           "headers)")
    period = InPlaceCall(period_fn)
    q_in, dq_in, ddq_in, ref_in = period.inputs
    h, g, x_lo, x_hi, task_error, a_mat, b_vec = period.outputs
    if lib is not None:
        loop = ik_native.CompiledIk(lib, np.array([lim.row() for lim in robot.axis_limits]), dt)
        state, flags = np.concatenate([q, dq, ddq_prev]), np.zeros((n, 6), dtype=np.uint8)
        k, wish = 0, None
        while (k := loop.run(k, state, refs, wish, (out_q, out_dq, out_ddq, err, flags))) != n:
            if k < 0:
                raise RuntimeError(f"ruckig could not stop a joint in period {-1 - k}")
            # Period k's active-set iteration did not settle: the general solver, as below.
            q_in[:], dq_in[:], ddq_in[:], ref_in[:] = state[:6], state[6:12], state[12:], refs[k]
            period()
            wish = np.clip(lsq_linear(a_mat, b_vec, bounds=(x_lo, x_hi), method="bvls").x, x_lo, x_hi)
        t = np.asarray(t_s, dtype=float)
        return JointMotion(t, out_q, out_dq, out_ddq, err, flags.astype(bool), True)
    solve = BoxSolver(h, g, x_lo, x_hi)
    joints = RuckigTracker(robot.axis_limits, dt)
    for k in range(n):
        q_in[:], dq_in[:], ddq_in[:], ref_in[:] = q, dq, ddq_prev, refs[k]
        period()
        err[k] = task_error
        wish = solve()
        if wish is None:   # the active-set iteration did not settle: the general solver
            wish = np.clip(lsq_linear(a_mat, b_vec, bounds=(x_lo, x_hi), method="bvls").x, x_lo, x_hi)
        out_q[k], out_dq[k], out_ddq[k] = q, dq, ddq_prev
        # The wish as a state one period ahead, reached with constant jerk (inside its box).
        jerk = (wish - ddq_prev) / dt
        target_v = dq + 0.5 * (ddq_prev + wish) * dt
        target_q = q + dq * dt + 0.5 * ddq_prev * dt * dt + jerk * dt**3 / 6
        q, dq, ddq_prev, braked[k] = joints.step_all(q, dq, ddq_prev, target_q, target_v, wish)
    return JointMotion(np.asarray(t_s, dtype=float), out_q, out_dq, out_ddq, err, braked, False)


def _limit_arrays(robot: SerialRobot) -> tuple[np.ndarray, ...]:
    """(6,) arrays of q_min, q_max, v_max, a_max, j_max over the joints."""
    return tuple(np.array(col) for col in zip(*(lim.row() for lim in robot.axis_limits)))


# -- the robot in the chain ------------------------------------------------------------------


@functools.lru_cache(maxsize=8)
def robot_kinematics(geometry: SerialRobotGeometry, limits: JointLimits) -> SerialRobot:
    """The robot for a geometry and joint limits, built once per process (CasADi graphs, home
    pose): parsing, running and reporting a study share it, and so do a tuning's trials."""
    try:
        return SerialRobot(geometry, limits)
    except RuntimeError as exc:
        raise InputError(f"platform: {exc}") from None


@dataclass(frozen=True)
class SerialRobotSpec:
    """``[platform] type = "serial_robot"``: geometry, ``[platform.joint_limits]`` and
    ``[platform.ik]`` (the control period and the IK's gains)."""

    geometry: SerialRobotGeometry
    joint_limits: JointLimits
    ik: IkParams

    type = "serial_robot"
    platform_tables: ClassVar[dict[str, type]] = {"": SerialRobotGeometry, "joint_limits": JointLimits,
                                                  "ik": IkParams}
    """The dataclass [platform] ("") and each of its sub-tables is read into."""
    sections = ()
    default_cueing = "cylindrical"
    tolerances: ClassVar[dict[str, float]] = {"max_head_error_m": 0.05, "max_head_error_rad": 0.05}
    """Tolerances of the head's lag behind the commanded path [m, rad] ([tolerances] keys, with
    defaults): the IK keeps the joints inside their limits by braking, so a washout that asks
    too much shows as lag."""

    @classmethod
    def parse(cls, platform: dict, sections: dict, where: str) -> SerialRobotSpec:
        """Validate ``[platform]`` (without ``type``); the home pose must lie inside the joint ranges."""
        platform = dict(platform)
        subtables = {k: c for k, c in cls.platform_tables.items() if k}
        tables = {k: platform.pop(k, {}) for k in subtables}
        geometry = build(cls.platform_tables[""], platform, f"{where}: platform")
        limits, ik = (build(c, tables[k], f"{where}: platform.{k}") for k, c in subtables.items())
        try:
            robot = robot_kinematics(geometry, limits)
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from None
        inside = all(lim.min_position < q < lim.max_position
                     for q, lim in zip(robot.home_q, robot.axis_limits))
        if not inside:
            raise InputError(f"{where}: platform.joint_limits: the home pose "
                             f"{np.degrees(robot.home_q).round(2).tolist()} deg is outside the joint ranges")
        return cls(geometry, limits, ik)

    def build(self) -> SerialRobotPlatform:
        return SerialRobotPlatform(robot_kinematics(self.geometry, self.joint_limits), self.ik)

    def as_table(self) -> dict:
        return {"type": self.type, **to_table(self.geometry), "joint_limits": to_table(self.joint_limits),
                "ik": to_table(self.ik),
                "home_q_rad": robot_kinematics(self.geometry, self.joint_limits).home_q.tolist()}


def _euler(rotation: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations -> (N, 3) roll, pitch, yaw (ZYX, ``rotations.rotation_zyx``'s convention)."""
    return Rotation.from_matrix(rotation).as_euler("ZYX")[:, ::-1]


class JointSpace:
    """The robot as an optimal-control stage plans it (``optimal.stage``): its degrees of freedom
    are the joints' offsets from the home pose [rad], and its "legs" (the limited axes) are the
    joints themselves."""

    def __init__(self, robot: SerialRobot):
        self.robot = robot
        self.realised_dofs = robot.joint_names

    def symbolic_joints(self, q, dq, ddq, gravity_mps2: float):
        """CasADi: offsets from home, rates and accelerations (6 each) -> (joints (18,): positions,
        rates, accelerations; felt cues (6,): f = R^T (a + (0, 0, g)) and R^T omega at the head)."""
        home = ca.DM(self.robot.home_q)
        _, rot, _, acc, omega, *_ = self.robot._head_fn(home + q, dq, ddq)
        felt = ca.vertcat(rot.T @ (acc + ca.DM([0.0, 0.0, gravity_mps2])), rot.T @ omega)
        return ca.vertcat(home + q, dq, ddq), felt

    def planned(self, t_s: np.ndarray, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray):
        """A joint-space plan ((N, 6) offsets from home, rates, accelerations) as (its head path,
        a command relative to the home pose with the tilt-rate channel (N, 3) = the head's roll
        and pitch rates; the joints' motion)."""
        robot, joints = self.robot, self.robot.home_q + q
        pos, rot, vel, acc, omega = robot.head_path(joints, dq, ddq)
        euler = _euler(rot)
        rate = euler_rates_from_body_rates(euler, np.einsum("nji,nj->ni", rot, omega))
        motion = PlatformMotion(t_s, pos - robot.head(robot.home_q).position_m, vel, acc, euler, rate,
                                np.gradient(rate, float(t_s[1] - t_s[0]), axis=0))
        tilt_rate = np.column_stack([rate[:, :2], np.zeros(len(t_s))])
        return motion, tilt_rate, AxisMotion(t_s, joints, dq, ddq)


class SerialRobotPlatform(Platform):
    """The robot in the chain: the head follows home + the command through
    ``best_feasible_motion`` at the IK's control period; the joints are the axes."""

    axis_kind = "joint"

    def __init__(self, robot: SerialRobot, ik: IkParams):
        self.robot, self.ik = robot, ik
        self.control_period_s = ik.period_s
        self.kinematics = JointSpace(robot)
        self.axes = tuple(Axis(name, f"q{j + 1}", "rad", float(robot.home_q[j]), lim)
                          for j, (name, lim) in enumerate(zip(robot.joint_names, robot.axis_limits)))

    @property
    def neutral_position_m(self) -> np.ndarray:
        return self.robot.head(self.robot.home_q).position_m

    def realise(self, motion: PlatformMotion, gravity_mps2: float) -> Realisation:
        robot, m = self.robot, motion
        dt = float((m.t_s[-1] - m.t_s[0]) / (len(m.t_s) - 1))
        target = commanded_pose(self.neutral_position_m, m)
        omega = world_omega_from_euler_rates(m.euler_rad, m.euler_rate_radps)
        joints = best_feasible_motion(robot, m.t_s, target.position_m, m.euler_rad, m.velocity_mps, omega,
                                      m.acceleration_mps2, np.gradient(omega, dt, axis=0), self.ik)
        err = joints.task_error
        lag = (np.linalg.norm(err[:, :3], axis=1), np.linalg.norm(err[:, 3:], axis=1))
        ik = "compiled (ik_loop.cpp)" if joints.compiled else "Python"
        return self._realisation(AxisMotion(m.t_s, joints.q_rad, joints.dq_radps, joints.ddq_radps2),
                                 gravity_mps2, target, lag, joints.braked,
                                 f"best feasible motion every {self.ik.period_s:g} s, {ik}")

    def realise_axes(self, motion: AxisMotion, gravity_mps2: float) -> Realisation:
        """The joints move as given (a joint-space plan): the head's path is their forward
        kinematics, commanded and made alike (no lag)."""
        zero = np.zeros(len(motion.t_s))
        return self._realisation(motion, gravity_mps2, None, (zero, zero), None, "none: joints as planned")

    def _realisation(self, joints: AxisMotion, gravity_mps2: float, target: Pose | None, lag, braked,
                     ik: str) -> Realisation:
        """The run's realisation from the joints' motion: felt cues and pose by forward kinematics,
        ``target`` the commanded pose (None: the pose made), ``lag`` the head's position and
        orientation error series [m, rad]."""
        position, rotation, felt = self.robot.felt_cues(joints.position, joints.velocity, joints.acceleration,
                                                        gravity_mps2)
        pose = Pose(position, _euler(rotation))
        target = pose if target is None else target
        deviations = {"head.position_error": Deviation(lag[0], "m", "max_head_error_m"),
                      "head.orientation_error": Deviation(lag[1], "rad", "max_head_error_rad")}
        return Realisation(joints, felt, pose, target, deviations=deviations, braking=braked,
                           code_path={"ik": ik},
                           diagnostics={"reach": self._reach(joints.t_s, target.position_m,
                                                             target.euler_rad)})

    def _reach(self, t_s: np.ndarray, position_m: np.ndarray, euler_rad: np.ndarray) -> dict:
        """Where the commanded head path leaves the arm's reach (``SerialRobot.reach_excess_m``)."""
        excess = self.robot.reach_excess_m(position_m, rotation_zyx(euler_rad))
        k = int(np.argmax(excess))
        dt = float(t_s[-1] - t_s[0]) / max(len(t_s) - 1, 1)
        figures = {"commanded_outside_s": float(np.count_nonzero(excess > 0) * dt),
                   "commanded_outside_share": float(np.mean(excess > 0)),
                   "worst_excess_m": max(float(excess[k]), 0.0)}
        return figures | ({"worst_at_s": float(t_s[k])} if excess[k] > 0 else {})
