"""A check and repair of Optuna's journal file ``tune.log`` before a tuning opens it.

Optuna's journal is an append-only file with one JSON record per line. A crash or a full disk can
leave the last record without its newline (a torn write); Optuna's reader skips such a last line,
but its next append is glued onto it, and from then on every read fails with a ``JSONDecodeError``.
Garbage, NUL bytes or binary content, records Optuna cannot replay, or a directory in place of the
file end every resume in a raw traceback as well. :func:`check_journal` turns each of these into
one ``InputError`` that names the file and line, cuts a torn last record off by itself, and with
``repair`` cuts the journal at the first bad record. What it cuts is first saved beside the journal
(``tune.log.cut-<UTC time>``), so no record is ever lost.
"""

from __future__ import annotations

import json
import os
import stat
from collections.abc import Generator, Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, BinaryIO

import optuna
from optuna.storages.journal import BaseJournalBackend, JournalFileBackend

from workbench.errors import InputError
from workbench.text import collector_paused

__all__ = ["check_journal", "check_file"]

_OP_CODES = frozenset(range(11))
"""The op codes of Optuna's journal format (0 CREATE_STUDY ... 10 DISCARD_TRIALS): on-disk values."""
_CREATE_TRIAL = 4
_COPY_CHUNK = 1 << 20
_JSON_TYPES = {list: "array", str: "string", int: "number", float: "number", bool: "boolean",
               type(None): "null"}


def _trials(n: int) -> str:
    return f"{n} trial" if n == 1 else f"{n} trials"


def _parse(line: bytes) -> tuple[int | None, str | None]:
    """The ``op_code`` of one journal line (without its newline), or what is wrong with it."""
    if b"\0" in line:
        return None, "NUL bytes"
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError:
        return None, "not UTF-8 text"
    if not text.strip():
        return None, "an empty line"
    try:
        with collector_paused():
            record = json.loads(text)
    except ValueError:  # json.JSONDecodeError, or an integer too long to convert
        return None, "invalid JSON"
    except RecursionError:
        return None, "JSON nested too deep"
    if not isinstance(record, dict):
        return None, f"a JSON {_JSON_TYPES.get(type(record), 'value')}, not a record object"
    if "op_code" not in record:
        return None, "a JSON object without 'op_code'"
    op = record["op_code"]
    if type(op) is not int or op not in _OP_CODES:
        return None, f"'op_code' {json.dumps(op)[:20]} is not an Optuna journal operation"
    if not isinstance(record.get("worker_id"), str):
        return None, "a record without a 'worker_id' string"
    return op, None


def _looks_torn(fragment: bytes) -> bool:
    """Whether a last line without newline is what a cut-short append leaves: the start of a record
    (Optuna writes each as one JSON object), or the NUL bytes a crash can leave in unwritten blocks."""
    return fragment.startswith(b"{") or fragment.strip(b"\0") == b""


def _side_file(path: Path) -> Path:
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    side = path.with_name(f"{path.name}.cut-{stamp}")
    n = 1
    while os.path.lexists(side):
        side = path.with_name(f"{path.name}.cut-{stamp}-{n}")
        n += 1
    return side


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # a platform that cannot open folders
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _cut(path: Path, offset: int) -> tuple[Path, int]:
    """Save the bytes of ``path`` from ``offset`` on to a side file (fsynced), then truncate
    ``path`` there (fsynced). Returns the side file and the number of bytes cut."""
    side = _side_file(path)
    try:
        with open(path, "rb") as src, open(side, "xb") as dst:
            src.seek(offset)
            cut = 0
            while chunk := src.read(_COPY_CHUNK):
                dst.write(chunk)
                cut += len(chunk)
            dst.flush()
            os.fsync(dst.fileno())
    except OSError as exc:
        side.unlink(missing_ok=True)
        raise InputError(f"{path}: could not save the part to cut off to {side} ({exc}); "
                         "the journal is unchanged") from None
    _fsync_dir(side.parent)
    try:
        with open(path, "r+b") as f:
            f.truncate(offset)
            f.flush()
            os.fsync(f.fileno())
    except OSError as exc:
        raise InputError(f"{path}: could not cut the journal at byte {offset} ({exc}); "
                         f"the part after it is saved in {side}") from None
    return side, cut


