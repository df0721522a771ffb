"""Judging a run: axis limits, cue fidelity, vestibular perception."""

from workbench.evaluation.fidelity import AXES, AxisFidelity, cue_fidelity
from workbench.evaluation.limits import Axis, AxisCheck, AxisLimits, LimitCheck, check_axes

__all__ = ["AXES", "Axis", "AxisCheck", "AxisFidelity", "AxisLimits", "LimitCheck", "check_axes",
           "cue_fidelity"]
