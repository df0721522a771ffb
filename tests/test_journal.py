"""check_journal on real Optuna journals: torn tails, garbage lines, repairs, replay failures."""

from __future__ import annotations

import json
import os
import random
import re
from pathlib import Path

import optuna
import pytest

from workbench.errors import InputError
from workbench.tuning import journal as journal_module
from workbench.tuning.journal import check_journal

optuna.logging.set_verbosity(optuna.logging.WARNING)

STUDY = "quadratic"
TRIALS = 5
SIDE_FILE = re.compile(r"tune\.log\.cut-\d{8}T\d{6}Z(-\d+)?")


def _storage(path: Path) -> optuna.storages.JournalStorage:
    return optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(path)))


def _objective(trial: optuna.Trial) -> float:
    return (trial.suggest_float("x", -3.0, 3.0) - 1.0) ** 2


def _trials(path: Path) -> list[tuple[int, str, dict, float | None]]:
    """(number, state, params, value) of each trial Optuna loads from the journal at ``path``."""
    study = optuna.load_study(study_name=STUDY, storage=_storage(path))
    return [(t.number, t.state.name, t.params, t.value) for t in study.trials]


@pytest.fixture
def journal(tmp_path: Path) -> Path:
    """A journal ``tune.log`` of a finished study of TRIALS trials: one CREATE_STUDY line, then a
    CREATE_TRIAL, a SET_TRIAL_PARAM and a SET_TRIAL_STATE_VALUES line per trial."""
    path = tmp_path / "tune.log"
    study = optuna.create_study(study_name=STUDY, storage=_storage(path),
                                sampler=optuna.samplers.RandomSampler(seed=0))
    study.optimize(_objective, n_trials=TRIALS)
    ops = [json.loads(line)["op_code"] for line in _lines(path)]
    assert ops == [0] + [4, 5, 6] * TRIALS
    return path


def _lines(path: Path) -> list[bytes]:
    return path.read_bytes().splitlines(keepends=True)


def _side_files(folder: Path) -> list[Path]:
    return sorted(folder.glob("tune.log.cut-*"))


def _only_side_file(folder: Path) -> Path:
    (side,) = _side_files(folder)
    assert SIDE_FILE.fullmatch(side.name), side.name
    return side


def _assert_no_leftovers(folder: Path) -> None:
    """Neither Optuna's lock file nor its renamed lock files are left behind by the check."""
    assert [p.name for p in folder.iterdir() if ".lock" in p.name] == []


def _resume(path: Path, n: int) -> None:
    study = optuna.load_study(study_name=STUDY, storage=_storage(path))
    study.optimize(_objective, n_trials=n)


# --- sound journals ----------------------------------------------------------------------------


def test_a_clean_journal_passes_untouched(journal: Path) -> None:
    before = journal.read_bytes()
    assert check_journal(journal) is None
    assert check_journal(journal, repair=True) is None
    assert journal.read_bytes() == before
    assert _side_files(journal.parent) == []
    _assert_no_leftovers(journal.parent)


def test_an_absent_journal_passes_and_is_not_created(tmp_path: Path) -> None:
    assert check_journal(tmp_path / "tune.log") is None
    assert list(tmp_path.iterdir()) == []


def test_an_empty_journal_passes(tmp_path: Path) -> None:
    path = tmp_path / "tune.log"
    path.write_bytes(b"")
    assert check_journal(path) is None
    assert path.read_bytes() == b""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tune.log"]


def test_a_symlink_to_a_journal_is_checked_through(journal: Path, tmp_path: Path) -> None:
    link = tmp_path / "link" / "tune.log"
    link.parent.mkdir()
    link.symlink_to(journal)
    assert check_journal(link) is None


# --- torn last record: cut off without being asked ---------------------------------------------


