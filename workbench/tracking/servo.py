"""Optional actuator response after the tracker: first- or second-order servo lag per axis.

first_order: y = u / (tau s + 1); second_order: y = w^2 / (s^2 + 2 zeta w s + w^2) u, with u the
tracked position. Both have unit DC gain and start settled (y = u at the first sample). The
response is advanced exactly for u linear between samples (``cueing.filters.FirstOrderHold``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from workbench.config import check_positive
from workbench.cueing.filters import FirstOrderHold
from workbench.evaluation.limits import mean_jerk
from workbench.tracking.base import TrackedMotion

__all__ = ["ServoLag"]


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
            y = u[0] + FirstOrderHold(np.array([[-1 / tau]]), np.array([1 / tau]), period_s).run(du)[:, 0]
            dy = (u - y) / tau
            ddy = (motion.velocity_mps[:, j] - dy) / tau
        else:
            w, z = lag.omega_n_radps, lag.zeta
            states = FirstOrderHold(np.array([[0, 1], [-w * w, -2 * z * w]]), np.array([0, w * w]),
                                    period_s).run(du)
            y = u[0] + states[:, 0]
            dy = states[:, 1]
            ddy = w * w * (du - states[:, 0]) - 2 * z * w * dy
        p[:, j], v[:, j], a[:, j] = y, dy, ddy
    return TrackedMotion(motion.t_s, p, v, a, mean_jerk(a, period_s), motion.braking)
