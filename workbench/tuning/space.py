"""The ``[tune]`` section of a study: search space, objectives, sampler, inputs.

Layout::

    [tune]
    trials = 200                  # total trials (a resumed study runs only the missing ones)
    seed = 1
    sampler = "tpe"               # "tpe" (default), "cmaes", "random", "nsga2"
    timeout_s = 600               # optional wall-clock limit of one `workbench tune` call
    aggregate = "mean"            # over the training inputs: "mean" or "worst"
    margin = 0.05                 # optional design margin in [0, 0.5), default 0: see below
    max_tilt_rate_radps = 0.06    # optional: bound the tilt coordination's roll and pitch rate

    [[tune.parameter]]            # a number in [low, high] (log = true: log-uniform) ...
    path = "cueing.tilt.x.omega_n_radps"
    also = ["cueing.tilt.y.omega_n_radps"]   # optional: more paths that take the same value
    low = 1.0
    high = 6.0
    log = true
    [[tune.parameter]]            # ... or one of a list
    path = "cueing.tilt.mode"
    choices = ["exact", "small_angle"]

    [[tune.objective]]            # one, or two for a Pareto front; all minimised
    metric = "perception.rms_error"          # see METRICS
    weights = { fx = 1.0, fy = 1.0, wx = 5.0, wy = 5.0 }

    [[tune.input]]                # optional extra inputs (same form as [input]); the study's
    csv = "other_drive.csv"       # own [input] is always the first training input
    validation = true             # held out: reported for the best trial, not used in the search


Besides every axis limit, the study's [tolerances] are constraints (the motion made may deviate
from the commanded one by at most these, e.g. the serial robot's head lag ``max_head_error_m``),
the same that judge a run. Paths address keys of the study document; every trial's document is
validated by the same parser as a study file, so a parameter can only take values a study file
could hold.

``margin`` is a design margin on every axis limit: the search's constraint is excess + margin <= 0,
so a feasible set peaks at most at (1 - margin) x every velocity, acceleration and jerk limit and
stays margin x the half range inside either end of every position range (within (1 - margin) of
the half range about its centre). It holds for the search's constraints, the feasibility of the
best and the validation inputs; tolerances (head lag, tracking gap) and the tilt-rate bound keep no
margin, and a run of the study (``workbench run``, ``tuned.toml``) is judged against the limits
themselves.

``max_tilt_rate_radps`` adds the constraint ``tilt_rate`` = peak |tilt-coordination Euler rate|
(roll and pitch, over every training input) / max_tilt_rate_radps - 1. Tilt coordination is meant
to go unnoticed: the canal thresholds of the study's perception model (3.0 deg/s = 0.052 rad/s
roll, 3.6 deg/s = 0.063 rad/s pitch by default) are the natural bound.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from workbench import registry
from workbench.errors import InputError
from workbench.evaluation.fidelity import AXES
from workbench.study import Study, parse_study

__all__ = ["METRICS", "Objective", "Parameter", "TuneSpec", "parse_tune"]

METRICS = {
    "fidelity.rms_error": "RMS of felt minus scaled vehicle cue",
    "fidelity.one_minus_correlation": "1 - Pearson correlation of felt and scaled vehicle cue",
    "fidelity.abs_delay_s": "|delay| of felt behind scaled vehicle cue",
    "vehicle.rms_error": "RMS of felt minus unscaled vehicle cue",
    "vehicle.one_minus_correlation": "1 - correlation of felt and unscaled vehicle cue",
    "perception.rms_error": "RMS of perceived simulator minus perceived vehicle cue",
    "perception.one_minus_correlation": "1 - correlation of perceived cues",
    "perception.abs_delay_s": "|delay| of the perceived simulator cue",
    "perception.error_above_threshold_share": "share of time the perceived error is above threshold",
    "perception.false_cue_share": "share of time with a false cue",
}
SAMPLERS = ("tpe", "cmaes", "random", "nsga2")
AGGREGATES = ("mean", "worst")
TUNE_KEYS = ("trials", "seed", "sampler", "timeout_s", "aggregate", "margin", "max_tilt_rate_radps",
             "parameter", "objective", "input")
"""The keys of [tune] (workbench/keys.py describes each); TUNE_DEFAULTS: of those that have a default."""
TUNE_DEFAULTS = {"trials": 100, "seed": 0, "sampler": "tpe", "aggregate": "mean", "margin": 0.0}
PARAMETER_KEYS = ("path", "also", "low", "high", "log", "choices")
OBJECTIVE_KEYS = ("metric", "weights")


@dataclass(frozen=True)
class Parameter:
    """One search dimension. ``paths``: document keys set to the sampled value (dot-separated)."""

    name: str
    paths: tuple[str, ...]
    low: float | None = None
    high: float | None = None
    log: bool = False
    choices: tuple[Any, ...] | None = None


@dataclass(frozen=True)
class Objective:
    metric: str
    weights: dict[str, float]

    @property
    def label(self) -> str:
        return f"{self.metric}[" + ",".join(f"{a}:{w:g}" for a, w in self.weights.items()) + "]"


@dataclass(frozen=True)
class TuneSpec:
    """A parsed ``[tune]`` section with the study document it belongs to."""

    path: Path
    document: dict
    parameters: tuple[Parameter, ...]
    objectives: tuple[Objective, ...]
    sampler: str
    trials: int
    seed: int
    timeout_s: float | None
    aggregate: str
    training_inputs: tuple[dict, ...]
    validation_inputs: tuple[dict, ...]
    tolerances: dict[str, float]
    """The study's [tolerances] (the platform's keys, its defaults where the study gives none)."""
    margin: float = 0.0
    """Design margin on every axis limit, a fraction in [0, 0.5) (module docstring)."""
    max_tilt_rate_radps: float | None = None
    """Bound of the tilt coordination's peak roll and pitch Euler rate (None: not constrained)."""

    @property
    def name(self) -> str:
        return self.document.get("name", self.path.stem)

    def baseline_values(self) -> dict[str, Any]:
        """The values the study file itself gives each parameter (None where it gives none)."""
        return {p.name: _get(self.document, p.paths[0]) for p in self.parameters}

    def reference_values(self) -> dict[str, Any]:
        """The study file's value of every parameter, its range's low end (or first choice) where
        the file gives none: a valid point of the space."""
        base = self.baseline_values()
        return {p.name: base[p.name] if base[p.name] is not None else _first(p) for p in self.parameters}

    def files(self) -> tuple[Path, ...]:
        """The study file and every input's files."""
        values = self.reference_values()
        return (self.path, *(f for table in self.training_inputs + self.validation_inputs
                             for f in self.study_with(values, table).files()[1:]))

    def input_label(self, table: dict) -> str:
        """Where an input table of ``training_inputs`` or ``validation_inputs`` is given: "input"
        (the study's own) or "tune.input[i]"."""
        if table is self.training_inputs[0]:
            return "input"
        tables = _get(self.document, "tune.input") or []
        same = lambda t: isinstance(t, dict) and {k: v for k, v in t.items() if k != "validation"} == table
        return next((f"tune.input[{i}]" for i, t in enumerate(tables) if same(t)), "tune.input")

    def input_error(self, table: dict, exc: InputError) -> InputError:
        """``exc``, raised by an input table, named by where the file gives it (the study's own
        input's errors name it already)."""
        label = self.input_label(table)
        if label == "input":
            return exc
        text = str(exc).removeprefix(f"{self.path}: ")   # the table parsed as the study's [input]
        if text.startswith("input: "):
            return InputError(f"{self.path}: {label}: {text.removeprefix('input: ')}")
        if text.startswith("input."):
            return InputError(f"{self.path}: {label}.{text.removeprefix('input.')}")
        return InputError(f"{self.path}: {label}: {text}")

    def document_with(self, values: dict[str, Any], input_table: dict | None = None) -> dict:
        """A copy of the study document with the parameters set (and the input replaced)."""
        doc = copy.deepcopy(self.document)
        doc.pop("tune", None)
        for p in self.parameters:
            for path in p.paths:
                _set(doc, path, values[p.name])
        if input_table is not None:
            doc["input"] = copy.deepcopy(input_table)
        return doc

    def study_with(self, values: dict[str, Any], input_table: dict | None = None) -> Study:
        return parse_study(self.document_with(values, input_table), self.path)


