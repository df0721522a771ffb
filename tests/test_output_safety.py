"""Output folders: workbench replaces only what it wrote, never the current folder, never half.

Every command (run, compare, omct, lap, tune) through the CLI as a subprocess: a folder the user
owns is refused (exit 2, one message, nothing written), so are the current folder, a file and a
parent that cannot be written; ``--force`` replaces a foreign folder; a rerun replaces (tune:
resumes) its own output; the swap is atomic, also when two commands write one folder at once and
when a command is killed while it writes.
"""

import json
import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT

from workbench import __version__, cli
from workbench.errors import InputError
from workbench.reports import output
from workbench.reports.output import MARKER, atomic_directory, read_marker

STUDY = '''name = "{name}"
[input]
sample_rate_hz = {rate}
[input.drive]
initial_speed_mps = 20.0
[[input.drive.maneuvers]]
kind = "cruise"
duration_s = {cruise}
[[input.drive.maneuvers]]
kind = "brake"
duration_s = 3.0
peak_mps2 = 5.0
ramp_s = 0.6
[cueing]
[cueing.specific_force]
scale = {{ x = 0.5, y = 0.5, z = 0.5 }}
[cueing.tilt]
max_angle_rad = 0.15
x = {{ zeta = 1.0, omega_n_radps = 3.0 }}
y = {{ zeta = 1.0, omega_n_radps = 3.0 }}
[platform]
type = "pneumatic_3dof"
'''

TUNE = '''[tune]
trials = 2
seed = 3
[[tune.parameter]]
path = "cueing.tilt.x.omega_n_radps"
low = 1.0
high = 12.0
log = true
[[tune.objective]]
metric = "vehicle.rms_error"
weights = { fx = 1.0 }
'''


def _study(folder: Path, name: str, rate=50.0, cruise=1.0, extra="") -> Path:
    path = folder / f"{name}.toml"
    path.write_text(STUDY.format(name=name, rate=rate, cruise=cruise) + extra)
    return path


@pytest.fixture(scope="module")
def studies(tmp_path_factory):
    folder = tmp_path_factory.mktemp("studies")
    return {"a": _study(folder, "safety_a"), "b": _study(folder, "safety_b"),
            "tune": _study(folder, "safety_tune", extra=TUNE)}


# Each command with the fastest arguments that still write its whole output, and a file it writes.
COMMANDS = {
    "run": (lambda s: ["run", s["a"]], "report.json"),
    "compare": (lambda s: ["compare", s["a"], s["b"]], "comparison.json"),
    "omct": (lambda s: ["omct", s["a"], "--tests", "6"], "omct.csv"),
    "lap": (lambda s: ["lap", "Monza", "--rate-hz", "10"], "lap.json"),  # cached after the first lap
    "tune": (lambda s: ["tune", s["tune"], "--trials", "2"], "summary.json"),
}
KINDS = list(COMMANDS)


def _cli(*args, cwd=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "workbench", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=300)


def _command(kind, studies, out):
    args, _ = COMMANDS[kind]
    return _cli(*args(studies), "--out", out)


def _refused(proc, *fragments):
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("workbench: error: "), proc.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    assert proc.stdout == ""
    return lines[0]


def _listing(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else b"<dir>")
            for p in sorted(folder.rglob("*"))}


def _user_folder(parent: Path) -> Path:
    folder = parent / "mine"
    (folder / "sub").mkdir(parents=True)
    (folder / "thesis.tex").write_text("a user's own work\n")
    (folder / "sub" / "data.csv").write_text("1,2,3\n")
    return folder


# ---------------------------------------------------------------------------- every command


@pytest.mark.parametrize("kind", KINDS)
def test_a_folder_workbench_did_not_write_is_refused(kind, studies, tmp_path):
    mine = _user_folder(tmp_path)
    before, around = _listing(mine), sorted(p.name for p in tmp_path.iterdir())
    _refused(_command(kind, studies, mine), str(mine), f"no {MARKER}", "--out", "--force")
    assert _listing(mine) == before                           # the user's files untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == around  # no temp folder, no lock file


@pytest.mark.parametrize("kind", KINDS)
def test_the_current_folder_is_refused(kind, studies, tmp_path):
    cwd = tmp_path / "work"
    cwd.mkdir()
    (cwd / "keep.txt").write_text("keep\n")
    before, around = _listing(cwd), _listing(tmp_path)
    args, _ = COMMANDS[kind]
    for out in ([".", ".."] if kind == "run" else ["."]):  # the current folder, or one containing it
        proc = _cli(*args(studies), "--out", out, "--force", cwd=cwd)  # --force does not change that
        _refused(proc, "is the current folder or contains it")
        assert _listing(cwd) == before and _listing(tmp_path) == around  # no ..tmp-* folder either


