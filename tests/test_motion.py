"""MotionSignal validation, CSV round trip and errors, resampling."""

import pickle

import numpy as np
import pytest

from workbench.errors import InputError
from workbench.sources.motion import CSV_COLUMNS, MotionSignal, read_motion_csv, write_motion_csv


def _signal(n=50, dt=0.01, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    f = rng.normal(size=(n, 3)) + [0, 0, 9.81]
    w = rng.normal(scale=0.1, size=(n, 3))
    return MotionSignal(t, f, w)


def test_rest_signal_reads_plus_g():
    s = MotionSignal.at_rest(1.0, 0.01)
    np.testing.assert_allclose(s.specific_force_mps2, np.tile([0, 0, 9.81], (s.n_samples, 1)))
    assert s.period_s == pytest.approx(0.01)


@pytest.mark.parametrize(
    "field, mutate, expect",
    [
        ("specific_force_mps2", lambda t, f, w: (t, f[:, :2], w),
         "specific_force_mps2: expected shape (5, 3)"),
        ("angular_velocity_radps", lambda t, f, w: (t, f, w[:4]),
         "angular_velocity_radps: expected shape (5, 3)"),
        ("t_s", lambda t, f, w: (t[:1], f[:1], w[:1]), "t_s: expected shape (N,) with N >= 2"),
        ("specific_force_mps2", lambda t, f, w: (t, np.where(np.arange(5)[:, None] == 3, np.nan, f), w),
         "specific_force_mps2: non-finite value at sample 3"),
        ("angular_velocity_radps", lambda t, f, w: (t, f, np.where(np.arange(5)[:, None] == 2, np.inf, w)),
         "angular_velocity_radps: non-finite value at sample 2"),
        ("t_s", lambda t, f, w: (np.array([0, 0.1, 0.2, 0.2, 0.4]), f, w),
         "t_s: time does not increase at sample 3"),
        ("t_s", lambda t, f, w: (np.array([0, 0.1, 0.05, 0.3, 0.4]), f, w),
         "t_s: time does not increase at sample 2"),
    ],
)
def test_construction_rejects_bad_values_naming_field_and_sample(field, mutate, expect):
    t = np.arange(5) * 0.1
    f = np.zeros((5, 3))
    w = np.zeros((5, 3))
    with pytest.raises(InputError, match=expect.replace("(", r"\(").replace(")", r"\)")):
        MotionSignal(*mutate(t, f, w))


def test_arrays_are_read_only_copies():
    t = np.arange(3) * 0.1
    f = np.zeros((3, 3))
    s = MotionSignal(t, f, np.zeros((3, 3)))
    f[0, 0] = 5.0
    assert s.specific_force_mps2[0, 0] == 0.0
    with pytest.raises(ValueError):
        s.t_s[0] = 1.0


def test_the_cues_are_one_array_the_two_fields_view():
    s = _signal()
    assert s.cues.shape == (s.n_samples, 6)
    np.testing.assert_array_equal(s.cues, np.hstack([s.specific_force_mps2, s.angular_velocity_radps]))
    for field in (s.specific_force_mps2, s.angular_velocity_radps):
        assert np.shares_memory(field, s.cues)   # no second copy of the input
    with pytest.raises(ValueError):
        s.cues[0, 0] = 1.0
    again = pickle.loads(pickle.dumps(s))     # tuning workers receive signals pickled
    np.testing.assert_array_equal(again.cues, s.cues)
    assert np.shares_memory(again.specific_force_mps2, again.cues)


def test_the_digest_is_of_every_sample_and_of_nothing_else():
    """The key of the cached optima: equal samples, equal digests (a pickled copy's too); one
    value changed anywhere, in time or in either cue, another."""
    s = _signal()
    assert s.digest == MotionSignal(s.t_s, s.specific_force_mps2, s.angular_velocity_radps).digest
    assert s.digest == pickle.loads(pickle.dumps(s)).digest
    for field, k, j in (("t", 5, None), ("f", 7, 1), ("w", s.n_samples - 1, 2)):
        t, f, w = s.t_s.copy(), s.specific_force_mps2.copy(), s.angular_velocity_radps.copy()
        if field == "t":
            t[k:] += 1e-9
        else:
            (f if field == "f" else w)[k, j] += 1e-12
        assert MotionSignal(t, f, w).digest != s.digest, field


def test_csv_round_trip_is_exact(tmp_path):
    s = _signal()
    path = tmp_path / "m.csv"
    write_motion_csv(s, path)
    assert path.read_text().splitlines()[0] == ",".join(CSV_COLUMNS)
    back = read_motion_csv(path)
    np.testing.assert_array_equal(back.t_s, s.t_s)
    np.testing.assert_array_equal(back.specific_force_mps2, s.specific_force_mps2)
    np.testing.assert_array_equal(back.angular_velocity_radps, s.angular_velocity_radps)


def test_csv_columns_in_any_order_extra_columns_ignored(tmp_path):
    path = tmp_path / "m.csv"
    path.write_text(
        "speed_mps,wz_radps,wy_radps,wx_radps,fz_mps2,fy_mps2,fx_mps2,t_s\n"
        "10,0.3,0.2,0.1,9.81,2,1,0\n"
        "10,0.3,0.2,0.1,9.81,2,1,0.5\n"
    )
    s = read_motion_csv(path)
    np.testing.assert_array_equal(s.specific_force_mps2[0], [1, 2, 9.81])
    np.testing.assert_array_equal(s.angular_velocity_radps[0], [0.1, 0.2, 0.3])


def test_resampling_is_linear_interpolation_on_a_uniform_grid():
    t = np.array([0.0, 0.3, 1.0])
    f = np.column_stack([t * 2.0, np.zeros(3), np.full(3, 9.81)])
    s = MotionSignal(t, f, np.zeros((3, 3)))
    assert not s.is_uniform
    r = s.resampled(0.1)
    assert r.is_uniform and r.n_samples == 11
    np.testing.assert_allclose(r.specific_force_mps2[:, 0], 2.0 * r.t_s, atol=1e-12)
    with pytest.raises(InputError, match="not uniform"):
        _ = s.period_s


@pytest.mark.parametrize("row, said", [
    ("0.02,0,0.5,9.81,0,0,0,7", "line 4: 8 fields, header has 7 (values are separated by ','"),
    ("0,03,0,0,5,9,81,0,0,0", "line 4: 10 fields, header has 7 (values are separated by ',' and decimals "
                              "written with '.')"),   # a decimal comma
])
def test_a_row_longer_than_the_header_is_refused_trailing_commas_are_not(tmp_path, row, said):
    """Both readers used to take what they used of a longer row and drop the rest: a stray value
    or a decimal comma ran (the latter as 'time does not increase'). Empty fields after the last
    column (a spreadsheet's trailing commas) are still read."""
    good = "".join(f"{k / 100},0,0.5,9.81,0,0,0\n" for k in range(2))
    path = tmp_path / "m.csv"
    path.write_text(",".join(CSV_COLUMNS) + "\n" + good + row + "\n" + "0.05,0,0.5,9.81,0,0,0\n")
    with pytest.raises(InputError) as exc:
        read_motion_csv(path)
    assert str(exc.value).startswith(str(path)) and said in str(exc.value), exc.value
    rows = "".join(f"{k / 100},0,0.5,9.81,0,0,0,,\n" for k in range(3))
    path.write_text(",".join(CSV_COLUMNS) + ",\n" + rows)
    assert read_motion_csv(path).n_samples == 3


def test_the_fast_reader_gives_the_precise_readers_numbers_and_lines(tmp_path, monkeypatch):
    """Well-formed files take numpy's one-pass reader; anything else the precise one. Both give
    the same values and file line numbers (comments, blank lines, spaces, extra columns)."""
    from workbench.sources import motion

    text = ("# logged\n\nwz_radps, t_s,fx_mps2,fy_mps2,fz_mps2,wx_radps,wy_radps, extra\n"
            + "".join(f"{0.01 * k}, {0.1 * k},{k % 7 - 3.5e-3},1e-3,9.81,0,-{k},x{k}\n" for k in range(50))
            + "# a comment in the middle\n\n"
            + "".join(f"0,{5 + 0.1 * k},0,0,9.81,0,0,y\n" for k in range(5)))
    path = tmp_path / "m.csv"
    path.write_text(text)
    wanted = list(motion.CSV_COLUMNS)
    fast = motion._read_fast(path, wanted)
    assert fast is not None
    monkeypatch.setattr(motion, "_read_fast", lambda p, w: None)
    precise = motion.read_numeric_columns(path, wanted)
    np.testing.assert_array_equal(fast[0], precise[0])
    np.testing.assert_array_equal(fast[1], precise[1])
    assert precise[1][0] == 4 and precise[1][-1] == 60   # 3 lines before the data, 2 in between
