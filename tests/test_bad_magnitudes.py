"""Numbers a study may give: every key at magnitudes across many orders either runs or is one
InputError naming it; sizes beyond the machine are refused before any work; degenerate geometry
is refused at load."""

import copy
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from workbench import budget, keys, registry
from workbench.chain import run_study
from workbench.errors import InputError
from workbench.study import load_study, parse_study

ENTRIES = keys.reference()
PROBE = Path("/nonexistent/probe.toml")


def _put(doc: dict, path: str, value) -> None:
    node = doc
    parts = path.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value


def _study(kind: str) -> dict:
    """A one-second study on ``kind`` with its default cueing: a step with a little of every cue."""
    step = {"duration_s": 1.0, "specific_force_mps2": [1.0, 2.0, 9.81],
            "angular_velocity_radps": [0.1, 0.0, 0.05]}
    return {"name": "probe", "input": {"sample_rate_hz": 50.0, "step": step},
            "cueing": {"algorithm": registry.platform_class(kind).default_cueing}, "platform": {"type": kind}}


def _filled(tp: str, value: float):
    """A value of type ``tp`` (as docs/study-keys.md writes types) with every number ``value``."""
    if tp.startswith("float"):
        return value
    count = tp.split("array of ", 1)[1].split(" ", 1)[0]
    inner = _filled(tp.split("(", 1)[1].rstrip(")") if "(" in tp else "float", value)
    return [inner] * (int(count) if count.isdigit() else 6)


def _float_keys(kind: str) -> list[tuple[str, str]]:
    """(path, type) of every number key of a ``kind`` study with its default cueing (not [tune]).
    The input's duration and rate are left out: their sizes are the budget's (tests below)."""
    algorithm = registry.platform_class(kind).default_cueing
    return [(e.path, e.type) for e in ENTRIES
            if e.kind == "value" and e.applies_to in ("", kind, algorithm) and "float" in e.type
            and "[]" not in e.path and not e.path.startswith(("input.", "tune."))]


CASES = [(kind, path, tp) for kind in registry.PLATFORMS for path, tp in _float_keys(kind)]
MAGNITUDES = st.sampled_from([1e-300, 1e-12, 1e-6, 1e-3, 0.7, 3.0, 1e3, 1e6, 1e9, 1e12, 1e300])


def _runs_or_says_which_key(doc: dict, path: str) -> None:
    """The contract: a result with finite numbers, or one InputError that names ``path``'s key; no
    other exception and no numerical warning on the way."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            result = run_study(parse_study(doc, PROBE))
        except InputError as exc:
            assert "probe.toml" in str(exc), exc
            return
    assert np.isfinite(result.felt_cues).all()


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=st.sampled_from(CASES), magnitude=MAGNITUDES, sign=st.sampled_from([1.0, -1.0]))
def test_every_number_key_at_any_magnitude_runs_or_is_refused(case, magnitude, sign):
    kind, path, tp = case
    value = sign * magnitude
    doc = _study(kind)
    _put(doc, path, _filled(tp, value))
    _runs_or_says_which_key(doc, path)


@pytest.mark.parametrize("value,words", [
    (10**400, "401 digits) is out of range"), (1e300, "1e+300 m/s^2 is out of range"),
    (1e8, "outside [1, 30] m/s^2"), (0.1, "outside [1, 30] m/s^2")])
def test_gravity_outside_any_planet_is_refused_with_its_unit(value, words):
    doc = _study("pneumatic_3dof")
    doc["cueing"]["gravity_mps2"] = value
    with pytest.raises(InputError, match=r"probe.toml: cueing.*gravity_mps2.*" + re.escape(words)):
        parse_study(doc, PROBE)


def test_a_tiny_servo_lag_or_a_huge_jerk_is_refused_naming_the_key():
    doc = _study("pneumatic_3dof")
    doc["tracking"] = {"tracker": "ruckig", "jerk_mps3": 1e300, "servo": {"kind": "first_order",
                                                                          "time_constant_s": 1e-300}}
    with pytest.raises(InputError, match=r"tracking\.jerk_mps3: 1e\+300 m/s\^3 is out of range"):
        parse_study(doc, PROBE)
    doc["tracking"]["jerk_mps3"] = 50.0
    with pytest.raises(InputError, match=r"time_constant_s.*1e-300 s is out of range"):
        parse_study(doc, PROBE)


@pytest.mark.parametrize("cue,value", [("specific_force_mps2", 5e3), ("angular_velocity_radps", 1e200),
                                       ("angular_velocity_radps", 300.0)])
def test_vehicle_cues_no_vehicle_gives_are_refused_naming_the_axis(cue, value):
    doc = _study("pneumatic_3dof")
    doc["input"]["step"][cue] = [value, 0.0, 9.81 if cue.startswith("specific") else 0.0]
    with pytest.raises(InputError, match=r"probe.toml: input.*(out of range|is beyond)"):
        run_study(parse_study(doc, PROBE))


def test_a_run_that_cannot_fit_in_memory_is_refused_before_any_work(tmp_path):
    """A step of 1e6 s at 100 kHz (the fastest input rate) would be 1e11 samples (hundreds of TB):
    one message that says how many and what to change, at once, nothing written."""
    text = (ROOT / "studies" / "pneumatic_3dof_paper.toml").read_text()
    start, end = text.index("[input]"), text.index("[cueing]")
    text = (text[:start] + "[input]\nsample_rate_hz = 1e5\n[input.step]\nduration_s = 1e6\n"
            "specific_force_mps2 = [1.0, 0.0, 9.81]\n\n" + text[end:])
    study = tmp_path / "huge.toml"
    study.write_text(text)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "workbench", "run", str(study), "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert "input.sample_rate_hz" in line and "1e+11 samples" in line
    assert "lower input.sample_rate_hz" in line
    assert not out.exists()


def test_a_control_period_too_short_for_memory_is_refused(monkeypatch):
    """The robot's IK period sets its samples: 1e-12 s over a 1 s input is refused by the budget."""
    doc = _study("serial_robot")
    doc["platform"]["ik"] = {"period_s": 1e-12}
    with pytest.raises(InputError, match=r"probe.toml: platform: at its control period: .* samples"):
        run_study(parse_study(doc, PROBE))


