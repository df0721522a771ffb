"""The reference of every study key, generated from the definitions the study parser uses.

``reference()`` gives one ``Entry`` per key path (dotted, ``[]`` marking an array of tables:
``input.drive.maneuvers[].kind``) with the platform type or cueing algorithm it applies to, its
type, unit, default and meaning; ``markdown()`` renders it as docs/study-keys.md (``workbench
keys``) and ``json_schema()`` as a JSON Schema (draft 2020-12) of a study file for editors
(``workbench keys --format json-schema``).

Where the parser builds a dataclass (``config.build``), the keys, types and defaults come from
that dataclass exactly as ``build`` reads it (``typing.get_type_hints``, ``dataclasses.fields``;
defaults of nested tables from the parent's default instance), so a new field appears here by
itself: the input (``InputSpec`` and what it nests), every algorithm of ``registry.CUEING``, the
platforms' [platform] tables, ``[perception]``. Where a parser reads a table by hand ([limits],
[tracking], [tolerances], [tune]), the key names, choices and defaults are the module constants
that parser uses; this module adds their types and meanings, and refuses (RuntimeError) a
constant's key it has no description for, so they cannot drift apart silently.

Meanings are the definitions' own words: a field's attribute docstring, else its trailing
comment, else its ``name: ...`` entry in the class docstring; a table's is its class docstring.
A key without any of these has an empty meaning. Units come from the name's suffix
(``UNIT_SUFFIXES``, the README's convention); a key without one (``x`` in ``limit_mps2 = { x =
... }``) takes its table's.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import io
import json
import math
import re
import textwrap
import tokenize
import types
import typing
from dataclasses import dataclass, field

from workbench import registry

__all__ = ["REQUIRED", "UNIT_SUFFIXES", "Described", "Entry", "json_schema", "markdown", "reference",
           "unit_of"]

UNIT_SUFFIXES = {
    "m": "m", "mps": "m/s", "mps2": "m/s^2", "mps3": "m/s^3",
    "rad": "rad", "radps": "rad/s", "radps2": "rad/s^2", "radps3": "rad/s^3",
    "s": "s", "ms": "ms", "hz": "Hz", "1ps": "1/s", "1ps2": "1/s^2",
    "kg": "kg", "n": "N", "w": "W", "deg": "deg", "degps": "deg/s", "kph": "km/h",
}
"""Name suffix -> unit (``omega_n_radps`` is in rad/s); ``a_per_b`` is unit(a) / unit(b)."""

SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED = _Required()
"""The default of a key that must be given whenever its table is."""


@dataclass(frozen=True)
class Described:
    """A default that is not a literal value (e.g. "the [limits] value"); None as a default means
    the key is optional and has none (leaving it out means what its meaning says)."""

    text: str


@dataclass(frozen=True)
class Entry:
    """One key of a study file. ``kind``: "value", "table" or "array of tables"; ``applies_to``:
    "" (every study) or the platform type / cueing algorithm whose key it is; ``default``: a
    value, ``REQUIRED``, ``None`` (optional, no default) or ``Described``."""

    path: str
    applies_to: str
    section: str
    kind: str
    type: str
    unit: str
    default: object
    meaning: str


# -- the tree the reference and the schema are made of ---------------------------------------------


@dataclass(frozen=True)
class _Value:
    type: str
    schema: dict
    unit: str
    default: object
    meaning: str


@dataclass(frozen=True)
class _Table:
    children: dict
    meaning: str = ""
    doc: str = ""
    required: tuple[str, ...] = ()
    array: bool = False
    closed: bool = True
    extends: _Table | None = None   # takes every key of this table too (listed there, not here)
    absent: object = Described("its keys' defaults")   # what leaving the table out means
    source: tuple[str, ...] = ()   # the definitions it comes from, e.g. "workbench.sources.input.InputSpec"


@dataclass(frozen=True)
class _Section:
    title: str
    applies_to: str
    path: str
    table: _Table


def unit_of(name: str, table_unit: str = "") -> str:
    """The unit a key's name carries (``UNIT_SUFFIXES``), else its table's (``table_unit``)."""
    if "_per_" in name:
        left, right = name.rsplit("_per_", 1)
        num, den = unit_of(left), UNIT_SUFFIXES.get(right, "")
        if num and den:
            return f"{num}/({den})" if "/" in den else f"{num}/{den}"
    if "_" in name:
        unit = UNIT_SUFFIXES.get(name.rsplit("_", 1)[1], "")
        if unit:
            return unit
    return table_unit


def _value(tp, name: str, default, meaning: str, table_unit: str = "") -> _Value:
    text, schema = _type(tp)
    return _Value(text, schema, unit_of(name, table_unit), default, meaning)


def _type(tp) -> tuple[str, dict]:
    """(type as the reference words it, JSON Schema) of a ``config.build`` annotation."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):   # X | None: the key is left out for None
        (inner,) = [a for a in args if a is not type(None)]
        return _type(inner)
    if origin is typing.Literal:
        return "one of " + ", ".join(_toml(a) for a in args), {"enum": list(args)}
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            text, schema = _type(args[0])
            return f"array of {_paren(text)}", {"type": "array", "items": schema}
        parts = [_type(a) for a in args]
        if all(p == parts[0] for p in parts):
            text, schema = parts[0]
            return (f"array of {len(args)} {_paren(text)}",
                    {"type": "array", "items": schema, "minItems": len(args), "maxItems": len(args)})
        return ("array (" + ", ".join(p[0] for p in parts) + ")",
                {"type": "array", "prefixItems": [p[1] for p in parts], "items": False,
                 "minItems": len(args)})
    simple = {float: ("float", "number"), int: ("int", "integer"), bool: ("bool", "boolean"),
              str: ("string", "string")}
    if tp in simple:
        text, json_type = simple[tp]
        return text, {"type": json_type}
    raise TypeError(f"keys: unsupported annotation {tp!r}")   # config.build does not read it either