def _get(doc: dict, path: str):
    node: Any = doc
    for key in path.split("."):
        if not isinstance(node, dict) or key not in node:
            return None
        node = node[key]
    return node


def _set(doc: dict, path: str, value) -> None:
    keys = path.split(".")
    node = doc
    for key in keys[:-1]:
        nxt = node.setdefault(key, {})
        if not isinstance(nxt, dict):
            raise InputError(f"tune parameter path '{path}': '{key}' is not a table")
        node = nxt
    node[keys[-1]] = value


def _number(table: dict, key: str, where: str, default=None, positive=False, integer=False):
    v = table.get(key, default)
    if v is None:
        return None
    ok = isinstance(v, int) if integer else isinstance(v, (int, float))
    if (isinstance(v, bool) or not ok or (isinstance(v, float) and not math.isfinite(v))
            or (positive and v <= 0)):
        kind = "a positive integer" if integer else ("a positive number" if positive else "a number")
        raise InputError(f"{where}.{key}: expected {kind}, got {v!r}")
    return v


def parse_tune(document: dict, path: Path) -> TuneSpec:
    """Validate the ``[tune]`` section of ``document``, including every parameter path's range."""
    where = f"{path}: tune"
    table = document.get("tune")
    if not isinstance(table, dict):
        raise InputError(f"{path}: no [tune] section; `workbench tune` needs one "
                         "(see workbench/tuning/space.py)")
    allowed = TUNE_KEYS
    for key in table:
        if any(key in registry.platform_class(kind).tolerances for kind in registry.PLATFORMS):
            raise InputError(f"{where}.{key}: tolerances belong to the study, so that a run is judged by "
                             "what the search was held to: move it to [tolerances]")
        if key not in allowed:
            raise InputError(f"{where}: unknown key '{key}' (allowed: {', '.join(allowed)})")
    sampler = table.get("sampler", TUNE_DEFAULTS["sampler"])
    if not isinstance(sampler, str) or sampler not in SAMPLERS:
        raise InputError(f"{where}.sampler: expected one of {', '.join(SAMPLERS)}, got {sampler!r}")
    aggregate = table.get("aggregate", TUNE_DEFAULTS["aggregate"])
    if not isinstance(aggregate, str) or aggregate not in AGGREGATES:
        raise InputError(f"{where}.aggregate: expected 'mean' or 'worst', got {aggregate!r}")
    trials = _number(table, "trials", where, TUNE_DEFAULTS["trials"], positive=True, integer=True)
    seed = _number(table, "seed", where, TUNE_DEFAULTS["seed"], integer=True)
    if not 0 <= seed < 2**32:   # the samplers' (numpy's) seed range
        raise InputError(f"{where}.seed: expected an integer from 0 to 2**32 - 1, got {seed!r}")
    timeout = _number(table, "timeout_s", where, None, positive=True)
    margin = _number(table, "margin", where, TUNE_DEFAULTS["margin"])
    if not 0 <= margin < 0.5:
        raise InputError(f"{where}.margin: expected a fraction in [0, 0.5) (0.05 keeps 5 % off every "
                         f"limit), got {margin!r}")
    max_tilt_rate = _number(table, "max_tilt_rate_radps", where, None, positive=True)

    params = tuple(_parameter(t, f"{where}.parameter[{i}]")
                   for i, t in enumerate(_array(table, "parameter", where)))
    if not params:
        raise InputError(f"{where}: give at least one [[tune.parameter]]")
    _check_paths_disjoint(params, where)
    objectives = tuple(_objective(t, f"{where}.objective[{i}]")
                       for i, t in enumerate(_array(table, "objective", where)))
    if not 1 <= len(objectives) <= 2:
        raise InputError(f"{where}.objective: give one objective, or two for a Pareto front "
                         f"(got {len(objectives)})")
    if len(objectives) == 2 and sampler == "cmaes":
        raise InputError(f"{where}.sampler: cmaes optimises one objective; use 'nsga2' or 'tpe' for two")

    training, validation = [document.get("input")], []
    for i, t in enumerate(_array(table, "input", where)):
        t = dict(t)
        flag = t.pop("validation", False)
        if not isinstance(flag, bool):
            raise InputError(f"{where}.input[{i}].validation: expected true or false")
        (validation if flag else training).append(t)
    spec = TuneSpec(path, document, params, objectives, sampler, trials, seed, timeout, aggregate,
                    tuple(training), tuple(validation), {}, float(margin),
                    None if max_tilt_rate is None else float(max_tilt_rate))
    _check_space(spec, where)   # validates the study, its [tolerances] included
    return dataclasses.replace(spec, tolerances=spec.study_with(spec.reference_values()).tolerances)


