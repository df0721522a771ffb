"""`workbench tune` on one machine with the journal storage: a torn or corrupt tune.log, a directory
in its place, one tune per folder, a killed parent with --jobs 2, interrupted trials that do not
count, --trials/--jobs bounds, per-trial seeds and the exact total.

Every command is a real subprocess (with a timeout); every wait is bounded; nothing is timed.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
from conftest import ROOT
from test_tuning import _cli, _tune_study

from workbench.tuning import ledger

optuna.logging.set_verbosity(optuna.logging.WARNING)

_State = optuna.trial.TrialState
SIDE_FILE = re.compile(r"tune\.log\.cut-\d{8}T\d{6}Z(-\d+)?")
PROGRESS = re.compile(r"^\s+\[\d+/\d+\]")
WAIT_S = 120.0
"""The longest any test waits for a background command to reach a state."""


# --- helpers ------------------------------------------------------------------------------------

def _slow_study(tmp_path: Path, name: str, trials: int) -> Path:
    """``_tune_study`` with a 90 s turn instead of 3 s: a trial takes a few tenths of a second, so
    that a signal or a kill reliably lands while the command is still running."""
    path = _tune_study(tmp_path, name=name, trials=trials)
    text = path.read_text()
    slow = text.replace('kind = "turn_left"\nduration_s = 3.0', 'kind = "turn_left"\nduration_s = 90.0')
    assert slow != text
    path.write_text(slow)
    return path


def _trials(out: Path, name: str) -> list[optuna.trial.FrozenTrial]:
    storage = optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(str(out / "tune.log")))
    return optuna.load_study(study_name=name, storage=storage).trials


def _complete(trials) -> list[optuna.trial.FrozenTrial]:
    return [t for t in trials if t.state == _State.COMPLETE]


def _poll_complete(out: Path, name: str) -> int:
    """COMPLETE trials in ``out``'s journal so far (0 before the journal or the study exists).
    The journal is never created here: Optuna's backend would make an empty one."""
    if not (out / "tune.log").is_file():
        return 0
    try:
        return len(_complete(_trials(out, name)))
    except KeyError:   # the study is not created yet
        return 0


def _refused(*args, cwd=None) -> subprocess.CompletedProcess:
    """``_cli`` for a command that must be refused at once: a short timeout, so that a command that
    runs instead (thousands of trials) fails the test quickly rather than after ``_cli``'s 600 s."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "workbench", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=60)


def _messages(stderr: str) -> list[str]:
    """The lines of stderr that are neither progress nor the "<name>: tuning (...)" header."""
    return [line for line in stderr.splitlines()
            if line.strip() and not PROGRESS.match(line) and not re.match(r"\S+: tuning \(", line)]


def _assert_one_error(proc: subprocess.CompletedProcess, *parts: str) -> str:
    """Exit 2, no traceback, one error message, naming every one of ``parts``."""
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    messages = _messages(proc.stderr)
    assert len(messages) == 1 and messages[0].startswith("workbench: error: "), proc.stderr
    for part in parts:
        assert part in messages[0], (part, messages[0])
    return messages[0]


def _side_files(out: Path) -> list[Path]:
    return sorted(out.glob("tune.log.cut-*"))


class _Background:
    """``python -m workbench ARGS`` started in a session of its own, stderr to a file."""

    def __init__(self, tmp_path: Path, *args):
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        self.err_path = tmp_path / f"stderr-{time.monotonic_ns()}.txt"
        self._err = open(self.err_path, "w")
        self.proc = subprocess.Popen([sys.executable, "-m", "workbench", *map(str, args)], env=env,
                                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=self._err,
                                     start_new_session=True)

    @property
    def stderr(self) -> str:
        return self.err_path.read_text()

    def wait_for_complete(self, out: Path, name: str, n: int) -> int:
        deadline = time.monotonic() + WAIT_S
        while (done := _poll_complete(out, name)) < n:
            assert self.proc.poll() is None, f"exited {self.proc.returncode} early:\n{self.stderr}"
            assert time.monotonic() < deadline, f"fewer than {n} COMPLETE trials:\n{self.stderr}"
            time.sleep(0.05)
        return done

    def wait(self, timeout_s: float = WAIT_S) -> int:
        try:
            return self.proc.wait(timeout=timeout_s)
        finally:
            self.close()

    def close(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=30)
        self._err.close()


@pytest.fixture
def background(tmp_path):
    """Start background commands; whatever is still running at the end is killed."""
    started: list[_Background] = []

    def start(*args) -> _Background:
        command = _Background(tmp_path, *args)
        started.append(command)
        return command

    yield start
    for command in started:
        command.close()


def _proc_stat(pid: int) -> tuple[str, int] | None:
    """(state, start time) of process ``pid`` from /proc, None if there is none."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    except OSError:
        return None
    return fields[0], int(fields[19])


