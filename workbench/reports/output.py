"""Output folders that appear whole or not at all, and only where workbench may write.

The rule: never lose or delete what a user owns. Every output folder carries a marker file,
``.workbench-output`` (JSON: ``kind`` — the command that wrote it —, ``study``,
``workbench_version``, and for a whole output ``files``, what it wrote), written first. An existing
destination is replaced only if it is an empty folder, or its marker says workbench wrote it with
the same command and it holds nothing else, or the user passes ``--force``; otherwise one
``InputError`` names the folder and why, before anything is written.
The current folder (or one that contains it) is never a destination.

Whole outputs (``run``, ``compare``, ``omct``, ``lap``: :func:`atomic_directory`) are written to a
temporary folder beside the destination and swapped in at the end: on Linux in one step with
``renameat2(RENAME_EXCHANGE)``, elsewhere (or on file systems without it) with two renames, so
the destination is at any instant the old complete output, the new complete output or (between
the two renames only) absent — never a mix. The swap is serialised by an ``flock`` on
``.<name>.workbench-lock`` beside the folder, so two commands writing one folder at once end with
one complete output of one of them. ``tune`` writes into its folder as it goes and claims it
first (:func:`claim_directory`).

A temporary folder is named ``.<name>.tmp-<pid>@<host>-<random>`` and locked (``flock`` on the
folder) by its writer while it writes; one whose writer is gone (killed, so no clean-up ran) is
removed by the next command writing that destination, never one a live process holds. Folders are
created with mode 0o777 less the umask, like any folder the user creates. An ``OSError`` while
writing (a full disk) is one ``InputError`` naming the folder; the previous output stays as it was.
"""

from __future__ import annotations

import ctypes
import errno
import json
import os
import platform
import re
import secrets
import shutil
import signal
import socket
import stat
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from workbench.errors import InputError
from workbench.stopping import StopSignals, interruptible

__all__ = ["KINDS", "MARKER", "atomic_directory", "check_destination", "claim_directory", "private_folder",
           "read_marker"]

MARKER = ".workbench-output"
KINDS = ("run", "optimize", "tune", "compare", "omct", "lap")
_ADVICE = "give another --out or --force"


def _marker_text(kind: str, study: str | None, files: list[str] | None = None) -> str:
    from workbench import __version__

    marker = {"kind": kind, "study": study, "workbench_version": __version__}
    if files is not None:
        marker["files"] = files
    return json.dumps(marker, indent=2) + "\n"


def _listing(folder: Path) -> set[str]:
    """Every file and folder under ``folder`` but the marker, as paths relative to it ("a/b")."""
    found = set()
    for root, dirs, files in os.walk(folder):
        rel = Path(root).relative_to(folder)
        found.update((rel / name).as_posix() for name in (*dirs, *files))
    found.discard(MARKER)
    return found


def _foreign(folder: Path, marker: dict, before: set[str] | None) -> list[str]:
    """What ``folder`` holds beyond the files its marker lists (a whole output's marker lists what
    workbench wrote; one of an older version, or of a tuning written as it goes, lists nothing).
    ``before``: its listing read before the marker; a different one now means another command
    swapped the folder meanwhile (``_Moved``: the check is made again)."""
    written = marker.get("files")
    if not isinstance(written, list):
        return []
    try:
        now = _listing(folder)
    except OSError:
        return []
    if before is not None and now != before:
        raise _Moved
    return sorted(now - set(written))


def read_marker(folder: Path) -> dict | None:
    """The marker of ``folder``; None without one, ``{"kind": None}`` for one workbench cannot read."""
    try:
        data = json.loads((Path(folder) / MARKER).read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return {"kind": None}
    if not isinstance(data, dict) or data.get("kind") not in KINDS:
        return {"kind": None}
    return data


def _real(final: Path) -> Path:
    """``final``, or the folder a symbolic link ``final`` points to (the link is the user's)."""
    try:
        if not final.is_symlink():
            return final
        target = final.resolve()
        folder = target.is_dir()
    except OSError as exc:   # a parent folder that cannot be searched
        raise InputError(f"{final}: cannot read the output path ({_reason(exc)}); give another --out"
                         ) from None
    except RuntimeError:     # Python before 3.13 says so of a loop
        raise InputError(f"{final}: output path is a loop of symbolic links; give another --out") from None
    if not folder:
        raise InputError(f"{final}: output path is a symbolic link to no folder; give another --out")
    return target


def _check_parent(final: Path) -> None:
    parent = final.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"{final}: cannot create output folder ({parent} is not a folder)")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{final}: cannot create output folder ({parent} is not writable)")


