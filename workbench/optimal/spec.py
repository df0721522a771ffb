"""``[optimize]``: the cost and the numerics of the offline optimal-control problem."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.config import check_positive
from workbench.errors import InputError

__all__ = ["DEFAULT_TOLERANCE", "REFERENCES", "CueWeights", "OptimizeSpec", "SOLVERS"]

SOLVERS = ("ipopt", "fatrop")
"""NLP solvers of the casadi wheel the transcription can use."""
DEFAULT_TOLERANCE = {"ipopt": 1e-8, "fatrop": 1e-6}
"""Each solver's default ``OptimizeSpec.tolerance``."""
REFERENCES = ("vehicle", "cueing")
"""What the optimised motion's perceived cues are held to (``OptimizeSpec.reference``)."""


@dataclass(frozen=True)
class CueWeights:
    """Weight of each axis' perceived-cue error in the objective (dimensionless: the errors are
    divided by the axis' perception threshold first)."""

    fx: float = 1.0   # perceived specific force, forward
    fy: float = 1.0   # perceived specific force, left
    fz: float = 1.0   # perceived specific force, up
    wx: float = 1.0   # perceived angular velocity, roll
    wy: float = 1.0   # perceived angular velocity, pitch
    wz: float = 1.0   # perceived angular velocity, yaw

    def __post_init__(self) -> None:
        for name, value in zip(("fx", "fy", "fz", "wx", "wy", "wz"), self.as_array()):
            if not (np.isfinite(value) and value >= 0):
                raise InputError(f"weights.{name}: expected a finite number >= 0, got {float(value)!r}")
        if not self.as_array().any():
            raise InputError("weights: at least one weight must be positive")

    def as_array(self) -> np.ndarray:
        return np.array([self.fx, self.fy, self.fz, self.wx, self.wy, self.wz], dtype=float)


@dataclass(frozen=True)
class OptimizeSpec:
    """The optimal-control problem of ``workbench optimize`` and the ``objective`` of every report.

    Objective = sum over the axes of weight x mean((perceived error / threshold)^2): the simulator
    rider's perceived cues (the study's [perception] models) against the unscaled vehicle's, as
    ``perception.rms_error`` compares them. The optimum minimises it plus ``jerk_weight`` x the
    mean squared jerk of the platform's degrees of freedom (a small regularisation, reported
    apart)."""

    weights: CueWeights = CueWeights()
    """Weight of each axis' perceived error (fx, fy, fz, wx, wy, wz)."""
    jerk_weight: float = 1e-6
    """Weight of the mean squared jerk of the platform's degrees of freedom [(m/s^3)^-2, (rad/s^3)^-2]."""
    window_s: float = 20.0
    """Input solved per window: each window keeps its first window_s and passes its end state on."""
    overlap_s: float = 10.0
    """How far each window looks beyond what it keeps (its preview of the next window's input)."""
    solver: str = "ipopt"
    """NLP solver: "ipopt" (MUMPS) or "fatrop" (structure-exploiting: a Riccati recursion over the
    samples, fed the stage's compiled derivatives: on the 3-DOF Monza lap 21-37 s against IPOPT's
    4.3 minutes, to the same optimum)."""
    tolerance: float | None = None
    """The solver's convergence tolerance on its scaled KKT residual (default: 1e-8 for ipopt, 1e-6
    for fatrop, whose steps stall short of 1e-8 on the Monza lap: the objective then differs by
    5e-8 of itself)."""
    max_iterations: int = 500
    """Iterations per window before the solver gives up (reported, not a crash)."""
    mu_init: float | None = None
    """The interior-point solver's initial barrier parameter (default: the solver's own, 0.1). The
    barrier's path decides which local optimum a non-convex window ends in, and how fast."""
    reference: str = "vehicle"
    """"vehicle": the perceived cues of the unscaled vehicle (the objective itself: the optimum, the
    bound every report compares with); "cueing": those of the cues the study's cueing algorithm
    desires (the platform motion that best reproduces its washout, planned over the whole input
    with every limit held: an inverse kinematics that plans ahead; not the optimum, so no report
    takes it as the bound)."""

    def __post_init__(self) -> None:
        given = tuple(k for k in ("tolerance", "mu_init") if getattr(self, k) is not None)
        check_positive(self, "window_s", *given)
        if not (np.isfinite(self.jerk_weight) and self.jerk_weight >= 0):
            raise InputError(f"jerk_weight: expected a finite number >= 0, got {self.jerk_weight!r}")
        if not (np.isfinite(self.overlap_s) and self.overlap_s >= 0):
            raise InputError(f"overlap_s: expected a finite number >= 0, got {self.overlap_s!r}")
        if self.solver not in SOLVERS:
            raise InputError(f"solver: expected one of {', '.join(map(repr, SOLVERS))}, got {self.solver!r}")
        if self.reference not in REFERENCES:
            raise InputError(f"reference: expected one of {', '.join(map(repr, REFERENCES))}, "
                             f"got {self.reference!r}")
        if self.max_iterations < 1:
            raise InputError(f"max_iterations: expected a positive integer, got {self.max_iterations!r}")

    @property
    def solver_tolerance(self) -> float:
        """``tolerance``, or the solver's default (``DEFAULT_TOLERANCE``)."""
        return DEFAULT_TOLERANCE[self.solver] if self.tolerance is None else self.tolerance
