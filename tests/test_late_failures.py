"""What can fail late is checked before the work starts: exit 2, one line, nothing left behind.

`tune --out` that is a file, a read-only folder, a tuning whose journal cannot be written or a
folder in a read-only parent; `run --out` in a read-only parent; `--refine` with an objective
that is not smooth: each refused before the first trial or simulation. A full disk while the
outputs are written (an ``OSError(ENOSPC)`` from a write) is one message naming the folder, the
previous output as it was and no temporary folder. And valid input is not a failure: a serial
robot at rest passes, exit 0.
"""

import errno
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT, deny_access, without_root_override
from test_interrupts import _small_tuning

from workbench import cli
from workbench.reports import run_report, tune_report

ENOSPC = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

ROBOT_AT_REST = '''name = "robot_at_rest"
[input]
sample_rate_hz = 50.0
[input.step]
duration_s = 2.0
specific_force_mps2 = [0.0, 0.0, 9.81]
[cueing]
algorithm = "cylindrical"
[platform]
type = "serial_robot"
'''


@pytest.fixture(scope="module")
def tuning(tmp_path_factory) -> Path:
    return _small_tuning(tmp_path_factory.mktemp("late"))


def _cli(*args, cwd=None, prefix=()):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    start = time.monotonic()
    proc = subprocess.run([*prefix, sys.executable, "-m", "workbench", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=300)
    proc.elapsed_s = time.monotonic() - start
    return proc


def _refused(proc, *fragments) -> str:
    """Exit 2 with one line on stderr and nothing on stdout: refused before any work."""
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("workbench: error: "), proc.stderr
    assert proc.stdout == ""
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


def _one_error(capsys, *fragments) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    errors = [line for line in lines if line.startswith("workbench: error: ")]
    assert len(errors) == 1 and "Traceback" not in captured.err, captured.err
    for fragment in fragments:
        assert fragment in errors[0], errors[0]
    return errors[0]


def _listing(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else b"<dir>")
            for p in sorted(folder.rglob("*"))}


def test_tune_into_a_file_is_refused(tuning, tmp_path):
    target = tmp_path / "notes.txt"
    target.write_text("notes\n")
    _refused(_cli("tune", tuning, "--out", target), str(target), "not a folder")
    assert target.read_text() == "notes\n" and [p.name for p in tmp_path.iterdir()] == ["notes.txt"]


@pytest.mark.parametrize("what", ["empty_folder", "own_tuning", "journal", "parent"])
def test_tune_where_it_cannot_write_is_refused_before_the_first_trial(what, tuning, tmp_path):
    prefix = without_root_override()
    out = tmp_path / "out"
    if what != "parent":
        out.mkdir()
    if what in ("own_tuning", "journal"):
        assert _cli("tune", tuning, "--out", out, "--trials", "1").returncode in (0, 1)
    locked = {"empty_folder": out, "own_tuning": out, "journal": out / "tune.log", "parent": tmp_path}[what]
    before = _listing(tmp_path)
    locked.chmod(0o444 if what == "journal" else 0o555)
    try:
        proc = _cli("tune", tuning, "--out", out, "--trials", "3", prefix=prefix)
    finally:
        locked.chmod(0o644 if what == "journal" else 0o755)
    _refused(proc, str(locked), "not writable")
    assert _listing(tmp_path) == before


def test_a_read_only_tuning_folder_is_refused_in_process(tuning, tmp_path, monkeypatch, capsys):
    """The same check as a user meets it (``os.access`` says no), where root cannot drop its override."""
    out = tmp_path / "out"
    out.mkdir()
    deny_access(monkeypatch, out)
    monkeypatch.chdir(tmp_path)
    assert cli.main(["tune", str(tuning), "--out", str(out), "--trials", "3"]) == 2
    _one_error(capsys, f"{out}: the output folder is not writable")
    assert list(out.iterdir()) == []


def test_run_into_a_read_only_parent_is_refused(tmp_path):
    prefix = without_root_override()
    parent = tmp_path / "readonly"
    parent.mkdir()
    (tmp_path / "robot.toml").write_text(ROBOT_AT_REST)
    parent.chmod(0o555)
    try:
        proc = _cli("run", tmp_path / "robot.toml", "--out", parent / "sub" / "out", prefix=prefix)
    finally:
        parent.chmod(0o755)
    _refused(proc, "cannot create output folder", "not writable")
    assert list(parent.iterdir()) == []


