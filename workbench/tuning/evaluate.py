"""One trial: run every training input, aggregate the objectives, collect the limit constraints.

Constraints (Optuna's convention, feasible when <= 0), the worst over all inputs:
- 3-DOF platform: for every actuator and every limit, peak / limit - 1, over the run and its
  start and park phases;
- serial robot: for every joint, -(position margin) and peak / limit - 1 of velocity,
  acceleration and jerk, and the head's peak position and orientation error behind the
  washout's path / the [tune] tolerance - 1. The IK keeps the joints inside their ranges by
  braking; the head error is where a washout that asks too much shows.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from workbench.cms import CmsResult, CmsStudy, run_cms
from workbench.evaluation.fidelity import MAX_DELAY_S
from workbench.pipeline import RunResult, run_study
from workbench.study import Study
from workbench.tuning.space import Objective, TuneSpec

__all__ = ["TrialOutcome", "constraint_values", "evaluate", "metric_values", "objective_value", "run_chain"]

_LIMITS = (("stroke", "peak_stroke_m", "stroke_m"), ("velocity", "peak_velocity_mps", "velocity_mps"),
           ("acceleration", "peak_acceleration_mps2", "acceleration_mps2"))


def metric_values(result: RunResult | CmsResult, metric: str) -> dict[str, float]:
    """Per-axis value of a ``METRICS`` entry for one run (lower is better)."""
    group, name = metric.split(".", 1)
    items = {"fidelity": result.fidelity, "vehicle": result.vehicle_fidelity, "perception": result.perception.metrics}[group]
    out = {}
    for item in items:
        if name == "one_minus_correlation":
            out[item.axis] = 1.0 - (item.correlation if item.correlation is not None else 0.0)
        elif name == "abs_delay_s":
            out[item.axis] = abs(item.delay_s) if item.delay_s is not None else MAX_DELAY_S
        else:
            out[item.axis] = float(getattr(item, name))
    return out


def objective_value(result: RunResult | CmsResult, objective: Objective) -> float:
    values = metric_values(result, objective.metric)
    return float(sum(w * values[axis] for axis, w in objective.weights.items()))


def constraint_values(result: RunResult | CmsResult, spec: TuneSpec | None = None) -> dict[str, float]:
    """{"A1.stroke": peak/limit - 1, ...} over the run and its start/park phases (3-DOF), or the
    joint and head constraints of the module docstring (serial robot; tolerances from ``spec``)."""
    if isinstance(result, CmsResult):
        return _robot_constraints(result, spec)
    checks = [result.limits] + (list(result.tracking.phase_limits.values()) if result.tracking else [])
    out = {}
    for j, name in enumerate(result.actuator_names):
        for label, peak_attr, limit_attr in _LIMITS:
            peak = max(getattr(c.actuators[j], peak_attr) for c in checks)
            out[f"{name}.{label}"] = float(peak / getattr(result.study.limits[j], limit_attr) - 1.0)
    return out


def _robot_constraints(result: CmsResult, spec: TuneSpec | None) -> dict[str, float]:
    out = {}
    for j in result.joints:
        out[f"{j.name}.position"] = -j.position_margin_pct / 100.0
        # The IK moves joints right up to their rate limits; 1e-9 relative absorbs the round-off.
        out[f"{j.name}.velocity"] = j.peak_velocity / (j.max_velocity * (1 + 1e-9)) - 1.0
        out[f"{j.name}.acceleration"] = j.peak_acceleration / (j.max_acceleration * (1 + 1e-9)) - 1.0
        out[f"{j.name}.jerk"] = j.peak_jerk / (j.max_jerk * (1 + 1e-9)) - 1.0
    err = result.motion.task_error
    tol_m = (spec or TuneSpec).max_head_error_m           # the dataclass defaults without a spec
    tol_rad = (spec or TuneSpec).max_head_error_rad
    out["head.position_error"] = float(np.linalg.norm(err[:, :3], axis=1).max() / tol_m - 1.0)
    out["head.orientation_error"] = float(np.linalg.norm(err[:, 3:], axis=1).max() / tol_rad - 1.0)
    return {k: float(v) for k, v in out.items()}


def run_chain(study: Study | CmsStudy) -> RunResult | CmsResult:
    """The study through its platform's chain."""
    return run_cms(study) if isinstance(study, CmsStudy) else run_study(study)


@dataclass(frozen=True)
class TrialOutcome:
    """Aggregated objectives and constraints of one parameter set over the training inputs."""

    objectives: tuple[float, ...]
    constraints: dict[str, float]
    per_input: tuple[tuple[float, ...], ...]

    @property
    def feasible(self) -> bool:
        return all(v <= 0 for v in self.constraints.values())


def evaluate(spec: TuneSpec, values: dict[str, Any], inputs: tuple[dict, ...] | None = None) -> TrialOutcome:
    """Run ``values`` on ``inputs`` (default: the training inputs)."""
    inputs = spec.training_inputs if inputs is None else inputs
    per_input, constraints = [], {}
    for table in inputs:
        result = run_chain(spec.study_with(values, table))
        per_input.append(tuple(objective_value(result, o) for o in spec.objectives))
        for k, v in constraint_values(result, spec).items():
            constraints[k] = max(constraints.get(k, -np.inf), v)
    arr = np.array(per_input)
    agg = arr.mean(axis=0) if spec.aggregate == "mean" else arr.max(axis=0)
    return TrialOutcome(tuple(float(x) for x in agg), constraints, tuple(per_input))
