"""Motion platforms: desired motion -> actuator motion (inverse kinematics with derivatives)."""

from workbench.platforms.base import Platform, PlatformTrajectory
from workbench.platforms.pneumatic_3dof import Pneumatic3Dof, Pneumatic3DofGeometry

__all__ = ["Platform", "PlatformTrajectory", "Pneumatic3Dof", "Pneumatic3DofGeometry"]
