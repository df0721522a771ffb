"""Model predictive cueing (MPC): at every sample, the platform motion over a finite horizon
that best reproduces the cues the rider is expected to perceive, every limit a hard constraint;
the plan's first period is applied and the next sample plans again (receding horizon).

Model: the chain's stage (``optimal.stage``), the same one the offline optimum optimises over:
the jets z = (q, q', q'') of the platform's degrees of freedom, driven by their jerk (constant
over each stage: z follows exactly), the platform's kinematics (legs and felt cues of z) and
the rider's perception sensors (linear, fed with the felt cues). Horizon: one stage of one
sample period, then stages that end on a grid of ``step_s`` (a whole number of periods) fixed in
time (the first of them 1 to step_s / period samples long), up to ``horizon_s``.

Cost: the objective's (``optimal.objective``, the study's ``[optimize]`` weights and
``jerk_weight``): sum over the horizon's nodes of the node's stage length x
sum_a w_a ((perceived_a - target_a) / threshold_a)^2, plus ``jerk_weight`` x the squared jerk;
the target is the vehicle's perceived cue (unscaled), as the ``preview`` gives it:

- "oracle": the input's future is known (the vehicle's perceived cues at the nodes' times);
- "constant": the vehicle's cues are taken to stay at their present value over the horizon,
  and the target is what the rider's sensors would perceive of that (causal);
- "none": only the present is known: the next node's target is the vehicle's perceived cue now,
  the later nodes' the vehicle at rest (causal; the controller washes out by itself).

Each sample solves one QP (real-time iteration, Gauss-Newton): the kinematics linearised about
the previous plan shifted by a sample, the jerks the variables (condensed: the jets and the
sensors are linear in them), the legs' lengths, rates and accelerations bounded by the limits at
every node and at the sample after the first node (the next sample's first node, which the
stages would not see), the nodes after the first ``limit_margin`` inside them (room for the
motion between nodes), the plan's end at rest. Behind a jerk-limited tracker (``[tracking]
tracker = "ruckig"``) the limits are the tracker's where tighter (``stage.planning_limits``),
and each stage's mean leg jerk and, at every node, the rate a leg reaches once its acceleration
is brought to zero at the jerk limit (v + a |a| / 2j, what the tracker's safety filter checks)
are bounded too: the tracker then follows the plan instead of braking it. The nodes sit on a
grid fixed in time, so the plan shifted a sample on is the same motion and, the end at rest,
still a solution of the next QP. The solver is qpOASES (dense, warm-started from the previous
sample); while the applied period breaks a leg limit (or the jerk bounds) on the nonlinear
model, the sample is planned again about the new plan (``MAX_ITERATIONS``; counted in
``mpc_extra_iterations`` of timeseries.csv). If a QP's solution breaks its bounds (qpOASES made
anew and tried again first), the QP is solved with the bounds relaxed as little as possible (a
fallback step, counted in the code path and marked in ``mpc_fallback``). Channel
``mpc_step_seconds``: each sample's compute time. The chain checks every limit on every sample
of what was applied, as for any cueing, and a platform with ``[tracking] tracker = "ruckig"``
passes it through the same jerk-limited, position-safe tracking.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import sys
import time
from dataclasses import dataclass
from typing import Literal

import casadi as ca
import numpy as np

from workbench.config import GRAVITY_RANGE_MPS2, check_range
from workbench.cueing.base import CueingAlgorithm, CueingResult
from workbench.errors import InputError
from workbench.evaluation.perception import sensor_model
from workbench.optimal.objective import error_weights, perceived_reference
from workbench.optimal.stage import (
    LIMIT_SHRINK,
    braking_rate,
    chain_stage,
    compile_functions,
    has_stage,
    jerk_limits,
    limit_bounds,
    planned_command,
    planned_in_joints,
)
from workbench.progress import Ticker
from workbench.sources.motion import GRAVITY_MPS2, MotionSignal
from workbench.steps import InPlaceCall, StepLoop
from workbench.stopping import check_stop

__all__ = ["MpcCueing", "MpcParams"]

FEASIBILITY_TOL = 1e-9
"""How far a QP's solution may break its linearised leg bounds [m, m/s, m/s^2] and still count."""
DEFAULT_DAMPING = {"pose": 1e-2, "joints": 1.0}
"""``step_damping`` where the study gives none, for a platform planned in its pose (the parallel
platforms) and one planned in its joints (the serial robot), measured with 0.2 s steps and the
constant preview:

- 3-DOF, seed 001's drive: 0.01 / 0.1 / 0.3 score 83.90 / 88.22 / 90.52; without damping the
  plan's far end (which the cost barely sees) drifts where the linearisation fails (every QP
  infeasible after 1.7 s).
- Serial robot, Monza lap: 0.1 / 0.3 / 1 / 3 score 4827 / 4537 / 4442 / 4771; with 0.1 felt f_z
  still rings at 2.5 Hz (63-72 s). Seed 000's lateral step (8 s): 0.01 rings (felt lateral -1.5
  to 8.4 m/s^2 about the 4 m/s^2 step, 18.46), 0.1 and 1 do not (3.6-3.8 m/s^2, 15.40, 15.39)."""
