"""What every motion platform offers: actuator-space inverse kinematics with exact derivatives."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from workbench.cueing.base import PlatformMotion
from workbench.rotations import rotation_zyx

__all__ = ["Platform", "PlatformTrajectory"]


@dataclass(frozen=True, eq=False)
class PlatformTrajectory:
    """The motion a platform actually makes to follow a cueing command.

    t_s: (N,) [s]. Pose of the moving frame B at its reference point in the base frame A:
    position_m, velocity_mps, acceleration_mps2 (N, 3); euler_rad (N, 3) roll, pitch, yaw (ZYX);
    angular_velocity_radps, angular_acceleration_radps2 (N, 3) in frame A.
    Actuators: actuator_m, actuator_mps, actuator_mps2 (N, n_actuators), e.g. leg lengths.
    """

    t_s: np.ndarray
    position_m: np.ndarray
    velocity_mps: np.ndarray
    acceleration_mps2: np.ndarray
    euler_rad: np.ndarray
    angular_velocity_radps: np.ndarray
    angular_acceleration_radps2: np.ndarray
    actuator_m: np.ndarray
    actuator_mps: np.ndarray
    actuator_mps2: np.ndarray

    def felt_specific_force_mps2(self, gravity_mps2: float) -> np.ndarray:
        """Specific force at the reference point in frame B: R^T (a - (0, 0, -g)), (N, 3)."""
        r = rotation_zyx(self.euler_rad)
        return np.einsum("nji,nj->ni", r, self.acceleration_mps2 + np.array([0.0, 0.0, gravity_mps2]))

    def felt_angular_velocity_radps(self) -> np.ndarray:
        """Angular velocity of frame B expressed in frame B: R^T omega, (N, 3)."""
        return np.einsum("nji,nj->ni", rotation_zyx(self.euler_rad), self.angular_velocity_radps)


class Platform(ABC):
    """A motion platform: realises a cueing command in actuator space.

    Contract (tests/test_platform_contract.py): at the neutral command every actuator sits at its
    rest position with zero rate; output is finite; forward kinematics inverts inverse
    kinematics; actuator rates and accelerations agree with finite differences.
    """

    actuator_names: tuple[str, ...]

    @property
    @abstractmethod
    def rest_actuator_m(self) -> np.ndarray:
        """(n_actuators,) actuator positions in the neutral pose [m]."""

    @abstractmethod
    def realise(self, motion: PlatformMotion) -> PlatformTrajectory:
        """Inverse kinematics of the degrees of freedom this platform has, with exact derivatives.

        Components of ``motion`` the platform cannot produce independently are dropped; the
        trajectory carries the pose the mechanism really takes (including dependent motion).
        """

    @abstractmethod
    def forward_kinematics(self, actuator_m: np.ndarray) -> np.ndarray:
        """(N, n_actuators) actuator positions -> (N, n_dof) independent coordinates."""

    @abstractmethod
    def follow(
        self, t_s: np.ndarray, actuator_m: np.ndarray, actuator_mps: np.ndarray, actuator_mps2: np.ndarray
    ) -> PlatformTrajectory:
        """Forward kinematics of motion: the trajectory the platform makes when its actuators
        move as given (pose by forward kinematics, twist and its derivative exactly)."""
