"""A simulated F1 lap of Monza: plausibility against real figures, caching, study input, CLI."""

import json

import numpy as np
import pytest
from conftest import ROOT, run_workbench

from workbench.sources import lap as lap_module
from workbench.sources.car import CARS
from workbench.sources.lap import LapSpec, cached_lap, simulate_lap
from workbench.sources.motion import GRAVITY_MPS2, read_motion_csv
from workbench.sources.tracks import load_track
from workbench.study import parse_study, read_study_document

G = GRAVITY_MPS2


@pytest.fixture(scope="module")
def monza():
    return cached_lap(load_track("Monza"))


def test_monza_lap_is_plausible_for_an_f1_car(monza):
    """Real figures (docs/reference.md §4) and seed 000 Fig. 9(a), with the reasons for each range.

    - Lap time: pole laps are 1:19-1:21; the driver model keeps 10 % of the grip in hand
      (``profile_grip_share``) to stay on the line, which costs about 3 s: 79-87 s.
    - Top speed 340-360 km/h; ours has no tow, DRS wherever the line is straight: 330-360.
    - Minimum speed: turn 1 at ~88 km/h; our slowest point is the first chicane: 55-100 km/h.
    - Braking peaks 5-5.6 g real, seed 000's model -12 m/s^2; ours is limited by the brakes
      (30 kN estimate) plus drag, and the rider's head sees it through pitch: 4-6 g.
    - Lateral ~3 g in the fast corners real, ~34 m/s^2 in seed 000: 2.5-4.5 g.
    - Traction: seed 000 +8 m/s^2; an F1 car is rear-grip limited out of slow corners,
      about 1-2 g (0-100 km/h in ~2.6 s is 1.1 g average).
    """
    f = monza.motion.specific_force_mps2
    assert 79.0 < monza.lap_time_s < 87.0
    assert 330 < monza.speed_mps.max() * 3.6 < 360
    assert 55 < monza.speed_mps.min() * 3.6 < 100
    assert 4.0 * G < -f[:, 0].min() < 6.0 * G
    assert 2.5 * G < np.abs(f[:, 1]).max() < 4.5 * G
    assert 1.0 * G < f[:, 0].max() < 2.0 * G
    # The driver keeps to the line and ends where he began.
    assert np.abs(monza.lateral_offset_m).max() < 2.0
    assert monza.s_m[0] < monza.speed_mps[0] * monza.motion.period_s
    assert 0 <= monza.s_m[-1] - load_track("Monza").length_m < monza.speed_mps[-1] * monza.motion.period_s
    assert monza.lap_time_s == pytest.approx(monza.motion.t_s[-1], abs=monza.motion.period_s)
    # The driven lap is within 1.5 % of its own toppra profile.
    assert monza.lap_time_s == pytest.approx(monza.profile.lap_time_s, rel=0.015)
    # Rider's frame: vertical about 1 g, all three angular rates present (roll and pitch
    # of the sprung mass, yaw of the car).
    assert np.median(f[:, 2]) == pytest.approx(G, rel=0.05)
    w = monza.motion.angular_velocity_radps
    assert np.all(np.abs(w).max(axis=0) > [0.02, 0.02, 0.5])
    # Position: the car's track reproduces the line's length.
    steps = np.hypot(np.diff(monza.x_m), np.diff(monza.y_m))
    assert steps.sum() == pytest.approx(load_track("Monza").length_m, rel=2e-3)


def test_halving_the_integration_step_changes_the_lap_very_little():
    track = load_track("Norisring")
    fine, coarse = simulate_lap(track, period_s=5e-4), simulate_lap(track, period_s=1e-3)
    # RK4 at 1 ms is converged: measured 7e-8 s, 1e-3 m/s (mostly interpolation), 9e-6 m/s^2.
    assert fine.lap_time_s == pytest.approx(coarse.lap_time_s, abs=1e-5)
    v_fine = np.interp(coarse.s_m, fine.s_m, fine.speed_mps)
    assert np.abs(v_fine - coarse.speed_mps).max() < 0.01
    f_fine = np.interp(coarse.motion.t_s, fine.motion.t_s, fine.motion.specific_force_mps2[:, 1])
    assert np.sqrt(np.mean((f_fine - coarse.motion.specific_force_mps2[:, 1]) ** 2)) < 1e-3


