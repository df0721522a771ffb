"""Bad input files: every kind of user text file (study TOML, motion CSV, telemetry CSV, track CSV)
with bytes that are not UTF-8, byte-order marks, NULs, overflowing cells, truncated lines or
impossible contents is one InputError naming the file (and the line, column or key): through the
readers for many generated files, through the CLI for a handful (exit 2, one line on stderr, no
traceback, nothing written)."""

import gc
import math
import os
import subprocess
import sys
import time
import tracemalloc

import numpy as np
import pytest
import tomli_w
from conftest import ROOT, STUDIES
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from workbench.errors import InputError
from workbench.sources import motion
from workbench.sources.motion import CSV_COLUMNS, read_motion_csv
from workbench.sources.telemetry import TelemetryColumns, TelemetrySpec, import_telemetry
from workbench.sources.tracks import load_track_csv
from workbench.study import MAX_NAME_CHARS, load_study, read_study_document
from workbench.tuning import journal

KINDS = ("study", "motion", "telemetry", "track")
PROPERTY = settings(max_examples=50, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])
NON_FINITE = ("1e400", "-1e999", "1e309", "nan", "NaN", "inf", "-inf", "Infinity")


# --- good files of each kind -------------------------------------------------------------------

def _motion_text(rows: int = 12, seed: int = 0) -> str:
    rng = np.random.default_rng(seed)
    lines = [",".join(CSV_COLUMNS)]
    for k in range(rows):
        f = rng.normal(size=3) + [0.0, 0.0, 9.81]
        w = rng.normal(scale=0.1, size=3)
        lines.append(",".join(f"{v:.6g}" for v in (0.01 * k, *f, *w)))
    return "# a drive, µ-logged\n" + "\n".join(lines) + "\n"


def _telemetry_text(rows: int = 12, seed: int = 0) -> str:
    rng = np.random.default_rng(seed)
    body = "\n".join(f"{10 * k},{rng.normal():.5f},{rng.normal():.5f},note {k}" for k in range(rows))
    return "time_ms,ax,ay,comment\n" + body + "\n"


def _track_text(points: int = 60, radius_m: float = 100.0) -> str:
    a = np.linspace(0.0, 2 * math.pi, points, endpoint=False)
    body = "\n".join(f"{radius_m * math.cos(t):.4f},{radius_m * math.sin(t):.4f},5.0,5.0" for t in a)
    return "# x_m,y_m,w_tr_right_m,w_tr_left_m\n" + body + "\n"


def _study_doc(name: str = "bad_input", description: str = "a study of bad input files") -> dict:
    return {"name": name, "description": description, "input": {"csv": "drive.csv"},
            "cueing": {"algorithm": "classical"}, "platform": {"type": "pneumatic_3dof"}}


def _study_text(**kwargs) -> str:
    return "# Prüfstand: a study\n" + tomli_w.dumps(_study_doc(**kwargs))


TEXT = {"study": _study_text, "motion": _motion_text, "telemetry": _telemetry_text, "track": _track_text}


def _path(folder, kind):
    return folder / {"study": "study.toml", "motion": "m.csv", "telemetry": "t.csv", "track": "T.csv"}[kind]


def _read(kind, path):
    """What the workbench makes of ``path`` as a file of ``kind``, as comparable numbers."""
    if kind == "study":
        (path.parent / "drive.csv").write_text(_motion_text())
        study = load_study(path)
        return [study.name, study.description, study.input.csv]
    if kind == "motion":
        s = read_motion_csv(path)
    elif kind == "telemetry":
        spec = TelemetrySpec(path.name, TelemetryColumns("ax", "ay"), time_column="time_ms", time_unit="ms")
        s = import_telemetry(spec, path.parent)
    else:
        t = load_track_csv(path)
        return np.column_stack([t.x_m, t.y_m, t.curvature_1pm])
    return np.column_stack([s.t_s, s.specific_force_mps2, s.angular_velocity_radps])