@pytest.mark.parametrize("kind", KINDS)
def test_a_file_as_output_is_refused(kind, studies, tmp_path):
    target = tmp_path / "notes.txt"
    target.write_text("notes\n")
    _refused(_command(kind, studies, target), str(target), "not a folder")
    assert target.read_text() == "notes\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


@pytest.mark.parametrize("kind", KINDS)
def test_a_parent_that_is_a_file_is_refused(kind, studies, tmp_path):
    """A parent that cannot hold the output because it is a file (this one stops root too)."""
    parent = tmp_path / "parent"
    parent.write_text("x\n")
    _refused(_command(kind, studies, parent / "out"), "cannot create output folder", "not a folder")
    assert parent.read_text() == "x\n" and sorted(p.name for p in tmp_path.iterdir()) == ["parent"]


@pytest.mark.parametrize("kind", KINDS)
def test_a_read_only_parent_is_refused_before_any_work(kind, studies, tmp_path, monkeypatch, capsys):
    """The check a user meets in a read-only folder (``os.access`` says no), in process with
    ``os.access`` monkeypatched: chmod 0o555 does not stop root, who runs these tests in CI and
    containers, and setpriv (next test) may be missing. Refused before any simulation."""
    parent = tmp_path / "readonly"
    parent.mkdir()
    real_access = os.access
    monkeypatch.setattr(output.os, "access",
                        lambda p, mode, **kw: False if Path(p) == parent else real_access(p, mode, **kw))
    monkeypatch.chdir(tmp_path)
    args, _ = COMMANDS[kind]
    assert cli.main([*map(str, args(studies)), "--out", str(parent / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot create output folder" in err[0] and "not writable" in err[0], err
    assert list(parent.iterdir()) == []


def _without_root_override() -> list[str]:
    """A command prefix under which chmod 0o555 stops this process: none for a normal user; for root,
    setpriv dropping CAP_DAC_OVERRIDE (root may write anywhere with it). Skips where neither works."""
    if os.geteuid() != 0:
        return []
    prefix = ["setpriv", "--bounding-set", "-dac_override,-dac_read_search"]
    if shutil.which("setpriv") is None or subprocess.run([*prefix, "true"], capture_output=True).returncode:
        pytest.skip("running as root without setpriv: a read-only folder does not stop root")
    return prefix


@pytest.mark.parametrize("kind", KINDS)
def test_a_really_read_only_parent_is_refused(kind, studies, tmp_path):
    prefix = _without_root_override()
    parent = tmp_path / "readonly"
    parent.mkdir()
    parent.chmod(0o555)
    try:
        args, _ = COMMANDS[kind]
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        proc = subprocess.run([*prefix, sys.executable, "-m", "workbench", *map(str, args(studies)),
                               "--out", str(parent / "out")], capture_output=True, text=True, env=env,
                              timeout=300)
        _refused(proc, "cannot create output folder", "not writable")
        assert list(parent.iterdir()) == []
    finally:
        parent.chmod(0o755)


@pytest.mark.parametrize("kind", KINDS)
def test_force_replaces_a_foreign_folder_and_a_rerun_replaces_its_own_output(kind, studies, tmp_path):
    _, written = COMMANDS[kind]
    mine = _user_folder(tmp_path)
    proc = _cli(*COMMANDS[kind][0](studies), "--out", mine, "--force")
    assert proc.returncode in (0, 1), proc.stderr
    assert not (mine / "thesis.tex").exists() and not (mine / "sub").exists()   # replaced, as asked
    marker = read_marker(mine)
    assert marker == {"kind": kind, "study": marker["study"], "workbench_version": __version__}
    assert (mine / written).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine"]    # no temp folder, no lock file
    # Rerun into its own output: replaced whole (tune: resumed in place), the marker kept.
    (mine / "stale.txt").write_text("from an earlier run\n")
    again = _cli(*COMMANDS[kind][0](studies), "--out", mine,
                 *(["--trials", "3"] if kind == "tune" else []))
    assert again.returncode in (0, 1), again.stderr
    assert read_marker(mine) == marker and (mine / written).exists()
    if kind == "tune":
        assert json.loads((mine / "summary.json").read_text())["trials_finished"] == 3
        assert (mine / "tune.log").exists()
    else:
        assert not (mine / "stale.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine"]


def test_marker_of_each_output_names_its_command_and_study(studies, tmp_path):
    proc = _cli("run", studies["a"], "--out", tmp_path / "r")
    assert proc.returncode in (0, 1), proc.stderr
    assert json.loads((tmp_path / "r" / MARKER).read_text()) == {
        "kind": "run", "study": "safety_a", "workbench_version": __version__}
    # another command's output is refused, and the message says whose it is
    _refused(_cli("omct", studies["a"], "--tests", "6", "--out", tmp_path / "r"),
             "holds a run output of safety_a", "give another --out or --force")
    # an empty folder is the user's too, but there is nothing in it to lose
    (tmp_path / "empty").mkdir()
    assert _cli("run", studies["a"], "--out", tmp_path / "empty").returncode in (0, 1)
    assert read_marker(tmp_path / "empty")["kind"] == "run"


def test_tune_refuses_the_tuning_folder_of_another_study(studies, tmp_path):
    out = tmp_path / "t"
    assert _cli("tune", studies["tune"], "--trials", "1", "--out", out).returncode in (0, 1)
    other = _study(tmp_path, "other_tune", extra=TUNE)
    before = _listing(out)
    _refused(_cli("tune", other, "--trials", "1", "--out", out), "holds the tuning of safety_tune")
    assert _listing(out) == before


def test_run_refuses_the_committed_tuning_folder(tmp_path):
    """`workbench run studies/pneumatic_3dof_tune.toml` would write results/pneumatic_3dof_tune/,
    the committed tuning record: refused, with the advice to give --out."""
    committed = ROOT / "results" / "pneumatic_3dof_tune"
    assert read_marker(committed) == {"kind": "tune", "study": "pneumatic_3dof_tune",
                                      "workbench_version": __version__}
    assert read_marker(ROOT / "results" / "cms_f1_lap_tune")["study"] == "cms_f1_lap_tune"
    shutil.copytree(committed, tmp_path / "results" / "pneumatic_3dof_tune")
    before = _listing(tmp_path)
    proc = _cli("run", ROOT / "studies" / "pneumatic_3dof_tune.toml", cwd=tmp_path)
    _refused(proc, "results/pneumatic_3dof_tune holds a tune output of pneumatic_3dof_tune", "--out")
    assert _listing(tmp_path) == before
    assert (tmp_path / "results" / "pneumatic_3dof_tune" / "tuned.toml").exists()


def test_version_force_and_storage_help():
    proc = _cli("--version")
    assert proc.returncode == 0 and proc.stdout.strip() == f"workbench {__version__}"
    for kind in KINDS:
        text = " ".join(_cli(kind, "--help").stdout.split())
        assert "--force replace DIR even if workbench did not write it" in text, kind
    text = " ".join(_cli("tune", "--help").stdout.split())
    assert "tune.log" in text and "sqlite" not in text.lower()


# ---------------------------------------------------------------------------- the swap itself


def _write(tmp: Path, tag: str, n: int = 4, pause_s: float = 0.0) -> None:
    for k in range(n):
        (tmp / f"{tag}-{k}.txt").write_text(tag * 1000)
        time.sleep(pause_s)


def _files(folder: Path) -> set[str]:
    return {p.name for p in folder.iterdir()}


def test_the_swap_exchanges_the_folders_in_one_step(tmp_path, monkeypatch):
    if output._renameat2() is None:
        pytest.skip("renameat2 is not available here (the two-rename fallback is tested below)")
    calls = []
    real = output._exchange
    monkeypatch.setattr(output, "_exchange", lambda a, b: calls.append((a, b)) or real(a, b))
    out = tmp_path / "out"
    with atomic_directory(out, "run", "one") as tmp:
        _write(tmp, "one")
    with atomic_directory(out, "run", "two") as tmp:
        _write(tmp, "two")
    assert len(calls) == 1 and calls[0][1] == out  # the second write swapped by RENAME_EXCHANGE
    assert _files(out) == {MARKER, *(f"two-{k}.txt" for k in range(4))}
    assert _files(tmp_path) == {"out"}


@pytest.mark.parametrize("variant", ["_libc_renameat2", "_syscall_renameat2"])
def test_both_ways_to_call_renameat2_exchange(variant, tmp_path):
    import ctypes

    if not sys.platform.startswith("linux"):
        pytest.skip("renameat2 is Linux's")
    call = getattr(output, variant)(ctypes.CDLL(None, use_errno=True))
    if call is None:
        pytest.skip(f"{variant}: not available on this machine")
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "in_a").touch()
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "in_b").touch()
    assert call(os.fsencode(tmp_path / "a"), os.fsencode(tmp_path / "b"), output._RENAME_EXCHANGE) == 0
    assert _files(tmp_path / "a") == {"in_b"} and _files(tmp_path / "b") == {"in_a"}


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "two_renames"])
def test_a_failing_body_leaves_the_old_folder_whole(exchange, tmp_path, monkeypatch):
    if not exchange:
        monkeypatch.setattr(output, "_renameat2", lambda: None)
    out = tmp_path / "out"
    with atomic_directory(out, "run", "old") as tmp:
        _write(tmp, "old")
    before = _listing(out)
    with pytest.raises(RuntimeError, match="half way"):
        with atomic_directory(out, "run", "new") as tmp:
            _write(tmp, "new", n=2)
            raise RuntimeError("half way")
    assert _listing(out) == before and _files(tmp_path) == {"out"}
    with atomic_directory(out, "run", "new") as tmp:  # and a body that succeeds replaces it whole
        _write(tmp, "new")
    assert _files(out) == {MARKER, *(f"new-{k}.txt" for k in range(4))} and _files(tmp_path) == {"out"}


