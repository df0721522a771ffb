"""CasADi model of the chain against the numpy simulation, and IPOPT refinement."""

import json

import casadi as ca
import numpy as np
import pytest
from conftest import PAPER_STUDY
from scipy.linalg import expm as scipy_expm
from test_tuning import _cli, _tune_study

from workbench.chain import run_study
from workbench.cueing.filters import expm_taylor as expm
from workbench.study import load_study, parse_study, read_study_document
from workbench.tuning import load_spec, metric_values, run_tuning
from workbench.tuning.casadi_model import ChainModel
from workbench.tuning.refine import refine
from workbench.tuning.runner import best_feasible, is_feasible

GROUPS = (
    ("cueing.tilt.x.omega_n_radps", "cueing.tilt.y.omega_n_radps"),
    ("cueing.tilt.x.zeta",),
    ("cueing.specific_force.scale.x", "cueing.specific_force.scale.y"),
    ("cueing.specific_force.scale.z",),
    ("cueing.angular_velocity.scale.x",),
    ("cueing.translational.z.omega_n_radps",),
    ("cueing.translational.z.omega_b_radps",),
    ("cueing.rotational.y.omega_n_radps",),
    ("cueing.rotational.x.zeta",),
)
LOW = np.array([1.0, 0.6, 0.2, 0.2, 0.2, 1.5, 0.3, 0.3, 0.6])
HIGH = np.array([6.0, 1.4, 0.9, 0.9, 0.9, 8.0, 2.0, 2.0, 1.4])


def test_taylor_expm_equals_scipy():
    rng = np.random.default_rng(0)
    for _ in range(5):
        m = rng.normal(size=(5, 5)) * 0.3
        np.testing.assert_allclose(expm(m), scipy_expm(m), rtol=1e-12, atol=1e-14)


@pytest.fixture(scope="module")
def short_paper():
    study = load_study(PAPER_STUDY)
    sig = study.load_signal()
    n = 2400  # the first 24 s: accelerating, a left turn, braking
    return study, sig.head(n)


def _with(study, values):
    doc = read_study_document(study.path)
    for group, v in zip(GROUPS, values):
        for path in group:
            node = doc
            keys = path.split(".")
            for k in keys[:-1]:
                node = node.setdefault(k, {})
            node[keys[-1]] = float(v)
    return parse_study(doc, study.path)


@pytest.mark.parametrize("seed", range(4))
def test_casadi_model_agrees_with_the_simulation(short_paper, seed):
    """Legs, their rates and accelerations, and the felt cues on random parameters (measured
    agreement: about 1e-12; held at 1e-9)."""
    study, sig = short_paper
    values = np.random.default_rng(seed).uniform(LOW, HIGH)
    varied = _with(study, values)
    model = ChainModel(varied, sig, GROUPS)
    out = np.array(model.run(values))
    r = run_study(varied, sig)
    m = r.realisation.motion
    legs = np.vstack([m.position.T, m.velocity.T, m.acceleration.T])
    assert np.abs(out[:9] - legs).max() < 1e-9
    assert np.abs(out[9:15] - r.felt_cues.T).max() < 1e-9
    # The model's objectives are the simulation's metrics.
    for metric in ("vehicle.rms_error", "perception.rms_error", "fidelity.rms_error"):
        weights = {"fx": 1.0, "fy": 2.0, "fz": 0.5, "wx": 3.0, "wy": 3.0}
        f = ca.Function("f", [model.pm], [model.rms_objective(metric, weights)])
        expected = sum(w * metric_values(r, metric)[a] for a, w in weights.items())
        assert float(f(values)) == pytest.approx(expected, rel=1e-8)
    # The smooth limit aggregates bound the true peaks from above, within ln(N) / beta.
    agg = np.array(ca.Function("g", [model.pm], [model.limit_aggregates()])(values)).ravel()
    peaks = []
    for a in r.limits.axes:
        lim = a.axis.limits
        peaks += [a.peak_excursion / lim.half_range, a.peaks["velocity"] / lim.max_velocity,
                  a.peaks["acceleration"] / lim.max_acceleration]
    assert (np.all(agg >= np.array(peaks) - 1e-9)
            and np.all(agg <= np.array(peaks) + np.log(sig.n_samples) / 1000 + 1e-6))


def test_refinement_never_worsens_the_objective_and_keeps_every_limit(tmp_path):
    spec = load_spec(_tune_study(tmp_path, name="refined", trials=5))
    run = run_tuning(spec, tmp_path / "out")
    before = run.best.values[0]
    ref = refine(spec, run.study, max_iter=30)
    after = best_feasible(run.study)
    assert ref.start_objective == before and ref.model_objective_before == pytest.approx(before, rel=1e-9)
    assert after.values[0] <= before and is_feasible(after)
    if ref.accepted:
        assert after.number == ref.refined_trial and ref.refined_objective < before
    assert ref.ipopt_status == "Solve_Succeeded"


def test_cli_refine_reports_before_and_after(tmp_path):
    study = _tune_study(tmp_path, name="cli_refine", trials=4)
    proc = _cli("tune", study, "--refine", "--out", tmp_path / "out")
    assert proc.returncode == 0, proc.stderr
    assert "refinement" in proc.stderr and "->" in proc.stderr
    assert "IPOPT iteration 0: objective" in proc.stderr and "worst constraint" in proc.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    ref = summary["refinement"]
    assert ref["refined_feasible"] is not None and summary["best"]["objectives"][0] <= ref["start_objective"]
    assert "Gradient refinement" in (tmp_path / "out" / "report.md").read_text()


def test_a_ctrl_c_that_casadi_swallows_stops_the_refinement_before_it_adds_a_trial(tmp_path, monkeypatch):
    """The refinement builds its CasADi model and runs IPOPT, where a signal's exception can be
    swallowed: it must still stop (Interrupted, which `workbench tune` reports with the finished
    trials kept), before the refined set is run as a trial."""
    import signal

    import workbench.tuning.refine as refinement
    from workbench.stopping import Interrupted

    spec = load_spec(_tune_study(tmp_path, name="stopped", trials=3))
    run = run_tuning(spec, tmp_path / "out")
    trials = len(run.study.trials)

    class Swallowing(ChainModel):
        def __init__(self, *args, **kwargs):
            try:
                signal.raise_signal(signal.SIGINT)
            except BaseException:
                pass
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(refinement, "ChainModel", Swallowing)
    with pytest.raises(Interrupted):
        refine(spec, run.study, max_iter=30)
    assert len(run.study.trials) == trials
