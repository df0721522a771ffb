"""The study-key reference (workbench/keys.py): the committed page is current, known keys read right,
the JSON Schema accepts every study file, and every key it lists is one the parser accepts with the
default it states."""

import copy
import json
import math
import os
import subprocess
import sys
import tomllib

import pytest
import tomli_w
from conftest import ROOT, STUDIES

from workbench import keys, registry
from workbench.errors import InputError
from workbench.platforms.pneumatic_3dof import Pneumatic3Dof
from workbench.platforms.stewart_6dof import Stewart6Dof
from workbench.study import parse_study
from workbench.tuning.space import parse_tune

PAGE = ROOT / "docs" / "study-keys.md"
PROBE = STUDIES / "keys_probe.toml"   # never written: names the documents (files resolve in studies/)
ENTRIES = keys.reference()
KINDS = tuple(registry.PLATFORMS)
ALGORITHMS = tuple(registry.CUEING)


def _entry(path: str, applies_to: str = "") -> keys.Entry:
    (found,) = [e for e in ENTRIES if e.path == path and e.applies_to == applies_to]
    return found


def _plain(value):
    return [_plain(v) for v in value] if isinstance(value, (tuple, list)) else value


def _literal(default) -> bool:
    return not (default is None or default is keys.REQUIRED or isinstance(default, keys.Described))


def _put(doc: dict, path: str, value) -> None:
    node = doc
    parts = path.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part[:-2], [{}])[0] if part.endswith("[]") else node.setdefault(part, {})
    node[parts[-1]] = copy.deepcopy(_plain(value))


def _defaults(prefix: str, *applies_to: str) -> dict:
    """The stated default of every key under ``prefix`` of the given sections, as a document."""
    doc: dict = {}
    for e in ENTRIES:
        if (e.kind == "value" and e.applies_to in ("", *applies_to) and e.path.startswith(prefix + ".")
                and _literal(e.default)):
            _put(doc, e.path, e.default)
    return doc


def _toml_round_trip(doc: dict) -> dict:
    """What a study file holding ``doc`` reads as (so every value is one TOML can write)."""
    return tomllib.loads(tomli_w.dumps(doc))


def _paths(node, prefix: str = "") -> set[str]:
    """Every key path of a document, tables and arrays of tables included (``a[].b``)."""
    out = set()
    for key, value in node.items():
        path = f"{prefix}.{key}" if prefix else key
        out.add(path)
        if isinstance(value, dict):
            out |= _paths(value, path)
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            for item in value:
                out |= _paths(item, path + "[]")
    return out


STEP = {"step": {"duration_s": 1.0}, "sample_rate_hz": 100.0}


def _study_with_defaults(kind: str, algorithm: str) -> dict:
    """A study of ``kind`` and ``algorithm`` that states the reference's default for every key."""
    doc = {"input": copy.deepcopy(STEP)}
    for section in ("name", "description", "cueing", "platform", "perception", "tolerances", "optimize",
                    *registry.platform_class(kind).sections):
        for e in ENTRIES:
            if (e.kind == "value" and e.applies_to in ("", kind, algorithm) and _literal(e.default)
                    and (e.path == section or e.path.startswith(section + "."))):
                _put(doc, e.path, e.default)
    doc["cueing"]["algorithm"] = algorithm
    doc["platform"]["type"] = kind
    return doc


def _minimal(kind: str, algorithm: str) -> dict:
    return {"input": copy.deepcopy(STEP), "cueing": {"algorithm": algorithm}, "platform": {"type": kind}}


def _input_forms() -> dict[str, tuple[dict, dict]]:
    """Per input form that has defaults: ([input] giving every stated default, the same without them)."""
    columns = {a: f"col_{a}" for a in ("fx", "fy", "fz", "wx", "wy", "wz")}
    given = {
        "step": {"duration_s": 2.0},
        "drive": {"initial_speed_mps": 10.0, "maneuvers": [
            {"kind": "cruise", "duration_s": 2.0},
            {"kind": "accelerate", "duration_s": 2.0, "peak_mps2": 1.0, "ramp_s": 0.5}]},   # no default
        "telemetry": {"file": "data/example_telemetry.csv", "columns": columns, "time_column": "t_ms"},
    }
    forms = {}
    for form, table in given.items():
        full = _defaults(f"input.{form}")["input"][form]
        for key, value in table.items():
            if isinstance(value, list):   # the maneuvers: their stated defaults and their given keys
                full[key] = [full[key][0] | v for v in value]
            elif isinstance(value, dict):
                full[key] = full.get(key, {}) | value
            else:
                full[key] = value
        rate = {"sample_rate_hz": 100.0} if form != "telemetry" else {}
        forms[form] = ({form: full, **rate}, {form: table, **rate})
    return forms