def test_a_temporary_folder_that_cannot_be_made_is_one_clear_error(tmp_path, monkeypatch):
    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(output.tempfile, "mkdtemp", denied)
    with pytest.raises(InputError, match=r"out: cannot create output folder \(Permission denied\)"):
        with atomic_directory(tmp_path / "out", "run"):
            pass
    assert list(tmp_path.iterdir()) == []


def _writer(out: str, tag: str, exchange: bool, start, results) -> None:
    if not exchange:
        output._renameat2 = lambda: None
    start.wait()
    try:
        with atomic_directory(Path(out), "run", tag) as tmp:
            _write(tmp, tag, n=5, pause_s=0.01)
        results.put((tag, "ok"))
    except BaseException as exc:  # reported to the test
        results.put((tag, repr(exc)))


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "two_renames"])
def test_commands_writing_one_folder_at_once_leave_one_complete_output(exchange, tmp_path):
    ctx = multiprocessing.get_context("fork")
    out = tmp_path / "out"
    for _ in range(3):
        start, results = ctx.Barrier(6), ctx.Queue()
        procs = [ctx.Process(target=_writer, args=(str(out), f"w{i}", exchange, start, results))
                 for i in range(6)]
        for p in procs:
            p.start()
        for p in procs:
            p.join(timeout=60)
        outcome = dict(results.get(timeout=5) for _ in procs)
        assert set(outcome.values()) == {"ok"}, outcome
        tag = read_marker(out)["study"]
        assert _files(out) == {MARKER, *(f"{tag}-{k}.txt" for k in range(5))}  # one writer's, whole
        assert _files(tmp_path) == {"out"}  # no temp folder, old folder or lock file left