class _LineTracking(BaseJournalBackend):
    """A read-only journal file backend that knows which line Optuna is replaying."""

    def __init__(self, path: Path) -> None:
        self._backend = JournalFileBackend(str(path))  # its lock (a file) serves appends only
        self._reading: Generator[dict[str, Any], None, None] | None = None
        self.line: int | None = None

    def read_logs(self, log_number_from: int) -> Iterator[dict[str, Any]]:
        self._reading = self._backend.read_logs(log_number_from)
        for n, log in enumerate(self._reading, start=log_number_from + 1):
            self.line = n
            yield log
        self.line = None  # not reached when the replay of a record raised

    def close(self) -> None:
        """Close the journal file a replay that raised left open."""
        if self._reading is not None:
            self._reading.close()

    def append_logs(self, logs: list[dict[str, Any]]) -> None:
        raise RuntimeError("the journal check only reads the journal")


def _replay(path: Path) -> None:
    """Raise ``InputError`` unless Optuna replays the journal and reads every study's trials."""
    backend = _LineTracking(path)
    try:
        storage = optuna.storages.JournalStorage(backend)
        for study in storage.get_all_studies():
            storage.get_all_trials(storage.get_study_id_from_name(study.study_name), deepcopy=False)
    except Exception as exc:
        where = f"line {backend.line}: " if backend.line is not None else ""
        raise InputError(f"{path}: {where}not a journal Optuna can replay: "
                         f"{type(exc).__name__}: {exc}") from exc
    finally:
        backend.close()


def _open_journal(path: Path) -> BinaryIO:
    """``path`` opened for binary reading; ``InputError`` unless it is a readable regular file."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise InputError(f"{path}: the tuning journal is a symlink to nothing") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read the tuning journal ({exc.strerror or exc})") from None
    if not stat.S_ISREG(mode):
        what = "a directory" if stat.S_ISDIR(mode) else "a special file"
        if os.path.islink(path):
            what = f"a symlink to {what}"
        raise InputError(f"{path}: the tuning journal is {what}, not a regular file; "
                         "move it away or give another --out")
    try:
        return open(path, "rb")
    except OSError as exc:
        raise InputError(f"{path}: cannot read the tuning journal ({exc.strerror or exc})") from None


def check_file(path: Path) -> None:
    """``InputError`` unless the journal ``path``, where present, is a readable regular file."""
    if os.path.lexists(path):
        _open_journal(Path(path)).close()


def check_journal(path: Path, repair: bool = False) -> str | None:
    """Check Optuna's journal file ``path`` before it is opened; None if it is absent or sound.

    Every line must be a record Optuna writes (UTF-8 JSON object with an ``op_code`` that is a
    journal operation and a ``worker_id`` string). A last record without its newline (a torn
    write) is cut off, with or without ``repair``; the first other bad line raises ``InputError``,
    unless ``repair`` cuts the journal there. Cut bytes go to ``<name>.cut-<UTC time>`` beside it
    first. Returns the one-line message of a cut. Then Optuna must replay the journal, else
    ``InputError``. Only the caller may write the journal meanwhile.
    """
    path = Path(path)
    if not os.path.lexists(path):
        return None
    records = trials = 0
    offset = 0
    bad: tuple[int, str] | None = None  # (line number, what is wrong) of the first bad line
    torn = False
    with _open_journal(path) as f:
        try:
            for line in f:  # one line at a time: a journal may be hundreds of MB
                whole = line.endswith(b"\n")
                if not whole and (_looks_torn(line) or _parse(line)[1] is None):
                    torn = True  # Optuna skips such a last line, then glues its next append to it
                    break
                op, problem = _parse(line[:-1] if whole else line)
                if problem is not None:
                    bad = (records + 1, problem)
                    break
                records += 1
                trials += op == _CREATE_TRIAL
                offset += len(line)
        except OSError as exc:
            raise InputError(f"{path}: cannot read the tuning journal ({exc.strerror or exc})") from None
    message = None
    if torn:
        side, cut = _cut(path, offset)
        message = (f"{path}: line {records + 1} was a torn write ({cut} bytes without the newline that "
                   f"ends a record); cut it off into {side}, keeping the {_trials(trials)} before it")
    elif bad is not None:
        number, problem = bad
        if not repair:
            raise InputError(
                f"{path}: line {number} is not an Optuna journal record ({problem}); the "
                f"{records} records before it hold {_trials(trials)}; `workbench tune ... --repair` "
                "cuts the journal there, keeping those trials (what it cuts is saved beside it)")
        side, cut = _cut(path, offset)
        message = (f"{path}: line {number} is not an Optuna journal record ({problem}); cut the "
                   f"journal there into {side} ({cut} bytes), keeping the {_trials(trials)} before it")
    try:
        _replay(path)
    except InputError as exc:
        if message is None:
            raise
        raise InputError(f"{exc} (after this check had cut it: {message})") from exc
    return message
