"""Where a tuning's trials live, and who may write them.

Storages: Optuna's journal file ``tune.log`` in the output folder (several processes of one
machine), an RDB URL such as ``postgresql://USER:PASSWORD@HOST/DB`` (several machines; SQLAlchemy
with psycopg), or ``grpc://HOST:PORT``, Optuna's gRPC proxy in front of an RDB storage
(:func:`serve_storage_proxy`). No message shows a password (:func:`redact`). An output folder is
held by one ``workbench tune`` at a time (:func:`folder_lock`, ``flock``: released by the kernel
when the process dies, even by ``kill -9``), and a next command waits for the workers of the
last one to exit.
"""

from __future__ import annotations

import contextlib
import fcntl
import importlib.util
import os
import re
import socket
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import optuna

from workbench.errors import InputError

__all__ = ["JOURNAL_FILE", "LOCK_FILE", "STOP_GRACE_S", "check_unlocked", "folder_lock",
           "hold_workers_lock", "open_storage", "redact", "serve_storage_proxy", "storage_failure"]

JOURNAL_FILE = "tune.log"
LOCK_FILE = ".workbench-tune.lock"
"""Held (``flock``) by the ``workbench tune`` using the folder; it names that command."""
WORKERS_LOCK_FILE = ".workbench-tune.workers"
"""Held shared by that command's worker processes, so that a next command waits for them."""
STOP_GRACE_S = 60.0
"""How long stopped workers may take to mark their trial and exit before they are killed."""


# --- one tuning per output folder ---------------------------------------------------------------

def check_unlocked(out_dir: Path) -> None:
    path = out_dir / LOCK_FILE
    if not path.is_file():
        return
    with open(path, "rb") as f:
        if not _try_lock(f):
            raise InputError(_held_message(out_dir, f))