def _paren(text: str) -> str:
    return f"({text})" if " " in text else text


def _per_actuator(node, n: int):
    """A value (or every value of a table) given as one number for all actuators or one each."""
    if isinstance(node, _Table):
        return dataclasses.replace(node, children={k: _per_actuator(v, n) for k, v in node.children.items()})
    schema = {"anyOf": [node.schema, {"type": "array", "items": node.schema, "minItems": n, "maxItems": n}]}
    return dataclasses.replace(node, type=f"{_paren(node.type)} or array of {n}", schema=schema)


# -- dataclasses, as config.build reads them -----------------------------------------------------


def _dataclass(cls, default=None, table_unit: str = "", meaning: str = "") -> _Table:
    """The table ``config.build(cls, ...)`` reads; ``default``: the instance the parent's default
    holds (its values are the defaults), else the fields' own defaults."""
    hints = typing.get_type_hints(cls)
    docs = _field_docs(cls)
    children, required = {}, []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        if default is not None:
            value = getattr(default, f.name)
        elif f.default is not dataclasses.MISSING:
            value = f.default
        elif f.default_factory is not dataclasses.MISSING:
            value = f.default_factory()
        else:
            value = REQUIRED
            required.append(f.name)
        tp = _strip_optional(hints[f.name])
        text = docs.get(f.name, "")
        absent = value if value is REQUIRED or value is None else Described("its keys' defaults")
        if dataclasses.is_dataclass(tp):
            nested = value if dataclasses.is_dataclass(value) else None
            table = _dataclass(tp, nested, unit_of(f.name), text)
            children[f.name] = dataclasses.replace(table, absent=absent)
        elif (typing.get_origin(tp) is tuple and len(typing.get_args(tp)) == 2
              and typing.get_args(tp)[1] is Ellipsis and dataclasses.is_dataclass(typing.get_args(tp)[0])):
            table = _dataclass(typing.get_args(tp)[0], None, "", text)
            children[f.name] = dataclasses.replace(table, array=True,
                                                   absent=REQUIRED if value is REQUIRED else None)
        else:
            children[f.name] = _value(hints[f.name], f.name, value, text, table_unit)
    doc = _class_doc(cls)
    return _Table(children, meaning or _first_paragraph(doc), doc, tuple(required),
                  source=(f"{cls.__module__}.{cls.__qualname__}",))


def _strip_optional(tp):
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        inner = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(inner) == 1:
            return inner[0]
    return tp


@functools.cache
def _class_source(cls) -> tuple[ast.ClassDef, dict[int, str]] | None:
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return None
    node = ast.parse(source).body[0]
    tokens = tokenize.generate_tokens(io.StringIO(source).readline)
    comments = {t.start[0]: t.string.lstrip("#").strip() for t in tokens if t.type == tokenize.COMMENT}
    return node, comments