def _array(table: dict, key: str, where: str) -> list:
    value = table.get(key, [])
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise InputError(f"{where}.{key}: expected [[tune.{key}]] tables")
    return value


def _parameter(t: dict, where: str) -> Parameter:
    allowed = PARAMETER_KEYS
    for key in t:
        if key not in allowed:
            raise InputError(f"{where}: unknown key '{key}' (allowed: {', '.join(allowed)})")
    path = t.get("path")
    also = t.get("also", [])
    if (not isinstance(path, str) or not path or not isinstance(also, list)
            or not all(isinstance(a, str) for a in also)):
        raise InputError(f"{where}.path: expected a dotted key path such as 'cueing.tilt.x.omega_n_radps'")
    if path.split(".")[0] in ("name", "description", "tune", "input"):
        raise InputError(f"{where}.path: '{path}' cannot be tuned")
    paths = (path, *also)
    if "choices" in t:
        if any(k in t for k in ("low", "high", "log")):
            raise InputError(f"{where}: give either choices or low/high, not both")
        choices = t["choices"]
        if not isinstance(choices, list) or not choices:
            raise InputError(f"{where}.choices: expected a non-empty array")
        return Parameter(path, paths, choices=tuple(choices))
    low, high = _number(t, "low", where), _number(t, "high", where)
    if low is None or high is None:
        raise InputError(f"{where}: give low and high (or choices)")
    if not low < high:
        raise InputError(f"{where}: low ({low}) must be below high ({high})")
    log = t.get("log", False)
    if not isinstance(log, bool):
        raise InputError(f"{where}.log: expected true or false")
    if log and low <= 0:
        raise InputError(f"{where}: a log-scale range needs low > 0, got {low}")
    return Parameter(path, paths, float(low), float(high), log)


