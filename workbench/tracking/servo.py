"""Optional actuator response after the tracker: first- or second-order servo lag per axis.

first_order: y = u / (tau s + 1); second_order: y = w^2 / (s^2 + 2 zeta w s + w^2) u, with u the
tracked position. Both have unit DC gain and start settled (y = u at the first sample). The
response is advanced exactly for u linear between samples (``cueing.filters.FirstOrderHold``'s
matrices, ``foh_advance_sx``'s step compiled over the run, ``steps.StepLoop``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal

import casadi as ca
import numpy as np

from workbench.config import check_positive
from workbench.cueing.filters import FirstOrderHold, foh_advance_sx
from workbench.errors import InputError
from workbench.evaluation.limits import mean_jerk
from workbench.steps import StepLoop, held_pairs
from workbench.tracking.base import TrackedMotion

__all__ = ["FASTEST_S", "ServoLag"]

FASTEST_S = 1e-6
"""The fastest servo lag [s] (a first-order time constant, or 1 / a second-order's natural frequency)."""


@dataclass(frozen=True)
class ServoLag:
    """Servo response of one axis; ``kind = "none"`` passes the tracked motion through.

    kind: "none", "first_order" (y = u / (tau s + 1)) or "second_order"
    (y = w^2 / (s^2 + 2 zeta w s + w^2) u), u the tracked position.
    time_constant_s: tau of the first-order lag. omega_n_radps: natural frequency w of the
    second-order lag. zeta: damping ratio of the second-order lag.
    """

    kind: Literal["none", "first_order", "second_order"] = "none"
    time_constant_s: float = 0.05
    omega_n_radps: float = 30.0
    zeta: float = 0.7

    def __post_init__(self) -> None:
        check_positive(self, "time_constant_s", "omega_n_radps", "zeta")
        # the response's derivatives come from the lag error over tau (and tau^2): faster lags are
        # no lag at all, and their derivatives round-off (0.7 m eps / tau^2 = 1.5 m/s^2 at 1e-8 s)
        key, lag_s = {"first_order": ("time_constant_s", self.time_constant_s),
                      "second_order": ("omega_n_radps", 1.0 / self.omega_n_radps)}.get(self.kind, ("", 1.0))
        if lag_s < FASTEST_S:
            raise InputError(f"{key} = {getattr(self, key):g} makes a lag faster than {FASTEST_S:g} s, which "
                             "is no lag (its derivatives would be round-off): leave the servo out "
                             '(kind = "none")')


def apply_servo(lags: tuple[ServoLag, ...], motion: TrackedMotion, period_s: float) -> TrackedMotion:
    """The axes' response to the tracked motion, axis j through ``lags[j]``."""
    p, v, a = (x.copy() for x in (motion.position_m, motion.velocity_mps, motion.acceleration_mps2))
    for j, lag in enumerate(lags):
        if lag.kind == "none":
            continue
        u = motion.position_m[:, j]
        du = u - u[0]
        if lag.kind == "first_order":
            tau = lag.time_constant_s
            y = u[0] + _response(np.array([[-1 / tau]]), np.array([1 / tau]), du, period_s)[:, 0]
            dy = (u - y) / tau
            ddy = (motion.velocity_mps[:, j] - dy) / tau
        else:
            w, z = lag.omega_n_radps, lag.zeta
            states = _response(np.array([[0, 1], [-w * w, -2 * z * w]]), np.array([0, w * w]), du, period_s)
            y = u[0] + states[:, 0]
            dy = states[:, 1]
            ddy = w * w * (du - states[:, 0]) - 2 * z * w * dy
        if not (np.isfinite(y).all() and np.isfinite(dy).all() and np.isfinite(ddy).all()):
            raise InputError(f"tracking.servo: the {lag.kind} lag ({_parameters(lag)}) gives no finite "
                             f"response at the {period_s:g} s period: a lag that fast or slow is beyond "
                             "what the sampled model represents")
        p[:, j], v[:, j], a[:, j] = y, dy, ddy
    return TrackedMotion(motion.t_s, p, v, a, mean_jerk(a, period_s), motion.braking)


def _parameters(lag: ServoLag) -> str:
    if lag.kind == "first_order":
        return f"time_constant_s = {lag.time_constant_s:g}"
    return f"omega_n_radps = {lag.omega_n_radps:g}, zeta = {lag.zeta:g}"


def _response(a: np.ndarray, b: np.ndarray, u: np.ndarray, period_s: float) -> np.ndarray:
    """States (N, n) of x' = A x + B u from x = 0 for the input u (N,), at every sample
    (``_servo_loop`` over the run: the first-order hold's exact step)."""
    foh = FirstOrderHold(a, b, period_s)
    n = foh.n_states
    coefficients = np.concatenate([foh.phi.ravel(order="F"), foh.gamma[:, 0], [1.0 / period_s]])
    start = np.concatenate([np.zeros(n), u[:1]])   # the hold's own state: the input at the start
    held = np.empty((len(u) + 1, 1))
    held[:-1, 0] = u
    return _servo_loop(n).run(start, held_pairs(held), coefficients)[1]


@functools.lru_cache(maxsize=4)
def _servo_loop(n: int) -> StepLoop:
    """The servo's step: state (x (n,), held input), input (u_k, u_k+1), coefficients (Phi
    (n + 1, n + 1) column-major, Gamma (n + 1,), 1 / period) -> (next state, x_k (n,))."""
    m = n + 1
    x, u, c = ca.SX.sym("x", m), ca.SX.sym("u", 2), ca.SX.sym("c", m * m + m + 1)
    phi, gamma = ca.reshape(c[:m * m], m, m), c[m * m:m * m + m]
    advanced = foh_advance_sx(phi, gamma, x, u[0], u[1], c[-1])
    return StepLoop(ca.Function(f"servo_{n}", [x, u, c], [advanced, ca.densify(x[:n])]))