def _class_doc(cls) -> str:
    found = _class_source(cls)
    doc = ast.get_docstring(found[0]) if found else None
    return _clean(doc or "")


@functools.cache
def _field_docs(cls) -> dict[str, str]:
    """Each field's own words: its attribute docstring, else its trailing comment (comments that
    run on over the next field's line, an open parenthesis, belong to both), else its
    ``name: ...`` entry in the class docstring."""
    found = _class_source(cls)
    if found is None:
        return {}
    node, comments = found
    fields, attribute_docs = [], {}
    for i, stmt in enumerate(node.body):
        if isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name):
            name = stmt.target.id
            nxt = node.body[i + 1] if i + 1 < len(node.body) else None
            if (isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                    and isinstance(nxt.value.value, str)):
                attribute_docs[name] = _clean(nxt.value.value)
            line = " ".join(comments[k] for k in range(stmt.lineno, stmt.end_lineno + 1) if k in comments)
            fields.append((name, line))
    trailing: dict[str, str] = {}
    group: list[str] = []
    text = ""
    for name, line in fields:
        if group and not line:
            trailing.update((g, text) for g in group)
            group, text = [], ""
        if not line:
            continue
        group.append(name)
        text = f"{text} {line}".strip()
        if text.count("(") <= text.count(")"):
            trailing.update((g, text) for g in group)
            group, text = [], ""
    trailing.update((g, text) for g in group)
    entries = _docstring_entries(ast.get_docstring(node) or "", [name for name, _ in fields])
    return {name: attribute_docs.get(name) or trailing.get(name) or entries.get(name, "")
            for name, _ in fields}


def _docstring_entries(doc: str, names: list[str]) -> dict[str, str]:
    """``name: text`` (or ``a, b: text``) entries of a docstring, for the given field names; an entry
    starts a line or follows '. ' or '; ' and runs to the next entry or the end of its paragraph."""
    if not names:
        return {}
    one = "(?:" + "|".join(re.escape(n) for n in sorted(names, key=len, reverse=True)) + ")"
    start = re.compile(rf"(?:^|(?<=[.;] ))(``)?({one}(?:``)?(?:, (?:``)?{one}(?:``)?)*): ")
    out: dict[str, str] = {}
    for paragraph in re.split(r"\n\s*\n", doc):
        text = " ".join(line.strip() for line in paragraph.splitlines())
        matches = list(start.finditer(text))
        for k, m in enumerate(matches):
            end = matches[k + 1].start() if k + 1 < len(matches) else len(text)
            body = _clean(text[m.end():end]).rstrip(" ;.")
            for name in re.split(r",\s*", m.group(0).rstrip(": ").replace("``", "")):
                out.setdefault(name, body)
    return out


def _clean(text: str) -> str:
    """Docstring text as one paragraph per blank line, RST literals as Markdown code."""
    paragraphs = re.split(r"\n\s*\n", inspect.cleandoc(text))
    joined = [" ".join(line.strip() for line in p.splitlines()) for p in paragraphs]
    return "\n\n".join(p for p in joined if p).replace("``", "`")


def _first_paragraph(text: str) -> str:
    return text.split("\n\n", 1)[0]


def _module_doc(module, name: str) -> str:
    """The attribute docstring of module constant ``name`` ("" if it has none)."""
    tree = ast.parse(inspect.getsource(module))
    for stmt, nxt in zip(tree.body, tree.body[1:]):
        targets = (stmt.targets if isinstance(stmt, ast.Assign)
                   else [stmt.target] if isinstance(stmt, ast.AnnAssign) else [])
        if (any(isinstance(t, ast.Name) and t.id == name for t in targets) and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str)):
            return _clean(nxt.value.value)
    return ""


def _attribute_doc(cls, name: str) -> str:
    """The attribute docstring of class attribute ``name`` (a ClassVar, e.g. a spec's tolerances),
    from the first class of the MRO that defines it with one."""
    for klass in cls.__mro__:
        found = _class_source(klass) if name in vars(klass) else None
        body = found[0].body if found else []
        for stmt, nxt in zip(body, body[1:]):
            target = stmt.target if isinstance(stmt, ast.AnnAssign) else None
            if (isinstance(target, ast.Name) and target.id == name and isinstance(nxt, ast.Expr)
                    and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str)):
                return _clean(nxt.value.value)
    return ""