def _refused(kind, path) -> str:
    with pytest.raises(InputError) as exc:
        _read(kind, path)
    message = str(exc.value)
    assert str(path) in message and "\n" not in message, message
    return message


def _same(a, b) -> bool:
    return a == b if isinstance(a, list) else np.array_equal(a, b)


def _position(text: str, index: int) -> str:
    """'line L, column C' of character ``index`` of ``text``."""
    start = text.rfind("\n", 0, index) + 1
    return f"line {text.count(chr(10), 0, start) + 1}, column {index - start + 1}"


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("bad-input")


# --- properties, through the readers ----------------------------------------------------------

@PROPERTY
@given(kind=st.sampled_from(KINDS), where=st.floats(0, 1, exclude_max=True),
       char=st.characters(min_codepoint=0xA0, max_codepoint=0xFF),
       encoding=st.sampled_from(["latin-1", "cp1252"]))
def test_a_file_not_in_utf8_names_line_and_column_of_the_first_bad_byte(folder, kind, where, char, encoding):
    text = TEXT[kind]().replace("µ", "u").replace("ü", "u")
    index = int(where * len(text))
    text = text[:index] + char + text[index:]
    path = _path(folder, kind)
    path.write_bytes(text.encode(encoding))
    message = _refused(kind, path)
    assert f"{path} {_position(text, index)}: byte 0x{ord(char):02X} is not UTF-8 text" in message
    assert "save the" in message and "as UTF-8" in message


@PROPERTY
@given(kind=st.sampled_from(KINDS), data=st.binary(min_size=1, max_size=400))
def test_random_bytes_are_one_input_error_naming_the_file(folder, kind, data):
    path = _path(folder, kind)
    path.write_bytes(data)
    _refused(kind, path)


@PROPERTY
@given(kind=st.sampled_from(KINDS), encoding=st.sampled_from(["utf-16-le", "utf-16-be", "utf-32-le"]))
def test_utf16_and_utf32_without_a_byte_order_mark_are_refused_at_their_first_nul(folder, kind, encoding):
    path = _path(folder, kind)
    path.write_bytes(TEXT[kind]().encode(encoding))
    message = _refused(kind, path)
    assert "line 1, column" in message and "NUL character" in message and "byte-order mark" in message


@PROPERTY
@given(kind=st.sampled_from(KINDS), seed=st.integers(0, 1000), crlf=st.booleans(),
       mark=st.sampled_from(["utf-8-sig", "utf-16", "utf-16-be", "utf-32", "utf-32-be"]))
def test_byte_order_marks_give_the_numbers_of_the_utf8_file(folder, kind, seed, crlf, mark):
    text = TEXT[kind](seed=seed) if kind in ("motion", "telemetry") else TEXT[kind]()
    text = text.replace("\n", "\r\n") if crlf else text
    path = _path(folder, kind)
    path.write_bytes(text.encode("utf-8"))
    expected = _read(kind, path)
    bom = {"utf-16-be": b"\xfe\xff", "utf-32-be": b"\x00\x00\xfe\xff"}.get(mark, b"")
    path.write_bytes(bom + text.encode(mark))
    assert _same(_read(kind, path), expected)


@PROPERTY
@given(kind=st.sampled_from(KINDS), where=st.floats(0, 1, exclude_max=True))
def test_a_nul_byte_names_its_line_and_column(folder, kind, where):
    text = TEXT[kind]()
    index = int(where * len(text))
    text = text[:index] + "\0" + text[index:]
    path = _path(folder, kind)
    path.write_bytes(text.encode("utf-8"))
    assert f"{_position(text, index)}: NUL character" in _refused(kind, path)


@PROPERTY
@given(kind=st.sampled_from(["motion", "telemetry", "track"]), row=st.integers(0, 11), col=st.integers(0, 2),
       cell=st.sampled_from(NON_FINITE))
