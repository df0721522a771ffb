"""Motion platforms: a cueing command -> the motion of the platform's axes and what the rider feels."""

from workbench.platforms.base import AxisMotion, Platform, Realisation

__all__ = ["AxisMotion", "Platform", "Realisation"]