def _children(pid: int) -> dict[int, int]:
    """The child processes of ``pid``: {pid: start time}."""
    found = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rpartition(")")[2].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found[int(stat.parent.name)] = int(fields[19])
    return found


def _still_running(processes: dict[int, int]) -> list[int]:
    """Those of ``processes`` ({pid: start time}) that still run (not gone, not a zombie, not reused)."""
    alive = []
    for pid, start in processes.items():
        st = _proc_stat(pid)
        if st is not None and st[1] == start and st[0] not in ("Z", "X"):
            alive.append(pid)
    return alive


def _assert_replaced(trials) -> None:
    """Every FAIL trial was interrupted and queued again in a trial that names it, with its params."""
    cut = ledger.interrupted(trials)
    for t in trials:
        if t.state == _State.FAIL:
            assert t.number in cut, f"trial {t.number} FAILED without being interrupted"
            again = [w for w in trials if w.user_attrs.get(ledger.INTERRUPTED) == t.number]
            assert len(again) == 1 and again[0].number > t.number
            assert t.params in (again[0].params, again[0].system_attrs.get("fixed_params"))


# --- 1. a torn journal tail -----------------------------------------------------------------------

def test_a_torn_journal_tail_is_cut_off_and_the_tuning_resumes(tmp_path):
    study = _tune_study(tmp_path, name="tail", trials=3)
    out = tmp_path / "out"
    assert _cli("tune", study, "--out", out, "--trials", 3).returncode == 0
    journal = out / "tune.log"
    lines = journal.read_bytes().splitlines(keepends=True)
    before = {t.number: t.params for t in _complete(_trials(out, "tail"))}
    assert len(before) == 3
    fragment = lines[-1][:40]
    assert fragment.startswith(b"{") and not fragment.endswith(b"\n")
    with open(journal, "ab") as f:
        f.write(fragment)

    proc = _cli("tune", study, "--out", out, "--trials", 5)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    notes = [line for line in _messages(proc.stderr) if line.startswith("workbench: ")]
    assert len(notes) == 1 and "torn" in notes[0].replace(str(out), ""), proc.stderr
    torn = notes
    assert str(journal) in torn[0] and f"line {len(lines) + 1}" in torn[0], torn[0]
    (side,) = _side_files(out)
    assert SIDE_FILE.fullmatch(side.name) and side.name in torn[0], torn[0]
    assert side.read_bytes() == fragment
    trials = _trials(out, "tail")
    assert len(_complete(trials)) == 5 and len(ledger.census(trials).counted) == 5
    assert all(trials[n].params == p for n, p in before.items())   # the finished trials as they were
    assert journal.read_bytes().startswith(b"".join(lines))


# --- 2. a corrupt record in the middle --------------------------------------------------------------

def _after_second_complete(lines: list[bytes]) -> int:
    """The number of journal lines up to the one that completes the second trial."""
    seen = 0
    for n, line in enumerate(lines, start=1):
        record = json.loads(line)
        if record["op_code"] == 6 and record.get("state") == _State.COMPLETE.value:
            seen += 1
            if seen == 2:
                return n
    raise AssertionError("no second COMPLETE trial in the journal")