def test_a_cell_that_is_not_a_finite_number_names_line_and_column(folder, kind, row, col, cell):
    lines = TEXT[kind]().splitlines()
    first = 2 if kind == "motion" else 1                      # the first data line (index)
    cells = lines[first + row].split(",")
    col = col % 2 if kind == "track" else col                 # a track reads x_m and y_m only
    cells[col] = cell
    lines[first + row] = ",".join(cells)
    path = _path(folder, kind)
    path.write_text("\n".join(lines) + "\n")
    message = _refused(kind, path)
    line = first + row + 1
    if kind == "track":
        assert f"line {line}: expected finite x_m, y_m" in message
    else:
        name = (list(CSV_COLUMNS) if kind == "motion" else ["time_ms", "ax", "ay"])[col]
        assert f"line {line}: column {name}: not a finite number ({cell!r})" in message


@PROPERTY
@given(kind=st.sampled_from(KINDS), where=st.floats(0.05, 0.95))
def test_a_truncated_file_reads_or_is_one_input_error(folder, kind, where):
    text = TEXT[kind]()
    path = _path(folder, kind)
    path.write_bytes(text.encode("utf-8")[:int(where * len(text))])
    try:
        _read(kind, path)
    except InputError as exc:
        assert str(path) in str(exc)


@PROPERTY
@given(cell=st.sampled_from(["0_5", "1_000", "١٢", "１", "0x10", "1d5", "", " ", "1 2", "--1", "e5"]),
       row=st.integers(0, 11), col=st.integers(0, 6))
def test_a_cell_that_is_not_a_number_names_line_and_column(folder, cell, row, col):
    lines = _motion_text().splitlines()
    cells = lines[2 + row].split(",")
    cells[col] = cell
    lines[2 + row] = ",".join(cells)
    path = _path(folder, "motion")
    path.write_text("\n".join(lines) + "\n")
    assert f"line {row + 3}: column {CSV_COLUMNS[col]}: not a number ({cell.strip()!r})" in \
        _refused("motion", path)


# --- one test per category -------------------------------------------------------------------

def test_spreadsheet_exports_read_like_the_utf8_file(folder):
    """"CSV UTF-8" (a BOM before the header) and "Unicode text" (UTF-16 with a BOM) read as UTF-8."""
    path = folder / "sheet.csv"
    text = _motion_text(seed=3).replace("\n", "\r\n")
    path.write_bytes(text.encode("utf-8"))
    plain = read_motion_csv(path)
    for data in (b"\xef\xbb\xbf" + text.encode("utf-8"), text.encode("utf-16")):
        path.write_bytes(data)
        got = read_motion_csv(path)
        assert motion._read_fast(path, list(CSV_COLUMNS)) is not None   # the fast reader takes it too
        np.testing.assert_array_equal(got.specific_force_mps2, plain.specific_force_mps2)
        np.testing.assert_array_equal(got.t_s, plain.t_s)


def test_a_latin1_study_names_line_column_and_the_fix(folder):
    path = folder / "latin1.toml"
    path.write_bytes('name = "x"\ndescription = "Prüfstand"\n'.encode("latin-1"))
    with pytest.raises(InputError, match=r"latin1.toml line 2, column 18: byte 0xFC is not UTF-8 text; "
                                         r"save the study file as UTF-8$"):
        read_study_document(path)


def test_studies_nested_too_deep_or_with_huge_integers_are_invalid_toml(folder):
    path = folder / "deep.toml"
    for text in ("a = " + "[" * 100_000, "a = " + "9" * 5000):
        path.write_text(text)
        with pytest.raises(InputError, match=r"deep.toml: invalid TOML: "):
            read_study_document(path)
    path.write_bytes(b"#" * 1_000_001)
    with pytest.raises(InputError, match="larger than 1 MB"):
        read_study_document(path)