@pytest.mark.parametrize("repair", [False, True])
@pytest.mark.parametrize(("drop", "kept_lines", "kept_trials"), [
    (3, 15, 5),   # the last record (trial 4 finishing) cut mid-JSON: trial 4 stays running
    (1, 15, 5),   # only its newline is missing: still a torn write
    (None, 13, 4),  # the journal ends inside trial 4's CREATE_TRIAL record
], ids=["mid-json", "newline-only", "mid-create-trial"])
def test_a_torn_last_record_is_cut_off(journal: Path, drop: int | None, kept_lines: int,
                                       kept_trials: int, repair: bool) -> None:
    complete = _trials(journal)
    lines = _lines(journal)
    if drop is None:  # keep 13 lines and half of the 14th
        data = b"".join(lines[:13]) + lines[13][: len(lines[13]) // 2]
    else:
        data = b"".join(lines)[:-drop]
    journal.write_bytes(data)
    keep = sum(len(line) for line in lines[:kept_lines])

    message = check_journal(journal, repair=repair)

    assert message is not None and "\n" not in message
    assert f"line {kept_lines + 1} " in message and str(journal) in message
    assert f"{len(data) - keep} bytes" in message and f"{kept_trials} trials" in message
    side = _only_side_file(journal.parent)
    assert side.name in message
    assert side.read_bytes() == data[keep:]
    assert journal.read_bytes() == data[:keep]
    _assert_no_leftovers(journal.parent)
    trials = _trials(journal)
    assert len(trials) == kept_trials
    assert trials[:4] == complete[:4]  # finished trials before the cut are intact
    assert check_journal(journal) is None  # idempotent: nothing more to cut
    _resume(journal, 2)  # uncut, this append would be glued to the fragment and break the journal
    assert len(_trials(journal)) == kept_trials + 2


def test_a_tail_of_nul_bytes_without_newline_is_a_torn_write(journal: Path) -> None:
    before = journal.read_bytes()
    journal.write_bytes(before + b"\0" * 4096)
    message = check_journal(journal)
    assert message is not None and f"line {TRIALS * 3 + 2} " in message and "5 trials" in message
    assert _only_side_file(journal.parent).read_bytes() == b"\0" * 4096
    assert journal.read_bytes() == before


# --- bad records: an error naming the line, or a cut with repair=True ---------------------------


BAD_LINES = {
    "not-json": b"not json",
    "nul-bytes": b'{"op_code":4,\0\0\0\0"worker_id":"w"}',
    "random-binary": bytes(b for b in random.Random(0).randbytes(200) if b != ord("\n")),
    "not-utf8": b'{"op_code":8,"worker_id":"caf\xe9"}',
    "json-array": b'[0, "worker"]',
    "json-string": b'"op_code"',
    "no-op_code": b'{"worker_id":"w","study_id":0}',
    "unknown-op_code": b'{"op_code":99,"worker_id":"w"}',
    "op_code-as-string": b'{"op_code":"4","worker_id":"w"}',
    "no-worker_id": b'{"op_code":2,"study_id":0,"user_attr":{"a":1}}',
    "empty-line": b"",
    "deep-json": b"[" * 100_000,
}
WHAT = {
    "not-json": "invalid JSON", "nul-bytes": "NUL bytes", "random-binary": "not UTF-8",
    "not-utf8": "not UTF-8",
    "json-array": "JSON array", "json-string": "JSON string", "no-op_code": "without 'op_code'",
    "unknown-op_code": "99 is not", "op_code-as-string": "'op_code' \"4\"", "no-worker_id": "worker_id",
    "empty-line": "empty line", "deep-json": "nested too deep",
}


def _insert(path: Path, at: int, bad: bytes) -> bytes:
    """Put the line ``bad`` before line ``at + 1`` of the journal; return the journal's bytes."""
    lines = _lines(path)
    data = b"".join(lines[:at]) + bad + b"\n" + b"".join(lines[at:])
    path.write_bytes(data)
    return data


@pytest.mark.parametrize("kind", BAD_LINES)
def test_a_bad_line_in_the_middle_is_an_error_naming_it(journal: Path, kind: str) -> None:
    data = _insert(journal, 7, BAD_LINES[kind])  # after trial 1's records (lines 1 to 7)
    with pytest.raises(InputError) as caught:
        check_journal(journal)
    message = str(caught.value)
    assert message.startswith(f"{journal}: line 8 ")
    assert WHAT[kind] in message
    assert "the 7 records before it hold 2 trials" in message and "--repair" in message
    assert journal.read_bytes() == data
    assert _side_files(journal.parent) == []
    _assert_no_leftovers(journal.parent)


@pytest.mark.parametrize("kind", BAD_LINES)
def test_repair_cuts_the_journal_at_a_bad_line(journal: Path, kind: str) -> None:
    complete = _trials(journal)
    lines = _lines(journal)
    data = _insert(journal, 7, BAD_LINES[kind])
    message = check_journal(journal, repair=True)
    assert message is not None and "\n" not in message
    assert message.startswith(f"{journal}: line 8 ") and "2 trials" in message
    side = _only_side_file(journal.parent)
    assert side.name in message
    assert journal.read_bytes() == b"".join(lines[:7])
    assert side.read_bytes() == data[len(journal.read_bytes()):]
    assert _trials(journal) == complete[:2]
    _resume(journal, 1)
    assert len(_trials(journal)) == 3


def test_a_bad_last_line_with_its_newline_is_not_taken_for_a_torn_write(journal: Path) -> None:
    """Optuna's reader skips a bad last line silently; the check does not."""
    data = journal.read_bytes() + b"not json\n"
    journal.write_bytes(data)
    with pytest.raises(InputError, match=r"line 17 .*invalid JSON"):
        check_journal(journal)
    assert journal.read_bytes() == data


def test_garbage_without_newline_at_the_end_needs_repair(journal: Path) -> None:
    """A last line without newline is cut off by itself only if it may be a record cut short."""
    data = journal.read_bytes() + b"PNG\x89 not a record"
    journal.write_bytes(data)
    with pytest.raises(InputError, match=r"line 17 .*--repair"):
        check_journal(journal)
    assert journal.read_bytes() == data
    assert check_journal(journal, repair=True) is not None
    assert _only_side_file(journal.parent).read_bytes() == b"PNG\x89 not a record"


def test_only_the_first_bad_line_counts(journal: Path) -> None:
    lines = _lines(journal)
    data = b"".join(lines[:4]) + b"junk\n" + b"".join(lines[4:]) + b"more junk\n" + b'{"op_code":4,'
    journal.write_bytes(data)
    with pytest.raises(InputError, match=r"line 5 .*the 4 records before it hold 1 trial;"):
        check_journal(journal)
    assert check_journal(journal, repair=True) is not None
    assert journal.read_bytes() == b"".join(lines[:4])
    assert _only_side_file(journal.parent).read_bytes() == data[len(b"".join(lines[:4])):]


def test_an_existing_side_file_is_never_overwritten(journal: Path, monkeypatch) -> None:
    class Frozen(journal_module.datetime):
        @classmethod
        def now(cls, tz=None):
            return journal_module.datetime(2030, 1, 2, 3, 4, 5, tzinfo=tz)

    monkeypatch.setattr(journal_module, "datetime", Frozen)
    taken = journal.with_name("tune.log.cut-20300102T030405Z")
    taken.write_bytes(b"earlier cut")
    data = journal.read_bytes()
    journal.write_bytes(data[:-2])
    message = check_journal(journal)
    assert taken.read_bytes() == b"earlier cut"
    side = journal.with_name("tune.log.cut-20300102T030405Z-1")
    assert side.name in message and side.read_bytes() == data[data.rindex(b"\n", 0, -1) + 1:-2]


# --- not a file ---------------------------------------------------------------------------------


def test_a_directory_in_place_of_the_journal(tmp_path: Path) -> None:
    path = tmp_path / "tune.log"
    path.mkdir()
    with pytest.raises(InputError, match="directory") as caught:
        check_journal(path)
    assert str(path) in str(caught.value)


def test_a_symlink_to_a_directory_or_to_nothing(tmp_path: Path) -> None:
    path = tmp_path / "tune.log"
    path.symlink_to(tmp_path)
    with pytest.raises(InputError, match="symlink to a directory") as caught:
        check_journal(path)
    assert str(path) in str(caught.value)
    path.unlink()
    path.symlink_to(tmp_path / "gone.log")
    with pytest.raises(InputError, match="symlink to nothing"):
        check_journal(path)
    assert not (tmp_path / "gone.log").exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads any file")
def test_an_unreadable_journal(journal: Path) -> None:
    journal.chmod(0)
    try:
        with pytest.raises(InputError, match="cannot read") as caught:
            check_journal(journal)
        assert str(journal) in str(caught.value)
    finally:
        journal.chmod(0o644)


# --- records Optuna cannot replay ---------------------------------------------------------------


@pytest.mark.parametrize(("record", "error"), [
    ({"op_code": 4, "worker_id": "w", "study_id": 0}, "KeyError: 'datetime_start'"),
    ({"op_code": 0, "worker_id": "w", "study_name": "other", "directions": [7]}, "ValueError: 7"),
    ({"op_code": 4, "worker_id": "w", "study_id": 0, "datetime_start": None, "state": 42},
     "ValueError: 42"),
])
def test_a_record_optuna_cannot_replay(journal: Path, record: dict, error: str) -> None:
    lines = _lines(journal)
    data = b"".join(lines[:10]) + json.dumps(record).encode() + b"\n" + b"".join(lines[10:])
    journal.write_bytes(data)
    with pytest.raises(InputError) as caught:
        check_journal(journal, repair=True)
    message = str(caught.value)
    assert message.startswith(f"{journal}: line 11: not a journal Optuna can replay: ")
    assert error in message and "Traceback" not in message
    assert journal.read_bytes() == data
    assert _side_files(journal.parent) == []
    _assert_no_leftovers(journal.parent)


def test_a_replay_failure_after_a_torn_tail_mentions_the_cut(journal: Path) -> None:
    lines = _lines(journal)
    bad = json.dumps({"op_code": 4, "worker_id": "w", "study_id": 0}).encode() + b"\n"
    journal.write_bytes(b"".join(lines) + bad + lines[1][:20])
    with pytest.raises(InputError, match=r"line 17: not a journal Optuna can replay: .*after this check "
                                         r"had cut it: .*line 18 was a torn write"):
        check_journal(journal)
    assert journal.read_bytes() == b"".join(lines) + bad
    assert _only_side_file(journal.parent).read_bytes() == lines[1][:20]


def test_a_record_for_a_trial_that_does_not_exist_is_what_optuna_ignores(journal: Path) -> None:
    """Optuna skips, without error, another worker's record of a trial or study it does not know
    (a journal shared by workers may hold such records); the check replays as Optuna does."""
    complete = _trials(journal)
    record = {"op_code": 6, "worker_id": "w", "trial_id": 999, "state": 1, "values": [0.0],
              "datetime_complete": "2030-01-01T00:00:00.000000+00:00"}
    journal.write_bytes(journal.read_bytes() + json.dumps(record).encode() + b"\n")
    assert check_journal(journal) is None
    assert _trials(journal) == complete


def test_the_op_codes_checked_are_optunas():
    """journal.py keeps the on-disk op codes itself (Optuna's enum is private): the same values."""
    from optuna.storages.journal._storage import JournalOperation

    from workbench.tuning import journal

    assert journal._OP_CODES == {int(op) for op in JournalOperation}
    assert journal._CREATE_TRIAL == JournalOperation.CREATE_TRIAL
