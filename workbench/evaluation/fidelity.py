"""How well the cues are reproduced: per-axis RMS error, correlation and delay."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
from scipy import fft as sp_fft

__all__ = ["AXES", "ROTATION_DOF", "UNITS", "AxisFidelity", "ReproducedTransforms", "cross_correlation",
           "cue_fidelity", "estimate_delay_s", "lag_bound", "peak_lag_s", "pearson", "spans", "transform",
           "varies"]

AXES = ("fx", "fy", "fz", "wx", "wy", "wz")
"""Cue axes: specific force x, y, z [m/s^2] and angular velocity x, y, z [rad/s], rider frame."""
ROTATION_DOF = {"wx": "roll", "wy": "pitch", "wz": "yaw"}
"""The platform degree of freedom that reproduces each angular-velocity cue (specific force
reaches the rider through translation and tilt both, so it has no single one)."""
UNITS = {"fx": "m/s^2", "fy": "m/s^2", "fz": "m/s^2", "wx": "rad/s", "wy": "rad/s", "wz": "rad/s"}
MAX_DELAY_S = 1.0
"""Delays are searched within +-1 s (cueing lags are tens to hundreds of milliseconds)."""
CHANGE_FLOOR = 1e-6
"""A desired cue whose peak-to-peak is below this share of max(1, its size) counts as constant for
``AxisFidelity.change_ratio`` (its changes are round-off: 3e-8 m/s^2 of forward cue on a lateral
step; a ratio to them means nothing)."""
MIN_DELAY_CORRELATION = 0.2
"""Below this normalised cross-correlation peak a delay means nothing (a choice): undetermined."""


class ReproducedTransforms:
    """The transforms of the columns of one (N, 6) array of reproduced cues (``AXES`` order) that
    their delays take (``transform``, as the second signal), each computed when first needed and
    kept while the object lives, for signals up to ``SHARED_SAMPLES`` long: the felt cues are
    compared with the desired cues and with the vehicle's."""

    def __init__(self, cues: np.ndarray, period_s: float):
        self.cues, self._bound, self._kept = cues, lag_bound(len(cues), period_s), {}

    def __call__(self, j: int):
        """Column j's ``transform(cues[:, j], bound, True, centred=True)``."""
        if j not in self._kept:
            kept = transform(self.cues[:, j], self._bound, True, centred=True)
            if len(self.cues) > SHARED_SAMPLES:
                return kept
            self._kept[j] = kept
        return self._kept[j]


SHARED_SAMPLES = 1 << 20
"""``ReproducedTransforms`` keeps the transforms of signals up to this long (17 minutes at 1 kHz;
about 1.1 times the cue's own size each)."""


@dataclass(frozen=True)
class AxisFidelity:
    """RMS of (reproduced - desired) in the axis' SI unit; Pearson correlation; delay [s] of the
    reproduced cue behind the desired one by cross-correlation (positive: reproduced lags).
    Correlation is None when either signal is constant; delay is None (undetermined) then too,
    and when the cross-correlation peaks at the search bound or is too weak to mean anything
    (``estimate_delay_s``). ``change_ratio``: chatter, the RMS of the reproduced cue's change from
    sample to sample over the desired's (1: as smooth; None when the desired is constant to
    ``CHANGE_FLOOR``)."""

    axis: str
    rms_error: float
    correlation: float | None
    signals: tuple = field(repr=False, compare=False)
    """(desired (N,), reproduced (N,), period [s]): what the delay is estimated from."""
    reproduced_transforms: ReproducedTransforms | None = field(default=None, repr=False, compare=False,
                                                               kw_only=True)
    """The reproduced cues' transforms, shared with other comparisons against them."""

    @functools.cached_property
    def delay_s(self) -> float | None:
        """Computed when first read (a tuning trial that does not use it does not pay for it);
        None where the correlation is (a constant signal)."""
        if self.correlation is None:
            return None
        shared = self.reproduced_transforms
        known = None if shared is None else shared(AXES.index(self.axis))
        return _peak_lag_s(*self.signals, MAX_DELAY_S, known)

    @functools.cached_property
    def change_ratio(self) -> float | None:
        """Computed when first read, as ``delay_s``."""
        desired, reproduced, _ = self.signals
        if desired.size < 2 or not varies(desired, CHANGE_FLOOR):
            return None
        dd, dr = np.diff(desired), np.diff(reproduced)
        return float(np.sqrt(np.dot(dr, dr) / np.dot(dd, dd)))

    def as_dict(self) -> dict:   # of any object with these figures (evaluation.running's too)
        return {
            "unit": UNITS[self.axis],
            "rms_error": self.rms_error,
            "correlation": self.correlation,
            "delay_s": self.delay_s,
        }