@pytest.mark.parametrize("where", ["line 3", "after the second trial"])
def test_a_corrupt_record_stops_the_tuning_until_repair_cuts_it(where, tmp_path):
    name = "corrupt"
    study = _tune_study(tmp_path, name=name, trials=4)
    out = tmp_path / "out"
    assert _cli("tune", study, "--out", out, "--trials", 4).returncode == 0
    journal = out / "tune.log"
    lines = journal.read_bytes().splitlines(keepends=True)
    keep = 3 if where == "line 3" else _after_second_complete(lines)
    assert keep < len(lines)
    (tmp_path / "prefix").mkdir()   # what Optuna makes of the lines before the bad one
    (tmp_path / "prefix" / "tune.log").write_bytes(b"".join(lines[:keep]))
    kept = {t.number: t.params for t in _complete(_trials(tmp_path / "prefix", name))}
    assert len(kept) == (0 if where == "line 3" else 2)
    damaged = b"".join(lines[:keep]) + b"garbage\n" + b"".join(lines[keep:])
    journal.write_bytes(damaged)

    proc = _cli("tune", study, "--out", out, "--trials", 5)
    _assert_one_error(proc, str(journal), f"line {keep + 1}", "--repair")
    assert journal.read_bytes() == damaged
    assert _side_files(out) == []

    proc = _cli("tune", study, "--out", out, "--trials", 5, "--repair")
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    (side,) = _side_files(out)
    assert SIDE_FILE.fullmatch(side.name)
    assert side.read_bytes() == b"garbage\n" + b"".join(lines[keep:])
    assert any(str(journal) in line and side.name in line for line in _messages(proc.stderr)), proc.stderr
    trials = _trials(out, name)
    assert len(_complete(trials)) == 5 and len(ledger.census(trials).counted) == 5
    assert all(trials[n].state == _State.COMPLETE and trials[n].params == p for n, p in kept.items())
    assert journal.read_bytes().startswith(b"".join(lines[:keep]))


# --- 3. a directory named tune.log -----------------------------------------------------------------

def test_a_directory_in_place_of_the_journal_is_one_error(tmp_path):
    study = _tune_study(tmp_path, name="dir", trials=2)
    out = tmp_path / "out"
    assert _cli("tune", study, "--out", out).returncode == 0
    journal = out / "tune.log"
    journal.rename(tmp_path / "tune.log.moved")
    journal.mkdir()
    (journal / "keep.txt").write_text("mine\n")
    proc = _cli("tune", study, "--out", out, "--trials", 4)
    _assert_one_error(proc, str(journal))
    assert [p.name for p in journal.iterdir()] == ["keep.txt"]
    assert (journal / "keep.txt").read_text() == "mine\n"


# --- 4. one tune per folder ------------------------------------------------------------------------

def test_a_second_tune_on_a_running_folder_is_refused_and_harms_nothing(tmp_path, background):
    name = "busy"
    study = _tune_study(tmp_path, name=name, trials=2000)
    out = tmp_path / "out"
    first = background("tune", study, "--out", out, "--trials", 2000)
    first.wait_for_complete(out, name, 1)
    lock = out / ".workbench-tune.lock"
    assert f"pid {first.proc.pid} " in lock.read_text()

    for extra in ((), ("--force",)):
        proc = _refused("tune", study, "--out", out, "--trials", 2000, *extra)
        message = _assert_one_error(proc, str(out), f"pid {first.proc.pid}")
        assert "running" in message, message
        assert (out / "tune.log").is_file() and first.proc.poll() is None, extra
        assert f"pid {first.proc.pid} " in lock.read_text()   # the holder is still named
    # the first one goes on: a trial more finishes after the refused commands
    first.wait_for_complete(out, name, _poll_complete(out, name) + 1)

    os.killpg(first.proc.pid, signal.SIGINT)
    assert first.wait() == 130, first.stderr
    assert "Traceback" not in first.stderr, first.stderr
    assert re.search(r"workbench: interrupted; \d+ finished trials? kept in ", first.stderr), first.stderr
    trials = _trials(out, name)
    assert not [t for t in trials if t.state == _State.RUNNING]
    assert len(_complete(trials)) >= 2
    _assert_replaced(trials)   # no trial was failed by the refused commands