ELASTIC_WEIGHT = 1e6
"""Weight of the bounds' relaxation in the fallback QP (the cost's terms are O(1-100))."""
MAX_ITERATIONS = 3
"""QPs per sample at most: a sample whose applied period breaks a leg limit on the nonlinear model
(the QP saw it linearised) is planned again about the new plan (Gauss-Newton iterations)."""


MAX_STAGES = 500
"""The most stages a horizon may have: its prediction matrices hold (stages x 6)^2 numbers
(72 MB at 500), and each sample's QP is dense in the stages' jerks."""


@dataclass(frozen=True)
class MpcParams:
    """Model predictive cueing's parameters; its cost is the study's objective ([optimize])."""

    gravity_mps2: float = GRAVITY_MPS2
    """g of the rest cue (0, 0, g) [m/s^2]."""
    horizon_s: float = 2.0
    """How far each plan looks ahead [s]."""
    step_s: float = 0.2
    """The horizon's stage length after its first (one sample period) [s], rounded to whole periods."""
    preview: Literal["none", "constant", "oracle"] = "constant"
    """What the controller knows of the input's future: "oracle" (all of it), "constant" (the
    present cues persist), "none" (the present only; the future at rest)."""
    limit_margin: float = 0.1
    """Share of each leg limit the plan's nodes after the first keep clear of: room for the motion
    between nodes, which the QP does not see."""
    step_damping: float | None = None
    """Levenberg-Marquardt damping of each sample's change of the planned jerks [(m/s^3)^-2,
    (rad/s^3)^-2 on the cost's scale]; None: the platform's (``DEFAULT_DAMPING``). Too little and
    the closed loop rings at twice the grid's step (the horizon's grid is fixed in time, so the
    controller is periodic in step_s); too much and the plans follow the cues late."""

    algorithm = "mpc"

    def __post_init__(self) -> None:
        check_range(self, "gravity_mps2", *GRAVITY_RANGE_MPS2)
        for name in ("horizon_s", "step_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InputError(f"{name}: expected a finite number > 0, got {value!r}")
        if self.step_s > self.horizon_s:
            raise InputError(f"step_s: {self.step_s!r} s is longer than horizon_s ({self.horizon_s!r} s)")
        if self.horizon_s / self.step_s > MAX_STAGES:
            raise InputError(f"horizon_s: {self.horizon_s:g} s in steps of {self.step_s:g} s is "
                             f"{self.horizon_s / self.step_s:.3g} stages, more than {MAX_STAGES} (the "
                             "horizon's matrices grow with their square): lengthen step_s or shorten "
                             "horizon_s")
        if not (math.isfinite(self.limit_margin) and 0 <= self.limit_margin < 0.5):
            raise InputError(f"limit_margin: expected a number in [0, 0.5), got {self.limit_margin!r}")
        if self.step_damping is not None and not (math.isfinite(self.step_damping) and self.step_damping > 0):
            raise InputError(f"step_damping: expected a finite number > 0, got {self.step_damping!r}")

    def build(self, platform=None, study=None) -> MpcCueing:
        """The MPC of ``study`` on ``platform`` (both needed: the plan is the platform's motion and
        the cost the study's perception and objective)."""
        if platform is None or study is None:
            raise InputError("cueing.algorithm = 'mpc' needs the study's platform and perception")
        return MpcCueing(self, platform, study)

    def slowest_decay_radps(self) -> float:
        """1 / horizon [1/s]: the controller has no filters, and a transient it starts lasts
        about as long as its plans look ahead."""
        return 1.0 / self.horizon_s


def _integrator(h: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(A (3n, 3n), B (3n, n)): the jets z = (q, q', q'') after a stage of h [s] of constant jerk."""
    eye = np.eye(n)
    a = np.block([[eye, h * eye, h**2 / 2 * eye], [0 * eye, eye, h * eye], [0 * eye, 0 * eye, eye]])
    return a, np.vstack([h**3 / 6 * eye, h**2 / 2 * eye, h * eye])


@dataclass(frozen=True, eq=False)
class _Horizon:
    """The horizon's linear parts for one length of its second stage: stage lengths h (N,) and
    the nodes' samples after now (N,); the nodes' jets z_nodes = Z0 z + Tz U (Z0 ((N + 1) 3n, 3n),
    Tz (N + 1, 3n, nU)), the last a check point of the legs only: the sample after the first node
    (the next sample's first node, which the stage from the first node to the second would not
    see); the perceived cues at the nodes Y = Phi s + Psi V (Phi (6N, ns), node-major; Psi
    per axis (6, N, N): each sensor perceives its own axis; V (N, 6): the felt cues' deviations
    at the nodes); Psi_held (6N, 6): the response to one deviation held at every node; the cost's
    weights (6N,) and the jerks' (nU,)."""

    lengths: np.ndarray
    offsets: np.ndarray
    z0: np.ndarray
    tz: np.ndarray
    phi: np.ndarray
    psi: np.ndarray
    psi_held: np.ndarray
    weights: np.ndarray
    jerk_weights: np.ndarray


@functools.lru_cache(maxsize=8)
def _horizons(stage, period_s: float, params: MpcParams, factors: tuple[float, ...],
              jerk_weight: float) -> tuple[_Horizon, ...]:
    """The horizon at each sample, by the number r (1..m) of samples its second stage lasts.

    The nodes after the first sit on a grid fixed in time (every m = step_s / period samples), so
    that a plan, a sample on, is the same motion on the next sample's horizon (its second stage
    one sample shorter, or gone and the grid's next stage appended): the shift of a plan loses
    nothing and the real-time iteration's linearisation stays where the last solution was."""
    m = max(1, round(params.step_s / period_s))
    n_full = max(1, math.ceil((params.horizon_s - period_s) / (m * period_s) - 1e-9))
    return tuple(_horizon(stage, period_s, np.r_[1, r, np.full(n_full - 1, m)], np.array(factors),
                          jerk_weight) for r in range(1, m + 1))


def _horizon(stage, period_s: float, samples: np.ndarray, factors: np.ndarray,
             jerk_weight: float) -> _Horizon:
    lengths = samples * period_s
    n_stages, n, nu = len(lengths), 3 * stage.n_dofs, stage.n_dofs
    z0, tz = np.zeros((n_stages, n, n)), np.zeros((n_stages, n, nu * n_stages))
    a_acc, t_acc = np.eye(n), np.zeros((n, nu * n_stages))
    for j, h in enumerate(lengths):
        a, b = _integrator(h, nu)
        a_acc, t_acc = a @ a_acc, a @ t_acc
        t_acc[:, j * nu:(j + 1) * nu] += b
        z0[j], tz[j] = a_acc, t_acc
    # a check point: the sample after the first node, the next sample's first node
    if samples[1] > 1:
        a, b = _integrator(period_s, nu)
        z_check, t_check = a @ z0[0], a @ tz[0]
        t_check[:, nu:2 * nu] += b
    else:
        z_check, t_check = z0[1], tz[1]
    z0, tz = np.concatenate([z0, z_check[None]]), np.concatenate([tz, t_check[None]])
    # the sensors over the horizon: linear in their state and the felt cues' deviations
    sensors = sensor_model(stage.perception, period_s)
    s, v = ca.SX.sym("s", sensors.n_states), ca.SX.sym("v", 6, n_stages)
    state, outputs = s, []
    for j, h in enumerate(lengths):
        step = sensor_model(stage.perception, float(h))
        state, _ = step.step(state, ca.vertcat(step.held(state), v[:, j]), step.coefficients)
        held = step.held(state)
        outputs.append(step.step(state, ca.vertcat(held, held), step.coefficients)[1])
    y = ca.vertcat(*outputs)
    phi = np.array(ca.evalf(ca.jacobian(y, s)))
    psi = np.array(ca.evalf(ca.jacobian(y, ca.vec(v)))).reshape(n_stages, 6, n_stages, 6)
    psi_held = psi.sum(axis=2).reshape(6 * n_stages, 6)
    psi_axes = np.stack([psi[:, a, :, a] for a in range(6)])     # each sensor sees its own axis only
    return _Horizon(lengths, np.cumsum(samples), z0.reshape((n_stages + 1) * n, n), tz, phi, psi_axes,
                    psi_held, np.repeat(lengths, 6) * np.tile(factors, n_stages),
                    2 * jerk_weight * np.repeat(lengths, nu))


@functools.lru_cache(maxsize=8)
def _state_loop(step: ca.Function) -> StepLoop:
    """A loop of ``step`` (x, u, c) -> (x_next, ...) whose output is the state at each sample."""
    x, u, c = (ca.SX.sym(n, step.numel_in(i)) for i, n in enumerate("xuc"))
    return StepLoop(ca.Function(f"{step.name()}_states", [x, u, c], [step(x, u, c)[0], x]))


@functools.lru_cache(maxsize=8)
def _pose_jacobians(stage, n_nodes: int) -> InPlaceCall:
    """(z (3n, N)) -> (legs (n_legs, N), felt (6, N), d legs / dz (n_legs * 3n, N), d felt / dz
    (6 * 3n, N)), column-major per node, compiled where a compiler is found."""
    z = ca.SX.sym("z", stage.pose.numel_in(0))
    legs, felt = stage.pose(z)
    pose = ca.Function(f"{stage.pose.name()}_jac", [z], [legs, felt, ca.vec(ca.densify(ca.jacobian(legs, z))),
                                                          ca.vec(ca.densify(ca.jacobian(felt, z)))])
    mapped = pose.map(n_nodes)
    return InPlaceCall((compile_functions(mapped.name(), (mapped,)) or {}).get(mapped.name(), mapped))


class MpcCueing(CueingAlgorithm):
    """Model predictive cueing (see the module's docstring) on a platform with a stage model: a
    parallel platform planned in its pose, or the serial robot planned in its joints (whose plan
    is then realised as it is: ``CueingResult.axes``)."""

    def __init__(self, params: MpcParams, platform, study):
        kinematics = getattr(platform, "kinematics", None)
        if not has_stage(kinematics):
            raise InputError("cueing.algorithm = 'mpc' covers the parallel platforms (pneumatic 3-DOF, "
                             f"Stewart hexapod) and the serial robot, not '{study.platform.type}'")
        self.params, self.platform, self.study = params, platform, study
        self._chain_stage = functools.partial(chain_stage, study.platform, kinematics, study.perception,
                                              params.gravity_mps2, derivatives="none")
        self._lower, self._upper = limit_bounds(platform)
        self._jerk = jerk_limits(platform)               # None: no axis is jerk-limited
        self._margin = params.limit_margin * (self._upper - self._lower) / 2
        self._factors = error_weights(study.optimize, study.perception)
        self._jerk_weight = study.optimize.jerk_weight

    def run(self, signal: MotionSignal) -> CueingResult:
        dt, total = signal.period_s, signal.n_samples
        for key in ("step_s", "horizon_s"):   # stages are whole samples: shorter is a horizon of nothing
            if getattr(self.params, key) < dt * (1 - 1e-9):
                raise InputError(f"cueing: {key}: {getattr(self.params, key):g} s is shorter than the "
                                 f"{dt:g} s sample period (its stages are whole samples)")
        stage = self._chain_stage(dt)
        horizons = _horizons(stage, dt, self.params, tuple(self._factors), self._jerk_weight)
        m = len(horizons)                                   # the grid's step in samples
        n_stages, nu, nz = len(horizons[0].lengths), stage.n_dofs, 3 * stage.n_dofs
        n_u, n_legs = nu * n_stages, stage.n_legs
        pose = _pose_jacobians(stage, n_stages + 1)
        n_axes, jerk = n_legs // 3, self._jerk
        # each stage's and the check's jerk, and at each node the rate the leg reaches once its
        # acceleration is brought to zero at the jerk limit (what a jerk-limited tracker checks)
        n_jerks = 0 if jerk is None else 2 * n_axes * (n_stages + 1)
        n_rows = n_legs * (n_stages + 1) + 2 * nu + n_jerks   # the legs at every node and the check, the
        qp = _qp_solver(n_u, n_rows)                          # end at rest, the legs' jerks
        half = (self._upper - self._lower) / 2
        scale = np.r_[np.tile(half, n_stages + 1), np.ones(2 * nu)]
        if n_jerks:
            scale = np.r_[scale, np.tile(np.where(np.isfinite(jerk), jerk, 1.0), n_stages + 1),
                          np.tile(half[n_axes:2 * n_axes], n_stages + 1)]
        elastic = _elastic_qp(n_u, n_rows, scale)
        damping = self.params.step_damping
        if damping is None:
            damping = DEFAULT_DAMPING["joints" if planned_in_joints(self.platform.kinematics) else "pose"]

        cues = signal.cues
        target = self._targets(signal, cues)
        f0 = stage.felt_at_rest
        x = np.zeros(stage.n_states)
        states = np.zeros((total, stage.n_states))
        u_plan = np.zeros(n_u)
        fallback = np.zeros(total, dtype=bool)
        iterated = np.zeros(total, dtype=int)
        # the first node holds the limits, the later ones keep clear of them by the margin
        margin = np.vstack([np.zeros(n_legs), np.tile(self._margin, (n_stages - 1, 1)), np.zeros(n_legs)])
        lower, upper = self._lower + margin, self._upper - margin
        rates, acc = slice(n_axes, 2 * n_axes), slice(2 * n_axes, 3 * n_axes)
        a_now = np.array(stage.pose(np.zeros(nz))[0]).ravel()[acc]   # the legs' accelerations now
        if n_jerks:
            # stage j's mean jerk: its end node's acceleration against the node before (the present
            # sample's before the first), over its length; the check's against the first node
            previous = np.r_[-1, np.arange(n_stages - 1), 0]
            keep = np.r_[1 - LIMIT_SHRINK, np.full(n_stages - 1, 1 - self.params.limit_margin),
                         1 - LIMIT_SHRINK][:, None] * jerk

        def jerk_rows(hz: _Horizon, legs: np.ndarray, a_legs: np.ndarray):
            """(rows, lower, upper) of the legs' jerks and braking rates about the nodes' ``legs``
            (n_legs, N + 1), d legs / dU ``a_legs`` (N + 1, n_legs, nU)."""
            lengths = np.r_[hz.lengths, dt][:, None]
            a_acc, now = a_legs[:, acc], legs[acc].T
            before, start = a_acc[previous], now[previous]
            before[0], start[0] = 0.0, a_now                 # the present is fixed
            mean = (now - start) / lengths
            braked = braking_rate(legs[rates].T, now, jerk)
            d_braked = a_legs[:, rates] + (np.abs(now) / jerk)[:, :, None] * a_acc
            rows = np.concatenate([((a_acc - before) / lengths[:, :, None]).reshape(-1, n_u),
                                   d_braked.reshape(-1, n_u)])
            return (rows, np.r_[(-keep - mean).ravel(), (lower[:, rates] - braked).ravel()],
                    np.r_[(keep - mean).ravel(), (upper[:, rates] - braked).ravel()])
        plant = InPlaceCall(stage.step)                                      # the applied period
        plant.inputs[2][:] = stage.constants

        def improved(k: int, hz: _Horizon, x: np.ndarray, u_plan: np.ndarray) -> tuple[np.ndarray, bool]:
            """The plan after one QP about ``u_plan`` from state x at sample k, and whether the QP held."""
            tz = hz.tz
            z_nodes = hz.z0 @ x[:nz] + tz.reshape((n_stages + 1) * nz, n_u) @ u_plan
            pose.inputs[0][:] = z_nodes.reshape(n_stages + 1, nz).T
            pose()
            legs, felt, d_legs, d_felt = pose.outputs
            jf = d_felt.T.reshape(n_stages + 1, nz, 6).transpose(0, 2, 1)[:-1]    # (N, 6, 3n)
            jl = d_legs.T.reshape(n_stages + 1, nz, n_legs).transpose(0, 2, 1)  # (N + 1, n_legs, 3n)
            v = felt[:, :-1].T - f0                                          # (N, 6)
            y = hz.phi @ x[nz:] + np.matmul(hz.psi, v.T[:, :, None])[:, :, 0].T.ravel()   # perceived
            dy = np.matmul(hz.psi, np.matmul(jf, tz[:-1]).transpose(1, 0, 2))   # dY / dU per axis (6, N, nU)
            dy = dy.transpose(1, 0, 2).reshape(6 * n_stages, n_u)            # node-major
            wdy = hz.weights[:, None] * dy
            h = 2 * dy.T @ wdy
            h.flat[::n_u + 1] += hz.jerk_weights + damping
            g = 2 * wdy.T @ (y - target(k, hz)) + hz.jerk_weights * u_plan
            # the legs' bounds, and the plan's end at rest (linear in U: exact)
            a = np.concatenate([np.matmul(jl, tz).reshape((n_stages + 1) * n_legs, n_u), tz[-2, nu:]])
            rest = -z_nodes[-2 * nz + nu:-nz]
            lba = np.concatenate([(lower - legs.T).ravel(), rest])
            uba = np.concatenate([(upper - legs.T).ravel(), rest])
            if n_jerks:
                d_legs = a[:(n_stages + 1) * n_legs].reshape(n_stages + 1, n_legs, n_u)
                rows, lo, hi = jerk_rows(hz, legs, d_legs)
                a, lba, uba = np.concatenate([a, rows]), np.r_[lba, lo], np.r_[uba, hi]
            du, ok = qp(h, g, a, lba, uba)
            if not ok:                # the least violation of the bounds, then the cost
                du = elastic(h, g, a, lba, uba)
            return u_plan + du, ok

        seconds = np.zeros(total)
        tick = Ticker(total, "samples cued by MPC")
        for k in range(total):
            check_stop()                   # a Ctrl-C that CasADi swallowed ends the run here
            t0 = time.perf_counter()
            states[k] = x
            r = m - (k + 1) % m                              # samples of the second stage
            hz = horizons[r - 1]
            for _ in range(MAX_ITERATIONS):   # again about the new plan while the next sample breaks a limit
                u_plan, ok = improved(k, hz, x, u_plan)
                fallback[k] |= not ok
                plant.inputs[0][:], plant.inputs[1][:] = x, u_plan[:nu]
                plant()
                next_legs = plant.outputs[1]
                held = (next_legs >= self._lower).all() and (next_legs <= self._upper).all()
                if n_jerks:
                    braked = braking_rate(next_legs[rates], next_legs[acc], jerk)
                    held &= bool((np.abs(next_legs[acc] - a_now) <= jerk * dt).all()
                                 and (braked >= self._lower[rates]).all()
                                 and (braked <= self._upper[rates]).all())
                if held:
                    break
                iterated[k] += 1
            x = plant.outputs[0].copy()
            a_now = plant.outputs[1][acc].copy()
            seconds[k] = time.perf_counter() - t0
            # the plan a sample on: its second stage's jerk starts now; where that stage was one
            # sample, the grid's stages move up one and a stage at rest is appended
            second = u_plan[nu:2 * nu]
            u_plan = np.concatenate([second, u_plan[nu:]] if r > 1 else [u_plan[nu:], np.zeros(nu)])
            tick(k + 1)
        return self._result(signal, stage, states, fallback, iterated, seconds, cues)

    def _targets(self, signal, cues):
        """target(k, horizon) (6N,): the perceived cues the plan made at sample k aims at, by the
        preview."""
        total = signal.n_samples
        deviation = cues - cues[0]
        reference = perceived_reference(self.study.perception, cues, signal.period_s)
        preview = self.params.preview
        if preview == "oracle":
            return lambda k, hz: reference[np.minimum(k + hz.offsets, total - 1)].ravel()
        if preview == "none":
            return lambda k, hz: np.r_[reference[k], np.zeros(6 * len(hz.lengths) - 6)]
        sensors = sensor_model(self.study.perception, signal.period_s)
        u = np.hstack([deviation, np.vstack([deviation[1:], deviation[-1:]])])
        _, states = _state_loop(sensors.step).run(np.zeros(sensors.n_states), u, sensors.coefficients)
        return lambda k, hz: hz.phi @ states[k] + hz.psi_held @ deviation[k]

    def _result(self, signal, stage, states, fallback, iterated, seconds, cues) -> CueingResult:
        n = stage.n_dofs
        q, dq, ddq = states[:, :n], states[:, n:2 * n], states[:, 2 * n:3 * n]
        motion, tilt_rate, axes = planned_command(self.platform.kinematics, signal.t_s, q, dq, ddq)
        where = "compiled" if stage.compiled else "in CasADi's virtual machine (no C++ compiler)"
        return CueingResult(
            motion, cues, channels={"tilt_euler_rate_radps": tilt_rate, "mpc_step_seconds": seconds},
            columns={"mpc_fallback": fallback.astype(float), "mpc_extra_iterations": iterated.astype(float)},
            code_path={"cueing": f"MPC (real-time iteration, qpOASES QP per sample, preview "
                                  f"{self.params.preview}), chain stage {where}; "
                                  f"{int(fallback.sum())} fallback steps (QP bounds relaxed), "
                                  f"{int(np.count_nonzero(iterated))} samples re-linearised"},
            axes=axes)


def _elastic_qp(n_variables: int, n_constraints: int, scale: np.ndarray):
    """solve(H, g, A, lba, uba) -> x: the QP with its bounds relaxed by s >= 0 times ``scale``
    (each bound's half range), s weighted far above the cost: always feasible (qpOASES; zeros if
    even that fails)."""
    n, m = n_variables, n_constraints
    with _quiet(True):
        solver = ca.conic("mpc_elastic_qp", "qpoases", {"h": ca.Sparsity.dense(n + 1, n + 1),
                                                         "a": ca.Sparsity.dense(2 * m, n + 1)}, _QPOASES)

    def solve(h, g, a, lba, uba):
        hh = np.zeros((n + 1, n + 1))
        hh[:n, :n], hh[n, n] = h, ELASTIC_WEIGHT
        aa = np.block([[a, scale[:, None]], [a, -scale[:, None]]])
        with _quiet(True):
            out = solver(h=hh, g=np.r_[g, ELASTIC_WEIGHT], a=aa, lba=np.r_[lba, np.full(m, -np.inf)],
                         uba=np.r_[np.full(m, np.inf), uba], lbx=np.r_[np.full(n, -np.inf), 0.0])
        x = np.asarray(out["x"]).ravel()[:n]
        return x if np.isfinite(x).all() else np.zeros(n)

    return solve


def _qp_solver(n_variables: int, n_constraints: int):
    """solve(H, g, A, lba, uba) -> (x, ok) of min 1/2 x'Hx + g'x, lba <= A x <= uba, dense, by
    qpOASES, warm-started from its previous call; ok: x is finite and within the bounds. A
    failed warm start leaves qpOASES where it stopped, which the next call would start from: the
    solver is then made anew and the QP solved again from a cold start."""
    def make():
        with _quiet(True):
            solver = ca.conic("mpc_qp", "qpoases", {"h": ca.Sparsity.dense(n_variables, n_variables),
                                                    "a": ca.Sparsity.dense(n_constraints, n_variables)},
                              {**_QPOASES, "schur": False})
            call = InPlaceCall(solver)
        names = solver.name_in()
        slot = {key: call.inputs[names.index(key)] for key in ("h", "g", "a", "lba", "uba", "lbx", "ubx")}
        slot["lbx"][:], slot["ubx"][:] = -np.inf, np.inf
        return call, slot, call.outputs[solver.name_out().index("x")]

    state = [*make(), True]               # the call, its inputs and output, whether it is new

    def attempt(h, g, a, lba, uba):
        call, slot, x_out, new = state
        slot["h"][:], slot["g"][:], slot["a"][:] = h, g, a
        slot["lba"][:], slot["uba"][:] = lba, uba
        if new:
            with _quiet(True):
                call()
            state[3] = False
        else:
            call()
        x = x_out.copy()
        ax = a @ x        # the buffer call keeps no status: a solution counts if it is feasible
        ok = bool(np.isfinite(x).all() and (ax >= lba - FEASIBILITY_TOL).all()
                  and (ax <= uba + FEASIBILITY_TOL).all())
        return x, ok

    def solve(h, g, a, lba, uba):
        x, ok = attempt(h, g, a, lba, uba)
        if not ok:
            state[:] = [*make(), True]
            x, ok = attempt(h, g, a, lba, uba)
        return x, ok

    return solve


_QPOASES = {"error_on_fail": False, "print_time": False, "printLevel": "none", "sparse": False,
            # qpOASES's own preset for MPC (Options::setToMPC): no iterative refinement, ramping,
            # flipping bounds, zero-curvature tests or drift correction; far bounds. On the lap
            # (30 s) the same plans (objective equal to 6 digits), p99 per sample 1.5-1.7 ms
            # against 1.8-2.8 ms with the defaults (two runs each, a busy machine)
            "numRefinementSteps": 0, "enableRamping": False, "enableFlippingBounds": False,
            "enableNZCTests": False, "enableDriftCorrection": 0, "enableFarBounds": True}


@contextlib.contextmanager
def _quiet(active: bool):
    """Standard output silenced (qpOASES prints its copyright notice where it starts)."""
    if not active:
        yield
        return
    sys.stdout.flush()
    saved, null = os.dup(1), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(null)
