"""How well the cues are reproduced: per-axis RMS error, correlation and delay."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
from scipy import fft as sp_fft

__all__ = ["AXES", "ROTATION_DOF", "UNITS", "AxisFidelity", "cross_correlation", "cue_fidelity",
           "estimate_delay_s", "pearson", "varies"]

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

    @functools.cached_property
    def delay_s(self) -> float | None:
        """Computed when first read (a tuning trial that does not use it does not pay for it);
        None where the correlation is (a constant signal)."""
        return None if self.correlation is None else _peak_lag_s(*self.signals, MAX_DELAY_S)

    @functools.cached_property
    def change_ratio(self) -> float | None:
        """Computed when first read, as ``delay_s``."""
        desired, reproduced, _ = self.signals
        if desired.size < 2 or not varies(desired, CHANGE_FLOOR):
            return None
        dd, dr = np.diff(desired), np.diff(reproduced)
        return float(np.sqrt(np.dot(dr, dr) / np.dot(dd, dd)))

    def as_dict(self) -> dict:
        return {
            "unit": UNITS[self.axis],
            "rms_error": self.rms_error,
            "correlation": self.correlation,
            "delay_s": self.delay_s,
        }


def varies(x: np.ndarray, share: float = 1e-12) -> bool:
    """Not constant: peak-to-peak above ``share`` of max(1, max |x|) (two passes over x)."""
    hi, lo = float(np.max(x)), float(np.min(x))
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


def _peak_lag_s(desired: np.ndarray, reproduced: np.ndarray, period_s: float,
                max_delay_s: float) -> float | None:
    """``estimate_delay_s`` of two signals known not to be constant."""
    n = reproduced.size
    bound = min(n - 1, int(np.floor(max_delay_s / period_s)))
    while bound + 1 <= n - 1 and (bound + 1) * period_s <= max_delay_s:
        bound += 1
    while bound > 0 and bound * period_s > max_delay_s:
        bound -= 1
    window, norms = cross_correlation(desired, reproduced, bound, centred=True)
    best = int(np.argmax(window))
    lag = best - bound
    if window[best] < MIN_DELAY_CORRELATION * norms[0] * norms[1] or abs(lag) == bound:
        return None
    return round(float(lag * period_s), 9)


BLOCK_LAGS = 16
"""``cross_correlation`` sums blocks of BLOCK_LAGS x the lag bound samples of the first signal
(at least 8192): transforms that fit in cache, 1/8 longer than the block with its margins."""


def cross_correlation(d: np.ndarray, r: np.ndarray, bound: int, centred: bool = False):
    """c[k] = sum_t d[t] r[t + k - bound] for k = 0 .. 2 bound, (2 bound + 1,), both (N,) signals
    zero outside their samples. By FFT: of the whole signals (circular, no wrap-around once the
    length is N + bound) when N is at most two blocks or 32768 samples, else block by block of d
    against the part of r it meets, the blocks' cross spectra summed before one inverse
    transform (transforms that fit in cache: 5x faster than one transform at 3.6 M samples, 1.2x
    at 60 k). ``centred``: of d and r less their means (written straight into the transforms'
    padded buffers), returned with the two centred signals' norms, (c, (|d|, |r|))."""
    n = d.size
    block = max(BLOCK_LAGS * bound, 8192)
    whole = n <= max(2 * block, 1 << 15)
    size = sp_fft.next_fast_len(n + bound if whole else block + 2 * bound, real=True)
    nb = 1 if whole else -(-n // block)
    d_blocks = np.zeros(size if whole else nb * block)
    r_padded = np.zeros(size if whole else nb * block + 2 * bound)
    r_at = 0 if whole else bound                       # r's first sample in its buffer
    for signal, buffer in ((d, d_blocks[:n]), (r, r_padded[r_at:r_at + n])):
        np.subtract(signal, signal.mean() if centred else 0.0, out=buffer)
    norms = (np.linalg.norm(d_blocks[:n]), np.linalg.norm(r_padded[r_at:r_at + n])) if centred else None
    if whole:
        xc = sp_fft.irfft(sp_fft.rfft(r_padded) * np.conj(sp_fft.rfft(d_blocks)), size)
        c = xc[np.arange(-bound, bound + 1) % size]
    else:
        d_blocks = d_blocks.reshape(nb, block)
        # block b of d meets r[b block - bound, (b + 1) block + bound)
        segments = np.lib.stride_tricks.sliding_window_view(r_padded, block + 2 * bound)[::block]
        spectrum = np.zeros(size // 2 + 1, dtype=complex)
        for first in range(0, nb, 64):   # 64 blocks' transforms at a time
            part = slice(first, first + 64)
            spectrum += np.einsum("ij,ij->j", sp_fft.rfft(segments[part], size, axis=1),
                                  np.conj(sp_fft.rfft(d_blocks[part], size, axis=1)))
        c = sp_fft.irfft(spectrum, size)[:2 * bound + 1]
    return (c, norms) if centred else c


def cue_fidelity(desired: np.ndarray, reproduced: np.ndarray, period_s: float) -> tuple[AxisFidelity, ...]:
    """Compare (N, 6) desired and reproduced cues (columns in ``AXES`` order)."""
    out = []
    for j, axis in enumerate(AXES):
        d, r = desired[:, j], reproduced[:, j]
        rms = float(np.sqrt(np.mean((r - d) ** 2)))
        out.append(AxisFidelity(axis, rms, pearson(d, r), (d, r, period_s)))
    return tuple(out)
