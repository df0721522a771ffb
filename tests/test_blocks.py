"""A run in blocks (workbench.blocks) gives the whole run's report, files and verdict."""

import dataclasses
import json
import math
import re
import tomllib

import numpy as np
import pytest
import tomli_w
from conftest import PAPER_STUDY, STUDIES

from workbench import blocks
from workbench.blocks import run_in_blocks
from workbench.chain import run_study
from workbench.errors import InputError
from workbench.evaluation.fidelity import cue_fidelity, lag_bound
from workbench.evaluation.limits import Axis, AxisLimits, RunningLimits, check_axes
from workbench.evaluation.perception import PerceptionModel, perception_metrics
from workbench.evaluation.running import Comparison, Stream
from workbench.reports.plots import MAX_POINTS, ThinnedSeries
from workbench.reports.run_report import report_dict, run_and_write, write_run
from workbench.study import load_study, parse_study


def _same(whole, parts, path=""):
    """Reports equal: floats to 1e-9 relative, everything else exactly; the code path aside."""
    if isinstance(whole, dict):
        assert set(whole) == set(parts), path
        for key in whole:
            _same(whole[key], parts[key], f"{path}.{key}")
    elif isinstance(whole, list):
        assert len(whole) == len(parts), path
        for i, (a, b) in enumerate(zip(whole, parts, strict=True)):
            _same(a, b, f"{path}[{i}]")
    elif isinstance(whole, float) and isinstance(parts, float):
        assert parts == pytest.approx(whole, rel=1e-9, abs=1e-12), path
    else:
        assert whole == parts, path


def _reports(study, size):
    whole = report_dict(run_study(study), plots=False)
    summary = run_in_blocks(study, block_samples=size)
    parts = report_dict(summary, plots=False)
    ran = parts["code_path"].pop("run")
    return whole, parts, ran


def _variant(tmp_path, change, rate_hz=None):
    doc = tomllib.loads(PAPER_STUDY.read_text())
    change(doc)
    if rate_hz is not None:
        doc["input"]["sample_rate_hz"] = rate_hz
    path = tmp_path / "study.toml"
    path.write_text(tomli_w.dumps(doc))
    return load_study(path)


@pytest.mark.parametrize("size", [700, 1000, 2999])
def test_the_report_of_a_run_in_blocks_is_the_whole_run_s(size):
    """The default study in blocks (at 100 Hz its delays reach 100 samples; 1000 leaves a last
    block of 61 samples, shorter than that): every figure of report.json as the whole run's."""
    whole, parts, ran = _reports(load_study(PAPER_STUDY), size)
    assert ran == f"in {-(-6061 // size)} blocks of {size} samples (blocks.py)"
    _same(whole, parts)
    assert whole["fidelity"]["fx"]["delay_s"] is not None   # delays compared, not only None


def test_a_failing_run_in_blocks_fails_as_the_whole_run():
    """Tighter limits, small-angle tilt: the time beyond each limit, the first violation and the
    peaks are the whole run's."""
    doc = tomllib.loads(PAPER_STUDY.read_text())
    doc["limits"].update(velocity_mps=0.12, acceleration_mps2=1.2)
    doc["cueing"]["tilt"]["mode"] = "small_angle"
    whole, parts, _ = _reports(parse_study(doc, PAPER_STUDY), 512)
    beyond = whole["axes"][0]["violation_s"]
    assert not whole["pass"] and beyond["velocity"] > 0 and beyond["acceleration"] > 0
    _same(whole, parts)


def test_a_run_at_1_khz_in_blocks_whose_delays_are_summed_by_parts():
    """At 1 kHz the delay bound is 1000 samples: a first block of 40,000 samples takes
    ``cross_correlation``'s blocked transforms, the second its whole one."""
    study = load_study(PAPER_STUDY)
    study = dataclasses.replace(study, input=dataclasses.replace(study.input, sample_rate_hz=1000.0))
    whole, parts, ran = _reports(study, 40_000)
    assert ran.startswith("in 2 blocks")
    _same(whole, parts)


def test_the_hexapod_on_ideal_legs_goes_in_blocks_its_worst_conditioning_merged():
    """The hexapod's figure over the run (the legs' worst Jacobian conditioning and when) from its
    blocks', and every other figure, as the whole run's."""
    doc = tomllib.loads((STUDIES / "hexapod_hobby.toml").read_text())
    doc["tracking"]["tracker"] = "ideal"
    whole, parts, ran = _reports(parse_study(doc, STUDIES / "hexapod_hobby.toml"), 1500)
    assert ran.startswith("in ") and whole["diagnostics"]["leg_jacobian_condition"]["max"] > 1
    _same(whole, parts)


def test_chains_that_do_not_go_in_blocks_run_whole():
    """Tracked legs carry their state; a run of one block is the whole run."""
    for name in ("pneumatic_3dof_tracked", "hexapod_hobby"):
        assert run_in_blocks(load_study(STUDIES / f"{name}.toml"), block_samples=1000) is None
    assert run_in_blocks(load_study(PAPER_STUDY), block_samples=6061) is None
    assert run_in_blocks(load_study(PAPER_STUDY)) is None   # 6061 samples: one block


