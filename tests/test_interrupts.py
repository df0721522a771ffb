"""Interrupting a command: SIGINT (Ctrl-C) and SIGTERM end it with one line and exit 130 / 143.

``workbench tune`` as a real subprocess on a small tuning study (seed 001's tuning on a 3 s drive,
400 trials), with ``--jobs 1`` and ``--jobs 2``: signalled once a few trials have finished, it
keeps every finished trial, leaves no trial RUNNING (the one cut short is failed and marked
interrupted: it does not count), no worker outlives it, and running it again completes exactly
the requested total. A ``workbench run`` stopped while it writes leaves no temporary folder.
"""

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import optuna
import pytest
from conftest import ROOT

from workbench.tuning.ledger import interrupted

TOTAL = 400
PROGRESS = re.compile(r"^\s+\[(\d+)/(\d+)\]")


def _small_tuning(folder: Path) -> Path:
    """studies/pneumatic_3dof_tune.toml with a 3 s drive, no validation input and 400 trials."""
    text = (ROOT / "studies" / "pneumatic_3dof_tune.toml").read_text()
    head, tune = text.split("\n[tune]\n", 1)
    before_drive = head.split("[[input.drive.maneuvers]]", 1)[0]
    after_drive = head[head.index("\n[cueing]\n"):]
    drive = ('[[input.drive.maneuvers]]\nkind = "cruise"\nduration_s = 1.0\n\n'
             '[[input.drive.maneuvers]]\nkind = "brake"\nduration_s = 2.0\npeak_mps2 = 5.0\nramp_s = 0.6\n')
    tune = tune.split("[[tune.input]]", 1)[0].replace("trials = 150", f"trials = {TOTAL}")
    path = folder / "small_tune.toml"
    path.write_text(before_drive.replace('name = "pneumatic_3dof_tune"', 'name = "small_tune"') + drive
                    + after_drive + "\n[tune]\n" + tune)
    return path


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Path:
    return _small_tuning(tmp_path_factory.mktemp("interrupts"))


class _Command:
    """``python -m workbench ARGS`` in a session of its own (its process group: the command and its
    workers), its stderr collected line by line."""

    def __init__(self, *args, cwd=None):
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        self.proc = subprocess.Popen([sys.executable, "-m", "workbench", *map(str, args)], cwd=cwd, env=env,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     start_new_session=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=lambda: self.lines.extend(self.proc.stderr), daemon=True)
        self._reader.start()

    def finished_trials(self) -> int:
        return max((int(m[1]) for m in map(PROGRESS.match, list(self.lines)) if m), default=0)

    def wait_for_trials(self, n: int, timeout_s: float = 240.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.finished_trials() < n:
            assert self.proc.poll() is None, "".join(self.lines)
            assert time.monotonic() < deadline, "no progress: " + "".join(self.lines)
            time.sleep(0.05)

    def wait(self, timeout_s: float = 180.0) -> tuple[int, str]:
        try:
            code = self.proc.wait(timeout=timeout_s)
        finally:
            if self.proc.poll() is None:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        self._reader.join(timeout=30)
        self.proc.stdout.close()
        return code, "".join(self.lines)


def _group_alive(pgid: int) -> list[int]:
    """The processes of group ``pgid`` still running (zombies are not)."""
    alive = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rpartition(")")[2].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            alive.append(int(entry.name))
    return alive


def _assert_no_process_outlives(pgid: int) -> None:
    deadline = time.monotonic() + 60
    while _group_alive(pgid):
        if time.monotonic() > deadline:
            os.killpg(pgid, signal.SIGKILL)
            pytest.fail(f"processes outlived the command: {_group_alive(pgid)}")
        time.sleep(0.1)


def _trials(out: Path) -> list[optuna.trial.FrozenTrial]:
    backend = optuna.storages.journal.JournalFileBackend(str(out / "tune.log"))
    storage = optuna.storages.JournalStorage(backend)
    return optuna.load_study(study_name="small_tune", storage=storage).trials


def _counted(trials) -> int:
    """Trials that count toward the total: complete, or failed other than by an interrupt."""
    states = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.FAIL)
    cut = interrupted(trials)
    return sum(t.state in states and t.number not in cut for t in trials)


