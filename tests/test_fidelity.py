"""Cue fidelity: RMS, correlation and a delay that is only reported when it means something."""

import numpy as np
import pytest

from workbench.evaluation import fidelity
from workbench.evaluation.fidelity import (
    MAX_DELAY_S,
    ReproducedTransforms,
    cross_correlation,
    cue_fidelity,
    estimate_delay_s,
    pearson,
)

DT = 0.01
T = np.arange(0.0, 30.0, DT)


def _chirp(t):
    return np.sin(0.5 * t + 0.05 * t**2)


def test_a_clean_lag_is_measured_to_the_sample():
    assert estimate_delay_s(_chirp(T), _chirp(T - 0.25), DT) == pytest.approx(0.25, abs=DT)
    assert estimate_delay_s(_chirp(T), _chirp(T + 0.1), DT) == pytest.approx(-0.1, abs=DT)


def test_a_peak_on_the_search_bound_is_undetermined():
    """A lag longer than the +-1 s search window peaks on its edge: the true lag is unknown."""
    assert estimate_delay_s(_chirp(T), _chirp(T - 2.5 * MAX_DELAY_S), DT) is None


def test_unrelated_or_constant_signals_have_no_delay():
    noise = np.random.default_rng(4).normal(size=T.size)
    assert estimate_delay_s(_chirp(T), noise, DT) is None
    assert estimate_delay_s(_chirp(T), np.zeros_like(T), DT) is None
    cues = np.column_stack([_chirp(T)] * 6)
    still = cue_fidelity(cues, np.zeros_like(cues), DT)
    assert all(f.delay_s is None and f.correlation is None for f in still)
    assert still[0].rms_error == pytest.approx(np.sqrt(np.mean(_chirp(T) ** 2)))


@pytest.mark.parametrize("n,bound", [(500, 20), (16384, 100), (50001, 1000), (123457, 250),
                                     (600001, 20)])   # more than 64 blocks: transformed 64 at a time
def test_cross_correlation_is_the_direct_sum_on_whole_and_blocked_signals(n, bound):
    """Short signals take one transform, long ones (over 2 blocks and 32768 samples) the blocked
    sum; both equal sum_t d[t] r[t + lag] for |lag| <= bound (summed directly) to round-off."""
    rng = np.random.default_rng(n)
    d, r = rng.standard_normal(n), rng.standard_normal(n)
    direct = np.array([d[max(0, -k):n - max(0, k)] @ r[max(0, k):n + min(0, k)]
                       for k in range(-bound, bound + 1)])
    got = cross_correlation(d, r, bound)
    np.testing.assert_allclose(got, direct, rtol=0, atol=1e-11 * np.abs(direct).max())
    # centred: the same sums of the signals less their means, and the centred signals' norms
    offset = 3.0 + np.linspace(0.0, 1.0, n)            # a mean far from zero, and a drift
    centred, norms = cross_correlation(d + 5.0, r + offset, bound, centred=True)
    dc, rc = d + 5.0 - (d + 5.0).mean(), r + offset - (r + offset).mean()
    np.testing.assert_allclose(centred, cross_correlation(dc, rc, bound), rtol=0,
                               atol=1e-11 * np.abs(direct).max())
    np.testing.assert_allclose(norms, (np.linalg.norm(dc), np.linalg.norm(rc)), rtol=1e-13)


def test_pearson_is_numpys_correlation():
    rng = np.random.default_rng(7)
    d = 9.81 + 0.01 * rng.standard_normal(5000)           # a small cue on a large mean (f_z)
    for r in (d + 0.02 * rng.standard_normal(5000), -d, 2 * d + 1):
        assert pearson(d, r) == pytest.approx(np.corrcoef(d, r)[0, 1], abs=1e-13)
    assert -1.0 <= pearson(d, -d) <= -1.0 + 1e-15 and 1.0 - 1e-15 <= pearson(d, 2 * d + 1) <= 1.0
    assert pearson(d, np.full_like(d, 9.81)) is None   # a constant signal has no correlation


def test_the_change_ratio_is_the_felt_cues_chatter_against_the_desireds():
    desired = np.sin(T)
    chatter = desired + 0.01 * (-1.0) ** np.arange(T.size)   # +-0.01 every other sample
    fid = cue_fidelity(np.column_stack([desired] * 5 + [1e-9 * desired]),   # the last: round-off
                       np.column_stack([desired, chatter, 2 * desired, desired, desired, chatter]), DT)
    wanted = np.sqrt(np.mean(np.diff(desired) ** 2))
    assert fid[0].change_ratio == pytest.approx(1.0) and fid[2].change_ratio == pytest.approx(2.0)
    assert fid[1].change_ratio == pytest.approx(np.sqrt(np.mean(np.diff(chatter) ** 2)) / wanted)
    assert fid[1].change_ratio > 2.0        # 0.02 per sample against 0.01 of the sine's
    assert fid[5].change_ratio is None      # the desired cue changes by round-off only


@pytest.mark.parametrize("n", [3001, 70001])   # one transform; blocks
def test_shared_transforms_of_the_reproduced_cues_give_the_same_delays(n, monkeypatch):
    """The felt cues' transforms serve their comparison with the desired cues and with the
    vehicle's (``ReproducedTransforms``): the same delays as each comparison on its own, also
    where the signal is too long for them to be kept."""
    rng = np.random.default_rng(n)
    kernel = np.exp(-0.5 * (np.arange(-60, 61) / 20.0) ** 2)   # band-limited noise: one clear peak
    desired = np.column_stack([np.convolve(rng.standard_normal(n), kernel, "same") for _ in range(6)])
    vehicle = desired * 1.3 + 0.05 * rng.standard_normal(desired.shape)
    felt = np.roll(desired, 40, axis=0) + 0.01 * rng.standard_normal(desired.shape)
    for keep in (1 << 20, 1000):
        monkeypatch.setattr(fidelity, "SHARED_SAMPLES", keep)
        shared = ReproducedTransforms(felt, 0.001)
        for reference in (desired, vehicle):
            alone = [f.delay_s for f in cue_fidelity(reference, felt, 0.001)]
            assert [f.delay_s for f in cue_fidelity(reference, felt, 0.001, shared)] == alone
            assert all(d == pytest.approx(0.04, abs=0.0015) for d in alone)
        assert len(shared._kept) == (6 if n <= keep else 0)