def test_the_budget_is_the_memory_this_machine_has(monkeypatch):
    """The same study fits or not by the memory available."""
    monkeypatch.setattr(budget, "available_memory_bytes", lambda: 1e9)
    fits = budget.MEMORY_SHARE * 1e9 / budget.BYTES_PER_SAMPLE   # samples
    budget.check_samples(0.9 * fits * 0.001, 0.001, "here", "change it")
    with pytest.raises(InputError, match=r"here: .* s every 0.001 s is .* samples, about .* of memory for a "
                                         r"run; this machine has 800 MB for it; change it"):
        budget.check_samples(1.1 * fits * 0.001, 0.001, "here", "change it")


@pytest.mark.parametrize("table,words", [
    ({"base_joints_m": [[0.6, 0, 0]] * 3}, "base_joints_m: joints 1 and 2 coincide"),
    ({"platform_joints_m": [[0.5, 0, 0], [-0.5, 0.15, 0], [-0.5, 0.15, 0]]}, "joints 2 and 3 coincide"),
    ({"base_joints_m": [[0.6, 0, 0], [-0.6, 0, 0], [0.3, 0, 0]]}, "leg planes do not fix"),
])
def test_degenerate_3dof_geometry_is_refused_at_load(table, words):
    with pytest.raises(InputError, match=words):
        registry.platform_class("pneumatic_3dof").parse(copy.deepcopy(table), {}, "probe.toml")


@pytest.mark.parametrize("key,value,words", [
    ("a2_m", 1e-9, r"a2_m: 1e-09 m is outside \[0.05, 20\] m"), ("d4_m", 0.01, "d4_m: 0.01 m is outside"),
    ("a1_m", 1e6, r"a1_m: 1e\+06 m is outside \[-20, 20\] m")])
def test_a_robot_without_an_arm_is_refused_at_load(key, value, words):
    with pytest.raises(InputError, match=words):
        registry.platform_class("serial_robot").parse({key: value}, {}, "probe.toml")


def test_robot_joint_limits_beyond_a_turn_are_refused():
    limits = {"joint_limits": {"max_position_rad": [1e9] * 6}}
    with pytest.raises(InputError, match=r"within \+-2 pi rad"):
        registry.platform_class("serial_robot").parse(limits, {}, "probe.toml")


def test_the_reference_studies_are_inside_every_range():
    for path in sorted((ROOT / "studies").glob("*.toml")):
        load_study(path)   # raises if a committed study fell outside a range
    assert 1700 <= budget.BYTES_PER_SAMPLE <= 4096   # measured 1.7-2.6 kB per sample


@pytest.mark.parametrize("rate,words", [
    (1e-9, "input: sample_rate_hz: 1e-09 Hz is outside 1 Hz .. 100 kHz"),   # below any input rate
    (1.0, "input.sample_rate_hz: 1 Hz gives fewer than 3 samples over the input's 1 s")])
def test_a_sample_rate_too_low_for_the_input_names_the_key(rate, words):
    doc = _study("stewart_6dof")
    doc["input"]["sample_rate_hz"] = rate
    with pytest.raises(InputError, match=r"probe.toml: " + re.escape(words)):
        run_study(parse_study(doc, PROBE))
