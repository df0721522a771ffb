"""A throwaway PostgreSQL server for the tests, in a folder of its own.

As a module (the tests put tests/ on sys.path)::

    url = pgserver.start(folder)          # postgresql://workbench:<password>@127.0.0.1:<port>/postgres
    db_url = pgserver.create_database(url, "t_1")
    pgserver.stop(folder)

As a script::

    python3 tests/pgserver.py start DIR   # prints the URL once the server accepts connections
    python3 tests/pgserver.py stop DIR    # fast shutdown; DIR itself is left in place
    python3 tests/pgserver.py bindir      # the server binaries' folder, or exit 1 if there are none

The cluster lives in DIR/data (superuser ``workbench``, a random password, scram-sha-256), listens
on 127.0.0.1 only, on a free port, with its unix socket in DIR/run and its log in DIR/server.log.
PostgreSQL refuses to run as root: as root, initdb and pg_ctl run as the ``postgres`` user. Every
wait is bounded, and what fails is named in a PgServerError. Only the standard library is needed,
except psycopg for create_database and drop_database.
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import urlsplit, urlunsplit

USER = "workbench"
RUN_AS = "postgres"          # the system user the server runs as when we are root
START_TIMEOUT_S = 60
STOP_TIMEOUT_S = 30
TOOLS = ("initdb", "pg_ctl", "postgres")
SETTINGS = """
# tests/pgserver.py: a throwaway server for tests; speed over durability
listen_addresses = '127.0.0.1'
unix_socket_directories = '{socket_dir}'
max_connections = 200
shared_buffers = 32MB
fsync = off
synchronous_commit = off
full_page_writes = off
"""
HBA = """# tests/pgserver.py: password (scram-sha-256) logins over the socket and on 127.0.0.1 only
local all all scram-sha-256
host  all all 127.0.0.1/32 scram-sha-256
"""


class PgServerError(RuntimeError):
    """The server could not be found, set up, started or stopped; the message says which."""


def find_bindir() -> Path:
    """The folder holding initdb, pg_ctl and postgres: from PATH first, else the newest
    /usr/lib/postgresql/<version>/bin."""
    candidates = []
    on_path = shutil.which("pg_ctl")
    if on_path:
        candidates.append(Path(os.path.realpath(on_path)).parent)   # /usr/local/bin links, say
    version = lambda p: [int(n) for n in re.findall(r"\d+", p.parent.name)] or [0]
    candidates += sorted(Path("/usr/lib/postgresql").glob("*/bin"), key=version, reverse=True)
    for folder in candidates:
        if all(os.access(folder / tool, os.X_OK) for tool in TOOLS):
            return folder
    raise PgServerError("no PostgreSQL server binaries (initdb, pg_ctl, postgres) on PATH or in "
                        "/usr/lib/postgresql/*/bin; install them, e.g. `apt-get install postgresql`")


def _as_server_user() -> list[str]:
    """The command prefix that runs a server binary: none, or as root one that becomes ``postgres``."""
    if os.geteuid() != 0:
        return []
    try:
        import pwd

        pwd.getpwnam(RUN_AS)
    except KeyError:
        raise PgServerError(f"running as root, and PostgreSQL refuses root, but there is no "
                            f"{RUN_AS!r} system user to run it as") from None
    if shutil.which("runuser"):
        return ["runuser", "-u", RUN_AS, "--"]
    if shutil.which("setpriv"):
        return ["setpriv", f"--reuid={RUN_AS}", f"--regid={RUN_AS}", "--init-groups"]
    raise PgServerError(f"running as root, and PostgreSQL refuses root, but neither runuser nor "
                        f"setpriv is there to run it as {RUN_AS!r}")


def _run(command: list[str], what: str, folder: Path, timeout: float) -> str:
    """Run a server binary (as the server user), returning its output; PgServerError on failure."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PG")}   # no stray PGPORT etc.
    env["LC_ALL"] = "C"
    try:
        proc = subprocess.run([*_as_server_user(), *command], cwd=folder, env=env, text=True,
                              stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        output = exc.output.decode(errors="replace") if isinstance(exc.output, bytes) else exc.output
        raise PgServerError(f"{what}: no answer within {timeout:.0f} s:\n{output or ''}") from None
    if proc.returncode:
        raise PgServerError(f"{what} failed (exit {proc.returncode}):\n{proc.stdout.strip()}")
    return proc.stdout


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _log_tail(folder: Path, lines: int = 20) -> str:
    try:
        return "\n".join((folder / "server.log").read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no server.log)"


def start(folder: str | os.PathLike, timeout: float = START_TIMEOUT_S) -> str:
    """Create a cluster in ``folder``/data, start it, and return its superuser URL once it accepts
    connections. ``folder`` must exist and not hold a cluster yet."""
    folder = Path(folder).resolve()
    data, socket_dir = folder / "data", folder / "run"
    if not folder.is_dir():
        raise PgServerError(f"{folder}: no such folder")
    if data.exists():
        raise PgServerError(f"{data} exists already; start a server in an empty folder")
    bindir = find_bindir()
    prefix = _as_server_user()
    if prefix:   # the server user must own the folder and reach it through its parents
        shutil.chown(folder, RUN_AS, RUN_AS)
        folder.chmod(0o755)
        if subprocess.run([*prefix, "test", "-w", str(folder)], cwd="/", timeout=30).returncode:
            raise PgServerError(f"{folder}: not writable by the {RUN_AS!r} user; are all its parent "
                                f"folders traversable (o+x) by it?")
    socket_dir.mkdir()
    password = secrets.token_hex(16)
    pwfile = folder / "pwfile"
    pwfile.touch(mode=0o600)
    pwfile.write_text(password + "\n")
    if prefix:
        for path in (socket_dir, pwfile):
            shutil.chown(path, RUN_AS, RUN_AS)
    try:
        _run([str(bindir / "initdb"), "-D", str(data), "-U", USER, f"--pwfile={pwfile}",
              "--auth=scram-sha-256", "--no-locale", "-E", "UTF8", "--no-sync"],
             f"initdb in {data}", folder, timeout=120)
    finally:
        pwfile.unlink(missing_ok=True)
    with open(data / "postgresql.conf", "a") as conf:
        conf.write(SETTINGS.format(socket_dir=socket_dir))
    (data / "pg_hba.conf").write_text(HBA)
    for attempt in range(3):   # a free port may be taken between choosing and binding it
        port = _free_port()
        try:
            _run([str(bindir / "pg_ctl"), "-D", str(data), "-l", str(folder / "server.log"),
                  "-o", f"-p {port}", "-w", "-t", str(int(timeout)), "start"],
                 f"pg_ctl start in {data}", folder, timeout=timeout + 30)
            break
        except PgServerError as exc:
            if attempt == 2 or "could not bind" not in _log_tail(folder):
                raise PgServerError(f"{exc}\nserver.log ends:\n{_log_tail(folder)}") from None
    deadline = time.monotonic() + timeout   # pg_ctl -w waited for "ready"; check the TCP side too
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=2).close()
            break
        except OSError as exc:
            if time.monotonic() > deadline:
                stop(folder)
                raise PgServerError(f"the server in {data} started but 127.0.0.1:{port} refuses "
                                    f"connections: {exc}") from None
            time.sleep(0.1)
    return f"postgresql://{USER}:{password}@127.0.0.1:{port}/postgres"