def _try_lock(f, mode: int = fcntl.LOCK_EX) -> bool:
    try:
        fcntl.flock(f, mode | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


def _held_message(out_dir: Path, f) -> str:
    f.seek(0)
    holder = f.read(400).decode("utf-8", "replace").strip() or "another process"
    return (f"{out_dir}: another `workbench tune` is running on this folder ({holder}); wait for it, "
            "stop it, or give another --out")


@contextlib.contextmanager
def folder_lock(out_dir: Path) -> Iterator[None]:
    """Hold ``out_dir`` for this command (``InputError`` if another holds it); first wait, up to
    ``STOP_GRACE_S``, for the workers of an earlier command on it to exit."""
    try:
        f = open(out_dir / LOCK_FILE, "a+b")
    except OSError as exc:
        raise InputError(f"{out_dir}: cannot lock the tuning folder ({exc.strerror})") from None
    with f:
        if not _try_lock(f):
            raise InputError(_held_message(out_dir, f))
        with open(out_dir / WORKERS_LOCK_FILE, "a+b") as workers:
            end = time.monotonic() + STOP_GRACE_S
            while not _try_lock(workers):
                if time.monotonic() > end:
                    raise InputError(f"{out_dir}: worker processes of an earlier `workbench tune` on "
                                     f"this folder are still running after {STOP_GRACE_S:.0f} s")
                time.sleep(0.2)
            fcntl.flock(workers, fcntl.LOCK_UN)
        f.truncate(0)
        f.write(f"pid {os.getpid()} on {socket.gethostname()}, started "
                f"{time.strftime('%Y-%m-%d %H:%M:%S %Z')}: {redact(' '.join(sys.argv))[:200]}\n".encode())
        f.flush()
        try:
            yield
        finally:
            with contextlib.suppress(OSError):
                f.truncate(0)


def hold_workers_lock(out_dir: str) -> None:
    """In a worker: hold the folder's workers lock (shared) until this process exits."""
    f = open(Path(out_dir) / WORKERS_LOCK_FILE, "a+b")  # kept open: released by the exit
    fcntl.flock(f, fcntl.LOCK_SH)
    hold_workers_lock.file = f


# --- storages -------------------------------------------------------------------------------------

def redact(url: str) -> str:
    """``url`` with its password replaced by ``***``."""
    return re.sub(r"(://[^/@:]*:)[^/@]*@", r"\1***@", url)


def _storage_error(url: str, exc: BaseException) -> InputError:
    """One message for a storage that cannot be opened or used, its password (if any) nowhere."""
    missing = getattr(exc.__cause__, "name", None) if isinstance(exc, ImportError) else None
    if missing:   # Optuna's "Failed to import DB access module": say which
        return InputError(f"--storage {redact(url)}: its database driver {missing!r} is not installed "
                          "(PostgreSQL: python3 -m pip install 'psycopg[binary]', URL postgresql://...)")
    text = " ".join(str(exc).split("\n")[0].split()) or type(exc).__name__
    password = re.search(r"://[^/@:]*:([^/@]*)@", url)
    if password and password[1]:
        # a short password also stands inside words of the message: only where it is one word
        pw = re.escape(password[1])
        text = re.sub(pw if len(password[1]) >= 4 else rf"(?<![A-Za-z0-9]){pw}(?![A-Za-z0-9])", "***", text)
    return InputError(f"--storage {redact(url)}: {text[:300]}")


def _is_storage_error(exc: BaseException) -> bool:
    kinds = [optuna.exceptions.StorageInternalError]
    with contextlib.suppress(ImportError):
        from sqlalchemy.exc import SQLAlchemyError

        kinds.append(SQLAlchemyError)
    with contextlib.suppress(ImportError):
        import grpc

        kinds.append(grpc.RpcError)
    return isinstance(exc, tuple(kinds))


@contextlib.contextmanager
def storage_failure(url: str | None, where: str) -> Iterator[None]:
    """Turn a storage that fails mid-run (server gone, connection lost) into one ``InputError``
    without the password; the finished trials stay in it."""
    try:
        yield
    except Exception as exc:
        if url is None or not _is_storage_error(exc):
            raise
        raise InputError(f"{_storage_error(url, exc)}; the finished trials are kept in {where}, "
                         "run the same command to resume") from None


def open_storage(out_dir: Path, url: str | None) -> optuna.storages.BaseStorage:
    """The journal file in ``out_dir``, Optuna's gRPC proxy (``grpc://HOST:PORT``), or the RDB
    storage at ``url`` (PostgreSQL: ``postgresql://USER:PASSWORD@HOST/DB``, driver psycopg)."""
    if url is None:
        return optuna.storages.JournalStorage(
            optuna.storages.journal.JournalFileBackend(str((out_dir / JOURNAL_FILE).resolve())))
    if url.startswith("grpc://"):
        return _grpc_storage(url)
    kwargs = {"pool_pre_ping": True}
    if url.startswith("postgresql"):
        kwargs["connect_args"] = {"connect_timeout": 10}
    for attempt in range(6):
        try:
            return optuna.storages.RDBStorage(url, engine_kwargs=kwargs)
        except Exception as exc:  # bad URL, missing driver, unreachable server, a racing first start
            from sqlalchemy.exc import IntegrityError, ProgrammingError

            racing = isinstance(exc, (IntegrityError, ProgrammingError)) or "already exists" in str(exc)
            if not racing or attempt == 5:
                raise _storage_error(url, exc) from None
            time.sleep(0.2 + 0.3 * attempt)   # another machine is creating the tables: use them
    raise AssertionError("not reached")


def _grpc_storage(url: str) -> optuna.storages.BaseStorage:
    match = re.fullmatch(r"grpc://([^:/]+):(\d{1,5})/?", url)
    if match is None:
        raise InputError(f"--storage {url!r}: expected grpc://HOST:PORT")
    try:
        import grpc

        channel = grpc.insecure_channel(f"{match[1]}:{match[2]}")
        grpc.channel_ready_future(channel).result(timeout=10)
        channel.close()
        return optuna.storages.GrpcStorageProxy(host=match[1], port=int(match[2]))
    except ImportError:
        raise InputError(f"--storage {url}: the gRPC client is not installed "
                         "(python3 -m pip install grpcio protobuf)") from None
    except Exception as exc:  # grpc.FutureTimeoutError: nothing answers there
        raise InputError(f"--storage {url}: no storage proxy answers there within 10 s "
                         f"({type(exc).__name__}); start one with `workbench storage-proxy`") from None


def _cannot_listen(host: str, port: int) -> str | None:
    """Why no TCP socket can listen on host:port (None if one can)."""
    try:
        family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
        with socket.socket(family, kind, proto) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            probe.bind(address)
    except OSError as exc:
        return exc.strerror or str(exc)
    return None


def _installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:   # its parent package is missing
        return False


def serve_storage_proxy(url: str, host: str, port: int) -> None:
    """Run Optuna's gRPC storage proxy for the RDB storage ``url`` on ``host:port`` until stopped."""
    storage = open_storage(Path("."), url)
    if not isinstance(storage, optuna.storages.RDBStorage):
        raise InputError("storage-proxy: --storage must be an RDB URL such as postgresql://...")
    if not (_installed("grpc") and _installed("google.protobuf")):
        raise InputError("storage-proxy: Optuna's gRPC server needs grpcio and protobuf "
                         "(python3 -m pip install grpcio protobuf)")
    why = _cannot_listen(host, port)   # before gRPC tries: it would log a line of its own to stderr
    if why is not None:
        raise InputError(f"storage-proxy: --host {host} --port {port}: cannot listen there ({why}: a port "
                         "in use, or an address this machine does not have?)")
    print(f"workbench: storage proxy for {redact(url)} on grpc://{host}:{port}", file=sys.stderr, flush=True)
    try:
        optuna.storages.run_grpc_proxy_server(storage, host=host, port=port)
    except RuntimeError as exc:   # gRPC's "Failed to bind to address": a port in use, a bad host
        raise InputError(f"storage-proxy: --host {host} --port {port}: {exc} (a port in use, or an "
                         "address this machine does not have?)") from None
