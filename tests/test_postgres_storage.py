"""`workbench tune --storage postgresql://...` against a real PostgreSQL server (conftest's postgres_url)."""

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import optuna
import pytest
from conftest import ROOT

# A tiny tune study: a few seconds of driving, two parameters (as tests/test_tuning.py's _tune_study).
STUDY = '''name = "{name}"
[input]
sample_rate_hz = 50.0
[input.drive]
initial_speed_mps = 20.0
[[input.drive.maneuvers]]
kind = "cruise"
duration_s = 1.0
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
[tune]
trials = {trials}
seed = 3
sampler = "tpe"
[[tune.parameter]]
path = "cueing.tilt.x.omega_n_radps"
also = ["cueing.tilt.y.omega_n_radps"]
low = 1.0
high = 12.0
log = true
[[tune.parameter]]
path = "cueing.specific_force.scale.x"
also = ["cueing.specific_force.scale.y"]
low = 0.2
high = 1.0
[[tune.objective]]
metric = "vehicle.rms_error"
weights = {{ fx = 1.0, fy = 1.0 }}
'''


def _tune_study(tmp_path: Path, name: str, trials: int = 3) -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(STUDY.format(name=name, trials=trials))
    return path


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
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    script = Path(sys.executable).with_name("optuna-dashboard")   # the package's console script
    if not script.is_file():
        script = Path(shutil.which("optuna-dashboard") or "optuna-dashboard")
    command = [str(script), postgres_url, "--host", "127.0.0.1", "--port", str(port)]
    log = tmp_path / "dashboard.log"
    with open(log, "w") as sink:
        server = subprocess.Popen(command, stdout=sink, stderr=subprocess.STDOUT)
    try:
        deadline, names = time.monotonic() + 60, None
        while names is None and time.monotonic() < deadline and server.poll() is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/studies", timeout=2) as reply:
                    names = [s["study_name"] for s in json.load(reply)["study_summaries"]]
            except OSError:
                time.sleep(0.2)
    finally:
        server.terminate()
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait(timeout=10)
    assert names == ["pg_dash"], log.read_text()[-2000:]