# --- 5. kill -9 of the parent with --jobs 2 ---------------------------------------------------------

@pytest.mark.skipif(not Path("/proc").is_dir(), reason="finds the worker processes in /proc")
def test_a_rerun_right_after_kill_9_of_the_parent_waits_and_completes_the_total(tmp_path, background):
    name = "killed"
    study = _slow_study(tmp_path, name, trials=40)
    out = tmp_path / "out"
    command = ("tune", study, "--out", out, "--jobs", 2, "--trials", 40)
    first = background(*command)
    first.wait_for_complete(out, name, 3)
    workers = _children(first.proc.pid)
    assert first.proc.poll() is None, "the tuning finished before the kill: make the study slower"
    assert len([p for p in workers if "spawn_main" in Path(f"/proc/{p}/cmdline").read_text()]) == 2, workers
    os.kill(first.proc.pid, signal.SIGKILL)   # the parent only
    assert first.wait() == -signal.SIGKILL

    proc = _cli(*command)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    trials = _trials(out, name)
    assert len(ledger.census(trials).counted) == 40
    assert len(_complete(trials)) == 40
    assert not [t for t in trials if t.state in (_State.RUNNING, _State.WAITING)]
    _assert_replaced(trials)
    params = [tuple(sorted(t.params.items())) for t in _complete(trials)]
    assert len(set(params)) == len(params), "two COMPLETE trials with the same parameters"

    deadline = time.monotonic() + 30
    while _still_running(workers):
        assert time.monotonic() < deadline, f"processes of the killed run alive: {_still_running(workers)}"
        time.sleep(0.1)


# --- 6. interrupted trials do not count ---------------------------------------------------------------

def test_interrupted_trials_do_not_count_toward_the_total(tmp_path, background):
    name = "stopped"
    study = _slow_study(tmp_path, name, trials=30)
    out = tmp_path / "out"
    first = background("tune", study, "--out", out, "--trials", 30)
    first.wait_for_complete(out, name, 2)
    assert first.proc.poll() is None, "the tuning finished before the signal: make the study slower"
    os.killpg(first.proc.pid, signal.SIGINT)
    assert first.wait() == 130, first.stderr
    stopped = _trials(out, name)
    assert len(_complete(stopped)) < 30
    assert not [t for t in stopped if t.state == _State.RUNNING]

    proc = _cli("tune", study, "--out", out, "--trials", 30)
    assert proc.returncode == 0, proc.stderr
    trials = _trials(out, name)
    assert len(_complete(trials)) == 30 and len(ledger.census(trials).counted) == 30
    assert not [t for t in trials if t.state in (_State.RUNNING, _State.WAITING)]
    _assert_replaced(trials)
    fails = [t.number for t in trials if t.state == _State.FAIL]
    assert len(trials) == 30 + len(fails) + len([t for t in trials if t.state == _State.PRUNED])


# --- 7. bounds of --trials and --jobs -------------------------------------------------------------------

