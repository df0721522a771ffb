"""Parameter search: Optuna studies over a study file's [tune] space, limits as constraints."""

from workbench.tuning.evaluate import TrialOutcome, constraint_values, evaluate, metric_values
from workbench.tuning.runner import TuneRun, best_feasible, load_spec, run_tuning
from workbench.tuning.space import METRICS, Objective, Parameter, TuneSpec, parse_tune

__all__ = [
    "METRICS", "Objective", "Parameter", "TrialOutcome", "TuneRun", "TuneSpec", "best_feasible",
    "constraint_values", "evaluate", "load_spec", "metric_values", "parse_tune", "run_tuning",
]