def _stack_depth() -> int:
    frame, depth = sys._getframe(), 0
    while frame is not None:
        frame, depth = frame.f_back, depth + 1
    return depth


def test_no_garbage_collection_runs_at_the_recursion_limit_of_a_deep_document(folder):
    """A collection started inside a parser at the recursion limit runs other objects' finalizers
    without stack; CI once failed on the "Exception ignored" they printed. Without the pause
    a collection starts at a depth of about 980 here."""
    path = folder / "deep.toml"
    path.write_text("a = " + "[" * 100_000)
    depths = []

    def record(phase, info):
        if phase == "start":
            depths.append(_stack_depth())

    gc.callbacks.append(record)
    try:
        for _ in range(3):
            with pytest.raises(InputError, match="nested too deeply"):
                read_study_document(path)
            assert journal._parse(b"[" * 100_000)[1] == "JSON nested too deep"
    finally:
        gc.callbacks.remove(record)
    assert gc.isenabled()
    assert max(depths, default=0) < 200, depths


def test_overflowing_cells_are_refused_naming_line_and_column(folder):
    path = folder / "over.csv"
    lines = _motion_text().splitlines()
    cells = lines[4].split(",")
    cells[1] = "1e400"
    lines[4] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"over.csv line 5: column fx_mps2: not a finite number \('1e400'\)"):
        read_motion_csv(path)
    telemetry = folder / "over_t.csv"
    telemetry.write_text("time_ms,ax,ay\n0,1,1\n10,1e308,1\n20,1,1\n")
    spec = TelemetrySpec(telemetry.name, TelemetryColumns("ax", "ay"), time_column="time_ms",
                         time_unit="ms", acceleration_unit="g")
    with pytest.raises(InputError, match=r"over_t.csv line 3: a value is too large to convert to SI units"):
        import_telemetry(spec, folder)


def test_reading_a_motion_csv_is_fast_and_takes_memory_by_the_columns_read(folder):
    rows = 200_000
    path = folder / "long.csv"
    t = np.arange(rows) * 1e-3
    data = np.column_stack([t, *(np.sin((k + 1) * t) for k in range(6)), np.cos(t)])
    with open(path, "w") as fh:
        fh.write("# long\n" + ",".join(CSV_COLUMNS) + ",extra_m\n")
        np.savetxt(fh, data, delimiter=",", fmt="%.9g")
    wanted = list(CSV_COLUMNS)
    values_bytes = rows * (len(wanted) + 1) * 8            # the values and the line numbers
    t0 = time.perf_counter()
    values, lines = motion.read_numeric_columns(path, wanted)
    assert time.perf_counter() - t0 < 2.0                  # about 0.1 s: 1-2 M rows/s
    tracemalloc.start()
    values, lines = motion.read_numeric_columns(path, wanted)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert values.shape == (rows, 7) and lines[0] == 3 and lines[-1] == rows + 2
    assert peak < 1.3 * values_bytes + 3 * (1 << 22), peak / 1e6   # and one block of text
    assert motion._read_fast(path, wanted) is not None


@pytest.mark.parametrize("name, problem", [
    ("a\0b", "control character '\\x00' at character 2"),
    ("run\x1b[31m", "control character '\\x1b' at character 4"),
    ("line\nbreak", "control character '\\n' at character 5"),
    ("a\u202eb", "control character '\\u202e' at character 2"),
    ("../escape", "'/' at character 3"),
    ("sub\\dir", "'\\\\' at character 4"),
    ("c:drive", "':' at character 2"),
    ("x" * 101, "101 characters, at most 100"),
    ("x" * 300, "300 characters, at most 100"),
    ("é" * 80, "160 bytes in UTF-8, at most 150"),
    ("..", "it is a path"),
    (" padded", "blank at its start or end"),
    ("", "it is empty"),
])
def test_a_study_name_that_cannot_name_a_folder_is_refused_at_load(folder, name, problem):
    path = folder / "named.toml"
    path.write_text(tomli_w.dumps(_study_doc(name=name)))
    (folder / "drive.csv").write_text(_motion_text())
    with pytest.raises(InputError) as exc:
        load_study(path)
    message = str(exc.value)
    assert message.startswith(f"{path}: name: ") and problem in message and "\n" not in message
    assert len(message) < 250                                 # a 300-character name is not repeated