def _more_documents() -> list[dict]:
    """Studies that give the keys without a default (and the input forms, which exclude each other)."""
    inputs = [full for full, _ in _input_forms().values()] + [
        {"csv": "data/example_telemetry.csv", "sample_rate_hz": 50.0},
        {"telemetry": {"file": "data/example_telemetry.csv", "columns": {"fx": "a", "fy": "b"},
                       "file_sample_rate_hz": 100.0, "lowpass_hz": 10.0}},
        {"lap": "Monza", "car": "f1_2019"},
    ]
    docs = [_minimal("pneumatic_3dof", "classical") | {"input": table} for table in inputs]
    tracked = _minimal("pneumatic_3dof", "classical")
    tracked["name"] = "tracked_probe"
    tracked["tracking"] = {"tracker": "ruckig", "preview_s": 0.02,
                           "park_m": Pneumatic3Dof().rest_actuator_m.tolist(),
                           "stroke_m": 0.09, "velocity_mps": [0.2, 0.19, 0.18], "acceleration_mps2": 1.5,
                           "servo": {"kind": "second_order"}}
    docs.append(tracked)
    hexapod = _minimal("stewart_6dof", "classical")
    joints = Stewart6Dof()
    hexapod["platform"] |= {"base_joints_m": joints.base_m.tolist(), "top_joints_m": joints.top_m.tolist()}
    docs.append(hexapod)
    start = _minimal("serial_robot", "cylindrical")
    start["cueing"].update(start_radius_m=2.5, start_height_m=1.3)
    docs.append(start)
    damped = _minimal("pneumatic_3dof", "mpc")
    damped["cueing"]["step_damping"] = 0.1
    docs.append(damped)
    solver = {"optimize": {"solver": "fatrop", "tolerance": 1e-7, "mu_init": 0.01}}
    docs.append(_minimal("pneumatic_3dof", "classical") | solver)
    return docs


def _tune_document() -> dict:
    doc = _minimal("pneumatic_3dof", "classical")
    doc["tune"] = _defaults("tune")["tune"]
    doc["tune"].update(timeout_s=60.0, max_tilt_rate_radps=0.05)
    doc["tune"]["parameter"] = [
        {"path": "cueing.tilt.x.omega_n_radps", "also": ["cueing.tilt.y.omega_n_radps"], "low": 1.0,
         "high": 6.0, "log": True},
        {"path": "cueing.tilt.mode", "choices": ["exact", "small_angle"]},
    ]
    doc["tune"]["objective"][0]["metric"] = "fidelity.rms_error"
    doc["tune"]["input"] = [STEP | {"validation": True}]
    return doc


# -- the committed page ------------------------------------------------------------------------------


def test_the_committed_page_is_the_generated_one():
    assert PAGE.read_text() == keys.markdown(), (
        "docs/study-keys.md is not what the code generates: run `workbench keys > docs/study-keys.md`")


def test_the_command_prints_the_page_and_the_schema(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT), LC_ALL="C", LANG="C")
    run = lambda *args: subprocess.run([sys.executable, "-m", "workbench", "keys", *args],
                                       capture_output=True, env=env, cwd=tmp_path, timeout=120)
    page = run()
    assert page.returncode == 0, page.stderr
    assert page.stdout.decode("utf-8") == keys.markdown()
    schema = run("--format", "json-schema")
    assert schema.returncode == 0, schema.stderr
    assert json.loads(schema.stdout) == json.loads(json.dumps(keys.json_schema()))
    assert run("--format", "yaml").returncode == 2


# -- known keys --------------------------------------------------------------------------------------