def varies(x: np.ndarray, share: float = 1e-12) -> bool:
    """Not constant: peak-to-peak above ``share`` of max(1, max |x|) (two passes over x)."""
    return spans(float(np.max(x)), float(np.min(x)), share)


def spans(hi: float, lo: float, share: float = 1e-12) -> bool:
    """``varies`` of a signal whose maximum is hi and minimum lo."""
    return hi - lo > share * max(1.0, hi, -lo)


def pearson(x: np.ndarray, y: np.ndarray) -> float | None:
    """Pearson correlation of two (N,) signals, from their deviations from their means (as
    ``np.corrcoef``, without stacking them into one (2, N) copy); None when either is constant
    (``varies``)."""
    if not (varies(x) and varies(y)):
        return None
    dx, dy = x - x.mean(), y - y.mean()
    return float(np.clip(np.dot(dx, dy) / np.sqrt(np.dot(dx, dx) * np.dot(dy, dy)), -1.0, 1.0))


def estimate_delay_s(desired: np.ndarray, reproduced: np.ndarray, period_s: float,
                     max_delay_s: float = MAX_DELAY_S) -> float | None:
    """Lag of ``reproduced`` behind ``desired`` [s] maximising their cross-correlation, searched
    within +-``max_delay_s``; None (undetermined) when either signal is constant, when the peak
    lies on the search bound (the true one may be beyond it) or when the normalised peak is below
    ``MIN_DELAY_CORRELATION``."""
    if not (varies(desired) and varies(reproduced)):
        return None
    return _peak_lag_s(desired, reproduced, period_s, max_delay_s)


def _peak_lag_s(desired: np.ndarray, reproduced: np.ndarray, period_s: float, max_delay_s: float,
                reproduced_transform: tuple | None = None) -> float | None:
    """``estimate_delay_s`` of two signals known not to be constant (``reproduced_transform``:
    ``transform(reproduced, ...)`` where already known)."""
    n = reproduced.size
    bound = lag_bound(n, period_s, max_delay_s)
    window, norms = cross_correlation(desired, reproduced, bound, centred=True,
                                      second_transform=reproduced_transform)
    return peak_lag_s(window, norms, bound, period_s)


def peak_lag_s(window: np.ndarray, norms: tuple[float, float], bound: int, period_s: float) -> float | None:
    """The delay [s] at the peak of a centred cross-correlation ``window`` (2 bound + 1,) of two
    signals of centred norms ``norms``; None where the peak lies on the bound or below
    ``MIN_DELAY_CORRELATION`` of the norms' product."""
    best = int(np.argmax(window))
    lag = best - bound
    if window[best] < MIN_DELAY_CORRELATION * norms[0] * norms[1] or abs(lag) == bound:
        return None
    return round(float(lag * period_s), 9)


def lag_bound(n: int, period_s: float, max_delay_s: float = MAX_DELAY_S) -> int:
    """The largest lag [samples] within +-``max_delay_s`` of a signal of n samples."""
    bound = min(n - 1, int(np.floor(max_delay_s / period_s)))
    while bound + 1 <= n - 1 and (bound + 1) * period_s <= max_delay_s:
        bound += 1
    while bound > 0 and bound * period_s > max_delay_s:
        bound -= 1
    return bound


BLOCK_LAGS = 16
"""``cross_correlation`` sums blocks of BLOCK_LAGS x the lag bound samples of the first signal
(at least 8192): transforms that fit in cache, 1/8 longer than the block with its margins."""