def test_names_and_descriptions_that_are_fine(folder):
    (folder / "drive.csv").write_text(_motion_text())
    path = folder / "fine.toml"
    for name in ("Prüfstand Ölkühler 2", "x" * MAX_NAME_CHARS, "a.b-c_d (v2)", "テスト"):
        path.write_text(tomli_w.dumps(_study_doc(name=name, description="line one\n\tline two")))
        assert load_study(path).name == name
    path.write_text(tomli_w.dumps(_study_doc(description="bell\x07")))
    with pytest.raises(InputError, match=r"fine.toml: description: control character '\\x07' at character 5"):
        load_study(path)
    bad_stem = folder / "bad:stem.toml"   # no name: the file's own name must be usable
    doc = _study_doc()
    del doc["name"]
    bad_stem.write_text(tomli_w.dumps(doc))
    with pytest.raises(InputError, match=r"name \(the file's name, as the study sets none\): 'bad:stem'"):
        load_study(bad_stem)


def test_every_shipped_study_keeps_a_valid_name():
    for path in sorted(STUDIES.glob("*.toml")):
        assert load_study(path).name


def _points(pts) -> str:
    return "x_m,y_m\n" + "\n".join(f"{x:.6f},{y:.6f}" for x, y in pts) + "\n"


CIRCLE = [(100 * math.cos(a), 100 * math.sin(a)) for a in np.linspace(0, 2 * math.pi, 60, endpoint=False)]


@pytest.mark.parametrize("points, expect", [
    ([(x, 0.0) for x in range(0, 1001, 10)] + [(x, 0.0) for x in range(990, 0, -10)],
     r"T.csv line \d+: radius of curvature 0 m near"),                       # collinear: doubles back
    ([(x, 0.0) for x in range(0, 1001, 10)], r"T.csv: not a closed loop: the last point \(line 102\) is "
                                             r"1000 m from the first \(line 2\)"),   # collinear, open
    (CIRCLE[:30], r"T.csv: not a closed loop"),                                      # half a circle
    (CIRCLE[:3], r"T.csv: a closed track needs at least 4 points, found 3"),
    ([(5.0, 5.0)] * 6, r"T.csv line 3: the same point as line 2"),                  # zero length
    (CIRCLE[:10] + [CIRCLE[9]] + CIRCLE[10:], r"T.csv line 12: the same point as line 11"),
    ([(x / 10, y / 10) for x, y in CIRCLE], r"T.csv: the track is 62.8 m long; a track is 100 m to 100 km"),
    ([(x * 1e3, y * 1e3) for x, y in CIRCLE], r"T.csv: the track is 6.28e\+05 m long"),
    ([(0, 0), (100, 0), (100, 100), (99.0, 0.5), (0, 100)], r"T.csv line 4: radius of curvature"),  # a kink
    ([(0, 0), (100, 0), ("x", 1), (0, 100)], r"T.csv line 4: expected numbers x_m, y_m, got 'x,1'"),
    ([(0, 0), (100, 0), ("1_0", 1), (0, 100)], r"T.csv line 4: expected numbers x_m, y_m"),
    ([(0, 0), (100, 0), (3e8, 1), (0, 100)], r"T.csv line 4: expected finite x_m, y_m within ±1e\+08 m"),
])
def test_a_track_that_is_not_a_drivable_closed_loop_is_refused(folder, points, expect):
    path = folder / "T.csv"
    path.write_text("x_m,y_m\n" + "\n".join(f"{x},{y}" for x, y in points) + "\n")
    with pytest.raises(InputError, match=expect):
        load_track_csv(path)