def test_known_entries():
    e = _entry("cueing.translational.x.omega_n_radps", "classical")
    assert (e.type, e.unit, e.default) == ("float", "rad/s", 2.5)
    assert _entry("cueing.translational.z.omega_n_radps", "classical").default == 4.0
    assert _entry("cueing.translational.x.omega_n_radps", "cylindrical").default == 0.6
    e = _entry("limits.stroke_m", "pneumatic_3dof")
    assert (e.type, e.unit, e.default) == ("float or array of 3", "m", 0.1)
    e = _entry("platform.ik.period_s", "serial_robot")
    assert (e.type, e.unit, e.default) == ("float", "s", 0.004)
    e = _entry("tolerances.max_head_error_m", "serial_robot")
    assert (e.unit, e.default) == ("m", 0.05) and "lag" in e.meaning
    assert _entry("tolerances.max_gap_m", "pneumatic_3dof").default == 0.01
    assert _entry("cueing.tilt.mode", "classical").type == 'one of "exact", "small_angle"'
    assert _entry("cueing.tilt.max_angle_rad", "classical").default == math.inf
    e = _entry("cueing.specific_force.limit_mps2.x", "classical")
    assert e.unit == "m/s^2"   # the table's name carries the unit of its per-axis keys
    assert _entry("input.drive.roll_gradient_rad_per_mps2").unit == "rad/(m/s^2)"
    assert _entry("input.drive.maneuvers[].duration_s").meaning == "length of the maneuver [s]"
    assert _entry("input.drive.maneuvers[].kind").default is keys.REQUIRED
    assert _entry("input.step.specific_force_mps2").type == "array of 3 float"
    assert _entry("platform.base_joints_m", "pneumatic_3dof").type == "array of 3 (array of 3 float)"
    assert _entry("platform.ik.kp_1ps2", "serial_robot").unit == "1/s^2"
    # A comment that runs over two fields' lines belongs to both.
    kd, kp = _entry("platform.ik.kd_1ps", "serial_robot"), _entry("platform.ik.kp_1ps2", "serial_robot")
    assert kd.meaning == kp.meaning and kp.meaning.startswith("with kd:")
    assert _entry("tracking.tracker", "pneumatic_3dof").default == "ideal"
    assert _entry("tracking.jerk_mps3", "pneumatic_3dof").default == 20.0
    assert _entry("tracking.servo.kind", "pneumatic_3dof").type.endswith("or array of 3")
    assert _entry("tune.sampler").default == "tpe"
    assert _entry("tune.parameter").kind == "array of tables"


def test_units_from_name_suffixes():
    assert keys.unit_of("omega_n_radps") == "rad/s"
    assert keys.unit_of("acceleration_mps2") == "m/s^2"
    assert keys.unit_of("max_jerk_radps3") == "rad/s^3"
    assert keys.unit_of("sample_rate_hz") == "Hz"
    assert keys.unit_of("t_l_s") == "s"
    assert keys.unit_of("zeta") == ""
    assert keys.unit_of("time_unit") == ""
    assert keys.unit_of("x", "m/s^2") == "m/s^2"
    assert keys.unit_of("pitch_gradient_rad_per_mps2") == "rad/(m/s^2)"


def test_every_registered_platform_and_algorithm_is_described():
    assert {e.applies_to for e in ENTRIES} == {"", *KINDS, *ALGORITHMS}
    for kind in KINDS:
        spec = registry.platform_class(kind)
        sections = {e.path.split(".")[0] for e in ENTRIES if e.applies_to == kind}
        assert sections == {"platform", "tolerances", *spec.sections}
        assert {e.path for e in ENTRIES if e.applies_to == kind and e.path.startswith("tolerances.")} == {
            f"tolerances.{k}" for k in spec.tolerances}
    paths = [(e.path, e.applies_to) for e in ENTRIES]
    assert len(paths) == len(set(paths))


# -- the parser accepts every key with the default the reference states ------------------------------


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_stated_defaults_are_the_parsers(kind, algorithm):
    """A study giving every key its stated default parses to the same study as one giving none."""
    full = _toml_round_trip(_study_with_defaults(kind, algorithm))
    assert parse_study(full, PROBE) == parse_study(_minimal(kind, algorithm), PROBE)