def test_kill_9_while_writing_leaves_the_old_output_or_the_new_whole(tmp_path):
    """A `workbench run` killed (SIGKILL: no clean-up runs) while it writes its files: the folder is
    the old complete output or, if the swap was done, the new complete one — never a mix."""
    (tmp_path / "o").mkdir()
    out = tmp_path / "o" / "out"
    old_study = _study(tmp_path, "old_one")
    assert _cli("run", old_study, "--out", out).returncode in (0, 1)
    old = _listing(out)
    long_study = _study(tmp_path, "new_one", rate=1000.0, cruise=40.0)  # long enough to be caught writing
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "workbench", "run", str(long_study), "--out", str(out)],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not any(p.name.startswith(".out.tmp-") for p in out.parent.iterdir()):
            assert proc.poll() is None and time.monotonic() < deadline, "the run ended before writing"
            time.sleep(0.02)
        time.sleep(1.0)  # well inside the writing (the time series and the plots take seconds)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the run finished before the kill; make its input longer"
    now = _listing(out)
    marker = json.loads(now[MARKER])
    if marker["study"] == "old_one":
        assert now == old
        left = [p for p in out.parent.iterdir() if p.name.startswith(".out.tmp-")]
        assert left and (left[0] / MARKER).exists()  # it was killed while writing, beside the old output
    else:  # killed after the swap (while the old folder was removed): the new output, whole
        assert set(now) == set(old) and json.loads(now["report.json"])["study"] == "new_one"
    # what the kill left behind is only a hidden temporary folder (.gitignore: .*.tmp-*) and at most
    # a lock file (.*.workbench-lock)
    assert all(p.name == "out" or p.name.startswith(".out.tmp-") or p.name == ".out.workbench-lock"
               for p in out.parent.iterdir())
    assert _cli("run", old_study, "--out", out).returncode in (0, 1)  # and the next run replaces it
    assert json.loads((out / MARKER).read_text())["study"] == "old_one"
    # ... and removes what the killed run left (its process is gone)
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".out.tmp-")]