def _plan(n: int, bound: int) -> tuple[bool, int, int, int]:
    """(whole, block, transform size, blocks) of ``cross_correlation`` for n samples."""
    block = max(BLOCK_LAGS * bound, 8192)
    whole = n <= max(2 * block, 1 << 15)
    size = sp_fft.next_fast_len(n + bound if whole else block + 2 * bound, real=True)
    return whole, block, size, 1 if whole else -(-n // block)


def transform(x: np.ndarray, bound: int, second: bool, centred: bool = False):
    """The transforms ``cross_correlation`` takes of one (N,) signal, ``second``: as its second
    signal r (the parts of it each block of the first meets), else as its first d (its blocks):
    (spectra (blocks, size // 2 + 1), |x - mean| or None unless ``centred``)."""
    n = x.size
    whole, block, size, nb = _plan(n, bound)
    at = bound if second and not whole else 0           # x's first sample in its buffer
    buffer = np.zeros(size if whole else nb * block + (2 * bound if second else 0))
    np.subtract(x, x.mean() if centred else 0.0, out=buffer[at:at + n])
    norm = float(np.linalg.norm(buffer[at:at + n])) if centred else None
    if whole:
        parts = buffer[None, :]
    elif second:   # block b of d meets r[b block - bound, (b + 1) block + bound)
        parts = np.lib.stride_tricks.sliding_window_view(buffer, block + 2 * bound)[::block]
    else:
        parts = buffer.reshape(nb, block)
    if nb <= 64:   # the transforms as they come: a copy took a third of a 1 kHz minute's delay
        return sp_fft.rfft(parts, size, axis=1), norm
    spectra = np.empty((nb, size // 2 + 1), dtype=complex)
    for first in range(0, nb, 64):   # 64 blocks' transforms at a time
        spectra[first:first + 64] = sp_fft.rfft(parts[first:first + 64], size, axis=1)
    return spectra, norm


def cross_correlation(d: np.ndarray, r: np.ndarray, bound: int, centred: bool = False,
                      second_transform=None):
    """c[k] = sum_t d[t] r[t + k - bound] for k = 0 .. 2 bound, (2 bound + 1,), both (N,) signals
    zero outside their samples. By FFT: of the whole signals (circular, no wrap-around once the
    length is N + bound) when N is at most two blocks or 32768 samples, else block by block of d
    against the part of r it meets, the blocks' cross spectra summed before one inverse
    transform (transforms that fit in cache: 5x faster than one transform at 3.6 M samples, 1.2x
    at 60 k). ``centred``: of d and r less their means, returned with the two centred signals'
    norms, (c, (|d|, |r|)). ``second_transform``: ``transform(r, bound, True, centred)`` where
    already known (one reproduced cue against several desired ones)."""
    whole, _, size, _ = _plan(d.size, bound)
    spectra_d, norm_d = transform(d, bound, False, centred)
    spectra_r, norm_r = transform(r, bound, True, centred) if second_transform is None else second_transform
    np.conjugate(spectra_d, out=spectra_d)
    spectra_d *= spectra_r
    xc = sp_fft.irfft(spectra_d.sum(axis=0), size)
    c = xc[np.arange(-bound, bound + 1) % size] if whole else xc[:2 * bound + 1]
    return (c, (norm_d, norm_r)) if centred else c


def cue_fidelity(desired: np.ndarray, reproduced: np.ndarray, period_s: float,
                 transforms: ReproducedTransforms | None = None) -> tuple[AxisFidelity, ...]:
    """Compare (N, 6) desired and reproduced cues (columns in ``AXES`` order); ``transforms``: the
    reproduced cues', where shared with other comparisons."""
    if transforms is not None and transforms.cues is not reproduced:
        raise ValueError("cue_fidelity: the transforms are not those of the reproduced cues")
    out = []
    for j, axis in enumerate(AXES):
        d, r = desired[:, j], reproduced[:, j]
        rms = float(np.sqrt(np.mean((r - d) ** 2)))
        out.append(AxisFidelity(axis, rms, pearson(d, r), (d, r, period_s), reproduced_transforms=transforms))
    return tuple(out)
