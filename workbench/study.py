"""Study files: one TOML file names the input, the cueing algorithm, the platform and its limits.

Layout (every key is checked; unknown keys are errors)::

    name = "my_study"                    # optional, defaults to the file name
    description = "..."                  # optional

    [input]                              # exactly one of csv / telemetry / drive / step / lap
    csv = "drive.csv"                    # (workbench.sources.input)
    sample_rate_hz = 100.0

    [cueing]
    algorithm = "classical"              # a name of registry.CUEING; its parameters below it
    [cueing.translational.x]
    omega_n_radps = 2.5

    [platform]
    type = "pneumatic_3dof"              # a name of registry.PLATFORMS; its parameters below it
    rest_heave_m = 0.74
    [limits]                             # sections a platform reads besides [platform]
    stroke_m = 0.1                       # (pneumatic_3dof: [limits], [tracking])

    [tolerances]                         # optional: how far the motion made may deviate from the
    max_head_error_m = 0.05              # commanded one; keys and defaults are the platform's

    [perception]                         # optional; defaults docs/reference.md §2
    canal.x.t_l_s = 6.1                  # fields of evaluation.perception.PerceptionModel

    [optimize]                           # optional: the objective of every report and the
    weights = { wz = 0.0 }               # problem of ``workbench optimize`` (optimal.spec)

This module only dispatches: the registry maps ``platform.type`` and ``cueing.algorithm`` to
spec classes that validate their own tables; nothing here computes.
"""

from __future__ import annotations

import sys
import tomllib
import unicodedata
from dataclasses import dataclass, field
from pathlib import Path

from workbench import registry, text
from workbench.config import build, positive
from workbench.errors import InputError, shown
from workbench.evaluation.perception import PerceptionModel
from workbench.optimal.spec import OptimizeSpec
from workbench.sources.input import InputSpec

__all__ = ["Study", "load_study", "parse_study", "read_study_document"]

_COMMON_KEYS = ("name", "description", "input", "cueing", "platform", "tolerances", "perception", "optimize",
                "tune")


@dataclass(frozen=True)
class Study:
    """A parsed, validated study. ``cueing``: the algorithm's parameters (a ``registry.CUEING``
    class); ``platform``: the platform's spec (a ``registry.PLATFORMS`` class); ``tolerances``:
    bounds of the platform's deviations (its keys; its defaults where the study gives none);
    ``optimize``: the objective every report gives and ``workbench optimize`` minimises."""

    name: str
    description: str
    path: Path
    input: InputSpec
    cueing: object
    platform: object
    perception: PerceptionModel = PerceptionModel()
    tolerances: dict[str, float] = field(default_factory=dict)
    optimize: OptimizeSpec = OptimizeSpec()

    @property
    def base_dir(self) -> Path:
        return self.path.parent

    def files(self) -> tuple[Path, ...]:
        """What the study is made of: its file and its input's files (an output never replaces
        a folder that holds them)."""
        return (self.path, *self.input.files(self.path))

    def load_signal(self):
        """The study's vehicle motion (``MotionSignal``), uniformly sampled (InputError naming the file)."""
        return self.input.load(self.path)


MAX_STUDY_BYTES = 1_000_000
"""The largest study file [B] (the studies in studies/ are a few kB)."""

MAX_NAME_CHARS = 100
"""The longest study name: it names the output folder, ``results/<name>/`` (and beside it the
temporary ``.<name>-omct.tmp-<pid>@<host>-…`` folders, which must stay within a file name's 255 bytes,
hence also at most ``MAX_NAME_BYTES`` in UTF-8)."""
MAX_NAME_BYTES = 150

_NOT_IN_NAMES = '/\\<>:"|?*'   # path separators and what Windows refuses in a file name


def read_study_document(path: str | Path) -> dict:
    """The raw TOML document of a study file (InputError if unreadable, not UTF-8 text as
    ``workbench.text`` reads it, larger than ``MAX_STUDY_BYTES`` or not TOML)."""
    path = Path(path)
    source = text.read_text(path, "study file", MAX_STUDY_BYTES)
    try:
        with text.collector_paused():
            return tomllib.loads(source)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: invalid TOML: {exc}") from None
    except RecursionError:
        raise InputError(f"{path}: invalid TOML: arrays or tables nested too deeply") from None
    except ValueError:   # TOMLDecodeError is one; this is int()'s digit limit
        raise InputError(f"{path}: invalid TOML: an integer of more than {sys.get_int_max_str_digits()} "
                         "digits") from None


def _is_control(c: str) -> bool:
    return unicodedata.category(c) in ("Cc", "Cf", "Cs", "Zl", "Zp")