@pytest.mark.parametrize("args, expect", [
    (("--trials", 4294967297), "--trials must be in 1..1,000,000"),
    (("--trials", 0), "--trials must be in 1..1,000,000"),
    (("--trials", -1), "--trials must be in 1..1,000,000"),
    (("--jobs", 1000), "--jobs must be in"),
    (("--jobs", 0), "--jobs must be in"),
], ids=["trials-2^32+1", "trials-0", "trials-negative", "jobs-1000", "jobs-0"])
def test_trials_and_jobs_out_of_range_are_refused_before_anything_is_written(args, expect, tmp_path):
    study = _tune_study(tmp_path, name="bounds", trials=2)
    out = tmp_path / "out"
    proc = _refused("tune", study, "--out", out, *args, cwd=tmp_path)
    _assert_one_error(proc, expect)
    assert proc.stderr.count("\n") == 1, proc.stderr   # not even the "tuning (...)" line
    assert not out.exists() and not (tmp_path / "results").exists()


# --- 8. seeds per trial ----------------------------------------------------------------------------------

def test_one_job_repeats_itself_and_parallel_jobs_never_draw_the_same_trial(tmp_path):
    study = _tune_study(tmp_path, name="seeded", trials=12)
    for folder in ("a", "b"):
        proc = _cli("tune", study, "--out", tmp_path / folder, "--jobs", 1)
        assert proc.returncode == 0, proc.stderr
    a, b = _trials(tmp_path / "a", "seeded"), _trials(tmp_path / "b", "seeded")
    assert len(a) == 12
    assert [(t.number, t.state, t.params) for t in a] == [(t.number, t.state, t.params) for t in b]

    out = tmp_path / "parallel"
    for total in (8, 16):   # two runs with two workers each on one study
        proc = _cli("tune", study, "--out", out, "--jobs", 2, "--trials", total)
        assert proc.returncode == 0, proc.stderr
    trials = _trials(out, "seeded")
    counted = ledger.census(trials).counted
    assert len(counted) == 16
    params = [tuple(sorted(t.params.items())) for t in counted]
    assert len(set(params)) == len(params), "two trials of one study with the same parameters"


# --- 9. the total is exact ----------------------------------------------------------------------------

def test_a_rerun_with_fewer_trials_than_stored_runs_none(tmp_path):
    study = _tune_study(tmp_path, name="exact", trials=6)
    out = tmp_path / "out"
    assert _cli("tune", study, "--out", out, "--trials", 6).returncode == 0
    before = _trials(out, "exact")
    assert len(ledger.census(before).counted) == 6
    proc = _cli("tune", study, "--out", out, "--trials", 4)
    assert proc.returncode == 0, proc.stderr
    assert "this call ran 0 trials" in proc.stderr, proc.stderr
    after = _trials(out, "exact")
    assert [(t.number, t.state, t.params) for t in after] == [(t.number, t.state, t.params) for t in before]
    assert len(ledger.census(after).counted) == 6
    assert json.loads((out / "summary.json").read_text())["trials_complete"] == 6


def test_a_rerun_waits_for_the_workers_of_an_earlier_tune_to_exit(tmp_path):
    """A process that holds the folder's workers lock (as a worker of a killed `tune` still
    finishing its trial does) delays the next `tune` on the folder: its first trial starts only
    after that process has let go."""
    import datetime

    from workbench.tuning.storage import WORKERS_LOCK_FILE

    study, out = _tune_study(tmp_path, name="waits", trials=2), tmp_path / "out"
    assert _cli("tune", study, "--out", out, "--trials", 1).returncode == 0
    holder = subprocess.Popen(
        [sys.executable, "-c", "import fcntl, time\n"
         f"f = open({str(out / WORKERS_LOCK_FILE)!r}, 'a+b'); fcntl.flock(f, fcntl.LOCK_SH)\n"
         "print('held', flush=True); time.sleep(3); t = time.time(); f.close(); print(t, flush=True)"],
        stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    proc = _cli("tune", study, "--out", out, "--trials", 2)
    released = datetime.datetime.fromtimestamp(float(holder.stdout.readline()))
    assert holder.wait(timeout=60) == 0 and proc.returncode == 0, proc.stderr
    second = optuna.load_study(study_name="waits", storage=optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(str(out / "tune.log")))).trials[1]
    assert second.datetime_start >= released
