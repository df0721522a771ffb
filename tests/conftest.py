from __future__ import annotations

import dataclasses
import os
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