def _name_problem(name: str) -> str | None:
    """Why ``name`` cannot name the output folder ``results/<name>/`` on every system, or None.

    The rule: 1 to ``MAX_NAME_CHARS`` characters (at most ``MAX_NAME_BYTES`` in UTF-8), none a
    control or format character, a path separator or one of ``<>:"|?*``; not ``.`` or ``..``; no
    blank at either end."""
    if not name:
        return "it is empty"
    if len(name) > MAX_NAME_CHARS:
        return f"{len(name)} characters, at most {MAX_NAME_CHARS}"
    if len(name.encode("utf-8")) > MAX_NAME_BYTES:
        return f"{len(name.encode('utf-8'))} bytes in UTF-8, at most {MAX_NAME_BYTES}"
    for i, c in enumerate(name, start=1):
        if _is_control(c):
            return f"control character {c!r} at character {i}"
        if c in _NOT_IN_NAMES:
            return f"{c!r} at character {i} (not allowed: / \\ < > : \" | ? *)"
    if name in (".", ".."):
        return "it is a path"
    if name != name.strip():
        return "blank at its start or end"
    return None


def load_study(path: str | Path) -> Study:
    """Read and validate a study file; every problem raises one ``InputError`` naming file and key."""
    return parse_study(read_study_document(path), Path(path))


def parse_study(doc: dict, path: Path) -> Study:
    """Validate a study document; ``path`` names it in messages and anchors relative paths.

    A ``[tune]`` section is allowed and ignored here (``workbench.tuning`` reads it).
    """
    where = str(path)
    for key in ("input", "cueing", "platform"):
        if key not in doc:
            raise InputError(f"{where}: missing section [{key}]")
    platform_table = dict(_table(doc, "platform", where))
    kind = platform_table.pop("type", None)
    if not isinstance(kind, str) or kind not in registry.PLATFORMS:
        known = ", ".join(map(repr, registry.PLATFORMS))
        raise InputError(f"{where}: platform.type: expected one of {known}, got {shown(kind)}")
    spec_class = registry.platform_class(kind)
    allowed = _COMMON_KEYS + spec_class.sections
    for key in doc:
        if key not in allowed:
            raise InputError(f"{where}: unknown key '{key}' for a {kind} study "
                             f"(allowed: {', '.join(allowed)})")

    name = doc.get("name", path.stem)
    description = doc.get("description", "")
    for key, value in (("name", name), ("description", description)):
        if not isinstance(value, str):
            raise InputError(f"{where}: {key}: expected a string, got {shown(value)}")
    problem = _name_problem(name)
    if problem:
        given = "name" if "name" in doc else "name (the file's name, as the study sets none)"
        raise InputError(f"{where}: {given}: {shown(name)} is not usable as a folder name: {problem}")
    bad = next((c for c in description if _is_control(c) and c not in "\t\n\r"), None)
    if bad is not None:
        raise InputError(f"{where}: description: control character {bad!r} at character "
                         f"{description.index(bad) + 1}")

    input_spec = build(InputSpec, doc["input"], f"{where}: input")
    telemetry = input_spec.telemetry.file if input_spec.telemetry is not None else None
    for key, file in (("csv", input_spec.csv), ("telemetry.file", telemetry)):
        if file is not None and not (path.parent / file).is_file():
            what = "not a file" if (path.parent / file).exists() else "file not found"
            raise InputError(f"{where}: input.{key}: {what}: {path.parent / file}")

    cueing_table = dict(_table(doc, "cueing", where))
    algorithm = cueing_table.pop("algorithm", spec_class.default_cueing)
    if not isinstance(algorithm, str) or algorithm not in registry.CUEING:
        raise InputError(f"{where}: cueing.algorithm: unknown algorithm {shown(algorithm)} "
                         f"(available: {', '.join(map(repr, registry.CUEING))})")
    cueing = build(registry.cueing_class(algorithm), cueing_table, f"{where}: cueing")
    platform = spec_class.parse(platform_table, {k: doc[k] for k in spec_class.sections if k in doc}, where)
    perception = build(PerceptionModel, doc.get("perception", {}), f"{where}: perception")
    tolerances = _tolerances(doc.get("tolerances", {}), spec_class.tolerances, f"{where}: tolerances")
    optimize = build(OptimizeSpec, doc.get("optimize", {}), f"{where}: optimize")
    return Study(name, description, path, input_spec, cueing, platform, perception, tolerances, optimize)


def _tolerances(table, defaults: dict[str, float], where: str) -> dict[str, float]:
    """The platform's tolerance keys, each a positive number, the study's value or the default."""
    if not isinstance(table, dict):
        raise InputError(f"{where}: expected a table")
    for key in table:
        if key not in defaults:
            allowed = ", ".join(defaults) or "none for this platform"
            raise InputError(f"{where}: unknown key '{key}' (allowed: {allowed})")
    return {key: positive(table.get(key, value), f"{where}.{key}") for key, value in defaults.items()}


def _table(doc: dict, key: str, where: str) -> dict:
    value = doc[key]
    if not isinstance(value, dict):
        raise InputError(f"{where}: {key}: expected a table")
    return value
