"""Every study in studies/ loads, and a short version of it runs through the chain."""


import numpy as np
import pytest
from conftest import STUDIES

from workbench.chain import run_study
from workbench.study import load_study

ALL = sorted(STUDIES.glob("*.toml"))


def test_there_are_studies():
    assert ALL


@pytest.mark.parametrize("path", ALL, ids=[p.stem for p in ALL])
def test_study_loads_and_runs_short(path):
    study = load_study(path)
    signal = study.load_signal()
    n = min(signal.n_samples, int(round(5.0 / signal.period_s)) + 1)  # first 5 s
    short = signal.head(n)
    result = run_study(study, short)
    assert np.isfinite(result.realisation.motion.position).all() and np.isfinite(result.felt_cues).all()
    assert len(result.limits.axes) == len(result.platform.axes)


def test_nothing_points_outside_the_repository():
    """A user's clone has no ../shared: the README, the code, the studies and the docs cite papers
    by title and keep their reference numbers in docs/reference.md."""
    from conftest import ROOT

    files = [ROOT / "README.md", *ROOT.glob("docs/*.md"), *ROOT.glob("studies/*.toml"),
             *ROOT.glob("workbench/**/*.py"), *ROOT.glob("benchmarks/*.py")]
    offenders = [str(f.relative_to(ROOT)) for f in files
                 if "../shared" in f.read_text() or "REFERENCE.md" in f.read_text()]
    assert not offenders, offenders
