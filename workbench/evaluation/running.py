"""The fidelity figures of a run given block by block: what ``fidelity.cue_fidelity`` and
``perception.perception_metrics`` compute over whole arrays, from sums that blocks add to.

Each series is kept less the mean of its first block (``Stream``), so that the sums of a long
run do not grow with a constant offset (a specific force near g) nor lose digits to it: means,
correlations and norms follow from the sums (a sum of squares less n times the squared mean of
what is left). A delay's cross-correlation is the sum of each block's own (``cross_correlation``
of the block alone) and of the pairs across each boundary between blocks (at most ``bound``
samples either side of it), centred at the end with the sums of the run's first and last
``bound`` samples. tests/test_blocks.py holds the figures equal to the whole arrays'.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.evaluation.fidelity import (
    AXES,
    CHANGE_FLOOR,
    AxisFidelity,
    cross_correlation,
    peak_lag_s,
    spans,
    transform,
)
from workbench.evaluation.perception import PerceptionMetrics, false_cues

__all__ = ["Comparison", "FidelityFigures", "PerceptionFigures", "Stream"]


@dataclass(frozen=True)
class FidelityFigures:
    """``fidelity.AxisFidelity``'s figures, computed (the same names and meanings)."""

    axis: str
    rms_error: float
    correlation: float | None
    delay_s: float | None
    change_ratio: float | None = None

    as_dict = AxisFidelity.as_dict


@dataclass(frozen=True)
class PerceptionFigures(FidelityFigures):
    """``perception.PerceptionMetrics``' figures, computed."""

    error_above_threshold_share: float = 0.0
    false_cue_share: float = 0.0

    as_dict = PerceptionMetrics.as_dict


class Stream:
    """One (n, 6) series of a run, block by block (``feed``, in time order; the last block may
    be shorter than ``bound``, the others not): the current block as given (``values``) and less
    the first block's mean (``block``, less ``shift``), its sums, extremes and the transforms
    ``cross_correlation`` takes of it, and the samples next to the boundaries the delays need.
    ``bound``: the delays' lag bound [samples]."""

    def __init__(self, bound: int):
        self.bound, self.n = bound, 0
        self.shift = self.values = self.block = self.head = self.tail = self.before = None
        self.total, self.squares, self.changes = np.zeros(6), np.zeros(6), np.zeros(6)
        self.highest, self.lowest = np.full(6, -np.inf), np.full(6, np.inf)
        self._last = None
        self._transforms: dict[int, tuple] = {}

    def feed(self, x: np.ndarray) -> None:
        """The run's next samples (m, 6)."""
        x = np.asarray(x, dtype=float)
        if self.shift is None:
            self.shift = x.mean(axis=0)
        self.values, block = x, x - self.shift
        self.before = self.tail   # the run's last samples before this block, where there are any
        ending = block if self.tail is None or len(block) >= self.bound else np.vstack([self.tail, block])
        self.block, self.tail = block, ending[len(ending) - self.bound:]
        if self.head is None:
            self.head = block[:self.bound].copy()
        self.n += len(block)
        self.total = self.total + block.sum(axis=0)
        self.squares = self.squares + np.einsum("ij,ij->j", block, block)
        self.highest = np.maximum(self.highest, x.max(axis=0))
        self.lowest = np.minimum(self.lowest, x.min(axis=0))
        steps = np.diff(block, axis=0, prepend=block[:1] if self._last is None else self._last[None])
        self.changes = self.changes + np.einsum("ij,ij->j", steps, steps)
        self._last = block[-1].copy()
        self._transforms = {}

    def second(self, j: int):
        """Column j's transform as ``cross_correlation``'s second signal (kept for the block)."""
        if j not in self._transforms:
            self._transforms[j] = transform(self.block[:, j], self.bound, True)
        return self._transforms[j]

    def varies(self, j: int, share: float = 1e-12) -> bool:
        """``fidelity.varies`` of column j over the run so far."""
        return spans(float(self.highest[j]), float(self.lowest[j]), share)

    def mean(self) -> np.ndarray:
        """(6,) the mean less ``shift``."""
        return self.total / self.n

    def ends(self) -> tuple[np.ndarray, np.ndarray]:
        """(bound + 1, 6) sums of the run's first m and of its last m samples (less ``shift``),
        m = 0 .. bound: what the centring takes out at each lag."""
        zero = np.zeros((1, 6))
        first = np.vstack([zero, np.cumsum(self.head, axis=0)])
        last = np.vstack([zero, np.cumsum(self.tail[::-1], axis=0)])
        return first, last


