"""Output folders: workbench replaces only what it wrote, never the current folder, never half.

Every command (run, compare, omct, lap, tune) through the CLI as a subprocess: a folder the user
owns is refused (exit 2, one message, nothing written), so are the current folder, a file and a
parent that cannot be written; ``--force`` replaces a foreign folder; a rerun replaces (tune:
resumes) its own output; the swap is atomic, also when two commands write one folder at once and
when a command is killed while it writes; what a killed command left is cleaned by the next
write, and output folders follow the umask.
"""

import errno
import json
import multiprocessing
import os
import shutil
import signal
import socket
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import ROOT, deny_access, run_workbench, without_root_override

from workbench import __version__, cli
from workbench.errors import InputError
from workbench.reports import output
from workbench.reports.output import (
    MARKER,
    atomic_directory,
    check_destination,
    claim_directory,
    private_folder,
    read_marker,
)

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


_cli = run_workbench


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
    deny_access(monkeypatch, parent)
    monkeypatch.chdir(tmp_path)
    args, _ = COMMANDS[kind]
    assert cli.main([*map(str, args(studies)), "--out", str(parent / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot create output folder" in err[0] and "not writable" in err[0], err
    assert list(parent.iterdir()) == []


@pytest.mark.parametrize("kind", KINDS)
def test_a_really_read_only_parent_is_refused(kind, studies, tmp_path):
    prefix = without_root_override()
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
    files = marker.pop("files", [])   # a whole output lists what it wrote (a tuning grows as it runs)
    assert marker == {"kind": kind, "study": marker["study"], "workbench_version": __version__}
    assert (mine / written).exists() and (kind == "tune" or written in files)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine"]    # no temp folder, no lock file
    # Rerun into its own output: replaced whole (tune: resumed in place), the marker kept; a file
    # an earlier run wrote (listed in its marker) goes, one the user put in stops the rerun.
    (mine / "stale.txt").write_text("from an earlier run\n")
    if kind != "tune":
        (mine / MARKER).write_text(json.dumps({**marker, "files": [*files, "stale.txt"]}))
    again = _cli(*COMMANDS[kind][0](studies), "--out", mine,
                 *(["--trials", "3"] if kind == "tune" else []))
    assert again.returncode in (0, 1), again.stderr
    assert {k: v for k, v in read_marker(mine).items() if k != "files"} == marker
    assert (mine / written).exists()
    if kind == "tune":
        assert json.loads((mine / "summary.json").read_text())["trials_finished"] == 3
        assert (mine / "tune.log").exists()
    else:
        assert not (mine / "stale.txt").exists()
        (mine / "notes.txt").write_text("a user's own note\n")
        (mine / "sub").mkdir()
        before = _listing(mine)
        _refused(_command(kind, studies, mine), f"{mine} holds files workbench did not write there "
                 "(notes.txt, sub)", "--force")
        assert _listing(mine) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine"]


def test_marker_of_each_output_names_its_command_and_study(studies, tmp_path):
    proc = _cli("run", studies["a"], "--out", tmp_path / "r")
    assert proc.returncode in (0, 1), proc.stderr
    marker = json.loads((tmp_path / "r" / MARKER).read_text())
    assert marker == {"kind": "run", "study": "safety_a", "workbench_version": __version__,
                      "files": sorted(p.relative_to(tmp_path / "r").as_posix()
                                      for p in (tmp_path / "r").rglob("*") if p.name != MARKER)}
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
    real_mkdir = os.mkdir

    def denied(path, *args, **kwargs):
        if ".tmp-" in os.fspath(path):
            raise PermissionError(13, "Permission denied")
        return real_mkdir(path, *args, **kwargs)

    monkeypatch.setattr(output.os, "mkdir", denied)
    with pytest.raises(InputError, match=r"out: cannot create output folder \(Permission denied\)"):
        with atomic_directory(tmp_path / "out", "run"):
            pass
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_as_the_temporary_folder_is_made_leaves_nothing_behind(signum, tmp_path, monkeypatch):
    """The signal lands between the folder's mkdir and its lock (test_interrupts met it so under
    load): it takes effect once the folder is known, which is then removed."""
    class Stopped(BaseException):
        pass

    def stop(*_):
        raise Stopped

    real_lock = output._lock_folder

    def lock_after_a_signal(folder, *args):
        signal.raise_signal(signum)
        return real_lock(folder, *args)

    monkeypatch.setattr(output, "_lock_folder", lock_after_a_signal)
    previous = signal.signal(signum, stop)
    try:
        with pytest.raises(Stopped):
            with atomic_directory(tmp_path / "out", "run"):
                pytest.fail("the body ran despite the signal")
    finally:
        signal.signal(signum, previous)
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


# ---------------------------------------------------------------------------- races, stale folders, umask


def _write_repeatedly(out: Path, tag: str, n: int, outcome: list) -> None:
    for _ in range(n):
        try:
            with atomic_directory(out, "run", tag) as tmp:
                _write(tmp, tag, n=5)
            outcome.append("ok")
        except BaseException as exc:  # reported to the test
            outcome.append(repr(exc))


def _repeated_writer(out: str, tag: str, exchange: bool, n: int, results) -> None:
    if not exchange:
        output._renameat2 = lambda: None
    outcome = []
    _write_repeatedly(Path(out), tag, n, outcome)
    results.put(outcome)


@pytest.mark.parametrize("appeared", [False, True], ids=["held", "appeared_after_the_open"])
def test_a_check_between_two_swaps_is_not_fooled_by_a_reused_inode(appeared, tmp_path, monkeypatch):
    """What the racing writers' test once met in CI: the check listed p0's output, a swap put t0's
    in before its marker was read, and a second swap put p0's files back in a new folder that took
    the first one's freed inode (ext4 gives it at once). That folder passed for the one listed, and
    p0's files were called foreign to t0's marker. The folder being checked is now held open, so its
    inode is not reused; the check sees the swaps and reads again. ``appeared``: the check's open
    found no folder, one that came just after (a write, or the two renames of a swap): it is not
    held, so the check starts again."""
    out = tmp_path / "out"

    def write(tag):
        with atomic_directory(out, "run", tag) as tmp:
            _write(tmp, tag, n=5)

    write("p0")
    first, real, swaps = os.stat(out).st_ino, output.read_marker, []

    def swapped_meanwhile(folder):
        if swaps:  # the writes' own checks, and the check's reads after the swaps
            return real(folder)
        swaps.append("t0")
        write("t0")
        marker = real(folder)
        for _ in range(20):  # p0's files again, until its folder has the first one's inode
            swaps.append("p0")
            write("p0")
            if os.stat(out).st_ino == first:
                break
        return marker

    monkeypatch.setattr(output, "read_marker", swapped_meanwhile)
    if appeared:
        real_open, opens = os.open, []

        def open_before_it_came(path, *args, **kw):
            if Path(path) == out and not opens:
                opens.append(path)
                raise FileNotFoundError(errno.ENOENT, "No such file or directory", str(path))
            return real_open(path, *args, **kw)

        monkeypatch.setattr(os, "open", open_before_it_came)
    check_destination(out, "run", "x")
    assert swaps[0] == "t0" and len(swaps) > 1 and read_marker(out)["study"] == "p0"
    assert not appeared or opens


def test_an_output_path_in_a_loop_of_links_or_past_a_closed_folder_is_refused_in_one_line(tmp_path,
                                                                                          monkeypatch):
    (tmp_path / "a").symlink_to(tmp_path / "b")
    (tmp_path / "b").symlink_to(tmp_path / "a")
    with pytest.raises(InputError, match=r"a: output path is a loop of symbolic links|a: cannot read"):
        check_destination(tmp_path / "a", "run", "x")
    closed = tmp_path / "closed" / "out"
    real = Path.is_symlink
    monkeypatch.setattr(Path, "is_symlink", lambda p: (_ for _ in ()).throw(
        PermissionError(errno.EACCES, "Permission denied", str(p))) if p == closed else real(p))
    with pytest.raises(InputError, match=r"out: cannot read the output path \(Permission denied\); give"):
        check_destination(closed, "run", "x")


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "two_renames"])
def test_writers_racing_on_one_folder_all_succeed_one_after_the_other(exchange, tmp_path, monkeypatch):
    """Two threads and two processes write one folder over and over (the audit: 242 of 600 writes
    failed); every write succeeds, the last one wins whole, and a check of the folder made while
    they swap it never mistakes a folder in mid-swap for a user's."""
    if not exchange:
        monkeypatch.setattr(output, "_renameat2", lambda: None)
    out, n = tmp_path / "out", 75
    ctx = multiprocessing.get_context("fork")
    results = ctx.Queue()
    procs = [ctx.Process(target=_repeated_writer, args=(str(out), f"p{i}", exchange, n, results))
             for i in range(2)]
    outcomes = [[], []]
    threads = [threading.Thread(target=_write_repeatedly, args=(out, f"t{i}", n, outcomes[i]))
               for i in range(2)]
    checks, done = [], threading.Event()

    def check():
        while not done.is_set():
            try:
                check_destination(out, "run", "x")
                checks.append("ok")
            except InputError as exc:
                checks.append(str(exc))

    checker = threading.Thread(target=check)
    for worker in (*procs, *threads, checker):
        worker.start()
    for t in threads:
        t.join(timeout=120)
    outcomes += [results.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(timeout=60)
    done.set()
    checker.join(timeout=60)
    everything = [x for o in outcomes for x in o]
    assert len(everything) == 4 * n and set(everything) == {"ok"}, [x for x in everything if x != "ok"][:5]
    assert checks and set(checks) == {"ok"}, [c for c in checks if c != "ok"][:5]
    tag = read_marker(out)["study"]
    assert _files(out) == {MARKER, *(f"{tag}-{k}.txt" for k in range(5))}  # one writer's, whole
    assert _files(tmp_path) == {"out"}


def _dead_pid() -> int:
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True)
    return int(proc.stdout)


def _leftover(parent: Path, name: str) -> Path:
    folder = parent / name
    folder.mkdir()
    (folder / "report.json").write_text("{}" * 1000)
    (folder / "sub").mkdir()
    (folder / "sub" / "plot.png").write_bytes(b"x" * 1000)
    return folder


def _holding_lock(folder: Path) -> subprocess.Popen:
    """A live process holding ``folder``'s lock (a writer at work), until it is told to stop."""
    code = ("import fcntl, os, sys; fd = os.open(sys.argv[1], os.O_RDONLY); fcntl.flock(fd, fcntl.LOCK_EX); "
            "print('locked', flush=True); sys.stdin.read()")
    proc = subprocess.Popen([sys.executable, "-c", code, str(folder)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_the_next_write_removes_what_killed_writers_left_and_only_that(tmp_path):
    """Temporary folders of writers that are gone (a dead pid, nobody holding the folder's lock;
    also the old output a killed two-rename swap left) are removed at the next write to that
    destination, even if that write fails; those of live writers, of other hosts and of other
    destinations stay."""
    host, dead = socket.gethostname(), _dead_pid()
    out = tmp_path / "out"
    stale = [_leftover(tmp_path, f".out.tmp-{dead}@{host}-0a1b2c3d"),
             _leftover(tmp_path, f".out.tmp-{dead}@{host}-9f8e7d6c-old")]
    live_pid = _leftover(tmp_path, f".out.tmp-{os.getpid()}@{host}-11111111")         # this process
    locked = _leftover(tmp_path, f".out.tmp-{_dead_pid()}@{host}-22222222")          # a live lock holder
    other_host = _leftover(tmp_path, f".out.tmp-{dead}@{host}-elsewhere.example-33333333")
    other_dest = _leftover(tmp_path, f".other.tmp-{dead}@{host}-44444444")
    user = _leftover(tmp_path, ".out.tmp-notes")                                     # not workbench's name
    holder = _holding_lock(locked)
    try:
        with pytest.raises(RuntimeError, match="half way"):
            with atomic_directory(out, "run", "one") as tmp:
                _write(tmp, "one", n=2)
                raise RuntimeError("half way")
        assert not any(p.exists() for p in stale)  # removed although this write failed
        kept = {p.name for p in (live_pid, locked, other_host, other_dest, user)}
        assert _files(tmp_path) == kept
        with atomic_directory(out, "run", "two") as tmp:
            _write(tmp, "two")
        assert _files(tmp_path) == kept | {"out"}
    finally:
        holder.stdin.close()
        holder.wait(timeout=30)
    with atomic_directory(out, "run", "three") as tmp:  # the lock holder has gone now
        _write(tmp, "three")
    assert not locked.exists() and live_pid.exists() and other_host.exists() and user.exists()


def test_a_killed_writer_not_yet_reaped_is_gone_too(tmp_path):
    """A writer killed by SIGKILL whose parent has not reaped it yet (a zombie) no longer writes."""
    out = tmp_path / "out"
    code = ("import sys, time\nfrom pathlib import Path\n"
            "from workbench.reports.output import atomic_directory\n"
            "with atomic_directory(Path(sys.argv[1]), 'run', 'killed') as tmp:\n"
            "    (tmp / 'report.json').write_text('{}')\n"
            "    print('writing', flush=True)\n"
            "    time.sleep(600)\n")
    proc = subprocess.Popen([sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONPATH=str(ROOT)))
    try:
        assert proc.stdout.readline().strip() == "writing"
        left = [p for p in tmp_path.iterdir() if p.name.startswith(".out.tmp-")]
        assert len(left) == 1 and (left[0] / "report.json").exists()
        with atomic_directory(out, "run", "meanwhile") as tmp:  # the writer is alive: its folder stays
            _write(tmp, "meanwhile")
        assert left[0].exists()
        os.kill(proc.pid, signal.SIGKILL)
        deadline = time.monotonic() + 60
        while output._alive(proc.pid):  # a zombie (not reaped until proc.wait()) is not alive
            assert time.monotonic() < deadline
            time.sleep(0.05)
        with atomic_directory(out, "run", "after") as tmp:
            _write(tmp, "after")
        assert _files(tmp_path) == {"out"} and read_marker(out)["study"] == "after"
    finally:
        proc.kill()
        proc.wait()


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_output_folders_follow_the_umask(umask, tmp_path):
    """Like any folder the user creates: 0o777 less the umask (a temporary folder's 0o700 does not
    survive into the output), for atomic outputs, a tuning's claimed folder and parents made."""
    previous = os.umask(umask)
    try:
        with atomic_directory(tmp_path / "made" / "out", "run", "x") as tmp:
            _write(tmp, "x", n=1)
        claim_directory(tmp_path / "tune", "tune", "y")
    finally:
        os.umask(previous)
    for folder in (tmp_path / "made", tmp_path / "made" / "out", tmp_path / "tune"):
        assert stat.S_IMODE(folder.stat().st_mode) == 0o777 & ~umask, folder
    assert stat.S_IMODE((tmp_path / "made" / "out" / MARKER).stat().st_mode) == 0o666 & ~umask


def test_a_failing_write_leaves_no_folder_it_made(tmp_path):
    out = tmp_path / "new" / "deeper" / "out"
    with pytest.raises(InputError, match=r"out: cannot write the output \(No space left on device\); "
                                         "nothing written"):
        with atomic_directory(out, "run", "x") as tmp:
            _write(tmp, "x", n=1)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    assert list(tmp_path.iterdir()) == []


def test_a_private_working_folder_replaces_what_a_killed_command_left(tmp_path):
    """The folder a tuning writes its files in before renaming them (``write_tuning``): one a killed
    command left (its pid gone) is removed when the next one is made; a live command's stays."""
    host = socket.gethostname()
    dead = _leftover(tmp_path, f".tune.tmp-{_dead_pid()}@{host}-abc123")
    live = _leftover(tmp_path, f".tune.tmp-{os.getpid()}@{host}-def456")
    other_host = _leftover(tmp_path, f".tune.tmp-{_dead_pid()}@elsewhere.example-0")
    made = private_folder(tmp_path, ".tune.tmp-")
    assert made.name.startswith(f".tune.tmp-{os.getpid()}@{host}-") and made.is_dir()
    assert not dead.exists() and live.exists() and other_host.exists()