def _check_paths_disjoint(params: tuple[Parameter, ...], where: str) -> None:
    """Each key is set by one parameter: a path (``path`` or ``also``) given twice, or one inside
    another, would make the trials record values that were not simulated."""
    seen: dict[str, int] = {}
    for i, p in enumerate(params):
        for path in p.paths:
            for other, j in seen.items():
                if path == other or path.startswith(other + ".") or other.startswith(path + "."):
                    first = f"parameter[{j}]" if j != i else "the same parameter"
                    raise InputError(f"{where}.parameter[{i}]: '{path}' is already set by {first} "
                                     f"('{other}'); each key may be tuned by one parameter only")
            seen[path] = i


def _objective(t: dict, where: str) -> Objective:
    for key in t:
        if key not in OBJECTIVE_KEYS:
            raise InputError(f"{where}: unknown key '{key}' (allowed: metric, weights)")
    metric = t.get("metric")
    if metric not in METRICS:
        raise InputError(f"{where}.metric: expected one of {', '.join(METRICS)}, got {metric!r}")
    weights = t.get("weights", {a: 1.0 for a in AXES})
    if not isinstance(weights, dict) or not weights:
        raise InputError(f"{where}.weights: expected a table such as {{ fx = 1.0, wy = 2.0 }}")
    for axis, w in weights.items():
        if axis not in AXES:
            raise InputError(f"{where}.weights: unknown axis '{axis}' (axes: {', '.join(AXES)})")
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not (math.isfinite(w) and w >= 0):
            raise InputError(f"{where}.weights.{axis}: expected a number >= 0, got {w!r}")
    if not any(float(w) > 0 for w in weights.values()):   # every trial would score 0: no search at all
        raise InputError(f"{where}.weights: at least one weight must be positive")
    return Objective(metric, {a: float(w) for a, w in weights.items()})


def _check_space(spec: TuneSpec, where: str) -> None:
    """Every corner of the space must give a valid study (names the parameter otherwise)."""
    reference = spec.reference_values()
    for i, p in enumerate(spec.parameters):
        values = [p.low, p.high] if p.choices is None else list(p.choices)
        for v in values:
            trial = {**reference, p.name: v}
            try:
                spec.study_with(trial)
            except InputError as exc:
                raise InputError(f"{where}.parameter[{i}] ({p.name} = {v!r}): {exc}") from None
    for table in spec.training_inputs[1:] + spec.validation_inputs:
        try:
            spec.study_with(reference, table)
        except InputError as exc:
            raise spec.input_error(table, exc) from None


def _first(p: Parameter):
    return p.low if p.choices is None else p.choices[0]