def _described(meanings: dict[str, str], keys, where: str) -> None:
    """Every key of a hand-parsed table's constant has a description here, and no other."""
    if set(meanings) != set(keys):
        raise RuntimeError(f"workbench/keys.py: the keys of {where} are {', '.join(keys)}; described here: "
                           f"{', '.join(meanings)}. Describe each key there is (and only those).")


# -- hand-parsed tables: names and defaults from the parsers' constants ---------------------------

_LIMIT_MEANINGS = {
    "stroke_m": "stroke of the leg from its rest length: its range is rest length +- stroke_m",
    "velocity_mps": "velocity limit (symmetric)",
    "acceleration_mps2": "acceleration limit (symmetric)",
}
_TRACKING_MEANINGS = {
    "tracker": "\"ideal\": the actuators follow their references exactly; \"ruckig\": jerk-limited and "
               "position-safe tracking at the study's sample period (MPC cueing and `workbench optimize` "
               "then plan within the tracker's limits, its jerk included)",
    "preview_s": "how far ahead of each sample the tracker takes the reference, at least one sample period "
                 "(default: one sample period; needs tracker = \"ruckig\")",
    "jerk_mps3": "jerk limit of the tracker",
    "park_m": "park position of the actuator, where the run starts and ends (default: its rest length)",
    "servo": "servo lag after the tracker, per actuator (needs tracker = \"ruckig\" unless kind = \"none\")",
    "stroke_m": "the tracker's stroke limit (default: the [limits] value)",
    "velocity_mps": "the tracker's velocity limit (default: the [limits] value)",
    "acceleration_mps2": "the tracker's acceleration limit (default: the [limits] value)",
}


def _limits_table(n: int) -> _Table:
    from workbench.tracking import spec

    _described(_LIMIT_MEANINGS, spec.LIMIT_KEYS, "workbench/tracking/spec.py LIMIT_KEYS")
    children = {k: _per_actuator(_value(float, k, spec.LIMIT_DEFAULTS[k], _LIMIT_MEANINGS[k]), n)
                for k in spec.LIMIT_KEYS}
    doc = ("Each leg's limits about its rest length, one number for every actuator or an array with one per "
           "actuator. Defaults: " + _module_doc(spec, "LIMIT_DEFAULTS"))
    return _Table(children, _first_paragraph(doc), doc, source=("workbench.tracking.spec.LIMIT_KEYS",
                                                                   "workbench.tracking.spec.LIMIT_DEFAULTS"))


def _tracking_table(n: int) -> _Table:
    from workbench.tracking import spec
    from workbench.tracking.servo import ServoLag

    _described(_TRACKING_MEANINGS, spec.TRACKING_KEYS, "workbench/tracking/spec.py TRACKING_KEYS")
    jerk = _module_doc(spec, "DEFAULT_JERK_MPS3")
    tracker = _value(typing.Literal[spec.TRACKERS], "tracker", spec.DEFAULT_TRACKER,
                     _TRACKING_MEANINGS["tracker"])
    made = {
        "tracker": tracker,
        "preview_s": _value(float, "preview_s", None, _TRACKING_MEANINGS["preview_s"]),
        "jerk_mps3": _per_actuator(_value(float, "jerk_mps3", spec.DEFAULT_JERK_MPS3,
                                          f"{_TRACKING_MEANINGS['jerk_mps3']}. {jerk}"), n),
        "park_m": _per_actuator(_value(float, "park_m", None, _TRACKING_MEANINGS["park_m"]), n),
        "servo": _per_actuator(_dataclass(ServoLag, meaning=_TRACKING_MEANINGS["servo"]), n),
    }
    for k in spec.LIMIT_KEYS:
        made[k] = _per_actuator(_value(float, k, Described("the [limits] value"), _TRACKING_MEANINGS[k]), n)
    doc = _first_paragraph(_clean(spec.__doc__))
    return _Table({k: made[k] for k in spec.TRACKING_KEYS}, doc, doc,
                  source=("workbench.tracking.spec.TRACKING_KEYS",))


_SECTION_TABLES = {"limits": _limits_table, "tracking": _tracking_table}
"""How a top-level section that platforms read by hand is described, by section name (the tables of
``workbench.tracking.spec``, which every parallel platform can read); the argument is the number
of actuators its per-actuator keys take (the spec's ``n_actuators``)."""


