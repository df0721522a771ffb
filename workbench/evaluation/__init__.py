"""Judging a trajectory: actuator limits and cue fidelity."""

from workbench.evaluation.fidelity import AXES, AxisFidelity, cue_fidelity
from workbench.evaluation.limits import ActuatorCheck, ActuatorLimits, LimitCheck, check_limits

__all__ = ["AXES", "ActuatorCheck", "ActuatorLimits", "AxisFidelity", "LimitCheck", "check_limits", "cue_fidelity"]
