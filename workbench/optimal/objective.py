"""The objective: one number per run, the same for a washout, an MPC run and the optimum.

J = sum_a w_a mean_k (e_a,k / threshold_a)^2, e the perceived-cue error of axis a at sample k as
``perception.perception_metrics`` defines it (the rider's perceived cue against the unscaled
vehicle's, specific force as deviations from the first sample), so J = sum_a w_a (rms_a /
threshold_a)^2 with the report's ``perception`` RMS errors. ``problem`` sums the same terms
sample by sample (``error_weights``); tests/test_optimize.py holds the two equal on the optimum.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np

from workbench.cache import cache_dir, write_atomically
from workbench.evaluation.perception import PerceptionModel, perceive
from workbench.optimal.spec import OptimizeSpec

__all__ = ["OBJECTIVE_DEFINITION", "against_optimum", "error_weights", "known_optimum", "objective_terms",
           "objective_value", "optimum_key", "perceived_reference", "record_optimum"]


OBJECTIVE_DEFINITION = (
    "sum over the axes of weight x mean((perceived error / perception threshold)^2): the rider's perceived "
    "cues against the unscaled vehicle's, as perception.rms_error compares them ([optimize] weights); the "
    "optimum (workbench optimize) is the least any motion inside every limit can reach on the same input")


def error_weights(spec: OptimizeSpec, model: PerceptionModel) -> np.ndarray:
    """(6,) w_a / threshold_a^2 in ``AXES`` order: the factor of each axis' squared error."""
    return spec.weights.as_array() / model.thresholds**2


def perceived_reference(model: PerceptionModel, cues: np.ndarray, period_s: float) -> np.ndarray:
    """(N, 6) the vehicle's perceived cues of ``cues`` (N, 6) as the objective compares them:
    specific force as the deviation from its first sample, angular velocity as perceived."""
    perceived = perceive(model, cues, period_s)
    return perceived - np.concatenate([perceived[0, :3], np.zeros(3)])


def objective_terms(result, spec: OptimizeSpec) -> dict[str, float]:
    """Each axis' share of the objective of ``result`` (a ``chain.RunResult`` or ``blocks.RunSummary``)."""
    factors = error_weights(spec, result.study.perception)
    return {m.axis: float(f * m.rms_error**2)
            for m, f in zip(result.perception.metrics, factors, strict=True)}


def objective_value(result, spec: OptimizeSpec) -> float:
    """The objective of ``result`` (a ``chain.RunResult``)."""
    return float(sum(objective_terms(result, spec).values()))


# -- the optimum on an input, once computed ----------------------------------------------------

def optimum_key(study, signal) -> str:
    """What the optimum on ``signal`` depends on: the input, the platform and its limits, the
    perception models, gravity and the cost ([optimize] less the solver's own settings)."""
    return f"{_problem_key(study)}-{signal.digest}"


def _problem_key(study) -> str:
    """``optimum_key`` less the input."""
    spec = study.optimize
    return hashlib.sha256(repr((study.platform, study.perception, study.cueing.gravity_mps2, spec.weights,
                                spec.jerk_weight, spec.window_s, spec.overlap_s)).encode()).hexdigest()[:16]


def _optimum_folder(study):
    """Where the optima of ``study``'s problem on any input are kept, a file per input: a run
    whose problem has none does not hash its input (2.7 ms of a 1 kHz minute)."""
    return cache_dir("optimum") / _problem_key(study)


def _optimum_file(study, signal):
    return _optimum_folder(study) / f"{signal.digest}.json"


def record_optimum(study, signal, value: float) -> None:
    """Keep the optimum's objective for the reports of other runs on the same input (best effort:
    an unwritable cache only loses the comparison). A motion held to the cueing's desired cues
    (``[optimize] reference = "cueing"``) is not the optimum and is not kept."""
    if study.optimize.reference != "vehicle":
        return
    write_atomically(_optimum_file(study, signal),
                     lambda f: json.dump({"objective": value, "study": study.name}, f))


def known_optimum(result) -> float | None:
    """The optimum's objective on ``result``'s input and platform if ``workbench optimize`` has
    computed it on this machine (``record_optimum``), else None."""
    if not _optimum_folder(result.study).is_dir():
        return None
    try:
        return float(json.loads(_optimum_file(result.study, result.signal).read_text())["objective"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def against_optimum(result, spec: OptimizeSpec | None = None) -> dict:
    """``result``'s objective (``spec``, default its study's [optimize]), the optimum's on the
    same input where known (``known_optimum``) and their ratio (>= 1 when feasible; None when
    the optimum is unknown)."""
    value = objective_value(result, result.study.optimize if spec is None else spec)
    optimum = known_optimum(result)
    return {"objective": value, "optimum": optimum,
            "objective_vs_optimum": None if optimum is None or optimum <= 0 else value / optimum}
