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
  a washout that asks too much shows;
- with ``[tune] max_tilt_rate_radps``: ``tilt_rate``, the peak |tilt-coordination Euler rate|
  (roll and pitch) / max_tilt_rate_radps - 1.

``[tune] margin`` m adds m to every axis-limit constraint (excess + m <= 0: peaks at most
(1 - m) x the limit, positions m x the half range inside the range), not to the tolerances or
the tilt rate; ``headroom`` undoes it for reports.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from workbench.chain import RunResult, run_study
from workbench.errors import InputError
from workbench.evaluation.fidelity import MAX_DELAY_S
from workbench.evaluation.limits import KINDS
from workbench.sources.motion import MotionSignal
from workbench.tuning.space import Objective, TuneSpec

__all__ = ["PERTURBATION", "TILT_RATE", "TrialOutcome", "check_inputs", "constraint_values", "evaluate",
           "headroom", "is_axis_limit", "metric_values", "objective_value", "peak_tilt_rate", "perturbed"]

TILT_RATE = "tilt_rate"
"""Name of the tilt-rate constraint."""


def metric_values(result: RunResult, metric: str) -> dict[str, float]:
    """Per-axis value of a ``METRICS`` entry for one run (lower is better)."""
    group, name = metric.split(".", 1)
    # Only the group asked for is computed (``RunResult`` evaluates each when first read).
    items = {"fidelity": lambda: result.fidelity, "vehicle": lambda: result.vehicle_fidelity,
             "perception": lambda: result.perception.metrics}[group]()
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


def is_axis_limit(name: str) -> bool:
    """True for an axis-limit constraint ("A1.velocity"), False for a tolerance or the tilt rate."""
    return name.rpartition(".")[2] in KINDS


def headroom(name: str, value: float, margin: float = 0.0) -> float:
    """What is left of the limit behind constraint ``name`` = ``value``, as a fraction of the limit
    (1 - peak / limit; position: distance to the range end / half range), without the design
    ``margin`` the constraint holds for axis limits. Negative when the limit itself is exceeded."""
    return (margin if is_axis_limit(name) else 0.0) - value


def peak_tilt_rate(result: RunResult) -> dict[str, float]:
    """{"roll": .., "pitch": ..}: peak |Euler rate| of the tilt coordination [rad/s] of one run
    (inf if not finite)."""
    rate = np.asarray(result.cueing.channels["tilt_euler_rate_radps"])
    out = {}
    for k, name in enumerate(("roll", "pitch")):
        column = np.abs(rate[:, k])
        out[name] = float(column.max()) if column.size and np.isfinite(column).all() else math.inf
    return out


def constraint_values(result: RunResult, margin: float = 0.0,
                      max_tilt_rate_radps: float | None = None) -> dict[str, float]:
    """{"A1.position": excess + margin, ..., "head.position_error": peak / tolerance - 1, ...,
    "tilt_rate": peak / max_tilt_rate_radps - 1} of one run (module docstring), with the study's
    tolerances (``RunResult.tolerances``); ``evaluate`` passes the spec's margin and tilt-rate bound."""
    checks = [result.limits, *result.phase_limits.values()]
    out = {}
    for j, axis in enumerate(result.platform.axes):
        for kind in KINDS:
            excess = [c.axes[j].excess(kind) for c in checks]
            if excess[0] is not None:
                out[f"{axis.name}.{kind}"] = float(max(excess)) + margin
    for check in result.tolerances:
        out[check.name] = float(check.peak / check.tolerance - 1.0)
    if max_tilt_rate_radps is not None:
        out[TILT_RATE] = max(peak_tilt_rate(result).values()) / max_tilt_rate_radps - 1.0
    return out


@functools.lru_cache(maxsize=16)
def _cached_signal(path: str, input_spec) -> MotionSignal:
    signal = input_spec.load(Path(path))
    for array in (signal.t_s, signal.specific_force_mps2, signal.angular_velocity_radps):
        array.setflags(write=False)   # shared by every trial
    return signal


def _signal(study) -> MotionSignal:
    """The study's input, loaded once per process (no tuned parameter changes an input)."""
    try:
        return _cached_signal(str(study.path), study.input)
    except TypeError:   # an input spec that cannot be a key: load it each time
        return study.load_signal()


def check_inputs(spec: TuneSpec) -> None:
    """Load every training and validation input of ``spec`` (kept for the trials of this
    process): a bad input file or an input over the memory budget is refused before the first
    trial, naming where the tune study gives that input."""
    values = spec.reference_values()
    for table in spec.training_inputs + spec.validation_inputs:
        try:
            _signal(spec.study_with(values, table))
        except InputError as exc:
            raise spec.input_error(table, exc) from None


@dataclass(frozen=True)
class TrialOutcome:
    """Aggregated objectives and constraints of one parameter set over the training inputs;
    ``peak_tilt_rate_radps``: the tilt coordination's peak roll and pitch rate over them."""

    objectives: tuple[float, ...]
    constraints: dict[str, float]
    per_input: tuple[tuple[float, ...], ...]
    peak_tilt_rate_radps: dict[str, float] = field(default_factory=dict)
    optimum: tuple[dict, ...] = ()
    """Per input, with ``evaluate(..., against_optimum=True)``: the run's [optimize] objective, the
    optimum's on that input where ``workbench optimize`` has computed it, and their ratio."""

    @property
    def feasible(self) -> bool:
        return all(v <= 0 for v in self.constraints.values())


PERTURBATION = 1e-12
"""Relative size of the noise on a perturbed copy of an input (``perturbed``)."""


def perturbed(signal: MotionSignal, seed: int) -> MotionSignal:
    """The input with its specific force and angular velocity each multiplied by 1 + e, e drawn
    from N(0, PERTURBATION^2) per sample and axis (round-off sized): a result that changes on
    such a copy hangs on round-off."""
    rng = np.random.default_rng(seed)
    noisy = lambda x: x * (1.0 + PERTURBATION * rng.standard_normal(x.shape))
    return dataclasses.replace(signal, specific_force_mps2=noisy(signal.specific_force_mps2),
                               angular_velocity_radps=noisy(signal.angular_velocity_radps))


def evaluate(spec: TuneSpec, values: dict[str, Any], inputs: tuple[dict, ...] | None = None,
             against_optimum: bool = False, perturbation: int | None = None) -> TrialOutcome:
    """Run ``values`` on ``inputs`` (default: the training inputs); ``against_optimum``: also
    give each run's objective against the optimum on its input (``TrialOutcome.optimum``);
    ``perturbation``: on copies of the inputs perturbed with that seed (``perturbed``)."""
    from workbench.optimal import objective as optimal

    inputs = spec.training_inputs if inputs is None else inputs
    per_input, constraints, tilt, optimum = [], {}, {}, []
    for table in inputs:
        study = spec.study_with(values, table)
        signal = _signal(study)
        result = run_study(study, signal if perturbation is None else perturbed(signal, perturbation))
        per_input.append(tuple(objective_value(result, o) for o in spec.objectives))
        for k, v in constraint_values(result, spec.margin, spec.max_tilt_rate_radps).items():
            constraints[k] = max(constraints.get(k, -np.inf), v)
        for k, v in peak_tilt_rate(result).items():
            tilt[k] = max(tilt.get(k, 0.0), v)
        if against_optimum:
            optimum.append(optimal.against_optimum(result))
    arr = np.array(per_input)
    agg = arr.mean(axis=0) if spec.aggregate == "mean" else arr.max(axis=0)
    return TrialOutcome(tuple(float(x) for x in agg), constraints, tuple(per_input), tilt, tuple(optimum))