def test_laps_are_cached_by_their_parameters(monza, monkeypatch):
    def fail(*args, **kwargs):
        raise AssertionError("recomputed a cached lap")

    monkeypatch.setattr(lap_module, "simulate_lap", fail)
    again = cached_lap(load_track("Monza"))
    np.testing.assert_array_equal(again.motion.specific_force_mps2, monza.motion.specific_force_mps2)
    assert again.lap_time_s == monza.lap_time_s
    # Another car is another key: it would be simulated.
    heavier = CARS["f1_2019"].__class__(mass_kg=800.0)
    with pytest.raises(AssertionError, match="recomputed"):
        cached_lap(load_track("Monza"), heavier)


def test_a_study_names_a_lap_as_its_input(monza):
    doc = read_study_document(ROOT / "studies" / "cms_f1_lap.toml")
    doc["input"] = {"lap": "Monza", "car": "f1_2019", "sample_rate_hz": 250.0}
    study = parse_study(doc, ROOT / "studies" / "lap_variant.toml")
    signal = study.load_signal()
    assert signal.period_s == pytest.approx(0.004)
    assert signal.duration_s == pytest.approx(monza.lap_time_s, abs=0.005)
    k = 1000  # 4 s: every 4th 1 kHz sample
    np.testing.assert_allclose(signal.specific_force_mps2[k], monza.motion.specific_force_mps2[4 * k],
                               atol=1e-9)
    assert LapSpec("Monza").lap().lap_time_s == monza.lap_time_s


_cli = run_workbench


def test_lap_command_writes_telemetry_and_plots(monza, tmp_path):
    out = tmp_path / "lap"
    proc = _cli("lap", "Monza", "--out", out, "--rate-hz", 50)
    assert proc.returncode == 0, proc.stderr
    assert "lap 8" in proc.stdout and "top speed" in proc.stdout and "braking" in proc.stdout
    assert {p.name for p in out.iterdir()} == {".workbench-output", "lap.csv", "lap.json", "track.png",
                                               "accelerations.png"}
    header = (out / "lap.csv").read_text().splitlines()[0].split(",")
    assert header == ["t_s", "fx_mps2", "fy_mps2", "fz_mps2", "wx_radps", "wy_radps", "wz_radps",
                      "s_m", "x_m", "y_m", "speed_mps"]
    data = np.loadtxt(out / "lap.csv", delimiter=",", skiprows=1)
    assert np.allclose(np.diff(data[:, 0]), 0.02)
    assert data[-1, 0] == pytest.approx(monza.lap_time_s, abs=0.02)            # last row: end of lap
    assert data[-1, 7] == pytest.approx(load_track("Monza").length_m, abs=0.02 * 100)
    signal = read_motion_csv(out / "lap.csv")    # telemetry any study can read back
    assert signal.n_samples == data.shape[0]
    summary = json.loads((out / "lap.json").read_text())
    assert summary["lap_time_s"] == pytest.approx(monza.lap_time_s)
    assert (summary["samples"], summary["period_s"]) == (data.shape[0], pytest.approx(0.02))   # lap.csv's
    assert summary["simulation_period_s"] == pytest.approx(1e-3)


@pytest.mark.parametrize("args, expect", [
    (("lap", "Atlantis"), "unknown track 'Atlantis'"),
    (("lap", "Monza", "--car", "kart"), "--car: unknown car 'kart'"),
    (("lap", "Monza", "--rate-hz", "0"), "--rate-hz"),
    (("lap", "Monza", "--rate-hz", "0.5"), "--rate-hz: must be in [1, 1000]"),   # a study reads >= 1 Hz
    (("lap", "missing_track.csv"), "missing_track.csv: cannot read track file"),
])
def test_lap_command_rejects_bad_arguments(args, expect, tmp_path):
    proc = _cli(*args, "--out", tmp_path / "out")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and expect in proc.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", ["Austin", "BrandsHatch", "Budapest", "Catalunya", "Hockenheim", "IMS",
                                  "Melbourne", "MexicoCity", "Montreal", "MoscowRaceway", "Norisring",
                                  "Nuerburgring", "Oschersleben", "Sakhir", "SaoPaulo", "Sepang", "Shanghai",
                                  "Silverstone", "Sochi", "Spa", "Spielberg", "Suzuka", "YasMarina",
                                  "Zandvoort"])
def test_every_database_track_can_be_lapped(name):
    lap = simulate_lap(load_track(name))
    assert np.abs(lap.lateral_offset_m).max() < 5.0
    assert 35.0 < lap.lap_time_s < 115.0
    assert lap.lap_time_s == pytest.approx(lap.profile.lap_time_s, rel=0.03)
    assert 300 < lap.speed_mps.max() * 3.6 < 360