def test_a_track_closed_explicitly_loads_and_a_tight_ellipse_does_not(folder):
    path = folder / "T.csv"
    path.write_text(_points(CIRCLE + [CIRCLE[0]]))
    assert load_track_csv(path).length_m == pytest.approx(2 * math.pi * 100, rel=1e-3)
    tight = [(10 * math.cos(a), 40 * math.sin(a)) for a in np.linspace(0, 2 * math.pi, 120, endpoint=False)]
    path.write_text(_points(tight))        # 183 m round, 2.5 m radius at either end
    with pytest.raises(InputError, match=r"T.csv line (32|92): radius of curvature 2.5 m"):
        load_track_csv(path)


# --- the contract through the CLI ------------------------------------------------------------

def _write_cli_cases(root):
    """{case: (argv, the fragment its one message line must hold)}; every file written in ``root``."""
    root.mkdir()
    good_csv = _motion_text()
    cases = {}

    def study(case, text, csv=good_csv, csv_bytes=None):
        folder = root / case
        folder.mkdir()
        (folder / "drive.csv").write_bytes(csv_bytes if csv_bytes is not None else csv.encode("utf-8"))
        path = folder / "study.toml"
        path.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8"))
        return folder, path

    folder, path = study("latin1_study", _study_text(description="Prüfstand").encode("latin-1"))
    cases["latin1_study"] = (["run", path], f"{path} line 1, column 5: byte 0xFC is not UTF-8 text")
    folder, path = study("utf16_no_bom_csv", _study_text(), csv_bytes=good_csv.encode("utf-16-le"))
    cases["utf16_no_bom_csv"] = (["run", path], f"{folder / 'drive.csv'} line 1, column 2: NUL character")
    lines = good_csv.splitlines()
    lines[5] = "0.03,1e400," + lines[5].split(",", 2)[2]
    folder, path = study("overflow_cell", _study_text(), csv="\n".join(lines) + "\n")
    cases["overflow_cell"] = (["run", path],
                              f"{folder / 'drive.csv'} line 6: column fx_mps2: not a finite number ('1e400')")
    folder, path = study("long_name", _study_text(name="n" * 300))
    cases["long_name"] = (["run", path], f"{path}: name: 'nnnn")
    track = root / "Line.csv"
    track.write_text(_points([(x, 0.0) for x in range(0, 1001, 10)] + [(x, 0.0) for x in range(990, 0, -10)]))
    cases["collinear_track"] = (["lap", track], f"{track} line ")
    return cases


@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory):
    """Every CLI case run at once (they are independent): {case: (process, its --out)}."""
    root = tmp_path_factory.mktemp("cli") / "cases"
    cases = _write_cli_cases(root)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    running = {}
    for case, (argv, expect) in cases.items():
        out = root / case / "out" if (root / case).is_dir() else root / "lap_out"
        command = [sys.executable, "-m", "workbench", *map(str, argv), "--out", str(out)]
        command += ["--no-plots"] if argv[0] == "run" else []
        proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        running[case] = (proc, out, expect)
    done = {}
    for case, (proc, out, expect) in running.items():
        stdout, stderr = proc.communicate(timeout=300)
        done[case] = (proc.returncode, stdout, stderr, out, expect)
    return done


@pytest.mark.parametrize("case", ["latin1_study", "utf16_no_bom_csv", "overflow_cell", "long_name",
                                  "collinear_track"])
def test_the_cli_gives_exit_2_one_line_no_traceback_and_writes_nothing(cli_runs, case):
    code, stdout, stderr, out, expect = cli_runs[case]
    assert code == 2, stderr
    assert "Traceback" not in stderr and stdout == ""
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and expect in lines[0], stderr
    assert not out.exists()
    assert [p.name for p in out.parent.iterdir() if p.name.startswith(".")] == []
