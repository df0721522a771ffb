"""`workbench tune --storage postgresql://...` against a real PostgreSQL server (conftest's postgres_url)."""

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
from conftest import ROOT
from test_tune_robustness import _slow_study
from test_tuning import _tune_study, dashboard_studies, free_port


def _tune(study: Path, *args) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "workbench", "tune", str(study), *map(str, args)],
                          capture_output=True, text=True, env=env, timeout=600)


def _complete(url: str, name: str) -> list[optuna.trial.FrozenTrial]:
    study = optuna.load_study(study_name=name, storage=url)
    return study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))


def test_tune_puts_its_trials_into_postgresql(tmp_path, postgres_url):
    proc = _tune(_tune_study(tmp_path, "pg_smoke"), "--storage", postgres_url, "--trials", 3,
                 "--out", tmp_path / "out")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert len(_complete(postgres_url, "pg_smoke")) == 3


def test_optuna_dashboard_lists_a_study_in_postgresql(tmp_path, postgres_url):
    """optuna-dashboard on the PostgreSQL URL lists the study over HTTP on 127.0.0.1 (bounded waits)."""
    pytest.importorskip("optuna_dashboard")
    proc = _tune(_tune_study(tmp_path, "pg_dash", trials=2), "--storage", postgres_url,
                 "--out", tmp_path / "out")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    log = tmp_path / "dashboard.log"
    assert dashboard_studies(postgres_url, log) == ["pg_dash"], log.read_text()[-2000:]


# --- several machines on one storage --------------------------------------------------------------

def _machine(study: Path, cwd: Path, url: str, *args, hostname: str | None = None,
             env: dict | None = None) -> subprocess.Popen:
    """A `workbench tune` as one machine: its own working folder (results/<name>/ there), its own
    session (so that it can be killed whole); ``hostname``: in a UTS namespace of that name, so
    that no other machine can tell by process id whether it is alive (where unshare works)."""
    cwd.mkdir(parents=True, exist_ok=True)
    command = [sys.executable, "-m", "workbench", "tune", str(study), "--storage", url, *map(str, args)]
    if hostname is not None:
        command = ["unshare", "--uts", "sh", "-c", f'hostname {hostname} && exec "$@"', "sh", *command]
    env = dict(os.environ, PYTHONPATH=str(ROOT), **(env or {}))
    return subprocess.Popen(command, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)


def _finish(proc: subprocess.Popen, timeout: float = 600) -> tuple[int, str]:
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out + err


def _trials(url: str, name: str) -> list[optuna.trial.FrozenTrial]:
    return optuna.load_study(study_name=name, storage=url).get_trials(deepcopy=False)


def _outputs(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if not p.name.startswith(".")}


def _assert_exact(url: str, name: str, total: int) -> list[optuna.trial.FrozenTrial]:
    from workbench.tuning.ledger import census

    trials = _trials(url, name)
    complete = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(complete) == total and len(census(trials).counted) == total, \
        [(t.number, t.state.name, t.user_attrs) for t in trials]
    assert not [t for t in trials if t.state == optuna.trial.TrialState.RUNNING]
    params = [tuple(sorted(t.params.items())) for t in complete]
    assert len(set(params)) == len(params), "two trials drew the same parameters"
    return trials


@pytest.mark.parametrize("stagger_s", [0.0, 3.0], ids=["same_start", "staggered"])
def test_two_machines_run_exactly_the_requested_total(tmp_path, postgres_url, stagger_s):
    """Two `tune --jobs 2` on one database, started together (their first starts race on the
    empty database) or 3 s apart: exactly --trials COMPLETE trials, no parameter set twice, and
    the same output files whichever machine writes them."""
    study = _tune_study(tmp_path, "two", trials=24)
    a = _machine(study, tmp_path / "a", postgres_url, "--jobs", 2)
    time.sleep(stagger_s)
    b = _machine(study, tmp_path / "b", postgres_url, "--jobs", 2)
    (code_a, said_a), (code_b, said_b) = _finish(a), _finish(b)
    assert code_a == 0 and code_b == 0, said_a + said_b
    assert "Traceback" not in said_a + said_b
    _assert_exact(postgres_url, "two", 24)
    out_a, out_b = _outputs(tmp_path / "a" / "results" / "two"), _outputs(tmp_path / "b" / "results" / "two")
    assert "tuned.toml" in out_a and out_a == out_b


def test_first_starts_racing_on_an_empty_database(tmp_path, postgres_url):
    """Four machines started at once on a database without Optuna's tables: all create or find
    them, and together run exactly the total."""
    study = _tune_study(tmp_path, "race", trials=6)
    procs = [_machine(study, tmp_path / f"m{k}", postgres_url) for k in range(4)]
    results = [_finish(p) for p in procs]
    assert all(code == 0 for code, _ in results), [said for _, said in results]
    _assert_exact(postgres_url, "race", 6)


def _unshare_works() -> bool:
    probe = subprocess.run(["unshare", "--uts", "true"], capture_output=True)
    return shutil.which("unshare") is not None and probe.returncode == 0


def _kill_while_running(study: Path, cwd: Path, url: str, hostname: str | None, env: dict) -> list[int]:
    """Machine B started, then killed with kill -9 (processes and workers) once 3 trials are
    finished and B runs one: the numbers of the trials the kill left RUNNING."""
    from workbench.tuning.ledger import HEARTBEAT

    b = _machine(study, cwd, url, "--jobs", 2, hostname=hostname, env=env)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            trials = _trials(url, study.stem)
        except KeyError:   # the study is not created yet
            trials = []
        running = [t for t in trials if t.state == optuna.trial.TrialState.RUNNING
                   and HEARTBEAT in t.user_attrs]
        if running and sum(t.state == optuna.trial.TrialState.COMPLETE for t in trials) >= 3:
            break
        time.sleep(0.05)
    os.killpg(b.pid, 9)
    said = b.communicate(timeout=30)
    if time.monotonic() >= deadline:
        pytest.fail("machine B did not start trials: " + "".join(said)[-2000:])
    return [t.number for t in _trials(url, study.stem) if t.state == optuna.trial.TrialState.RUNNING]