def _platform_tables(kind: str) -> dict[str, _Table]:
    """[platform] (its spec's ``platform_tables``) and every section of its spec's ``sections``."""
    spec_class = registry.platform_class(kind)
    tables = dict(spec_class.platform_tables)
    table = _dataclass(tables.pop(""))
    children = {**table.children, **{name: _dataclass(cls) for name, cls in tables.items()}}
    source = (*table.source, f"{spec_class.__module__}.{spec_class.__qualname__}.platform_tables")
    out = {"platform": dataclasses.replace(table, children=children, source=source)}
    for section in spec_class.sections:
        if section not in _SECTION_TABLES:
            raise RuntimeError(f"workbench/keys.py: {kind} reads [{section}], which has no key description; "
                               "add it to _SECTION_TABLES")
        out[section] = _SECTION_TABLES[section](spec_class.n_actuators)
    return out


def _tolerances_table(kind: str) -> _Table:
    spec_class = registry.platform_class(kind)
    meaning = _attribute_doc(spec_class, "tolerances")
    children = {k: _value(float, k, v, meaning) for k, v in spec_class.tolerances.items()}
    doc = ("How far the motion made may deviate from the motion commanded; a run's verdict and a tuning's "
           "constraints both use them.")
    source = f"{spec_class.__module__}.{spec_class.__qualname__}.tolerances"
    return _Table(children, doc, doc, source=(source,))


_TUNE_MEANINGS = {
    "trials": "total trials (a resumed study runs only the missing ones)",
    "seed": "seed of the sampler (with --jobs 1 the same seed gives the same trials)",
    "sampler": "Optuna sampler; \"nsga2\" for two objectives",
    "timeout_s": "wall-clock limit of one `workbench tune` call",
    "aggregate": "how a trial's objective combines the training inputs",
    "margin": "design margin on every axis limit, a fraction in [0, 0.5): the search keeps every peak at "
              "most (1 - margin) x its limit (workbench/tuning/space.py)",
    "max_tilt_rate_radps": "",   # TuneSpec's field docstring says it
    "parameter": "one search dimension: a number in [low, high] or one of choices",
    "objective": "one, or two for a Pareto front; all minimised",
    "input": "extra inputs, the same keys as [input] (the study's own [input] is always the first "
             "training input)",
}
_PARAMETER_MEANINGS = {
    "path": "dotted key path of the study document that takes the sampled value, e.g. "
            "`cueing.tilt.x.omega_n_radps`",
    "also": "more key paths that take the same value",
    "low": "lower end of the range",
    "high": "upper end of the range",
    "log": "sample log-uniformly (needs low > 0)",
    "choices": "the values to choose from (instead of low and high)",
}
_OBJECTIVE_MEANINGS = {
    "metric": "the metric minimised (workbench.tuning.space.METRICS)",
    "weights": "weight per cue axis, each >= 0; the axes left out do not count",
}


