from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
import tempfile
import uuid
import warnings
from pathlib import Path

import pgserver
import pytest

from workbench.study import Study, load_study

# Laps simulated and libraries built by the tests go to a cache of this session (subprocesses
# inherit it; pytest-xdist's workers of one run share one, named by the run's id).
_RUN = os.environ.get("PYTEST_XDIST_TESTRUNUID")
if _RUN:
    os.environ["WORKBENCH_CACHE"] = str(Path(tempfile.gettempdir()) / f"workbench-test-cache-{_RUN}")
    Path(os.environ["WORKBENCH_CACHE"]).mkdir(exist_ok=True)
else:
    os.environ["WORKBENCH_CACHE"] = tempfile.mkdtemp(prefix="workbench-test-cache-")

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ROOT / "studies"
DATA = Path(__file__).resolve().parent / "data"
PAPER_STUDY = STUDIES / "pneumatic_3dof_paper.toml"

# The serial robot's IK, period by period at its limits, amplifies round-off: on seed 000's lap
# (studies/cms_f1_lap_planned.toml) 1e-15 relative noise on the input moves its objective by 0.04 %,
# and libm's variant (glibc picks one by the CPU's features) by 0.24 %: 5459.13 with the FMA
# variant, 5472.11 without (GLIBC_TUNABLES=glibc.cpu.hwcaps=-FMA), 5465.74 on the machine that
# recorded its figures. A robot figure recorded on one machine holds on another only to that
# spread: ROBOT_OBJECTIVE_REL for objectives; ROBOT_FIGURE_REL for the report's peaks, ranges and
# RMS errors (measured across those variants: up to 2.7 % on an RMS error, 1.7 % on a peak
# velocity); its correlations, delays, shares and margins near zero are ill-conditioned (a
# correlation of 0.005 becomes 0.014, a delay moves by 96 ms) and not compared.
ROBOT_OBJECTIVE_REL = 0.01
ROBOT_FIGURE_REL = 0.05
ROBOT_ILL_CONDITIONED = ("correlation", "delay_s", "false_cue_share", "error_above_threshold_share",
                         "margin_pct", "braking_share")


def robot_study(name: str) -> bool:
    """Whether the study of that name (studies/<name>.toml) runs the serial robot."""
    return name.startswith("cms")


@pytest.fixture(scope="session")
def paper_study() -> Study:
    return load_study(PAPER_STUDY)


def with_input(study: Study, **changes) -> Study:
    """A copy of ``study`` with fields of its InputSpec replaced."""
    return dataclasses.replace(study, input=dataclasses.replace(study.input, **changes))


def with_cueing(text: str, cueing: str) -> str:
    """A study's TOML ``text`` with its [cueing] table and sub-tables replaced by ``cueing`` (the
    lines of a new [cueing] table, header included)."""
    head, _, rest = text.partition("[cueing]")
    rest = rest[rest.index("\n[", 1):]
    while rest.lstrip().startswith("[cueing."):
        rest = rest[rest.index("\n[", 1):]
    return head + cueing.rstrip("\n") + "\n" + rest


def without_root_override() -> list[str]:
    """A command prefix under which chmod 0o555 stops this process: none for a normal user; for
    root, setpriv dropping CAP_DAC_OVERRIDE (root may write anywhere with it). Skips where neither
    works."""
    if os.geteuid() != 0:
        return []
    prefix = ["setpriv", "--bounding-set", "-dac_override,-dac_read_search"]
    if shutil.which("setpriv") is None or subprocess.run([*prefix, "true"], capture_output=True).returncode:
        pytest.skip("running as root without setpriv: a read-only folder does not stop root")
    return prefix


# --- PostgreSQL: a real server for the RDB-storage tests (tests/pgserver.py) ---------------------

def _no_postgres(reason: str):
    """Skip a test that needs PostgreSQL, except on CI (CI=true), where those tests must run: fail."""
    if os.environ.get("CI") == "true":
        pytest.fail(f"CI=true, and the PostgreSQL tests may not be skipped there: {reason}", pytrace=False)
    pytest.skip(reason)


@pytest.fixture(scope="session")
def postgres_server_url():
    """A PostgreSQL superuser's URL, postgresql://user:password@host:port/postgres: the server in
    $WORKBENCH_TEST_POSTGRES_URL (CI starts one), else a private one started for this session."""
    try:
        import psycopg  # noqa: F401
    except ImportError:
        psycopg = None
    if psycopg is None:
        _no_postgres("psycopg, the PostgreSQL driver, is not installed (pip install -e '.[test]')")
    url = os.environ.get("WORKBENCH_TEST_POSTGRES_URL")
    if url:
        yield url
        return
    folder = tempfile.mkdtemp(prefix="workbench-test-pg-")
    try:
        url, failure = pgserver.start(folder), None
    except pgserver.PgServerError as exc:
        url, failure = None, str(exc)
    if failure is not None:
        shutil.rmtree(folder, ignore_errors=True)
        _no_postgres(f"no PostgreSQL server for the tests (or set WORKBENCH_TEST_POSTGRES_URL): {failure}")
    try:
        yield url
    finally:
        pgserver.stop(folder)
        shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture
def postgres_url(postgres_server_url):
    """The URL (password included) of a fresh, empty database of its own for this test; dropped after."""
    name = f"workbench_test_{uuid.uuid4().hex[:12]}"
    url = pgserver.create_database(postgres_server_url, name)
    yield url
    try:
        pgserver.drop_database(postgres_server_url, name)
    except Exception as exc:   # a database left on a test server is harmless
        warnings.warn(f"could not drop test database {name}: {exc}", stacklevel=1)


def deny_access(monkeypatch, path: Path) -> None:
    """Make ``os.access`` say no for ``path`` (what a user meets in a read-only folder; chmod does
    not stop root, who runs the tests in CI and containers)."""
    real_access = os.access
    monkeypatch.setattr(os, "access",
                        lambda p, mode, **kw: False if Path(p) == path else real_access(p, mode, **kw))


def run_workbench(*args, cwd=None, timeout: float = 300) -> subprocess.CompletedProcess:
    """``python -m workbench ARGS`` in a subprocess that imports this checkout (output captured)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "workbench", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=timeout)