def test_a_killed_machines_trials_are_failed_by_heartbeat_and_run_again(tmp_path, postgres_url):
    """Machine B (its own host name, so only its heartbeat tells it is alive) is killed with
    kill -9, processes and workers, while it runs trials: machine A marks B's RUNNING trials
    failed once their heartbeat stands still, runs them again, and the total stays exact."""
    from workbench.tuning.ledger import interrupted

    study = _slow_study(tmp_path, "killed", trials=40)   # trials of tenths of a second
    hostname = "machine-b" if _unshare_works() else None
    # A beat every 0.5 s, dead after 8 s still (the defaults, 5 s and 60 s, would make this wait a minute).
    beats = {"WORKBENCH_TUNE_HEARTBEAT_S": "0.5", "WORKBENCH_TUNE_STALE_S": "8"}
    for attempt in range(5):   # a kill between two trials of both workers leaves none RUNNING: again
        left = _kill_while_running(study, tmp_path / f"b{attempt}", postgres_url, hostname, beats)
        if left:
            break
    assert left, "five kills left no trial RUNNING; the test proves nothing"
    a = _machine(study, tmp_path / "a", postgres_url, "--jobs", 2, env=beats)
    code, said = _finish(a, timeout=300)
    assert code == 0, said
    trials = _assert_exact(postgres_url, "killed", 40)
    replaced = interrupted(trials)
    assert set(left) <= replaced
    assert all(next(t for t in trials if t.number == n).state == optuna.trial.TrialState.FAIL for n in left)


def test_the_readme_recipe_for_several_machines_works_as_written(tmp_path, postgres_url):
    """The README's PostgreSQL commands, with its placeholders filled in (user, password, host:port
    and database of the test server) and 4 trials instead of 2000: the driver it names installs
    what the URL's scheme needs, and the tune command runs."""
    import re

    from sqlalchemy.engine import make_url

    readme = (ROOT / "README.md").read_text()
    block = next(b for b in re.findall(r"```sh\n(.*?)```", readme, re.S) if "--storage postgresql" in b)
    install = re.search(r"python3 -m pip install ('[^']+'|\S+)", block)
    assert install, block
    url = make_url(postgres_url)
    assert url.get_dialect().driver == "psycopg" and install[1].strip("'").startswith("psycopg")
    command = " ".join(line.rstrip("\\").strip() for line in block.splitlines()
                       if line.strip() and not line.lstrip().startswith("#"))
    command = command[command.index("workbench tune"):]
    command = (command.replace("USER", url.username).replace("PASSWORD", url.password)
               .replace("DBHOST", f"{url.host}:{url.port}").replace("workbench_tuning", url.database)
               .replace("--trials 2000", "--trials 4"))
    (tmp_path / "studies").symlink_to(ROOT / "studies")
    env = dict(os.environ, PYTHONPATH=str(ROOT), PATH=f"{Path(sys.executable).parent}:{os.environ['PATH']}")
    proc = subprocess.run(command, shell=True, cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert len(_complete(postgres_url, "pneumatic_3dof_tune")) == 4
    out = re.search(r"--out (\S+)", command)   # not the committed reference tuning's folder
    assert out and out[1] != "results/pneumatic_3dof_tune", command
    assert (tmp_path / out[1] / "tuned.toml").is_file()


def test_no_message_shows_the_password(tmp_path, postgres_url):
    from sqlalchemy.engine import make_url

    url = make_url(postgres_url)
    wrong = url.set(password="not-the-Secret-42")
    proc = _tune(_tune_study(tmp_path, "secret"), "--storage", wrong.render_as_string(hide_password=False),
                 "--out", tmp_path / "out")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert "not-the-Secret-42" not in proc.stdout + proc.stderr and "***" in proc.stderr
    assert not (tmp_path / "out").exists()
    ok = _tune(_tune_study(tmp_path, "secret"), "--storage", postgres_url, "--trials", 2,
               "--out", tmp_path / "out")
    assert ok.returncode == 0 and url.password not in ok.stdout + ok.stderr


def test_four_workers_through_the_grpc_storage_proxy(tmp_path, postgres_url):
    """`workbench storage-proxy` in front of PostgreSQL, four `tune` workers connected to it
    (grpc://127.0.0.1:PORT): exactly the total, no parameter set twice."""
    pytest.importorskip("grpc")
    port = free_port()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proxy = subprocess.Popen([sys.executable, "-m", "workbench", "storage-proxy", "--storage", postgres_url,
                              "--port", str(port)], env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True)
    try:
        study = _tune_study(tmp_path, "proxied", trials=16)
        procs = [_machine(study, tmp_path / f"w{k}", f"grpc://127.0.0.1:{port}") for k in range(4)]
        results = [_finish(p) for p in procs]
        assert all(code == 0 for code, _ in results), [said for _, said in results]
        _assert_exact(postgres_url, "proxied", 16)
    finally:
        proxy.terminate()
        _, err = proxy.communicate(timeout=30)
    assert postgres_url.split("@")[0].split(":")[-1] not in err   # the proxy's own line hides it too