class _Moved(Exception):
    """The destination changed while it was being checked (another command swapped it)."""


def check_destination(final: str | Path, kind: str, study: str | None = None, force: bool = False,
                      inputs: tuple[Path, ...] = ()) -> None:
    """Raise one ``InputError`` unless a ``kind`` output of ``study`` may replace ``final``; never
    a folder that holds one of the command's ``inputs`` (its study files and their data), even
    with ``force``.

    The folder is read as one snapshot: if another command swaps it meanwhile (the folder at
    ``final`` is no longer the one read), the check is made again."""
    final = _real(Path(final))
    resolved, cwd = final.resolve(), Path.cwd().resolve()
    if resolved == cwd or resolved in cwd.parents:
        raise InputError(f"{final}: is the current folder or contains it; give another --out")
    held = next((p for p in inputs if resolved in Path(p).resolve().parents), None)
    if held is not None:
        raise InputError(f"{final}: holds {held}, which this command reads; give another --out")
    for _ in range(200):
        try:
            return _check_once(final, kind, study, force)
        except _Moved:
            time.sleep(0.005)
    return _check_once(final, kind, study, force, settled=True)


def _identity(path: Path):
    try:
        st = os.stat(path)
    except (FileNotFoundError, NotADirectoryError):  # absent (a parent that is a file: _check_parent)
        return None
    except OSError as exc:
        raise InputError(f"{path}: cannot read the output folder ({_reason(exc)})") from None
    return st.st_dev, st.st_ino, stat.S_ISDIR(st.st_mode)


@contextmanager
def _pinned(final: Path, settled: bool) -> Iterator[tuple | None]:
    """The identity of the folder at ``final`` (as ``_identity``), held open while the check reads
    it: a swap that removes it then cannot free its inode for a folder swapped in next, which would
    pass for the one read. A folder that appears between a failed open and the look at the path
    is not held: ``_Moved`` (unless ``settled``), to be opened on the next try."""
    try:
        fd = os.open(final, os.O_RDONLY | os.O_DIRECTORY) if hasattr(os, "O_DIRECTORY") else None
        absent = False
    except OSError as exc:   # absent, not a folder, or unreadable (then read as before, not held)
        fd, absent = None, isinstance(exc, FileNotFoundError)
    if fd is None:
        seen = _identity(final)
        if absent and seen is not None and seen[2] and not settled:
            raise _Moved
        yield seen
        return
    try:
        try:
            st = os.fstat(fd)
        except OSError as exc:
            raise InputError(f"{final}: cannot read the output folder ({_reason(exc)})") from None
        yield st.st_dev, st.st_ino, stat.S_ISDIR(st.st_mode)
    finally:
        os.close(fd)


def _check_once(final: Path, kind: str, study: str | None, force: bool, settled: bool = False) -> None:
    with _pinned(final, settled) as before:
        _check_pinned(final, before, kind, study, force, settled)


