"""Race tracks from the shipped database: lengths, geometry, user files."""

import math

import numpy as np
import pytest

from workbench.errors import InputError
from workbench.sources.tracks import (
    DATABASE,
    _read_points,
    available_tracks,
    load_track,
    load_track_csv,
    polyline_length_m,
)


def test_all_25_tracks_ship_with_their_licence():
    assert len(available_tracks()) == 25 and "Monza" in available_tracks()
    assert (DATABASE / "LICENSE").is_file() and (DATABASE / "SOURCE").is_file()


@pytest.mark.parametrize("name", available_tracks())
def test_track_lengths_within_half_a_percent_of_the_database(name):
    for line, folder in (("centerline", "tracks"), ("raceline", "racelines")):
        track = load_track(name, line, spacing_m=2.0)
        ref = polyline_length_m(_read_points(DATABASE / folder / f"{name}.csv"))
        assert track.length_m == pytest.approx(ref, rel=0.005), (name, line)


def test_monza_matches_the_reference_lengths():
    # docs/reference.md §4: centre line 5790 m, race line 5758 m (official 5793 m).
    assert load_track("Monza", "centerline").length_m == pytest.approx(5790, rel=0.005)
    assert load_track("Monza", "raceline").length_m == pytest.approx(5758, rel=0.005)


def test_circle_has_constant_curvature_and_heading_turning_once(tmp_path):
    radius = 150.0
    a = np.linspace(0, 2 * math.pi, 200, endpoint=False)
    path = tmp_path / "Ring.csv"
    path.write_text("# x_m,y_m\n"
                    + "\n".join(f"{radius * math.cos(t):.6f},{radius * math.sin(t):.6f}" for t in a))
    track = load_track_csv(path)
    assert track.length_m == pytest.approx(2 * math.pi * radius, rel=1e-5)
    np.testing.assert_allclose(track.curvature_1pm, 1 / radius, rtol=1e-3)
    assert track.heading_rad[-1] - track.heading_rad[0] == pytest.approx(
        2 * math.pi * (1 - 1 / len(track.s_m)), rel=1e-3)
    np.testing.assert_allclose(np.diff(track.s_m), track.length_m / len(track.s_m))


def test_bad_track_inputs(tmp_path):
    with pytest.raises(InputError, match="unknown track 'Imola'; available: Austin"):
        load_track("Imola")
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2\n3,x\n")
    with pytest.raises(InputError, match="line 2: expected numbers"):
        load_track_csv(bad)
    few = tmp_path / "few.csv"
    few.write_text("0,0\n1,0\n1,1\n")
    with pytest.raises(InputError, match="at least 4 points"):
        load_track_csv(few)