def _assert_kept_and_resumable(study: Path, out: Path, jobs: int, finished: int) -> None:
    """No trial RUNNING, the interrupted ones failed and queued again, and a rerun runs exactly the
    trials missing to its total."""
    trials = _trials(out)
    states = {t.state for t in trials}
    assert optuna.trial.TrialState.RUNNING not in states
    assert _counted(trials) == finished
    for number in interrupted(trials):
        t = trials[number]
        assert t.state == optuna.trial.TrialState.FAIL
        assert any(w.number > t.number and t.params in (w.params, w.system_attrs.get("fixed_params"))
                   for w in trials)  # queued again
    total = finished + 2
    rerun = _Command("tune", study, "--out", out, "--trials", total, "--jobs", jobs)
    code, err = rerun.wait()
    assert code in (0, 1), err
    trials = _trials(out)
    assert _counted(trials) == total and optuna.trial.TrialState.RUNNING not in {t.state for t in trials}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["trials_complete"] == sum(t.state == optuna.trial.TrialState.COMPLETE for t in trials)


@pytest.mark.parametrize("jobs, signum", [(1, signal.SIGINT), (1, signal.SIGTERM),
                                          (2, signal.SIGINT), (2, signal.SIGTERM)],
                         ids=["jobs1-SIGINT", "jobs1-SIGTERM", "jobs2-SIGINT", "jobs2-SIGTERM"])
def test_a_signal_ends_the_tuning_with_one_line_and_keeps_every_finished_trial(jobs, signum, study, tmp_path):
    out = tmp_path / "out"
    command = _Command("tune", study, "--out", out, "--jobs", jobs)
    command.wait_for_trials(3)
    if signum == signal.SIGINT:
        os.killpg(command.proc.pid, signum)  # Ctrl-C: the terminal signals the whole process group
    else:
        command.proc.send_signal(signum)   # kill PID: the command alone
    code, err = command.wait()
    assert code == 128 + signum, err
    assert "Traceback" not in err and "Error" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    messages = [line for line in lines if not PROGRESS.match(line) and "small_tune: tuning (" not in line]
    assert len(messages) == 1 and messages[0] == lines[-1], err
    found = re.fullmatch(rf"workbench: interrupted; (\d+) finished trials? kept in "
                         rf"{re.escape(str(out))}/tune.log; run the same command to resume", messages[0])
    assert found, messages[0]
    _assert_no_process_outlives(command.proc.pid)
    finished = int(found[1])
    assert 3 <= finished < TOTAL
    _assert_kept_and_resumable(study, out, jobs, finished)


def test_workers_do_not_outlive_a_killed_command(study, tmp_path):
    """SIGKILL leaves the command no chance to stop its workers: they stop themselves (the kernel's
    parent-death signal), marking the trials they were running."""
    out = tmp_path / "out"
    command = _Command("tune", study, "--out", out, "--jobs", 2)
    command.wait_for_trials(3)
    command.proc.send_signal(signal.SIGKILL)
    code, _ = command.wait()
    assert code == -signal.SIGKILL
    _assert_no_process_outlives(command.proc.pid)
    finished = _counted(_trials(out))
    assert finished < TOTAL // 2  # they stopped, not ran on to the total (which takes a minute or more)
    _assert_kept_and_resumable(study, out, 1, finished)


def test_a_run_stopped_while_writing_removes_its_temporary_folder(tmp_path):
    """SIGTERM while `workbench run` writes its report: exit 143, one line, the earlier output as it
    was and no temporary folder left (it unwinds like Ctrl-C). The run is frozen (SIGSTOP) as soon
    as its temporary folder appears and signalled while frozen, so that a busy machine cannot let
    it finish writing first (the test once skipped itself so under -n 2, polling every 20 ms)."""
    study = ROOT / "studies" / "pneumatic_3dof_paper.toml"
    out = tmp_path / "out"
    first = _Command("run", study, "--out", out, "--no-plots")
    assert first.wait()[0] in (0, 1)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    command = _Command("run", study, "--out", out)   # the plots take seconds to write
    deadline = time.monotonic() + 240
    while not any(p.name.startswith(".out.tmp-") for p in tmp_path.iterdir()):
        assert command.proc.poll() is None and time.monotonic() < deadline, "".join(command.lines)
        time.sleep(0.001)
    command.proc.send_signal(signal.SIGSTOP)
    command.proc.send_signal(signal.SIGTERM)   # pending until the run goes on
    command.proc.send_signal(signal.SIGCONT)
    code, err = command.wait()
    if code in (0, 1):
        pytest.skip("the run finished before the signal")
    assert code == 143 and err.strip() == "workbench: interrupted; no output written", err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def _swallowing(function):
    """``function`` that first takes a SIGINT and drops its exception, as a weakref callback or a
    CasADi call does (Python prints such an exception and goes on)."""
    def swallowed(*args, **kwargs):
        try:
            signal.raise_signal(signal.SIGINT)
        except BaseException:
            pass
        return function(*args, **kwargs)
    return swallowed


