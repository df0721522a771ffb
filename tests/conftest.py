from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

from workbench.study import Study, load_study

# Laps simulated by the tests go to a cache of this session (subprocesses inherit it).
os.environ["WORKBENCH_CACHE"] = tempfile.mkdtemp(prefix="workbench-test-cache-")

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ROOT / "studies"
DATA = Path(__file__).resolve().parent / "data"
PAPER_STUDY = STUDIES / "pneumatic_3dof_paper.toml"


@pytest.fixture(scope="session")
def paper_study() -> Study:
    return load_study(PAPER_STUDY)


def with_input(study: Study, **changes) -> Study:
    """A copy of ``study`` with fields of its InputSpec replaced."""
    return dataclasses.replace(study, input=dataclasses.replace(study.input, **changes))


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
