"""Washout filter sections and their exact discretisation.

Each filter is a frozen dataclass holding its parameters and giving its transfer function. The
cueing algorithms combine a filter with the integrators that follow it into one companion-form
state space (state z, z', z'', ... of the common denominator) so that position, velocity and
acceleration are read off the same exact state.

Discretisation: the input is taken as piecewise *linear* between samples (first-order hold),
which is how sampled telemetry is meant, and the state is advanced exactly over each period
(matrix exponential). For a smooth input the result therefore converges as O(dt^2) when the
sample period shrinks; the input derivative u' (piecewise constant) is also exact, which gives
finite angular accelerations after the rotational high-pass.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi
import numpy as np

from workbench.config import check_positive

__all__ = [
    "FirstOrderHold",
    "block_diag_companion",
    "simulate_transfer_function",
    "HighPass2",
    "HighPass3",
    "LowPass2",
    "companion",
    "companion_sx",
    "expm_taylor",
    "first_order_hold_sx",
    "MAX_NORM",
    "SQUARINGS",
    "squarings_for",
]


@dataclass(frozen=True)
class HighPass2:
    """Second-order high-pass s^2 / (s^2 + 2 zeta omega_n s + omega_n^2)."""

    zeta: float = 1.0            # damping ratio
    omega_n_radps: float = 1.0   # natural frequency omega_n

    def __post_init__(self) -> None:
        check_positive(self, "zeta", "omega_n_radps")

    @property
    def denominator(self) -> np.ndarray:
        w = self.omega_n_radps
        return np.array([1.0, 2 * self.zeta * w, w * w])

    def transfer_function(self) -> tuple[np.ndarray, np.ndarray]:
        """(numerator, denominator) polynomial coefficients in s, highest power first."""
        return np.array([1.0, 0.0, 0.0]), self.denominator


@dataclass(frozen=True)
class HighPass3:
    """Third-order high-pass s^2 / (s^2 + 2 zeta omega_n s + omega_n^2) * s / (s + omega_b)."""

    zeta: float = 1.0            # damping ratio of the second-order factor
    omega_n_radps: float = 1.0   # natural frequency omega_n of the second-order factor
    omega_b_radps: float = 1.0   # break frequency omega_b of the first-order high-pass s / (s + omega_b)

    def __post_init__(self) -> None:
        check_positive(self, "zeta", "omega_n_radps", "omega_b_radps")

    @property
    def denominator(self) -> np.ndarray:
        return np.polymul(HighPass2(self.zeta, self.omega_n_radps).denominator, [1.0, self.omega_b_radps])

    def transfer_function(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([1.0, 0.0, 0.0, 0.0]), self.denominator


@dataclass(frozen=True)
class LowPass2:
    """Second-order low-pass omega_n^2 / (s^2 + 2 zeta omega_n s + omega_n^2), unit DC gain."""

    zeta: float = 1.0            # damping ratio
    omega_n_radps: float = 1.0   # natural frequency omega_n

    def __post_init__(self) -> None:
        check_positive(self, "zeta", "omega_n_radps")

    @property
    def denominator(self) -> np.ndarray:
        return HighPass2(self.zeta, self.omega_n_radps).denominator

    def transfer_function(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([self.omega_n_radps**2]), self.denominator


def companion(denominator: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """State space of z^(n) + a_{n-1} z^(n-1) + ... + a_0 z = u with state (z, z', ..., z^(n-1)).

    ``denominator`` is monic, highest power first. Returns (A (n, n), B (n,)).
    """
    den = np.asarray(denominator, dtype=float)
    n = den.size - 1
    a = np.zeros((n, n))
    a[:-1, 1:] = np.eye(n - 1)
    a[-1, :] = -den[:0:-1]
    b = np.zeros(n)
    b[-1] = 1.0
    return a, b


class FirstOrderHold:
    """Exact discretisation of x' = A x + B u for u linear between samples.

    The augmented state X = (x, u) obeys X' = [[A, B], [0, 0]] X + [0, 1] v with v = u' constant
    over each period, so ``X[k+1] = Phi X[k] + Gamma v[k]`` holds exactly.
    Several independent channels are handled at once by block-diagonal A (shape (n, n)) and
    B (shape (n, m)); X then stacks (x, u) as (n + m,).
    """

    def __init__(self, a: np.ndarray, b: np.ndarray, period_s: float):
        a = np.atleast_2d(np.asarray(a, dtype=float))
        b = np.asarray(b, dtype=float).reshape(a.shape[0], -1)
        n, m = b.shape
        big = np.zeros((n + 2 * m, n + 2 * m))
        big[:n, :n] = a
        big[:n, n : n + m] = b
        big[n : n + m, n + m :] = np.eye(m)
        # CasADi's own arithmetic, not BLAS: the same matrices on every CPU; more squarings only
        # for a stiff filter (a time constant far below the period), which 8 would not resolve
        scaled = big * period_s
        e = np.asarray(expm_taylor(casadi.DM(scaled), squarings_for(scaled)))
        self.n_states, self.n_inputs, self.period_s = n, m, float(period_s)
        self.phi = e[: n + m, : n + m]
        self.gamma = e[: n + m, n + m :]

    def run(self, u: np.ndarray, chunk: int = 64) -> np.ndarray:
        """States x at every sample for the input samples u (N, m), from rest with x(0) = 0.

        Returns (N, n). The input starts at u[0] at t = 0 (a step from zero if u[0] != 0).
        The recursion is evaluated ``chunk`` samples at a time with precomputed powers of Phi
        (same result as the sample-by-sample loop, to rounding, at a fraction of the cost; 64 keeps
        the block operator in cache: 128 measured 10x slower here).
        """
        u = np.asarray(u, dtype=float).reshape(len(u), self.n_inputs)
        n_samples, m = u.shape
        n, big = self.n_states, self.n_states + m
        v = np.zeros_like(u)
        v[:-1] = np.diff(u, axis=0) / self.period_s
        steps = min(chunk, max(n_samples - 1, 1))
        powers, toeplitz = self._chunk_operators(steps)
        out = np.empty((n_samples, n))
        x = np.concatenate([np.zeros(n), u[0]])
        out[0] = x[:n]
        k = 0
        while k + 1 < n_samples:
            length = min(steps, n_samples - 1 - k)
            forced = toeplitz[: length * big, : length * m] @ v[k : k + length].ravel()
            states = (powers[:length] @ x) + forced.reshape(length, big)
            out[k + 1 : k + 1 + length] = states[:, :n]
            x = states[-1]
            x[n:] = u[k + length]  # the held input is known exactly: no drift
            k += length
        return out

    def _chunk_operators(self, steps: int):
        """Phi^1..Phi^steps (steps, n+m, n+m) and the block lower-triangular map from v to states."""
        cache = getattr(self, "_cache", {})
        if steps not in cache:
            big, m = self.phi.shape[0], self.n_inputs
            powers = np.empty((steps, big, big))
            gains = np.empty((steps, big, m))  # Phi^d Gamma
            p, g = np.eye(big), self.gamma
            for d in range(steps):
                gains[d] = g
                g = self.phi @ g
                p = self.phi @ p
                powers[d] = p
            lag = np.subtract.outer(np.arange(steps), np.arange(steps))  # j - i
            # State j+1 gets Phi^(j-i) Gamma v[i] for i <= j.
            blocks = gains[np.clip(lag, 0, None)] * (lag >= 0)[:, :, None, None]  # (j, i, big, m)
            toeplitz = blocks.transpose(0, 2, 1, 3).reshape(steps * big, steps * m)
            cache[steps] = (powers, toeplitz)
            self._cache = cache
        return cache[steps]


def simulate_transfer_function(numerator, denominator, u: np.ndarray, period_s: float,
                               settled: bool = True) -> np.ndarray:
    """Response of a proper transfer function to samples u (N,), input linear between samples.

    settled=True starts in steady state for the constant input u[0] (y = G(0) u[0] at t = 0),
    as for a sensor that has been exposed to the first sample for ever; otherwise from rest.
    """
    from scipy.signal import tf2ss

    num = np.atleast_1d(np.asarray(numerator, dtype=float))
    den = np.atleast_1d(np.asarray(denominator, dtype=float))
    u = np.asarray(u, dtype=float)
    a, b, c, d = tf2ss(num, den)
    u0 = u[0] if settled else 0.0
    dc = num[-1] / den[-1] if den[-1] != 0 else 0.0
    x = FirstOrderHold(a, b[:, 0], period_s).run(u - u0)
    return x @ c[0] + d[0, 0] * (u - u0) + dc * u0


SQUARINGS = 8
"""``expm_taylor``'s default squarings: round-off accuracy for ||M|| up to ``MAX_NORM``."""
MAX_NORM = 2.0**SQUARINGS / 4


def squarings_for(m: np.ndarray) -> int:
    """The squarings ``expm_taylor`` needs for the numeric matrix ``m``: ``SQUARINGS`` while its
    infinity norm is at most ``MAX_NORM`` (every filter at a sensible rate), more beyond."""
    norm = float(np.max(np.abs(m).sum(axis=1))) if m.size else 0.0
    return SQUARINGS if not norm > MAX_NORM else SQUARINGS + math.ceil(math.log2(norm / MAX_NORM))


def expm_taylor(m, squarings: int = SQUARINGS, order: int = 12):
    """exp(M) by scaling and squaring with a Taylor series; numpy arrays or CasADi matrices
    (CasADi has no symbolic expm).

    Accurate to round-off for ||M|| up to ~2^squarings / 4 (the washout filters' M = A dt have
    norms well below 1 at any sensible sample rate; ``squarings_for`` picks more for a numeric M
    beyond ``MAX_NORM``; a symbolic one is held to it by its callers, ``classical_step``)."""
    symbolic = isinstance(m, (casadi.SX, casadi.MX, casadi.DM))
    mm = casadi.mtimes if symbolic else np.matmul
    eye = casadi.DM.eye(m.shape[0]) if symbolic else np.eye(m.shape[0])
    a = m / 2.0**squarings
    term, total = eye, eye
    for k in range(1, order + 1):
        term = mm(term, a) / k
        total = total + term
    for _ in range(squarings):
        total = mm(total, total)
    return total


def companion_sx(den):
    """``companion`` of a monic denominator given as CasADi expressions (highest power first)."""
    n = len(den) - 1
    a = casadi.SX.zeros(n, n)
    for i in range(n - 1):
        a[i, i + 1] = 1.0
    for j in range(n):
        a[n - 1, j] = -den[n - j]
    b = casadi.SX.zeros(n, 1)
    b[n - 1] = 1.0
    return a, b


def first_order_hold_sx(a, b, period_s):
    """(Phi (n+1, n+1), Gamma (n+1,)) of ``FirstOrderHold`` for one input, CasADi expressions
    of the filter's coefficients and of the period."""
    n = a.shape[0]
    big = casadi.SX.zeros(n + 2, n + 2)
    big[:n, :n] = a
    big[:n, n] = b
    big[n, n + 1] = 1.0
    e = expm_taylor(big * period_s)
    return e[: n + 1, : n + 1], e[: n + 1, n + 1]


def foh_advance_sx(phi, gamma, x, u_now, u_next, inv_dt):
    """``FirstOrderHold``'s step for one input, CasADi: the state x = (filter states, held input)
    (n + 1,) at the next sample, for the input linear from u_now to u_next over the period
    (inv_dt = 1 / period [1/s]), the held input set to u_next exactly (no drift)."""
    advanced = casadi.mtimes(phi, x) + gamma * ((u_next - u_now) * inv_dt)
    return casadi.vertcat(advanced[:-1], u_next)


def block_diag_companion(denominators: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, list[slice]]:
    """Stack companion forms of several channels: (A, B (n, m), state slice of each channel)."""
    blocks = [companion(d) for d in denominators]
    n = sum(a.shape[0] for a, _ in blocks)
    a_all = np.zeros((n, n))
    b_all = np.zeros((n, len(blocks)))
    slices, i = [], 0
    for j, (a, b) in enumerate(blocks):
        k = a.shape[0]
        a_all[i : i + k, i : i + k] = a
        b_all[i : i + k, j] = b
        slices.append(slice(i, i + k))
        i += k
    return a_all, b_all, slices