def test_a_signal_inside_an_interruptible_computation_ends_it_however_the_computation_takes_it():
    """CasADi may swallow the exception a signal raises inside one of its calls (SWIG takes it for
    an argument that does not convert) or turn it into another error (a SystemError out of its
    array conversion): ``interruptible`` turns each into Interrupted, at the next check where the
    exception was swallowed, at the end where nothing checks."""
    from workbench.stopping import Interrupted, check_stop, interruptible

    swallowed = _swallowing(lambda: None)

    def turned_into_another_error():
        try:
            signal.raise_signal(signal.SIGINT)
        except BaseException as exc:
            raise SystemError("returned a result with an exception set") from exc

    checked = []
    with pytest.raises(Interrupted) as stopped:
        with interruptible():
            swallowed()
            checked.append("before")
            check_stop()
            checked.append("after")
    assert stopped.value.signum == signal.SIGINT and checked == ["before"]
    with pytest.raises(Interrupted):
        with interruptible():
            turned_into_another_error()
    with pytest.raises(Interrupted):
        with interruptible():
            swallowed()
    with interruptible():   # no signal: nothing to stop
        check_stop()
    check_stop()            # nor outside a computation
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_ctrl_c_that_casadi_swallows_still_stops_a_run_and_writes_nothing(tmp_path, monkeypatch):
    """The signal's exception raised inside a CasADi call and swallowed there (as the robot's MPC
    study's start-up did: exit 0 and its output written after a Ctrl-C): `workbench run` still
    ends with 130 and writes nothing."""
    import workbench.reports.run_report as run_report
    from workbench import cli

    monkeypatch.setattr(run_report, "run_study", _swallowing(run_report.run_study))
    out = tmp_path / "out"
    study = ROOT / "studies" / "pneumatic_3dof_paper.toml"
    assert cli.main(["run", str(study), "--out", str(out), "--no-plots"]) == 130
    assert not out.exists()


def test_a_ctrl_c_after_the_last_trial_stops_the_tuning_and_writes_no_outputs(tmp_path, monkeypatch):
    """A signal while the tuning sums up its finished trials (after the workers' exit: seen in a
    signal sweep, where `workbench tune` went on, wrote its outputs and ended with 0) ends the
    command with 130; every trial is kept, and the same command then writes the outputs."""
    from workbench import cli
    from workbench.tuning import runner

    choose = runner.robust_best

    def signalled(*args, **kwargs):
        signal.raise_signal(signal.SIGINT)
        return choose(*args, **kwargs)

    monkeypatch.setattr(runner, "robust_best", signalled)
    out = tmp_path / "out"
    study = ROOT / "studies" / "pneumatic_3dof_tune.toml"
    assert cli.main(["tune", str(study), "--trials", "3", "--out", str(out)]) == 130
    assert not (out / "tuned.toml").exists()
    monkeypatch.setattr(runner, "robust_best", choose)
    assert cli.main(["tune", str(study), "--trials", "3", "--out", str(out)]) == 0
    assert (out / "tuned.toml").is_file()


def test_a_ctrl_c_swallowed_while_writing_stops_a_run_before_its_output_appears(tmp_path, monkeypatch):
    """A SIGINT while `workbench run` writes its files, its exception dropped (seen in a signal
    sweep of `tune`, in a weakref callback: exit 0 and every output written): exit 130, and neither
    the output folder nor its temporary folder remains."""
    from workbench import cli
    from workbench.reports import run_report

    monkeypatch.setattr(run_report, "write_columns", _swallowing(run_report.write_columns))
    out = tmp_path / "out"
    study = ROOT / "studies" / "pneumatic_3dof_paper.toml"
    assert cli.main(["run", str(study), "--out", str(out), "--no-plots"]) == 130
    assert list(tmp_path.iterdir()) == []


def test_a_ctrl_c_swallowed_while_writing_stops_a_tuning_before_its_outputs_change(tmp_path, monkeypatch):
    """The same while `workbench tune` writes its outputs: exit 130, no output file replaced (the
    trials stay in the journal), and the same command then writes them."""
    from workbench import cli
    from workbench.reports import tune_report

    write = tune_report._plots
    monkeypatch.setattr(tune_report, "_plots", _swallowing(write))
    out = tmp_path / "out"
    study = ROOT / "studies" / "pneumatic_3dof_tune.toml"
    assert cli.main(["tune", str(study), "--trials", "3", "--out", str(out)]) == 130
    assert not (out / "tuned.toml").exists() and not list(out.glob(".tune.tmp-*"))
    monkeypatch.setattr(tune_report, "_plots", write)
    assert cli.main(["tune", str(study), "--trials", "3", "--out", str(out)]) == 0
    assert (out / "tuned.toml").is_file()