def _tune_table() -> _Table:
    from workbench.evaluation.fidelity import AXES
    from workbench.tuning import space

    _described(_TUNE_MEANINGS, space.TUNE_KEYS, "workbench/tuning/space.py TUNE_KEYS")
    _described(_PARAMETER_MEANINGS, space.PARAMETER_KEYS, "workbench/tuning/space.py PARAMETER_KEYS")
    _described(_OBJECTIVE_MEANINGS, space.OBJECTIVE_KEYS, "workbench/tuning/space.py OBJECTIVE_KEYS")
    spec_docs = _field_docs(space.TuneSpec)
    hints = typing.get_type_hints(space.TuneSpec)
    choices = {"sampler": space.SAMPLERS, "aggregate": space.AGGREGATES}

    def scalar(key):
        tp = typing.Literal[choices[key]] if key in choices else hints[key]
        return _value(tp, key, space.TUNE_DEFAULTS.get(key), _TUNE_MEANINGS[key] or spec_docs.get(key, ""))

    parameter = _Table({
        "path": _value(str, "path", REQUIRED, _PARAMETER_MEANINGS["path"]),
        "also": _value(tuple[str, ...], "also", [], _PARAMETER_MEANINGS["also"]),
        "low": _value(float, "low", None, _PARAMETER_MEANINGS["low"]),
        "high": _value(float, "high", None, _PARAMETER_MEANINGS["high"]),
        "log": _value(bool, "log", False, _PARAMETER_MEANINGS["log"]),
        "choices": _Value("array", {"type": "array", "minItems": 1}, "", None,
                          _PARAMETER_MEANINGS["choices"]),
    }, _TUNE_MEANINGS["parameter"], _clean(space.Parameter.__doc__), ("path",), array=True, absent=REQUIRED)
    weights_schema = {"type": "object", "propertyNames": {"enum": list(AXES)},
                      "additionalProperties": {"type": "number", "minimum": 0}}
    objective = _Table({
        "metric": _value(typing.Literal[tuple(space.METRICS)], "metric", REQUIRED,
                         _OBJECTIVE_MEANINGS["metric"]),
        "weights": _Value(f"table of float by axis ({', '.join(AXES)})", weights_schema, "",
                          {a: 1.0 for a in AXES}, _OBJECTIVE_MEANINGS["weights"]),
    }, _TUNE_MEANINGS["objective"], _TUNE_MEANINGS["objective"], ("metric",), array=True, absent=REQUIRED)
    tune_input = _Table(
        {"validation": _value(bool, "validation", False,
                              "held out: reported for the best trial, not used in the search")},
        _TUNE_MEANINGS["input"], _TUNE_MEANINGS["input"], array=True, extends=_input_table(), absent=None)
    made = {"parameter": parameter, "objective": objective, "input": tune_input}
    children = {k: made[k] if k in made else scalar(k) for k in space.TUNE_KEYS}
    doc = ("The search `workbench tune` runs (workbench/tuning/space.py); `workbench run` ignores it. "
           "Give at least one [[tune.parameter]] and one or two [[tune.objective]].")
    return _Table(children, _first_paragraph(doc), doc, source=("workbench.tuning.space.TUNE_KEYS",
                                                                             "workbench.tuning.space.TUNE_DEFAULTS"))


@functools.cache
def _input_table() -> _Table:
    from workbench.sources.input import InputSpec

    return _dataclass(InputSpec)


# -- the whole study -------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Study:
    top: _Table
    input: _Table
    algorithm: _Value
    cueing: dict
    platform_type: _Value
    platforms: dict
    sections: dict = field(default_factory=dict)
    tolerances: dict = field(default_factory=dict)
    perception: _Table | None = None
    optimize: _Table | None = None
    tune: _Table | None = None


@functools.cache
def _study() -> _Study:
    from workbench.evaluation.perception import PerceptionModel
    from workbench.optimal.spec import OptimizeSpec

    top = _Table({
        "name": _value(str, "name", Described("the file's name without .toml"),
                       "the study's name, usable as a folder name (outputs go to `results/<name>/`)"),
        "description": _value(str, "description", "", "free text"),
    }, source=("workbench.study.parse_study",))
    kinds = tuple(registry.PLATFORMS)
    defaults = {k: registry.platform_class(k).default_cueing for k in kinds}
    algorithm = _value(typing.Literal[tuple(registry.CUEING)], "algorithm",
                       Described("the platform's: " + ", ".join(f"{k}: {a}" for k, a in defaults.items())),
                       "the cueing algorithm (registry.CUEING); its parameters are the other keys of "
                       "[cueing]")
    cueing = {}
    for name in registry.CUEING:
        cls = registry.cueing_class(name)
        cueing[name] = _dataclass(cls, cls())
    platform_type = _value(typing.Literal[kinds], "type", REQUIRED,
                           "the platform (registry.PLATFORMS); its parameters are the other keys of "
                           "[platform]")
    platforms = {k: _platform_tables(k) for k in kinds}
    return _Study(top, _input_table(), algorithm, cueing, platform_type, platforms,
                  tolerances={k: _tolerances_table(k) for k in kinds},
                  perception=_dataclass(PerceptionModel, PerceptionModel()),
                  optimize=_dataclass(OptimizeSpec, OptimizeSpec()), tune=_tune_table())