def test_refine_with_an_objective_that_is_not_smooth_is_refused_before_the_search(tuning, tmp_path):
    text = tuning.read_text().replace('metric = "perception.rms_error"', 'metric = "perception.abs_delay_s"')
    study = tmp_path / "delay.toml"
    study.write_text(text)
    _refused(_cli("tune", study, "--out", tmp_path / "out", "--refine"),
             "--refine needs a smooth objective (an rms_error metric), not 'perception.abs_delay_s'")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["delay.toml"]


def test_refine_of_a_study_the_model_does_not_cover_is_refused_before_the_search(tmp_path):
    text = ROBOT_AT_REST + '''[tune]
trials = 50
[[tune.parameter]]
path = "cueing.translational.y.omega_n_radps"
low = 0.3
high = 2.0
[[tune.objective]]
metric = "fidelity.rms_error"
weights = { fy = 1.0 }
'''
    (tmp_path / "robot_tune.toml").write_text(text)
    _refused(_cli("tune", tmp_path / "robot_tune.toml", "--out", tmp_path / "out", "--refine"),
             "--refine: the CasADi model covers the classical washout on a parallel platform")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["robot_tune.toml"]


def _full_disk(*args, **kwargs):
    raise ENOSPC


def test_a_full_disk_while_a_run_writes_keeps_the_previous_output(tmp_path, monkeypatch, capsys):
    (tmp_path / "robot.toml").write_text(ROBOT_AT_REST)
    out = tmp_path / "out"
    monkeypatch.chdir(tmp_path)
    assert cli.main(["run", "robot.toml", "--out", str(out), "--no-plots"]) == 0
    capsys.readouterr()
    before, around = _listing(out), sorted(p.name for p in tmp_path.iterdir())
    monkeypatch.setattr(run_report, "write_columns", _full_disk)
    assert cli.main(["run", "robot.toml", "--out", str(out), "--no-plots"]) == 2
    _one_error(capsys, f"{out}: cannot write the output (No space left on device)",
               "the previous output is kept")
    assert _listing(out) == before and sorted(p.name for p in tmp_path.iterdir()) == around
    # a first run into a folder that does not exist yet leaves no folder at all
    assert cli.main(["run", "robot.toml", "--out", str(tmp_path / "new" / "out"), "--no-plots"]) == 2
    _one_error(capsys, "No space left on device", "nothing written")
    assert sorted(p.name for p in tmp_path.iterdir()) == around


def test_a_full_disk_while_a_tuning_writes_keeps_its_previous_outputs(tuning, tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    monkeypatch.chdir(tmp_path)
    assert cli.main(["tune", str(tuning), "--out", str(out), "--trials", "2"]) in (0, 1)
    capsys.readouterr()
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.name != "tune.log"}
    monkeypatch.setattr(tune_report, "_markdown", _full_disk)
    assert cli.main(["tune", str(tuning), "--out", str(out), "--trials", "3"]) == 2
    _one_error(capsys, f"{out}: cannot write the tuning outputs (No space left on device)",
               "the previous ones are kept", f"{out}/tune.log")
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.name != "tune.log"} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    monkeypatch.undo()
    monkeypatch.chdir(tmp_path)
    assert cli.main(["tune", str(tuning), "--out", str(out), "--trials", "3"]) in (0, 1)  # kept trials
    assert "this call ran 0 trials" in capsys.readouterr().err


def test_a_serial_robot_at_rest_passes(tmp_path):
    """Valid input that moves nothing: every deviation is zero, no delay can be estimated (the cues
    are constant) and the verdict is PASS, exit 0 (the audit saw a None printed as a number)."""
    (tmp_path / "robot.toml").write_text(ROBOT_AT_REST)
    proc = _cli("run", tmp_path / "robot.toml", "--out", tmp_path / "out")
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    assert "robot_at_rest: PASS" in proc.stdout and "motion as commanded: head.position_error" in proc.stdout
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["pass"] is True
    assert all(t["first_exceeded_s"] is None for t in report["tolerances"].values())


def test_tolerance_and_limit_lines_print_a_missing_number_as_na(capsys):
    from workbench.chain import DeviationCheck

    assert cli._number(None, ".2f") == "n/a" and cli._number(0.5, ".3g", 2.0) == "1"
    check = DeviationCheck("head.position_error", "m", 0.2, 0.05, None)
    assert check.passed and cli._number(check.first_exceeded_s, ".2f") == "n/a"