@pytest.mark.parametrize("form", ("step", "drive", "telemetry"))
def test_stated_input_defaults_are_the_parsers(form):
    full, bare = _input_forms()[form]
    doc = _minimal("pneumatic_3dof", "classical")
    assert (parse_study(_toml_round_trip(doc | {"input": full}), PROBE)
            == parse_study(doc | {"input": bare}, PROBE))


def test_every_listed_key_is_accepted_by_the_parser():
    documents = [_study_with_defaults(k, a) for k in KINDS for a in ALGORITHMS] + _more_documents()
    covered = set()
    for doc in documents:
        parse_study(_toml_round_trip(doc), PROBE)
        covered |= _paths(doc)
    tune = _tune_document()
    parse_tune(_toml_round_trip(tune), PROBE)
    covered |= _paths(tune)
    listed = {e.path for e in ENTRIES}
    missing = listed - covered
    assert not missing, f"keys of the reference that no document here gives (add them above): {missing}"


def test_the_parser_refuses_a_key_the_reference_does_not_list():
    for doc in (_study_with_defaults("pneumatic_3dof", "classical"), _study_with_defaults("serial_robot",
                                                                                          "cylindrical")):
        for path in ("cueing.tilt.nope", "platform.nope", "perception.canal.x.nope", "nope"):
            bad = copy.deepcopy(doc)
            _put(bad, path, 1.0)
            with pytest.raises(InputError, match="unknown key"):
                parse_study(bad, PROBE)


# -- the JSON Schema --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def validator():
    jsonschema = pytest.importorskip("jsonschema")
    schema = keys.json_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


STUDY_FILES = sorted(STUDIES.glob("*.toml")) + sorted((ROOT / "results").glob("*/tuned.toml"))


@pytest.mark.parametrize("path", STUDY_FILES, ids=[p.stem if p.parent == STUDIES else p.parent.name
                                                   for p in STUDY_FILES])
def test_every_study_file_is_valid_under_the_schema(validator, path):
    errors = [f"{e.json_path}: {e.message}" for e in validator.iter_errors(tomllib.loads(path.read_text()))]
    assert not errors, errors


def test_the_schema_accepts_what_the_parser_accepts(validator):
    documents = [_study_with_defaults(k, a) for k in KINDS for a in ALGORITHMS] + _more_documents()
    documents += [_minimal(k, a) for k in KINDS for a in ALGORITHMS] + [_tune_document()]
    for doc in documents:
        errors = [f"{e.json_path}: {e.message}" for e in validator.iter_errors(_toml_round_trip(doc))]
        assert not errors, errors


def _refused() -> dict[str, dict]:
    """Robot studies (classical cueing) the parser refuses, each for one reason."""
    cases = {}
    for name, path, value in [
        ("unknown key", "platform.nope", 1.0),
        ("not a choice", "cueing.tilt.mode", "steep"),
        ("wrong type", "cueing.translational.x.zeta", "one"),
        ("another algorithm's key", "cueing.inertial_compensation", True),
        ("another platform's section", "limits.stroke_m", 0.1),
        ("another platform's tolerance", "tolerances.max_gap_m", 0.1),
        ("too short an array", "platform.head_offset_m", [0.0, 0.0]),
    ]:
        cases[name] = _minimal("serial_robot", "classical")
        _put(cases[name], path, value)
    drive = {"initial_speed_mps": 10.0, "maneuvers": [{"kind": "cruise"}]}
    cases["required key left out"] = _minimal("serial_robot", "classical") | {
        "input": {"drive": drive, "sample_rate_hz": 10.0}}
    return cases


@pytest.mark.parametrize("case", list(_refused()))
def test_the_schema_refuses_what_the_parser_refuses(validator, case):
    doc = _refused()[case]
    assert list(validator.iter_errors(doc))
    with pytest.raises(InputError):
        parse_study(doc, PROBE)


def test_the_schema_applies_the_platforms_default_algorithm(validator):
    doc = _minimal("serial_robot", "cylindrical")
    doc["cueing"] = {"inertial_compensation": False}   # the robot's default algorithm is cylindrical
    assert not list(validator.iter_errors(doc))
    doc["platform"]["type"] = "pneumatic_3dof"          # the 3-DOF platform's is classical
    assert list(validator.iter_errors(doc))
    with pytest.raises(InputError):
        parse_study(doc, PROBE)