def _sections() -> list[_Section]:
    s = _study()
    out = [_Section("Top level", "", "", s.top),
           _Section("[input]", "", "input", s.input),
           _Section("[cueing]", "", "cueing", _Table({"algorithm": s.algorithm}))]
    out += [_Section(f'[cueing] algorithm = "{a}"', a, "cueing", t) for a, t in s.cueing.items()]
    out.append(_Section("[platform]", "", "platform", _Table({"type": s.platform_type})))
    for kind, tables in s.platforms.items():
        out.append(_Section(f'[platform] type = "{kind}"', kind, "platform", tables["platform"]))
        out += [_Section(f"[{name}] ({kind})", kind, name, t)
                for name, t in tables.items() if name != "platform"]
    out += [_Section(f"[tolerances] ({kind})", kind, "tolerances", t) for kind, t in s.tolerances.items()]
    out += [_Section("[perception]", "", "perception", s.perception),
            _Section("[optimize]", "", "optimize", s.optimize), _Section("[tune]", "", "tune", s.tune)]
    return out


def reference() -> tuple[Entry, ...]:
    """Every key of a study file, section by section (the order of docs/study-keys.md)."""
    out = []

    def walk(table: _Table, prefix: str, section: _Section):
        for name, node in table.children.items():
            path = f"{prefix}.{name}" if prefix else name
            if isinstance(node, _Table):
                kind = "array of tables" if node.array else "table"
                out.append(Entry(path, section.applies_to, section.title, kind, kind, "", node.absent,
                                 node.meaning))
                walk(node, path + ("[]" if node.array else ""), section)
            else:
                out.append(Entry(path, section.applies_to, section.title, "value", node.type, node.unit,
                                 node.default, node.meaning))

    for section in _sections():
        walk(section.table, section.path, section)
    return tuple(out)


# -- rendering -------------------------------------------------------------------------------------