class Comparison:
    """A reproduced ``Stream`` against a desired one, block by block (``update`` once both are
    fed a block), as ``cue_fidelity`` (``change``: with the change ratio) or, with
    ``thresholds`` (6,), as ``perception_metrics`` compares them (the streams then carry the
    specific forces less their first sample, as that compares them)."""

    def __init__(self, desired: Stream, reproduced: Stream, period_s: float, change: bool = False,
                 thresholds: np.ndarray | None = None):
        self.d, self.r, self.period_s = desired, reproduced, period_s
        self.change, self.thresholds = change, thresholds
        self.products, self.errors = np.zeros(6), np.zeros(6)
        self.above, self.false = np.zeros(6), np.zeros(6)
        self.correlations = np.zeros((6, 2 * desired.bound + 1))

    def update(self) -> None:
        d, r, bound = self.d.block, self.r.block, self.d.bound
        self.products = self.products + np.einsum("ij,ij->j", d, r)
        v, s = self.d.values, self.r.values
        error = s - v
        self.errors = self.errors + np.einsum("ij,ij->j", error, error)
        if self.thresholds is not None:
            self.above = self.above + np.count_nonzero(np.abs(error) > self.thresholds, axis=0)
            self.false = self.false + np.count_nonzero(false_cues(v, s, self.thresholds), axis=0)
        if bound == 0:
            return
        for j in range(6):
            c = cross_correlation(d[:, j], r[:, j], bound, second_transform=self.r.second(j))
            if self.d.before is not None:   # the pairs across the boundary with the block before
                dw = np.concatenate([self.d.before[:, j], d[:bound, j]])
                rw = np.concatenate([self.r.before[:, j], r[:bound, j]])
                c += (cross_correlation(dw, rw, bound)
                      - cross_correlation(self.d.before[:, j], self.r.before[:, j], bound)
                      - cross_correlation(d[:bound, j], r[:bound, j], bound))
            self.correlations[j] += c

    def figures(self) -> tuple[FidelityFigures, ...]:
        """The figures per axis (``AXES`` order) of the run so far."""
        d, r, n = self.d, self.r, self.d.n
        md, mr = d.mean(), r.mean()
        cross = self.products - n * md * mr
        var_d, var_r = d.squares - n * md * md, r.squares - n * mr * mr
        out = []
        for j, axis in enumerate(AXES):
            correlation = None
            if d.varies(j) and r.varies(j):
                correlation = float(np.clip(cross[j] / np.sqrt(var_d[j] * var_r[j]), -1.0, 1.0))
            rms = float(np.sqrt(self.errors[j] / n))
            delay = (None if correlation is None or d.bound == 0
                     else self._delay_s(j, md[j], mr[j], var_d[j], var_r[j]))
            if self.thresholds is not None:
                out.append(PerceptionFigures(axis, rms, correlation, delay, None, float(self.above[j] / n),
                                             float(self.false[j] / n)))
                continue
            change = None
            if self.change and n >= 2 and d.varies(j, CHANGE_FLOOR):
                change = float(np.sqrt(r.changes[j] / d.changes[j]))
            out.append(FidelityFigures(axis, rms, correlation, delay, change))
        return tuple(out)

    def _delay_s(self, j: int, md: float, mr: float, var_d: float, var_r: float) -> float | None:
        """``fidelity.peak_lag_s`` of column j from the summed cross-correlation, centred: at
        lag l, sum (d - md)(r - mr) over the pairs that lie in the run."""
        bound, n = self.d.bound, self.d.n
        lags = np.arange(-bound, bound + 1)
        (d_first, d_last), (r_first, r_last) = self.d.ends(), self.r.ends()
        m = np.abs(lags)
        ahead = lags >= 0   # d's last l and r's first l samples have no pair at lag l >= 0
        d_sum = self.d.total[j] - np.where(ahead, d_last[m, j], d_first[m, j])
        r_sum = self.r.total[j] - np.where(ahead, r_first[m, j], r_last[m, j])
        window = self.correlations[j] - mr * d_sum - md * r_sum + (n - m) * md * mr
        norms = (float(np.sqrt(max(var_d, 0.0))), float(np.sqrt(max(var_r, 0.0))))
        return peak_lag_s(window, norms, bound, self.period_s)