def _check_pinned(final: Path, before: tuple | None, kind: str, study: str | None, force: bool,
                  settled: bool) -> None:
    def same_folder() -> None:
        if not settled and _identity(final) != before:
            raise _Moved

    if before is not None and not before[2]:
        raise InputError(f"{final}: output path exists and is not a folder; give another --out")
    _check_parent(final)
    if before is None:
        return
    try:
        empty = not os.listdir(final)
    except FileNotFoundError:
        same_folder()
        raise InputError(f"{final}: cannot read the output folder (it vanished)") from None
    except OSError as exc:
        raise InputError(f"{final}: cannot read the output folder ({exc.strerror})") from None
    writable = os.access(final, os.W_OK | os.X_OK)
    try:   # read on both sides of the marker: a folder swapped in meanwhile is not taken for one
        listed = None if empty or force or settled else _listing(final)
    except OSError:
        listed = None
    marker = None if empty or force else read_marker(final)
    # a tuning's folder grows as it runs: its marker lists nothing
    foreign = _foreign(final, marker, listed) if marker and marker["kind"] not in (None, "tune") else []
    same_folder()  # what was read is the folder at ``final``, not one a swap moved away meanwhile
    if not writable and not settled and (os.access(final, os.W_OK | os.X_OK) or _identity(final) != before):
        # a swap between the reads: the path met no folder when its access was read (a folder not
        # held open, whose inode a folder swapped in reused, passes same_folder)
        raise _Moved
    if not writable:
        raise InputError(f"{final}: the output folder is not writable; give another --out")
    if empty or force:
        return
    if marker is None:
        raise InputError(f"{final} holds files workbench did not write (no {MARKER}); {_ADVICE}")
    if marker["kind"] is None:
        raise InputError(f"{final} holds a {MARKER} that workbench cannot read; {_ADVICE}")
    if marker["kind"] != kind:
        of = f" of {marker['study']}" if marker.get("study") else ""
        trials = " (its trials are in tune.log)" if (final / "tune.log").exists() else ""
        article = "an" if marker["kind"][0] in "aeiou" else "a"
        raise InputError(f"{final} holds {article} {marker['kind']} output{of}{trials}; {_ADVICE}")
    if foreign:
        more = f" and {len(foreign) - 3} more" if len(foreign) > 3 else ""
        raise InputError(f"{final} holds files workbench did not write there ({', '.join(foreign[:3])}"
                         f"{more}); {_ADVICE}")
    if kind == "tune" and marker.get("study") != study:
        raise InputError(f"{final} holds the tuning of {marker.get('study')}; tuning {study} there would "
                         f"mix two studies; {_ADVICE}")