def _toml(value) -> str:
    """A value as TOML writes it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"keys: cannot write {value!r} as TOML")


def _shown_default(default) -> str:
    if default is REQUIRED:
        return "required"
    if default is None:
        return "—"
    if isinstance(default, Described):
        return f"*{default.text}*"
    return f"`{_toml(default)}`"


def _cell(text: str) -> str:
    return text.replace("\n\n", " ").replace("|", "\\|")


def markdown() -> str:
    """docs/study-keys.md: every key, a table per section."""
    suffixes = ", ".join(f"`_{s}` {u}" for s, u in UNIT_SUFFIXES.items())
    lines = [
        "# Study keys",
        "",
        "<!-- Generated by `workbench keys > docs/study-keys.md` from the definitions the study parser "
        "uses (workbench/keys.py); do not edit. -->",
        "",
        "Every key a study file can hold, generated from the definitions the parser uses (the dataclasses "
        "`config.build` fills and the key tables of the parsers that read a section by hand), so it "
        "cannot drift from them. `workbench keys --format json-schema` prints the same as a JSON Schema "
        "for editors.",
        "",
        "- **key**: the dotted path in the study document; `a.b` is key `b` of table `[a]`, `a[].b` key "
        "`b` of each `[[a]]`.",
        "- **type**: `float` accepts an integer too; `X or array of 3` is one value for every actuator or "
        "one per actuator; `inf` is TOML's infinity.",
        f"- **unit**: from the name's suffix ({suffixes}; `_a_per_b` is a/b); a key without one takes "
        "its table's (`limit_mps2.x` is in m/s^2); — where the name carries no unit.",
        "- **default**: what a key left out means; *required*: must be given when its table is; — : "
        "none (leaving it out means what its meaning says).",
        "- **meaning**: the definition's own docstring or comment (a table's: its class docstring); empty "
        "where the code gives none.",
    ]
    every = reference()
    for section in _sections():
        entries = [e for e in every if e.section == section.title]
        lines += ["", f"## {section.title}", ""]
        if section.table.doc:
            lines += [section.table.doc, ""]
        if section.table.source:
            lines += ["From " + ", ".join(f"`{s}`" for s in section.table.source) + ".", ""]
        lines += ["| key | type | unit | default | meaning |", "|---|---|---|---|---|"]
        for e in entries:
            cells = (f"`{e.path}`", _cell(e.type), e.unit or "—", _cell(_shown_default(e.default)),
                     _cell(e.meaning))
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _json_default(value):
    """The default as JSON, or None where JSON cannot hold it (infinity) or there is none."""
    if value is None or value is REQUIRED or isinstance(value, Described):
        return None
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (tuple, list)):
        items = [_json_default(v) for v in value]
        return None if any(i is None for i in items) else items
    return value


def _description(node) -> str:
    text = node.meaning.replace("\n\n", " ")
    if isinstance(node, _Value):
        if node.unit:
            text = f"{text} [{node.unit}]" if text else f"[{node.unit}]"
        default = node.default
        if isinstance(default, Described) or (default is not None and default is not REQUIRED
                                                and _json_default(default) is None):
            shown = default.text if isinstance(default, Described) else _toml(default)
            text = f"{text.rstrip('.')}. Default: {shown}." if text else f"Default: {shown}."
    return text.strip()


def _schema(node) -> dict:
    if isinstance(node, _Value):
        out = dict(node.schema)
        description = _description(node)
        if description:
            out["description"] = description
        default = _json_default(node.default)
        if default is not None:
            out["default"] = default
        return out
    children = dict(node.extends.children if node.extends else {})
    children.update(node.children)
    out = {"type": "object"}
    if node.meaning:
        out["description"] = node.meaning.replace("\n\n", " ")
    out["properties"] = {k: _schema(v) for k, v in children.items()}
    required = [*(node.extends.required if node.extends else ()), *node.required]
    if required:
        out["required"] = required
    if node.closed:
        out["additionalProperties"] = False
    if node.array:
        description = out.pop("description", "")
        return {"type": "array", **({"description": description} if description else {}), "items": out}
    return out


def json_schema() -> dict:
    """A JSON Schema (draft 2020-12) of a study file: types, choices, defaults, descriptions with
    units; unknown keys are refused wherever the parser refuses them. ``platform`` is one of the
    registered types (by ``type``), which also decides the sections, [tolerances] keys and the
    default cueing algorithm."""
    s = _study()
    defs = {}
    for name, table in s.cueing.items():
        schema = _schema(table)
        schema["properties"] = {"algorithm": {"const": name}, **schema["properties"]}
        defs[f"cueing.{name}"] = schema
    owners: dict[str, list[str]] = {}
    for kind, tables in s.platforms.items():
        schema = _schema(tables["platform"])
        schema["properties"] = {"type": {"const": kind}, **schema["properties"]}
        schema["required"] = ["type", *schema.get("required", [])]
        defs[f"platform.{kind}"] = schema
        for name in tables:
            if name != "platform":
                owners.setdefault(name, []).append(kind)
    properties = {k: _schema(v) for k, v in s.top.children.items()}
    properties["input"] = _schema(s.input)
    properties["cueing"] = {"type": "object", "description": _description(s.algorithm),
                            "properties": {"algorithm": _schema(s.algorithm)},
                            "anyOf": [{"$ref": f"#/$defs/cueing.{a}"} for a in s.cueing]}
    properties["platform"] = {"description": _description(s.platform_type),
                              "oneOf": [{"$ref": f"#/$defs/platform.{k}"} for k in s.platforms]}
    for name, kinds in owners.items():
        properties[name] = (_schema(s.platforms[kinds[0]][name]) if len(kinds) == 1
                            else {"description": f"read by platform type {', '.join(kinds)}"})
    every_tolerance = {}
    for table in s.tolerances.values():
        every_tolerance.update({k: _schema(v) for k, v in table.children.items()})
    properties["tolerances"] = {"type": "object", "description": "how far the motion made may deviate from "
                                "the motion commanded; the keys are the platform's",
                                "properties": every_tolerance}
    properties["perception"] = _schema(s.perception)
    properties["optimize"] = _schema(s.optimize)
    properties["tune"] = _schema(s.tune)
    per_platform = []
    for kind, tables in s.platforms.items():
        default = registry.platform_class(kind).default_cueing
        then = {"cueing": {"if": {"not": {"required": ["algorithm"]}},
                           "then": {"$ref": f"#/$defs/cueing.{default}"}},
                "tolerances": _schema(s.tolerances[kind])}
        for name, kinds in owners.items():
            if kind not in kinds:
                then[name] = False
            elif len(kinds) > 1:
                then[name] = _schema(tables[name])
        per_platform.append({
            "if": {"properties": {"platform": {"properties": {"type": {"const": kind}},
                                               "required": ["type"]}},
                   "required": ["platform"]},
            "then": {"properties": then}})
    return {
        "$schema": SCHEMA_DIALECT,
        "title": "workbench study file",
        "description": "Generated by `workbench keys --format json-schema` (workbench/keys.py) from the "
                       "definitions the study parser uses.",
        "type": "object",
        "required": ["input", "cueing", "platform"],
        "properties": properties,
        "additionalProperties": False,
        "allOf": per_platform,
        "$defs": defs,
    }