def test_a_refusal_in_a_later_block_names_the_run_s_sample(tmp_path):
    """Tilt coordination beyond 1 g is refused at the sample of the run, not of the block."""
    def change(doc):
        doc["cueing"]["specific_force"]["scale"] = {"x": 2, "y": 2, "z": 0.5}
        del doc["cueing"]["tilt"]["max_angle_rad"]

    study = _variant(tmp_path, change)
    with pytest.raises(InputError) as whole:
        run_study(study)
    with pytest.raises(InputError) as parts:
        run_in_blocks(study, block_samples=700)
    assert str(parts.value) == str(whole.value)
    assert int(re.search(r"at sample (\d+) ", str(whole.value)).group(1)) > 700


def test_the_files_of_a_run_in_blocks_are_the_whole_run_s(tmp_path, monkeypatch):
    """`workbench run`'s files of a run in blocks: timeseries.csv byte for byte, report.json to
    round-off, the same plots."""
    study = load_study(PAPER_STUDY)
    write_run(run_study(study), tmp_path / "whole")
    monkeypatch.setattr(blocks, "BLOCK_SAMPLES", 2000)
    summary = run_and_write(study, tmp_path / "parts")
    assert summary.code_path["run"] == "in 4 blocks of 2000 samples (blocks.py)"
    whole, parts = (tmp_path / "whole", tmp_path / "parts")
    assert (parts / "timeseries.csv").read_bytes() == (whole / "timeseries.csv").read_bytes()
    report = json.loads((parts / "report.json").read_text())
    report["code_path"].pop("run")
    _same(json.loads((whole / "report.json").read_text()), report)
    assert sorted(p.name for p in parts.glob("*.png")) == sorted(p.name for p in whole.glob("*.png"))
    assert "run: in 4 blocks" in (parts / "report.md").read_text()


def _axes():
    return (Axis("A", "a", "m", 0.0, AxisLimits(-1.0, 1.0, 1.0, 2.0, 30.0)),
            Axis("B", "b", "m", 0.0, AxisLimits(-1.0, 1.0, 1.0, 2.0)))


@pytest.mark.parametrize("cuts", [[50], [1, 2, 3], [49, 50, 51, 150], [199]])
def test_limits_checked_block_by_block_are_the_whole_run_s(cuts):
    """Violations of every kind, a jump of acceleration at a cut (jerk there from two blocks) and a
    NaN: ``RunningLimits`` over blocks equals ``check_axes`` over the whole run."""
    rng = np.random.default_rng(3)
    n, dt = 200, 0.01
    t = np.arange(n) * dt
    p, v, a = (rng.normal(0, s, (n, 2)) for s in (0.5, 0.5, 1.0))
    a[cuts[0]:, 0] += 0.5   # a jerk of 50 /s^3 across the first cut
    p[120, 1] = np.nan
    whole = check_axes(t, _axes(), p, v, a)
    running = RunningLimits(_axes(), dt)
    for i0, i1 in zip([0, *cuts], [*cuts, n], strict=True):
        running.add(t[i0:i1], p[i0:i1], v[i0:i1], a[i0:i1])
    parts = running.result()
    assert [c.as_dict() for c in parts.axes] == [c.as_dict() for c in whole.axes]
    assert whole.axes[0].first_violation_s["jerk"] is not None and whole.axes[1].lowest == -math.inf


def _comparison(desired, reproduced, period, cuts, **options):
    d, r = Stream(lag_bound(len(desired), period)), Stream(lag_bound(len(desired), period))
    comparison = Comparison(d, r, period, **options)
    for i0, i1 in zip([0, *cuts], [*cuts, len(desired)], strict=True):
        d.feed(desired[i0:i1])
        r.feed(reproduced[i0:i1])
        comparison.update()
    return comparison.figures()


def _cues(n, rng):
    """(n, 6) desired cues (smoothed noise about the rest cue, one axis constant) and the same
    delayed by 0.13 s, scaled and noisy, at 100 Hz."""
    kernel = np.hanning(41)
    desired = np.column_stack([np.convolve(rng.normal(size=n + 40), kernel, "valid") for _ in range(6)])
    desired[:, 2] += 9.81
    desired[:, 5] = 0.3
    reproduced = 0.6 * np.roll(desired, 13, axis=0) + rng.normal(0, 0.05, desired.shape)
    reproduced[:, 5] = 0.0
    return desired, reproduced


@pytest.mark.parametrize("cuts", [[500], [230, 900, 1950], [1000, 2000, 2999]])
def test_fidelity_summed_over_blocks_is_the_whole_run_s(cuts):
    """RMS, correlation, change ratio and the delay (0.13 s, found by parts across the cuts),
    and None for a constant cue, as ``cue_fidelity`` gives them."""
    desired, reproduced = _cues(3000, np.random.default_rng(5))
    whole = cue_fidelity(desired, reproduced, 0.01)
    parts = _comparison(desired, reproduced, 0.01, cuts, change=True)
    for w, p in zip(whole, parts, strict=True):
        assert (p.axis, p.delay_s) == (w.axis, w.delay_s)
        assert p.rms_error == pytest.approx(w.rms_error, rel=1e-12)
        for name in ("correlation", "change_ratio"):
            expected = getattr(w, name)
            assert getattr(p, name) == (None if expected is None else pytest.approx(expected, rel=1e-9))
    assert whole[0].delay_s == 0.13 and whole[5].correlation is None


