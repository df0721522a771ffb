"""One trial: run every training input, aggregate the objectives, collect the limit constraints.

Constraints (Optuna's convention, feasible when <= 0): for every actuator and every limit,
peak / limit - 1, taken over the run and its start and park phases and over all inputs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from workbench.evaluation.fidelity import MAX_DELAY_S
from workbench.pipeline import RunResult, run_study
from workbench.tuning.space import Objective, TuneSpec

__all__ = ["TrialOutcome", "constraint_values", "evaluate", "metric_values", "objective_value"]

_LIMITS = (("stroke", "peak_stroke_m", "stroke_m"), ("velocity", "peak_velocity_mps", "velocity_mps"),
           ("acceleration", "peak_acceleration_mps2", "acceleration_mps2"))


def metric_values(result: RunResult, metric: str) -> dict[str, float]:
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


def objective_value(result: RunResult, objective: Objective) -> float:
    values = metric_values(result, objective.metric)
    return float(sum(w * values[axis] for axis, w in objective.weights.items()))


def constraint_values(result: RunResult) -> dict[str, float]:
    """{"A1.stroke": peak/limit - 1, ...} over the run and its start/park phases."""
    checks = [result.limits] + (list(result.tracking.phase_limits.values()) if result.tracking else [])
    out = {}
    for j, name in enumerate(result.actuator_names):
        for label, peak_attr, limit_attr in _LIMITS:
            peak = max(getattr(c.actuators[j], peak_attr) for c in checks)
            out[f"{name}.{label}"] = float(peak / getattr(result.study.limits[j], limit_attr) - 1.0)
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
