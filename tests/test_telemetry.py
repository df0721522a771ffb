"""Telemetry import: column mapping, units, frame conventions, gravity, low-pass, every error."""

import dataclasses
import math

import numpy as np
import pytest
from conftest import PAPER_STUDY, STUDIES

from workbench.errors import InputError
from workbench.sources.drive import synthesize_drive
from workbench.sources.telemetry import (
    STANDARD_GRAVITY_MPS2,
    TelemetryColumns,
    TelemetrySpec,
    import_telemetry,
)
from workbench.study import load_study

EXAMPLE = STUDIES / "telemetry_example.toml"
COLS = TelemetryColumns("ax", "ay", "az", "p", "q", "r")


def _write(tmp_path, text, name="t.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_example_file_round_trips_to_the_drive_it_was_made_from():
    # studies/data/example_telemetry.csv is the default study's first six maneuvers at 50 Hz in
    # ISO 8855 axes, g and deg/s: imported, it is that drive again (to the file's 9 digits).
    study = load_study(EXAMPLE)
    spec = dataclasses.replace(study.input.telemetry, lowpass_hz=None)
    got = import_telemetry(spec, study.base_dir)
    paper = load_study(PAPER_STUDY)
    drive = dataclasses.replace(paper.input.drive, maneuvers=paper.input.drive.maneuvers[:6])
    ref = synthesize_drive(drive, 0.02)
    np.testing.assert_allclose(got.t_s, ref.t_s, atol=1e-9)
    np.testing.assert_allclose(got.specific_force_mps2, ref.specific_force_mps2, atol=1e-7)
    np.testing.assert_allclose(got.angular_velocity_radps, ref.angular_velocity_radps, atol=1e-9)


def test_z_down_y_right_at_rest_reads_plus_g_and_turn_signs_flip(tmp_path):
    _write(tmp_path, "t,ax,ay,az,p,q,r\n0,0.1,0.2,-1,1,2,3\n0.5,0.1,0.2,-1,1,2,3\n")
    spec = TelemetrySpec("t.csv", COLS, time_column="t", acceleration_unit="g", angular_unit="degps",
                         frame="z_down_y_right")
    s = import_telemetry(spec, tmp_path)
    g0 = STANDARD_GRAVITY_MPS2
    np.testing.assert_allclose(s.specific_force_mps2[0], [0.1 * g0, -0.2 * g0, g0])
    np.testing.assert_allclose(s.angular_velocity_radps[0], np.radians([1, -2, -3]))


def test_kinematic_acceleration_gets_gravity_and_missing_axes_default(tmp_path):
    path = _write(tmp_path, "ax,ay\n1,2\n3,4\n5,6\n")
    spec = TelemetrySpec(path.name, TelemetryColumns("ax", "ay"), file_sample_rate_hz=10.0,
                         includes_gravity=False)
    s = import_telemetry(spec, tmp_path)
    np.testing.assert_allclose(s.t_s, [0.0, 0.1, 0.2])
    np.testing.assert_allclose(s.specific_force_mps2[:, 2], 9.81)
    assert np.all(s.angular_velocity_radps == 0)


def test_lowpass_removes_vibration_but_keeps_the_maneuver(tmp_path):
    t = np.arange(0, 10, 0.005)
    slow = 2.0 * np.sin(2 * math.pi * 0.2 * t)
    rows = "\n".join(f"{a:.6f},{b:.9f},0" for a, b in zip(t, slow + 0.5 * np.sin(2 * math.pi * 30 * t)))
    path = _write(tmp_path, "t,ax,ay\n" + rows + "\n")
    spec = TelemetrySpec(path.name, TelemetryColumns("ax", "ay"), time_column="t", lowpass_hz=5.0)
    s = import_telemetry(spec, tmp_path)
    inner = slice(200, -200)
    assert np.abs(s.specific_force_mps2[inner, 0] - slow[inner]).max() < 0.02


@pytest.mark.parametrize("text, kwargs, expect", [
    ("t,ax\n0,1\n1,1\n", {}, "missing column(s) ay"),
    ("t,ax,ay\n0,1,1\n1,x,1\n", {}, "line 3: column ax: not a number ('x')"),
    ("t,ax,ay\n0,1,1\n1,nan,1\n", {}, "line 3: column ax: not a finite number ('nan')"),
    ("t,ax,ay\n0,1,1\n2,1,1\n1,1,1\n", {}, "line 4: column t: time does not increase"),
    ("t,ax,ay\n0,1,1\n", {}, "needs at least 2 data rows, found 1"),
    ("t,ax,ay\n0,1,1\n0.1,1,1\n0.2,1,1\n", {"lowpass_hz": 50.0}, "is not below half the sample rate"),
    # a cut-off of 1e-9 Hz made sosfiltfilt raise LinAlgError (1e-7 Hz: garbage, no error)
    ("t,ax,ay\n" + "".join(f"{k / 10},1,1\n" for k in range(101)), {"lowpass_hz": 1e-9},
     "lowpass_hz = 1e-09 is below 0.1 Hz, the slowest cut-off of a 10 s record at 10 Hz"),
])
def test_each_mismatch_has_a_clear_error(tmp_path, text, kwargs, expect):
    path = _write(tmp_path, text)
    spec = TelemetrySpec(path.name, TelemetryColumns("ax", "ay"), time_column="t", **kwargs)
    with pytest.raises(InputError) as exc:
        import_telemetry(spec, tmp_path)
    assert expect in str(exc.value) and str(path) in str(exc.value)


def test_one_column_for_two_cues_is_refused():
    """wx and wz both mapped to the roll rate ran and passed (found by fuzzing)."""
    with pytest.raises(InputError, match="wx and wz: both the column 'roll_rate_dps'; each cue needs"):
        TelemetryColumns("ax", "ay", wx="roll_rate_dps", wz="roll_rate_dps")


def test_time_source_must_be_given_once():
    with pytest.raises(InputError, match="exactly one of 'time_column' or 'file_sample_rate_hz'"):
        TelemetrySpec("x.csv", COLS)
    with pytest.raises(InputError, match="exactly one"):
        TelemetrySpec("x.csv", COLS, time_column="t", file_sample_rate_hz=10.0)


def test_unknown_unit_in_a_study_names_the_key(tmp_path):
    text = EXAMPLE.read_text().replace('acceleration_unit = "g"', 'acceleration_unit = "ft/s2"')
    text = text.replace('file = "data/example_telemetry.csv"',
                        f'file = "{STUDIES / "data" / "example_telemetry.csv"}"')
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(InputError, match=r"input.telemetry.acceleration_unit: expected one of 'mps2', 'g'"):
        load_study(path)
