"""Motion cueing: vehicle cues -> desired platform motion."""

from workbench.cueing.base import CueingAlgorithm, CueingResult, PlatformMotion
from workbench.cueing.classical import ClassicalWashout, ClassicalWashoutParams

__all__ = ["ClassicalWashout", "ClassicalWashoutParams", "CueingAlgorithm", "CueingResult", "PlatformMotion"]
