"""One trial: run every training input, aggregate the objectives, collect the constraints.

Constraints (Optuna's convention, feasible when <= 0), the worst over all inputs, the same for
every platform:
- for every axis (actuator, joint) and every limit it has (position, velocity, acceleration,
  jerk where limited), how far beyond the limit it went as a fraction of it
  (``AxisCheck.excess``), over the run and the phases before and after it;
- for every deviation of the motion made from the motion commanded that the study bounds in
  [tolerances] (the serial robot's head lag: ``max_head_error_m``, ``max_head_error_rad``; a
  tracked 3-DOF leg's gap: ``max_gap_m``), its peak / tolerance - 1: what the run's verdict
  checks too. A robot's IK keeps the joints inside their limits by braking; its head lag is where
  a washout that asks too much shows.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from workbench.chain import RunResult, run_study
from workbench.evaluation.fidelity import MAX_DELAY_S
from workbench.evaluation.limits import KINDS
from workbench.tuning.space import Objective, TuneSpec

__all__ = ["TrialOutcome", "constraint_values", "evaluate", "metric_values", "objective_value"]


def metric_values(result: RunResult, metric: str) -> dict[str, float]:
    """Per-axis value of a ``METRICS`` entry for one run (lower is better)."""
    group, name = metric.split(".", 1)
    items = {"fidelity": result.fidelity, "vehicle": result.vehicle_fidelity,
             "perception": result.perception.metrics}[group]
    out = {}
    for item in items:
        if name == "one_minus_correlation":
            out[item.axis] = 1.0 - (item.correlation if item.correlation is not None else 0.0)
        elif name == "abs_delay_s":
            out[item.axis] = abs(item.delay_s) if item.delay_s is not None else MAX_DELAY_S
        else:
            out[item.axis] = float(getattr(item, name))
    return out


def objective_value(result: RunResult, objective: Objective) -> float:
    values = metric_values(result, objective.metric)
    return float(sum(w * values[axis] for axis, w in objective.weights.items()))


def constraint_values(result: RunResult) -> dict[str, float]:
    """{"A1.position": excess, ..., "head.position_error": peak / tolerance - 1, ...} of one run
    (module docstring), with the study's tolerances (``RunResult.tolerances``)."""
    checks = [result.limits, *result.phase_limits.values()]
    out = {}
    for j, axis in enumerate(result.platform.axes):
        for kind in KINDS:
            excess = [c.axes[j].excess(kind) for c in checks]
            if excess[0] is not None:
                out[f"{axis.name}.{kind}"] = float(max(excess))
    for check in result.tolerances:
        out[check.name] = float(check.peak / check.tolerance - 1.0)
    return out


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
        result = run_study(spec.study_with(values, table))
        per_input.append(tuple(objective_value(result, o) for o in spec.objectives))
        for k, v in constraint_values(result).items():
            constraints[k] = max(constraints.get(k, -np.inf), v)
    arr = np.array(per_input)
    agg = arr.mean(axis=0) if spec.aggregate == "mean" else arr.max(axis=0)
    return TrialOutcome(tuple(float(x) for x in agg), constraints, tuple(per_input))