@contextmanager
def atomic_directory(final: str | Path, kind: str, study: str | None = None,
                     force: bool = False) -> Iterator[Path]:
    """Yield a fresh temporary folder beside ``final`` (its marker already written); on success it
    replaces ``final`` in one step.

    ``final`` is checked first (:func:`check_destination`; again under the lock just before the
    swap). If the body raises (or is interrupted), the temporary folder and any parent folder made
    for it are removed and ``final`` is left exactly as it was; an ``OSError`` (a full disk) becomes
    one ``InputError`` naming ``final``.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown output kind {kind!r}")
    final = _real(Path(final))
    check_destination(final, kind, study, force)
    made = _make_parents(final)
    try:
        with _swap_lock(final):
            _remove_stale(final)  # what a killed command left here, before this one needs the space
        with _temporary(final) as tmp:
            try:
                # a signal while writing stops it before the swap, even where its exception is
                # swallowed (a weakref callback prints and drops it)
                with interruptible():
                    (tmp / MARKER).write_text(_marker_text(kind, study))
                    yield tmp
                    # what this command wrote, so that a file put in later is not replaced unsaid
                    (tmp / MARKER).write_text(_marker_text(kind, study, sorted(_listing(tmp))))
            except OSError as exc:
                raise InputError(f"{final}: cannot write the output ({_reason(exc)}); "
                                 f"{'the previous output is kept' if final.exists() else 'nothing written'}"
                                 ) from None
            with _swap_lock(final):
                check_destination(final, kind, study, force)  # another command may have written it meanwhile
                _swap(tmp, final)
    except BaseException:
        _remove_made(made)
        raise


def _reason(exc: OSError) -> str:
    return exc.strerror or str(exc) or type(exc).__name__


def _make_parents(final: Path) -> list[Path]:
    """Create the missing parents of ``final``; return them, innermost first."""
    made, parent = [], final.absolute().parent
    while not parent.exists():
        made.append(parent)
        parent = parent.parent
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _remove_made(made)
        raise InputError(f"{final}: cannot create output folder ({_reason(exc)})") from None
    return made


def _remove_made(made: list[Path]) -> None:
    """Remove the parent folders :func:`_make_parents` made, as far as they are still empty."""
    for folder in made:
        try:
            folder.rmdir()
        except OSError:
            return


@contextmanager
def _temporary(final: Path) -> Iterator[Path]:
    """A new folder ``.<name>.tmp-<pid>@<host>-<random>`` beside ``final`` (mode 0o777 less the
    umask), locked while the body runs, removed unless the body moved it away."""
    tmp = fd = None
    try:
        # A stop signal while the folder is made waits until its name is held here, so that the
        # clean-up below sees it (else a SIGTERM just after the mkdir left the folder behind).
        with StopSignals() as held:
            tmp = _new_folder(final)
            fd = _lock_folder(tmp)
        if held.signum is not None:
            signal.raise_signal(held.signum)   # now the command's own handler acts on it
        yield tmp
    finally:
        try:
            if tmp is not None:
                shutil.rmtree(tmp, ignore_errors=True)  # after a swap: the old output, or nothing
        finally:
            if fd is not None:
                os.close(fd)


def _new_folder(final: Path) -> Path:
    prefix = f".{final.name}.tmp-{_owner()}-"
    for _ in range(100):
        tmp = final.with_name(prefix + secrets.token_hex(4))  # 8 characters, as _remove_stale reads
        try:
            os.mkdir(tmp, 0o777)
            return tmp
        except FileExistsError:
            continue
        except OSError as exc:
            raise InputError(f"{final}: cannot create output folder ({_reason(exc)})") from None
    raise InputError(f"{final}: cannot create output folder (no free temporary name)")


def _lock_folder(folder: Path, blocking: bool = True) -> int | None:
    """An open descriptor of ``folder`` holding an exclusive ``flock`` on it (the writer's mark: a
    killed writer's lock is gone with it); None where folders cannot be locked or, not blocking,
    when another process holds the lock."""
    try:
        import fcntl
    except ImportError:
        return None
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
    except OSError:
        os.close(fd)
        return None
    return fd


def claim_directory(final: str | Path, kind: str, study: str | None = None, force: bool = False) -> Path:
    """Make ``final`` a folder that a command writing into it as it goes (``tune``) may use: kept as
    it is if its marker is of the same kind and study, created with the marker if it is absent or
    empty, replaced by an empty one with the marker under ``force``; else one ``InputError``."""
    final = _real(Path(final))
    try:
        check_destination(final, kind, study)
    except InputError:
        if not force:
            raise
        check_destination(final, kind, study, force=True)  # never the current folder, a file, ...
        with atomic_directory(final, kind, study, force=True):
            pass
        return final
    if read_marker(final) is None:
        made = _make_parents(final)
        part = final / f"{MARKER}.tmp-{os.getpid()}"
        try:
            if not final.exists():
                final.mkdir()
                made.insert(0, final)
            part.write_text(_marker_text(kind, study))
            os.replace(part, final / MARKER)
        except OSError as exc:
            part.unlink(missing_ok=True)
            _remove_made(made)
            raise InputError(f"{final}: cannot create output folder ({_reason(exc)})") from None
    with _swap_lock(final):
        _remove_stale(final)
    return final


def private_folder(parent: Path, prefix: str) -> Path:
    """A new working folder ``<prefix><pid>@<host>-<random>`` in ``parent``, after removing those of
    this host whose process is gone (what a killed command left there)."""
    ours = re.compile(re.escape(prefix) + r"(\d+)@" + re.escape(socket.gethostname()) + r"-.+")
    for entry in os.listdir(parent):
        match = ours.fullmatch(entry)
        path = parent / entry
        if match and not _alive(int(match[1])) and path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
    return Path(tempfile.mkdtemp(prefix=f"{prefix}{_owner()}-", dir=parent))


def _owner() -> str:
    """``pid@host`` of this process, in the names of its temporary folders."""
    return f"{os.getpid()}@{socket.gethostname()}"


def _remove_stale(final: Path) -> None:
    """Remove the temporary folders beside ``final`` that a killed command of this host left: its
    process is gone (or a zombie) and nobody holds the folder's lock. Those of running commands
    and of other hosts stay. Call it holding the swap lock."""
    ours = re.compile(re.escape(f".{final.name}.tmp-") + r"(\d+)@" + re.escape(socket.gethostname())
                      + r"-[a-z0-9_]{8}(?:-old)?")
    try:
        names = os.listdir(final.parent)
    except OSError:
        return
    for name in names:
        match = ours.fullmatch(name)
        tmp = final.parent / name
        if match is None or _alive(int(match[1])) or tmp.is_symlink() or not tmp.is_dir():
            continue
        fd = _lock_folder(tmp, blocking=False)
        for _ in range(20):   # a killed writer's lock goes with its last file reference, which the
            if fd is not None or not _can_lock_folders():   # kernel may drop a little after its exit
                break
            time.sleep(0.05)
            fd = _lock_folder(tmp, blocking=False)
        if fd is None and _can_lock_folders():
            continue  # someone holds it after all
        try:
            shutil.rmtree(tmp, ignore_errors=True)
        finally:
            if fd is not None:
                os.close(fd)
    if final.is_dir() and not final.is_symlink():  # a killed claim's marker part (tune)
        for part in final.glob(f"{MARKER}.tmp-*"):
            pid = part.name.rpartition("-")[2]
            if pid.isdigit() and not _alive(int(pid)):
                part.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    """True if process ``pid`` exists on this host and is not a zombie."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:   # alive, but not ours to signal
        return True
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rpartition(")")[2].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def _can_lock_folders() -> bool:
    try:
        import fcntl  # noqa: F401
    except ImportError:
        return False
    return True


@contextmanager
def _swap_lock(final: Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``.<name>.workbench-lock`` beside ``final``; the holder removes
    the file before it lets go, and a waiter that then gets a lock on a removed file tries again."""
    try:
        import fcntl
    except ImportError:  # no flock (Windows): the swap itself is still all or nothing
        yield
        return
    path = final.with_name(f".{final.name}.workbench-lock")
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise InputError(f"{final}: cannot lock the output folder ({_reason(exc)})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            mine = os.fstat(fd)
            try:
                now = os.stat(path)
            except FileNotFoundError:
                now = None
        except BaseException:
            os.close(fd)
            raise
        if now is not None and (now.st_dev, now.st_ino) == (mine.st_dev, mine.st_ino):
            break
        os.close(fd)
    try:
        yield
    finally:
        try:
            os.unlink(path)
        except OSError:
            pass
        os.close(fd)


def _swap(tmp: Path, final: Path) -> None:
    """Put ``tmp`` in the place of ``final`` and remove the old ``final``."""
    try:
        if not os.path.lexists(final):
            os.rename(tmp, final)
            return
        if _exchange(tmp, final):
            return  # tmp's name now holds the old folder, which _temporary removes
        old = tmp.with_name(tmp.name + "-old")
        os.rename(final, old)
        try:
            os.rename(tmp, final)
        except OSError:
            os.rename(old, final)  # put the old output back under its name
            raise
        shutil.rmtree(old, ignore_errors=True)
    except OSError as exc:
        raise InputError(f"{final}: cannot replace the output folder ({_reason(exc)})") from None


_AT_FDCWD = -100
_RENAME_EXCHANGE = 2
_SYS_RENAMEAT2 = {"x86_64": 316, "aarch64": 276}
_UNSUPPORTED = {errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP, errno.ENOTSUP}


def _libc_renameat2(libc):
    """glibc's (>= 2.28) ``renameat2`` wrapper, or None."""
    fn = getattr(libc, "renameat2", None)
    if fn is None:
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return lambda a, b, flags: fn(_AT_FDCWD, a, _AT_FDCWD, b, flags)


def _syscall_renameat2(libc):
    """The raw ``renameat2`` system call through libc's ``syscall`` (older C libraries), or None."""
    number = _SYS_RENAMEAT2.get(platform.machine())
    syscall = getattr(libc, "syscall", None)
    if number is None or syscall is None:
        return None
    syscall.restype = ctypes.c_long
    return lambda a, b, flags: syscall(ctypes.c_long(number), ctypes.c_long(_AT_FDCWD), ctypes.c_char_p(a),
                                       ctypes.c_long(_AT_FDCWD), ctypes.c_char_p(b), ctypes.c_ulong(flags))


def _renameat2():
    """``renameat2(AT_FDCWD, a, AT_FDCWD, b, flags)`` as a Python function, or None off Linux or
    where neither libc's wrapper nor the raw system call is known."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
    except OSError:
        return None
    return _libc_renameat2(libc) or _syscall_renameat2(libc)


def _exchange(a: Path, b: Path) -> bool:
    """Exchange the folders ``a`` and ``b`` in one step; False where that is not available."""
    call = _renameat2()
    if call is None:
        return False
    if call(os.fsencode(a), os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in _UNSUPPORTED:
        return False
    raise OSError(err, os.strerror(err), str(b))