def stop(folder: str | os.PathLike, timeout: float = STOP_TIMEOUT_S) -> None:
    """Stop the server in ``folder``/data (fast mode: clients are disconnected); nothing is removed.
    Nothing to do if it is not running."""
    folder = Path(folder).resolve()
    data = folder / "data"
    if not (data / "postmaster.pid").exists():
        return
    pg_ctl = str(find_bindir() / "pg_ctl")
    try:
        _run([pg_ctl, "-D", str(data), "-m", "fast", "-w", "-t", str(int(timeout)), "stop"],
             f"pg_ctl stop in {data}", folder, timeout=timeout + 30)
    except PgServerError:   # stuck in a fast shutdown: do not wait for ever
        _run([pg_ctl, "-D", str(data), "-m", "immediate", "-w", "-t", str(int(timeout)), "stop"],
             f"pg_ctl stop (immediate) in {data}", folder, timeout=timeout + 30)


def _with_database(url: str, name: str) -> str:
    parts = urlsplit(url)
    return urlunsplit(parts._replace(path="/" + name))


def _admin(url: str, statement, timeout: float):
    try:
        import psycopg
    except ImportError:
        raise PgServerError("psycopg is not installed (pip install 'psycopg[binary]')") from None
    # SQLAlchemy-style URLs (postgresql+psycopg://) are plain libpq URLs to psycopg.
    libpq_url = re.sub(r"^postgresql\+\w+://", "postgresql://", url)
    with psycopg.connect(libpq_url, autocommit=True, connect_timeout=int(timeout)) as conn:
        conn.execute(statement)


def create_database(url: str, name: str, timeout: float = 10) -> str:
    """Create an empty database ``name`` on the server at ``url`` (a role allowed to create databases)
    and return ``url`` pointing at it."""
    from psycopg import sql

    if not re.fullmatch(r"[a-z_][a-z0-9_]{0,62}", name):
        raise PgServerError(f"{name!r}: use a database name of lower-case letters, digits and _")
    _admin(url, sql.SQL("CREATE DATABASE {}").format(sql.Identifier(name)), timeout)
    return _with_database(url, name)


def drop_database(url: str, name: str, timeout: float = 10) -> None:
    """Drop database ``name`` on the server at ``url`` if it exists, disconnecting its clients."""
    from psycopg import sql

    _admin(_with_database(url, "postgres"),
           sql.SQL("DROP DATABASE IF EXISTS {} WITH (FORCE)").format(sql.Identifier(name)), timeout)


def main(argv: list[str]) -> int:
    usage = "usage: pgserver.py start DIR | stop DIR | bindir"
    try:
        if argv == ["bindir"]:
            print(find_bindir())
        elif len(argv) == 2 and argv[0] == "start":
            print(start(argv[1]), flush=True)
        elif len(argv) == 2 and argv[0] == "stop":
            stop(argv[1])
        else:
            print(usage, file=sys.stderr)
            return 2
    except PgServerError as exc:
        print(f"pgserver: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
