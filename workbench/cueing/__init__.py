"""Motion cueing: vehicle cues -> desired platform motion."""

from workbench.cueing.base import CueingAlgorithm, CueingResult, PlatformMotion
from workbench.cueing.classical import ClassicalWashout, ClassicalWashoutParams
from workbench.cueing.cylindrical import CylindricalWashout, CylindricalWashoutParams

__all__ = [
    "ClassicalWashout", "ClassicalWashoutParams", "CueingAlgorithm", "CueingResult", "CylindricalWashout",
    "CylindricalWashoutParams", "PlatformMotion",
]