def test_perception_figures_summed_over_blocks_are_the_whole_run_s():
    """Shares of time above threshold and of false cues too, on specific force less the rest cue."""
    vehicle, simulator = _cues(3000, np.random.default_rng(8))
    model = PerceptionModel()
    whole = perception_metrics(model, vehicle, simulator, 0.01)
    rest = lambda x: x - np.concatenate([x[0, :3], np.zeros(3)])
    parts = _comparison(rest(vehicle), rest(simulator), 0.01, [1400, 2100], thresholds=model.thresholds)
    for w, p in zip(whole, parts, strict=True):
        assert (p.delay_s, p.error_above_threshold_share, p.false_cue_share) == (
            w.delay_s, w.error_above_threshold_share, w.false_cue_share)
        assert p.rms_error == pytest.approx(w.rms_error, rel=1e-12)
        assert p.correlation == (None if w.correlation is None else pytest.approx(w.correlation, rel=1e-9))
    assert 0 < whole[0].false_cue_share < 1


def test_plot_series_kept_by_blocks_keep_every_peak_in_bounded_points():
    """Each column's first and last sample and its extremes over the run, at most MAX_POINTS plus
    four points per block."""
    rng = np.random.default_rng(2)
    n = 100_003
    t = np.arange(n) * 1e-3
    y = np.cumsum(rng.normal(size=n))
    series = ThinnedSeries(n)
    cuts = list(range(0, n, 7000))
    for i0, i1 in zip(cuts, [*cuts[1:], n], strict=True):
        series.add(i0, {"t_s": t[i0:i1], "y": y[i0:i1]})
    tt, yy = series.line("y")
    assert tt[0] == t[0] and tt[-1] == t[-1] and np.all(np.diff(tt) > 0)
    assert yy.max() == y.max() and yy.min() == y.min() and len(tt) <= MAX_POINTS + 4 * len(cuts)
    np.testing.assert_array_equal(series.strided("y"), y[::n // MAX_POINTS])


def test_a_run_in_blocks_is_budgeted_for_its_input_alone(tmp_path, monkeypatch):
    """With 8 MB for a run, the default study's 6061 samples are refused as a whole run (2.8 kB a
    sample) and run in blocks (0.3 kB a sample)."""
    from workbench import budget

    monkeypatch.setattr(budget, "available_memory_bytes", lambda: 10_000_000)
    monkeypatch.setattr(blocks, "BLOCK_SAMPLES", 2000)
    study = load_study(PAPER_STUDY)
    with pytest.raises(InputError, match="of memory for a run"):
        study.load_signal()
    assert run_and_write(study, tmp_path / "out", plots=False).code_path["run"].startswith("in 4 blocks")


def test_a_ctrl_c_ends_a_run_in_blocks_between_blocks_and_writes_nothing(tmp_path, monkeypatch):
    """A SIGINT whose exception is swallowed inside a block (as inside a CasADi call): the run
    stops before the next block, `workbench run` ends with 130 and writes nothing."""
    import signal

    from workbench import cli

    monkeypatch.setattr(blocks, "BLOCK_SAMPLES", 2000)
    added, add = [], blocks._Evaluation.add

    def swallowing(self, i0, cue):
        added.append(i0)
        if i0 == 2000:
            try:
                signal.raise_signal(signal.SIGINT)
            except KeyboardInterrupt:
                pass
        return add(self, i0, cue)

    monkeypatch.setattr(blocks._Evaluation, "add", swallowing)
    out = tmp_path / "out"
    assert cli.main(["run", str(PAPER_STUDY), "--out", str(out), "--no-plots"]) == 130
    assert added == [0, 2000] and not out.exists()


def test_sums_over_blocks_keep_their_digits_after_an_outlying_first_sample():
    """A logger's zero row before a specific force of 9.81 +- 1e-3 m/s^2: sums less the first
    sample lost more than 1e-9 of the correlation here (the loss grows with the run); less the
    first block's mean they keep the whole run's figures."""
    rng = np.random.default_rng(11)
    n = 400_000
    noise = np.convolve(rng.normal(size=n + 40), np.hanning(41), "valid")
    desired = 9.81 + 1e-3 * noise[:, None] * np.ones(6)
    desired[0] = 0.0
    reproduced = 0.5 * desired + 1e-4 * rng.normal(size=desired.shape)
    whole = cue_fidelity(desired, reproduced, 0.01)
    parts = _comparison(desired, reproduced, 0.01, [100_000, 200_000, 300_000])
    for w, p in zip(whole, parts, strict=True):
        assert p.correlation == pytest.approx(w.correlation, rel=1e-9)
        assert p.rms_error == pytest.approx(w.rms_error, rel=1e-12)
