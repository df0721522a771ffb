"""Gradient refinement of a tuned parameter set with IPOPT on the CasADi model of the chain.

Decision variables: the tuned continuous parameters the model covers (the others stay at the
trial's values), within their [tune] bounds. Cost: the objective (an rms_error metric),
aggregated over the training inputs like the search (mean, or worst through an epigraph
variable). Constraints: for every input, actuator and limit, a smooth log-sum-exp upper bound of
max |x| / limit <= 1 (``ChainModel.limit_aggregates``). The refined set is then run through the
numpy simulation as an ordinary trial: it replaces the best only if every limit holds there and
the objective is lower, so refinement never worsens the result.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import optuna

from workbench.errors import InputError
from workbench.stopping import interruptible
from workbench.tuning.casadi_model import PARAMETER_PATHS, ChainModel, covers
from workbench.tuning.runner import _objective, best_feasible, is_feasible
from workbench.tuning.space import TuneSpec

__all__ = ["Refinement", "check_refinable", "refine"]


@dataclass(frozen=True)
class Refinement:
    start_trial: int
    start_objective: float
    model_objective_before: float
    model_objective_after: float
    ipopt_status: str
    iterations: int
    refined_trial: int | None
    refined_objective: float | None
    refined_feasible: bool
    accepted: bool
    variables: tuple[str, ...]


class _Progress(ca.Callback):
    """IPOPT's iteration callback: ``report(iteration, objective, worst constraint excess)``
    every iteration (excess = max(g - ubg), <= 0 when every constraint holds)."""

    def __init__(self, nx: int, ubg: np.ndarray, report):
        ca.Callback.__init__(self)
        self._nx, self._ubg, self._report, self._k = nx, np.asarray(ubg, dtype=float), report, 0
        self.construct("refine_progress", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        sizes = {"x": self._nx, "lam_x": self._nx, "f": 1, "g": self._ubg.size, "lam_g": self._ubg.size}
        return ca.Sparsity.dense(sizes.get(ca.nlpsol_out(i), 0), 1)

    def eval(self, arg):
        values = dict(zip((ca.nlpsol_out(i) for i in range(ca.nlpsol_n_out())), arg))
        g = np.asarray(values["g"]).ravel()
        excess = float(np.max(g - self._ubg)) if g.size else 0.0
        self._report(self._k, float(values["f"]), excess)
        self._k += 1
        return [0]


def _free(spec: TuneSpec) -> list:
    """The tuned continuous parameters the CasADi model has."""
    return [p for p in spec.parameters
            if p.choices is None and all(path in PARAMETER_PATHS for path in p.paths)]


def _check_objective(spec: TuneSpec) -> None:
    if len(spec.objectives) != 1:
        raise InputError(f"{spec.path}: --refine works on one objective; this study has "
                         f"{len(spec.objectives)}")
    metric = spec.objectives[0].metric
    if not metric.endswith(".rms_error"):
        raise InputError(f"{spec.path}: --refine needs a smooth objective (an rms_error metric), "
                         f"not '{metric}'")


def check_refinable(spec: TuneSpec) -> None:
    """Raise the ``InputError`` :func:`refine` would raise for ``spec`` whatever its trials find;
    called before the search: one smooth objective (an ``rms_error`` metric), a study the CasADi
    model covers (with the study file's values, a parameter it does not give at its lower bound or
    first choice) and tuned parameters the model has."""
    _check_objective(spec)
    values = {name: v if v is not None else (p.choices[0] if p.choices is not None else p.low)
              for p, (name, v) in zip(spec.parameters, spec.baseline_values().items())}
    try:
        study = spec.study_with(values)
    except InputError:  # not a study with these values: the trials will say why
        study = None
    reason = None if study is None else covers(study)
    if reason is not None:
        raise InputError(f"{spec.path}: --refine: {reason}")
    if not _free(spec):
        raise InputError(f"{spec.path}: --refine: none of the tuned parameters is in the CasADi model")


def refine(spec: TuneSpec, study: optuna.Study, max_iter: int = 60, progress=None) -> Refinement:
    """Refine the best feasible trial of ``study``; the refined set is added as a trial.
    ``progress(iteration, objective, worst constraint excess)`` is called every IPOPT iteration."""
    _check_objective(spec)
    best = best_feasible(study)
    if best is None:
        raise InputError("--refine needs a feasible trial to start from; none was found")
    reason = covers(spec.study_with(best.params))
    if reason is not None:
        raise InputError(f"--refine: {reason}")
    free = _free(spec)
    if not free:
        raise InputError("--refine: none of the tuned parameters is in the CasADi model")
    with interruptible():   # a Ctrl-C inside CasADi stops it too; not the storage's writes below
        x_opt, model_before, model_after, stats = _solved(spec, best, free, max_iter, progress)
    values = dict(best.params)
    values.update({p.name: float(v) for p, v in zip(free, x_opt)})
    study.enqueue_trial(values, user_attrs={"refined_from": best.number})
    study.optimize(_objective(spec), n_trials=1, catch=(InputError,))
    trial = study.trials[-1]
    feasible = trial.values is not None and is_feasible(trial)
    return Refinement(
        best.number, best.values[0], model_before, model_after,
        stats.get("return_status", "?"), int(stats.get("iter_count", 0)), trial.number,
        trial.values[0] if trial.values else None, feasible,
        feasible and trial.values[0] < best.values[0], tuple(p.name for p in free),
    )


def _solved(spec: TuneSpec, best: optuna.trial.FrozenTrial, free: list, max_iter: int, progress):
    """(refined values of the ``free`` parameters, the CasADi model's objective at the ``best``
    trial's values and at the refined ones, IPOPT's statistics): IPOPT on the model of every
    training input, from the best trial."""
    objective = spec.objectives[0]
    x0 = np.array([best.params[p.name] for p in free])
    lo, hi = np.array([p.low for p in free]), np.array([p.high for p in free])
    opti_x = ca.MX.sym("x", len(free))
    costs, cons = [], []
    for table in spec.training_inputs:
        st = spec.study_with(best.params, table)
        model = ChainModel(st, st.load_signal(), [p.paths for p in free])
        f = ca.Function("f", [model.pm],
                        [model.rms_objective(objective.metric, objective.weights), model.limit_aggregates()])
        c, g = f(opti_x)
        costs.append(c)
        cons.append(g)
    if spec.aggregate == "worst" and len(costs) > 1:
        t = ca.MX.sym("t")
        x_all, cost = ca.vertcat(opti_x, t), t
        g_all = ca.vertcat(*cons, *[c - t for c in costs])
        lbg = np.concatenate([-np.inf * np.ones(sum(g.shape[0] for g in cons)),
                              -np.inf * np.ones(len(costs))])
        ubg = np.concatenate([np.ones(sum(g.shape[0] for g in cons)), np.zeros(len(costs))])
        lbx, ubx = np.append(lo, -np.inf), np.append(hi, np.inf)
    else:
        x_all, cost = opti_x, sum(costs) / len(costs)
        g_all = ca.vertcat(*cons)
        lbg, ubg = -np.inf * np.ones(g_all.shape[0]), np.ones(g_all.shape[0])
        lbx, ubx = lo, hi
    options = {"ipopt.hessian_approximation": "limited-memory", "ipopt.max_iter": max_iter, "ipopt.tol": 1e-7,
               "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"}
    if progress is not None:
        callback = _Progress(x_all.shape[0], ubg, progress)   # kept alive for the solve below
        options["iteration_callback"] = callback
    solver = ca.nlpsol("refine", "ipopt", {"x": x_all, "f": cost, "g": g_all}, options)
    cost_fn = ca.Function("cost", [opti_x],
                          [sum(costs) / len(costs) if spec.aggregate == "mean"
                           else ca.mmax(ca.vertcat(*costs))])
    start = x0 if x_all.shape[0] == len(free) else np.append(x0, float(cost_fn(x0)))
    sol = solver(x0=start, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    x_opt = np.clip(np.array(sol["x"]).ravel()[: len(free)], lo, hi)
    return x_opt, float(cost_fn(x0)), float(cost_fn(x_opt)), solver.stats()
