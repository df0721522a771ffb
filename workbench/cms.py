"""The serial-robot simulator chain (CyberMotion-style, seed 000): vehicle motion -> cylindrical
washout -> best-feasible-motion inverse kinematics at the control period -> joint motion ->
forward kinematics -> specific force and angular velocity felt at the head.

Study layout (besides [input] and optional [perception])::

    [cueing]
    algorithm = "cylindrical"            # fields of cueing.cylindrical.CylindricalWashoutParams
    [cueing.translational.y]             # x -> radial, y -> azimuth, z -> height
    zeta = 1.0
    omega_n_radps = 0.5
    omega_b_radps = 1.2

    [platform]
    type = "serial_robot"                # fields of platforms.serial_robot.SerialRobotGeometry
    [platform.joint_limits]              # JointLimits: six values per field
    [platform.ik]                        # IkParams; period_s is the control period (default 4 ms)

The input is resampled to the control period. The washout's start radius is the home pose's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workbench.config import build
from workbench.cueing.base import CueingResult
from workbench.cueing.cylindrical import CylindricalWashout, CylindricalWashoutParams
from workbench.errors import InputError
from workbench.evaluation.fidelity import AxisFidelity, cue_fidelity
from workbench.evaluation.limits import RangeCheck, check_ranges
from workbench.evaluation.perception import PerceptionModel, PerceptionResult, evaluate_perception
from workbench.platforms.serial_robot import IkParams, JointLimits, JointMotion, SerialRobot, SerialRobotGeometry, best_feasible_motion
from workbench.rotations import rotation_zyx, world_omega_from_euler_rates
from workbench.sources.motion import MotionSignal

__all__ = ["CmsResult", "CmsStudy", "parse_cms_study", "run_cms"]

_PLATFORM_SECTIONS = ("joint_limits", "ik")


@dataclass(frozen=True)
class CmsStudy:
    name: str
    description: str
    path: object
    input: object
    cueing: CylindricalWashoutParams
    geometry: SerialRobotGeometry
    joint_limits: JointLimits
    ik: IkParams
    perception: PerceptionModel

    @property
    def base_dir(self):
        return self.path.parent

    def make_robot(self) -> SerialRobot:
        return SerialRobot(self.geometry, self.joint_limits)

    def load_signal(self) -> MotionSignal:
        signal = self.input.load(self.path)
        if abs(signal.period_s - self.ik.period_s) > 1e-9 * self.ik.period_s:
            signal = signal.resampled(self.ik.period_s)
        return signal


def parse_cms_study(doc, path, name, description, input_spec, cueing_table, platform_table) -> CmsStudy:
    where = str(path)
    algorithm = cueing_table.pop("algorithm", "cylindrical")
    if algorithm != "cylindrical":
        raise InputError(f"{where}: cueing.algorithm: the serial robot takes 'cylindrical', got {algorithm!r}")
    if "limits" in doc or "tracking" in doc:
        raise InputError(f"{where}: the serial robot's limits are [platform.joint_limits]; remove [limits] / [tracking]")
    sections = {k: platform_table.pop(k, {}) for k in _PLATFORM_SECTIONS}
    geometry = build(SerialRobotGeometry, platform_table, f"{where}: platform")
    limits = build(JointLimits, sections["joint_limits"], f"{where}: platform.joint_limits")
    ik = build(IkParams, sections["ik"], f"{where}: platform.ik")
    try:
        robot = SerialRobot(geometry, limits)
    except RuntimeError as exc:
        raise InputError(f"{where}: platform: {exc}") from None
    lo, hi, *_ = limits.arrays()
    if not (np.all(robot.home_q > lo) and np.all(robot.home_q < hi)):
        raise InputError(f"{where}: platform.joint_limits: the home pose {np.degrees(robot.home_q).round(2).tolist()} deg "
                         "is outside the joint ranges")
    home = robot.head(robot.home_q).position_m
    cueing_table.setdefault("start_radius_m", float(math.hypot(home[0], home[1])))
    cueing_table.setdefault("start_height_m", float(home[2]))
    cueing = build(CylindricalWashoutParams, cueing_table, f"{where}: cueing")
    perception = build(PerceptionModel, doc.get("perception", {}), f"{where}: perception")
    return CmsStudy(name, description, path, input_spec, cueing, geometry, limits, ik, perception)


@dataclass(frozen=True, eq=False)
class CmsResult:
    """One run of the serial-robot chain.

    desired_*: the head motion the washout asks for (F_0); actual_*: what the joints make of it.
    desired_cues / felt_cues: (N, 6) specific force and angular velocity at the head (head frame)
    for the desired and the actual motion. joints: the limit check of every joint. perception:
    the vehicle's and the felt cues through the vestibular models of the study's [perception].
    """

    study: CmsStudy
    signal: MotionSignal
    cueing: CueingResult
    motion: JointMotion
    desired_position_m: np.ndarray
    actual_position_m: np.ndarray
    actual_euler_rad: np.ndarray
    desired_cues: np.ndarray
    felt_cues: np.ndarray
    joints: tuple[RangeCheck, ...]
    fidelity: tuple[AxisFidelity, ...]
    vehicle_fidelity: tuple[AxisFidelity, ...]
    perception: PerceptionResult

    @property
    def passed(self) -> bool:
        return all(j.passed for j in self.joints)


def run_cms(study: CmsStudy, signal: MotionSignal | None = None) -> CmsResult:
    signal = study.load_signal() if signal is None else signal
    dt = signal.period_s
    g = study.cueing.gravity_mps2
    robot = study.make_robot()
    cueing = CylindricalWashout(study.cueing).run(signal)
    m = cueing.motion
    home = robot.head(robot.home_q).position_m
    pos = home + m.position_m
    omega = world_omega_from_euler_rates(m.euler_rad, m.euler_rate_radps)
    omega_dot = np.gradient(omega, dt, axis=0)
    joints = best_feasible_motion(robot, signal.t_s, pos, m.euler_rad, m.velocity_mps, omega, m.acceleration_mps2,
                                  omega_dot, study.ik)
    rot_d = rotation_zyx(m.euler_rad)
    desired = np.hstack([np.einsum("nji,nj->ni", rot_d, m.acceleration_mps2 + [0.0, 0.0, g]),
                         np.einsum("nji,nj->ni", rot_d, omega)])
    actual_pos, actual_rot, felt = robot.felt_cues(joints.q_rad, joints.dq_radps, joints.ddq_radps2, g)
    from scipy.spatial.transform import Rotation

    actual_euler = Rotation.from_matrix(actual_rot).as_euler("ZYX")[:, ::-1]
    lo, hi, v, a, j = study.joint_limits.arrays()
    checks = check_ranges(signal.t_s, robot.joint_names, joints.q_rad, joints.dq_radps, joints.ddq_radps2,
                          joints.jerk_radps3, lo, hi, v, a, j)
    vehicle = np.hstack([signal.specific_force_mps2, signal.angular_velocity_radps])
    perception = evaluate_perception(study.perception, vehicle, felt, cueing.channels["tilt_euler_rate_radps"], dt)
    return CmsResult(study, signal, cueing, joints, pos, actual_pos, actual_euler, desired, felt, checks,
                     cue_fidelity(desired, felt, dt), cue_fidelity(vehicle, felt, dt), perception)

