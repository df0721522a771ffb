"""The optimal platform motion on a known input: a multiple-shooting transcription, solved
window by window with a solver of the casadi wheel.

Decision variables, per sample k of a window: the state x_k = (q, q', q'' of the platform's
degrees of freedom (``realised_dofs``, e.g. heave, roll, pitch), the six perception sensors'
states) and the control u_k = q''' (the jerk, constant over the period: q, q', q'' follow
exactly), the stage of ``stage.chain_stage``: the legs are exact functions of the pose, and every
leg's length, rate and acceleration is a hard constraint on every sample (the limits of
``stage.planning_limits``: behind a jerk-limited tracker also its jerk, as each period's mean
jerk, and the braking rate v + a |a| / 2j the tracker's safety filter checks, so that the tracker
follows the optimum without a gap). Cost: the objective's
terms sample by sample (``objective.error_weights``) plus ``jerk_weight`` x the squared jerk;
with ``[optimize] reference = "cueing"`` the perceived cues are held to those of the cueing
algorithm's desired cues instead of the vehicle's (the washout planned ahead, not the optimum).
The stage and the derivatives the solvers ask for are compiled once into a library (cached on
disk by the generated code); without a compiler the solver evaluates them in CasADi's virtual
machine (same numbers, slower). IPOPT gets the whole NLP's Jacobian and Hessian assembled from the
stage's blocks (``_derivatives``); fatrop gets the blocks themselves, stage by stage, through its
optimal-control interface (``fatrop_native``), and without a compiler CasADi's fatrop plugin.

Long inputs are solved in windows: each keeps ``window_s`` of its solution, having looked
``overlap_s`` further, and the next starts from the state it ends in (memory bounded by the
window; the last window is padded with samples of zero weight, on which the limits still hold,
so every window has the same size and one solver serves them all).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from workbench.cache import write_atomically
from workbench.chain import RunResult, run_study
from workbench.cueing.base import CueingResult, PlatformMotion
from workbench.errors import InputError
from workbench.optimal import fatrop_native
from workbench.optimal.objective import error_weights, objective_value, optimum_key, perceived_reference
from workbench.optimal.spec import OptimizeSpec
from workbench.optimal.stage import (
    Stage,
    chain_stage,
    has_stage,
    jerk_limits,
    limit_bounds,
    planned_command,
    planned_in_joints,
)
from workbench.platforms.base import DOFS
from workbench.sources.motion import MotionSignal
from workbench.steps import run_steps
from workbench.stopping import check_stop, interruptible
from workbench.study import Study

__all__ = ["InfeasibleProblem", "OptimizeResult", "WindowStats", "covered_platform", "optimize_study"]

class InfeasibleProblem(InputError):
    """No motion from the start state keeps every limit (the solver proved it, or could not
    leave the infeasible region)."""


@dataclass(frozen=True)
class WindowStats:
    """One window's solve: the input span it saw and kept [s], the solver's verdict, iterations,
    final primal and dual infeasibility (the solver's KKT residual, scaled as it tests them),
    its cost (objective and regularisation terms of the window) and the wall time [s], of which
    ``evaluation_s`` in the stage's functions and derivatives and, for fatrop,
    ``search_direction_s`` in its Riccati recursions (None: not known)."""

    start_s: float
    kept_until_s: float
    seen_until_s: float
    status: str
    converged: bool
    iterations: int
    primal_infeasibility: float | None
    dual_infeasibility: float | None
    cost: float
    seconds: float
    evaluation_s: float | None = None
    search_direction_s: float | None = None


@dataclass(frozen=True, eq=False)
class OptimizeResult:
    """The optimum as a run (``run``: evaluated as ``workbench run`` evaluates any), its
    objective (``objective.objective_value`` of ``run``), the regularisation the solver added
    (jerk_weight x mean squared jerk), the windows' solves (those of a resumed run included),
    this call's time [s] and the file of its checkpoints (None without)."""

    run: RunResult
    spec: OptimizeSpec
    objective: float
    regularisation: float
    windows: tuple[WindowStats, ...]
    seconds: float
    code_path: str
    warm_start_objective: float
    checkpoint: Path | None = None

    @property
    def converged(self) -> bool:
        return all(w.converged for w in self.windows)

    def as_dict(self) -> dict:
        """solver.json: the objective, the regularisation, and the solver's statistics per window."""
        return {
            "solver": self.spec.solver,
            "reference": self.spec.reference,
            "code_path": self.code_path,
            "converged": self.converged,
            "objective": self.objective,
            "regularisation": self.regularisation,
            "warm_start_objective": self.warm_start_objective,
            "seconds": self.seconds,
            "tolerance": self.spec.solver_tolerance,
            "windows": [w.__dict__ for w in self.windows],
        }


# -- one window's problem ----------------------------------------------------------------------


class _Window:
    """The NLP of a window of ``n_samples`` samples from a given state (rest in the neutral pose,
    or where the previous window's kept part ends), built once and solved for every window of
    that size."""

    def __init__(self, stage: Stage, lower: np.ndarray, upper: np.ndarray, n_samples: int,
                 spec: OptimizeSpec, ocp_library=None):
        self.stage, self.n_samples, self.spec = stage, n_samples, spec
        nx, nu, nh = stage.n_states, stage.n_dofs, stage.n_legs
        n = n_samples - 1                                  # periods
        self.nz = nx + nu
        self.barrier = {} if spec.mu_init is None else {"mu_init": spec.mu_init}   # both solvers' option
        self.native = None if ocp_library is None else fatrop_native.FatropWindow(
            ocp_library, n_samples, nx, nu, nh, stage.constants, lower, upper)
        if self.native is not None:
            return
        w = ca.MX.sym("w", n * self.nz + nx)
        z = ca.reshape(w[:n * self.nz], self.nz, n)
        xk, uk, x_last = z[:nx, :], z[nx:, :], w[n * self.nz:]
        # parameters: start state, per sample reference (6) and weight (1), error factors, jerk weight
        pm = ca.MX.sym("p", nx + 7 * n_samples + 6 + 1)
        ref = ca.reshape(pm[nx:nx + 6 * n_samples], 6, n_samples)
        weight = pm[nx + 6 * n_samples:nx + 7 * n_samples].T
        factors, jerk_weight = pm[-7:-1] / n_samples, pm[-1]   # means over the window's samples
        constants = ca.repmat(ca.DM(stage.constants), 1, n)
        x_next, legs = stage.step.map(n)(xk, uk, constants)
        gaps = ca.horzcat(xk[:, 1:], x_last) - x_next
        g = ca.vertcat(gaps[:, 0], xk[:, 0] - pm[:nx], legs[:, 0],
                       ca.reshape(ca.vertcat(gaps[:, 1:], legs[:, 1:]), -1, 1))
        costs = stage.cost.map(n)(xk, uk, constants, ref[:, :n], weight[:, :n], ca.repmat(factors, 1, n),
                                  jerk_weight / n)
        f = ca.sum2(costs) + stage.terminal(x_last, stage.constants, ref[:, n], weight[:, n], factors)
        zero = np.zeros(nx)
        self.lbg = np.concatenate([zero, zero, lower, np.tile(np.concatenate([zero, lower]), n - 1)])
        self.ubg = np.concatenate([zero, zero, upper, np.tile(np.concatenate([zero, upper]), n - 1)])
        nlp = {"x": w, "p": pm, "f": f, "g": g}
        if spec.solver == "fatrop":
            options = {"structure_detection": "manual", "N": n, "nx": [nx] * (n + 1), "nu": [nu] * n + [0],
                       "ng": [nx + nh] + [nh] * (n - 1) + [0],
                       "fatrop": {"print_level": 0, "tol": spec.solver_tolerance,
                                  "max_iter": spec.max_iterations, **self.barrier}}
        else:
            shown = int(os.environ.get("WORKBENCH_IPOPT_PRINT", "0"))   # IPOPT's log, for diagnosis
            # constr_viol_tol: a converged window meets its constraints to the tolerance unscaled
            # too (IPOPT's default allows 1e-4 where the scaled error is below tol)
            options = {"ipopt": {"print_level": shown, "sb": "yes", "tol": spec.solver_tolerance,
                                 "constr_viol_tol": spec.solver_tolerance, "max_iter": spec.max_iterations,
                                 "bound_relax_factor": 0.0, "linear_solver": "mumps", **self.barrier},
                       "calc_lam_p": False, "no_nlp_grad": True,   # (each would differentiate the step again)
                       **_derivatives(stage, w, pm, g, (xk, uk, constants),
                                      (ref, weight, factors, jerk_weight), x_last)}
        self.solver = ca.nlpsol("optimum", spec.solver, nlp, {**options, "print_time": False})

    def pack(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """States (n_samples, nx) and controls (n_samples - 1, nu) -> the variable vector."""
        return np.concatenate([np.hstack([x[:-1], u]).ravel(), x[-1]])

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, nx = self.n_samples - 1, self.stage.n_states
        z = w[:n * self.nz].reshape(n, self.nz)
        return np.vstack([z[:, :nx], w[n * self.nz:]]), z[:, nx:]

    def solve(self, start: np.ndarray, ref: np.ndarray, weight: np.ndarray, factors: np.ndarray,
              guess: np.ndarray):
        """(variables, cost, the solve's ``WindowStats`` fields from its status on) from ``start``
        (nx,) for references ``ref`` (n_samples, 6) of weight ``weight`` (n_samples,)."""
        if self.native is not None:
            return self._solve_native(start, ref, weight, factors, guess)
        p = np.concatenate([start, ref.ravel(), weight, factors, [self.spec.jerk_weight]])
        t0 = time.perf_counter()
        out = self.solver(x0=guess, p=p, lbg=self.lbg, ubg=self.ubg)
        stats = self.solver.stats()
        iterations = stats.get("iterations", {})
        last = lambda key: float(iterations[key][-1]) if iterations.get(key) else None
        # the solution's own constraint violation (the recorded iterations' last inf_pr can be an
        # earlier iterate's: 1.4e-8 where IPOPT ends at 9e-11)
        g = np.asarray(out["g"]).ravel()
        inf_pr = float(max(np.max(self.lbg - g, initial=0.0), np.max(g - self.ubg, initial=0.0)))
        evaluation = sum(stats.get(f"t_wall_nlp_{f}", 0.0) for f in ("f", "g", "grad_f", "jac_g", "hess_l"))
        return np.asarray(out["x"]).ravel(), float(out["f"]), {
            "status": stats.get("return_status", "?"), "converged": bool(stats.get("success", False)),
            "iterations": int(stats.get("iter_count", -1)), "primal_infeasibility": inf_pr,
            "dual_infeasibility": last("inf_du"), "seconds": time.perf_counter() - t0,
            "evaluation_s": float(evaluation)}

    def _solve_native(self, start, ref, weight, factors, guess):
        """``solve`` by fatrop over the stage's compiled blocks (``fatrop_native``); the cost as the
        IPOPT transcription sums it (means over the window's samples and periods)."""
        stage, spec, n = self.stage, self.spec, self.n_samples - 1
        factors, jerk_weight = factors / self.n_samples, spec.jerk_weight / n
        x0, u0 = self.unpack(guess)
        t0 = time.perf_counter()
        x, u, status, iterations, inf_pr, inf_du, times = self.native.solve(
            start, ref, weight, factors, jerk_weight, x0, u0, spec.solver_tolerance, spec.max_iterations,
            self.barrier)
        constants = np.tile(stage.constants[:, None], (1, n))
        costs = stage.cost.map(n)(x[:-1].T, u.T, constants, ref[:-1].T, weight[None, :-1],
                                  np.tile(factors[:, None], (1, n)), jerk_weight)
        cost = float(ca.sum2(costs) + stage.terminal(x[-1], stage.constants, ref[-1], weight[-1], factors))
        return self.pack(x, u), cost, {
            "status": status, "converged": status == "Success", "iterations": iterations,
            "primal_infeasibility": inf_pr, "dual_infeasibility": inf_du, "seconds": time.perf_counter() - t0,
            "evaluation_s": times[1], "search_direction_s": times[0]}


def _derivatives(stage: Stage, w: ca.MX, pm: ca.MX, g: ca.MX, stages: tuple, cost_inputs: tuple,
                 x_last: ca.MX) -> dict:
    """IPOPT's ``jac_g`` and ``hess_lag`` of a window's NLP, assembled from the stage's own
    ``jacobian`` and ``hessian`` (one map each over the periods) and placed by index arrays.

    CasADi's differentiation of the whole NLP gives the same matrices, but through the Jacobians
    of a map of the step with respect to every input (the period and the sensors' coefficients
    too): 154 and 328 us per period for the Jacobian and the Hessian on the lap, against 15 and
    26 us for these, which halves IPOPT's time per iteration (MUMPS takes most of the rest).

    ``stages`` = (x (nx, n), u (nu, n), constants) of the periods, ``cost_inputs`` = (ref
    (6, n + 1), weight (1, n + 1), factors (6,), jerk_weight); w and g as ``_Window`` lays them out."""
    nx, nu, nh = stage.n_states, stage.n_dofs, stage.n_legs
    nz, n = nx + nu, stages[0].shape[1]
    gap_row = np.r_[0, 2 * nx + nh + (nx + nh) * np.arange(n - 1)]   # first row of each period's gaps
    # Jacobian: each period's block (gaps: minus the step's, legs: the step's), the identity of
    # the next state in the gaps, and that of the start state
    r, c = (np.array(i) for i in stage.jacobian_pattern.get_triplet())
    k = np.repeat(np.arange(n), r.size)
    rr, gap = np.tile(r, n), np.tile(r < nx, n)
    rows = [gap_row[k] + rr + np.where((k == 0) & ~gap, nx, 0),   # period 0's legs follow the start
            np.repeat(gap_row, nx) + np.tile(np.arange(nx), n), nx + np.arange(nx)]
    cols = [k * nz + np.tile(c, n), np.repeat(np.arange(1, n + 1) * nz, nx) + np.tile(np.arange(nx), n),
            np.arange(nx)]
    values = ca.vertcat(ca.vec(stage.jacobian.map(n)(*stages)) * ca.DM(np.where(gap, -1.0, 1.0)),
                        ca.DM.ones(nx * (n + 1)))
    jac = _placed(values, np.concatenate(rows), np.concatenate(cols), g.numel(), w.numel())
    # Hessian: block diagonal, a block per period (the step's curvature weighted by the gaps' and
    # legs' multipliers, and the cost's) and the terminal cost's
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.numel())
    period_rows = ca.horzcat(ca.vertcat(lam_g[:nx], lam_g[2 * nx:2 * nx + nh]),
                             ca.reshape(lam_g[2 * nx + nh:], nx + nh, n - 1))
    multipliers = period_rows * ca.DM(np.r_[-np.ones(nx), np.ones(nh)])   # g holds x_next - step
    ref, weight, factors, jerk_weight = cost_inputs
    blocks = stage.hessian.map(n)(*stages, multipliers, lam_f, ref[:, :n], weight[:, :n],
                                  ca.repmat(factors, 1, n), jerk_weight / n)
    x, scale = ca.SX.sym("x", nx), ca.SX.sym("scale")
    args = [ca.SX.sym(f"a{i}", stage.terminal.sparsity_in(i)) for i in range(1, stage.terminal.n_in())]
    curvature = ca.triu(ca.hessian(scale * stage.terminal(x, *args), x)[0])
    last = ca.Function("terminal_hessian", [x, scale, *args], [curvature])(
        x_last, lam_f, stage.constants, ref[:, n], weight[:, n], factors)
    r, c = (np.array(i) for i in stage.hessian_pattern.get_triplet())
    rt, ct = (np.array(i) + n * nz for i in last.sparsity().get_triplet())
    k = np.repeat(np.arange(n), r.size) * nz
    hess = _placed(ca.vertcat(ca.vec(blocks), last.nz[:]), np.r_[k + np.tile(r, n), rt],
                   np.r_[k + np.tile(c, n), ct], w.numel(), w.numel())
    return {"jac_g": ca.Function("nlp_jac_g", [w, pm], [g, jac], ["x", "p"], ["g", "jac_g_x"]),
            "hess_lag": ca.Function("nlp_hess_l", [w, pm, lam_f, lam_g], [hess],
                                    ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])}


def _placed(values: ca.MX, rows: np.ndarray, cols: np.ndarray, n_rows: int, n_cols: int) -> ca.MX:
    """The sparse matrix with ``values[i]`` at (``rows[i]``, ``cols[i]``) (no position twice)."""
    order = np.lexsort((rows, cols))                     # CasADi's nonzeros: column by column
    pattern = ca.Sparsity.triplet(n_rows, n_cols, rows[order].tolist(), cols[order].tolist())
    if pattern.nnz() != rows.size:
        raise AssertionError("a position of the assembled matrix is given twice")
    return ca.MX(pattern, values[order.tolist()])


@functools.lru_cache(maxsize=4)
def _window(stage: Stage, lower: tuple, upper: tuple, n_samples: int, spec: OptimizeSpec,
            ocp_library=None) -> _Window:
    return _Window(stage, np.array(lower), np.array(upper), n_samples, spec, ocp_library)


# -- the whole input ---------------------------------------------------------------------------


def _dof_motion(motion: PlatformMotion, dofs: tuple[str, ...]) -> tuple[np.ndarray, ...]:
    """(q, q', q'') (N, n_dofs) of ``dofs`` in a platform motion."""
    pick = lambda lin, ang: np.column_stack([np.hstack([lin, ang])[:, DOFS.index(d)] for d in dofs])
    return (pick(motion.position_m, motion.euler_rad), pick(motion.velocity_mps, motion.euler_rate_radps),
            pick(motion.acceleration_mps2, motion.euler_acc_radps2))


def covered_platform(study: Study):
    """The study's platform, built, if the transcription covers it (else InputError naming why)."""
    platform = study.platform.build()
    if not has_stage(getattr(platform, "kinematics", None)):
        raise InputError(f"{study.path}: optimize covers the parallel platforms (pneumatic 3-DOF, Stewart "
                         f"hexapod) and the serial robot, not '{study.platform.type}'")
    return platform


def optimize_study(study: Study, spec: OptimizeSpec, signal: MotionSignal | None = None,
                   progress=None, start: np.ndarray | None = None,
                   checkpoints: Path | None = None) -> OptimizeResult:
    """The optimal motion of ``study``'s platform on ``signal`` (default: the study's input),
    starting at rest in the neutral pose (``start``: another (q, q', q'') of the platform's degrees
    of freedom, the sensors' states zero); ``progress(done, total, what)`` after each window.

    ``checkpoints``: a folder where the windows solved so far are kept after each window
    (``OptimizeResult.checkpoint``, named by everything the solution depends on); a later call on
    the same problem goes on after the last of them. The caller deletes the file once it has
    what it needs.

    From rest in the neutral pose the problem is always feasible (staying there is a solution);
    from another start it may not be, nor a later window where an earlier one's preview was too
    short to brake in: InfeasibleProblem. A stop signal (SIGINT, SIGTERM) ends it with Interrupted
    wherever it lands: inside CasADi, inside a solve (IPOPT returns a failed status at the signal,
    the compiled fatrop driver ends its solve at its next evaluation), or between windows."""
    with interruptible():
        return _optimized(study, spec, signal, progress, start, checkpoints)


def _optimized(study: Study, spec: OptimizeSpec, signal: MotionSignal | None, progress,
               start: np.ndarray | None, checkpoints: Path | None) -> OptimizeResult:
    t_start = time.perf_counter()
    signal = study.load_signal() if signal is None else signal   # planned at its period
    if spec.window_s < signal.period_s * (1 - 1e-9):   # windows of no period each: a plan that sees nothing
        raise InputError(f"{study.path}: optimize.window_s: {spec.window_s:g} s is shorter than the "
                         f"{signal.period_s:g} s period the motion is planned at")
    platform = covered_platform(study)
    washout = run_study(study, signal, platform)        # the warm start (at the platform's period)
    dt, total = signal.period_s, signal.n_samples
    jerk = jerk_limits(platform)
    stage = chain_stage(study.platform, platform.kinematics, study.perception, study.cueing.gravity_mps2,
                        dt, derivatives="ocp" if spec.solver == "fatrop" else "stage", jerk_mps3=jerk)
    dofs, n = tuple(platform.kinematics.realised_dofs), stage.n_dofs
    finer = platform.control_period_s is not None and platform.control_period_s < dt * (1 - 1e-9)
    lower, upper = (tuple(b) for b in limit_bounds(platform, jerk=jerk is not None,
                                                   between_s=dt if finer else 0.0))
    keep = max(1, int(round(spec.window_s / dt)))        # periods each window keeps
    size = min(total, keep + int(round(spec.overlap_s / dt)) + 1)   # samples each window solves
    if size == total:
        keep = total - 1
    n_windows = 1 + max(0, -(-(total - size) // keep))

    if spec.reference == "vehicle":
        target = washout.vehicle_cues
        cues = signal.cues
    else:   # the washout's desired cues (at the platform's period), at the plan's samples
        target = washout.desired_cues
        cues = np.column_stack([np.interp(signal.t_s, washout.t_s, c) for c in target.T])
    ref = perceived_reference(study.perception, cues, dt)
    factors = error_weights(spec, study.perception)
    jets = (np.column_stack([np.interp(signal.t_s, washout.t_s, c) for c in j.T])
            for j in _planned_motion(platform, washout, dofs))
    guess_x, guess_u = _warm_start(stage, tuple(jets), dt)
    ocp_library = fatrop_native.library(stage.ocp) if spec.solver == "fatrop" else None
    if spec.solver == "fatrop" and ocp_library is None:   # no compiler: CasADi's plugin differentiates
        stage = chain_stage(study.platform, platform.kinematics, study.perception, study.cueing.gravity_mps2,
                            dt, derivatives="map", jerk_mps3=jerk)
    window = _window(stage, lower, upper, size, spec, ocp_library)

    x, u = guess_x.copy(), guess_u.copy()                # overwritten window by window
    x[0] = 0.0                                           # rest in the neutral pose
    if start is not None:
        x[0, :3 * n] = np.asarray(start, dtype=float).ravel()
    windows: list[WindowStats] = []
    s0, calls = 0, fatrop_native.kernel_calls()
    checkpoint = None
    if checkpoints is not None:
        problem = (optimum_key(study, signal), spec, None if start is None else x[0, :3 * n].tolist(),
                   _model_digest(stage))
        checkpoint = Path(checkpoints) / f"{hashlib.sha256(repr(problem).encode()).hexdigest()[:24]}.npz"
        saved = _resumed(checkpoint, x.shape, u.shape)
        if saved is not None:
            s0, x, u, guess_x, guess_u, windows = saved
            if progress is not None:
                progress(len(windows), n_windows, f"resumed after t = {signal.t_s[s0]:.1f} s ({checkpoint})")
    while True:
        span = np.arange(s0, s0 + size)
        real = span < total
        samples = np.minimum(span, total - 1)            # padding repeats the last sample, weight 0
        gu = guess_u[np.minimum(span[:-1], total - 2)] * real[1:, None]
        check_stop()                                     # a signal CasADi swallowed starts no solve
        solution, cost, verdict = window.solve(
            x[s0], ref[samples], real.astype(float), factors, window.pack(guess_x[samples], gu))
        check_stop()                                     # a solve ended by a signal is not kept
        status = verdict["status"]
        if not verdict["converged"] and status in ("Infeasible_Problem_Detected", "Restoration_Failed",
                                                   "LocalInfeasibility"):
            # a later window starts where the previous one's kept part ends: with too short a
            # preview that state may leave no room to brake, though the input has a solution
            cause = ("the limits cannot hold on this input" if s0 == 0 else
                     f"the previous window's kept motion ends there, and its {spec.overlap_s:g} s of "
                     "preview ([optimize] overlap_s) left it no room to brake; give the windows more "
                     "overlap")
            raise InfeasibleProblem(
                f"{study.path}: optimize: no motion from t = {signal.t_s[s0]:.2f} s keeps every "
                f"{platform.axis_kind} limit (the solver: {status}): {cause}")
        xs, us = window.unpack(solution)
        end = total - 1 if s0 + size >= total else s0 + keep       # the last sample kept
        x[s0:end + 1], u[s0:end] = xs[:end + 1 - s0], us[:end - s0]
        seen = min(s0 + size, total)                     # the solution beyond is the next guess
        guess_x[s0:seen], guess_u[s0:seen - 1] = xs[:seen - s0], us[:seen - 1 - s0]
        windows.append(WindowStats(float(signal.t_s[s0]), float(signal.t_s[end]), float(signal.t_s[seen - 1]),
                                   cost=cost, **verdict))
        if checkpoint is not None and end < total - 1:
            _keep(checkpoint, end, x, u, guess_x, guess_u, windows)
        if progress is not None:
            progress(len(windows), n_windows, f"window to t = {signal.t_s[end]:.1f} s: {status}")
        if end == total - 1:
            break
        s0 = end

    run_signal = washout.signal                          # at the platform's period, where it has one
    jets = _between(run_signal.t_s, signal.t_s, x[:, :3 * n], u)
    motion, tilt_rate, axes = planned_command(platform.kinematics, run_signal.t_s, *jets)
    solver_name = {"ipopt": "IPOPT (MUMPS)", "fatrop": "fatrop"}[spec.solver]
    where = ("compiled into fatrop's optimal-control interface" if window.native is not None else
             "compiled (external)" if stage.compiled else "in CasADi's virtual machine (no C++ compiler)")
    if spec.solver == "fatrop":
        where += (", BLASFEO's dgemm/dgemv kernels built for this CPU" if fatrop_native.kernel_calls() > calls
                  else ", the casadi wheel's generic BLASFEO")
    code_path = f"optimal control ({solver_name}), stage {where}"
    cueing = CueingResult(motion, target, channels={"tilt_euler_rate_radps": tilt_rate},
                          code_path={"cueing": code_path}, axes=axes)
    run = run_study(study, run_signal, platform, cueing=cueing, cueing_params=spec)
    regularisation = spec.jerk_weight * float(np.mean(np.sum(u**2, axis=1)))
    return OptimizeResult(run, spec, objective_value(run, spec), regularisation, tuple(windows),
                          time.perf_counter() - t_start, code_path, objective_value(washout, spec),
                          checkpoint)


def _model_digest(stage: Stage) -> str:
    """The stage's model as this code builds it (its step and costs, serialised): a checkpoint is
    resumed only by code that poses the same problem, not one whose kinematics or sensors differ."""
    digest = hashlib.sha256()
    for function in (stage.step_sx, stage.cost, stage.terminal):
        digest.update(function.serialize().encode())
    return digest.hexdigest()[:24]


def _keep(path: Path, s0: int, x, u, guess_x, guess_u, windows: list[WindowStats]) -> None:
    """The windows solved so far, for a resumed run (best effort: an unwritable folder only loses
    the resumption); written beside and renamed, so a kill leaves the last whole checkpoint."""
    write_atomically(path, lambda f: np.savez(f, s0=s0, x=x, u=u, guess_x=guess_x, guess_u=guess_u,
                                              windows=json.dumps([w.__dict__ for w in windows])), binary=True)


def _resumed(path: Path, x_shape: tuple, u_shape: tuple):
    """(s0, x, u, guess_x, guess_u, windows) of a checkpoint, or None (none, or not readable)."""
    try:
        with np.load(path) as saved:
            arrays = [saved[k] for k in ("x", "u", "guess_x", "guess_u")]
            windows = [WindowStats(**w) for w in json.loads(str(saved["windows"]))]
            s0 = int(saved["s0"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if [a.shape for a in arrays] != [x_shape, u_shape, x_shape, u_shape]:
        return None
    return (s0, *arrays, windows)


def _planned_motion(platform, washout: RunResult, dofs: tuple[str, ...]) -> tuple[np.ndarray, ...]:
    """(q, q', q'') (N, n_dofs) of the degrees of freedom the stage plans, as the washout moved
    them: the joints' offsets from home where the platform is planned in its joints (the motion
    its inverse kinematics made), else the commanded pose's."""
    if not planned_in_joints(platform.kinematics):
        return _dof_motion(washout.cueing.motion, dofs)
    m = washout.realisation.motion
    return m.position - np.array([a.rest for a in platform.axes]), m.velocity, m.acceleration


def _between(t_s: np.ndarray, t_plan_s: np.ndarray, jets: np.ndarray,
             jerk: np.ndarray) -> tuple[np.ndarray, ...]:
    """(q, q', q'') at the times ``t_s`` of a plan whose jets (N, 3 n) hold (q, q', q'') at
    ``t_plan_s`` (N,) and whose jerk (N - 1, n) is constant over each period: exact in between."""
    n = jerk.shape[1]
    k = np.clip(np.searchsorted(t_plan_s, t_s, side="right") - 1, 0, len(t_plan_s) - 2)
    tau = (t_s - t_plan_s[k])[:, None]
    q, dq, ddq, j = jets[k, :n], jets[k, n:2 * n], jets[k, 2 * n:], jerk[k]
    return (q + dq * tau + ddq * tau**2 / 2 + j * tau**3 / 6, dq + ddq * tau + j * tau**2 / 2, ddq + j * tau)


def _warm_start(stage: Stage, jets: tuple[np.ndarray, ...], dt: float) -> tuple[np.ndarray, np.ndarray]:
    """States (N, nx) and controls (N - 1, n_dofs): the washout's motion ``jets`` (q, q', q'') of
    the stage's degrees of freedom, sampled every ``dt`` (its jerk run through the stage from its
    first state, so that the sensors' states follow it), the solvers' first guess (only its start
    may differ from rest)."""
    q, dq, ddq = jets
    total = len(q)
    jerk = np.diff(ddq, axis=0) / dt
    x0 = np.zeros(stage.n_states)
    n = stage.n_dofs
    x0[:n], x0[n:2 * n], x0[2 * n:3 * n] = q[0], dq[0], ddq[0]
    constants = np.tile(stage.constants[:, None], (1, total - 1))
    states, _ = run_steps(stage.step, x0, (jerk.T, constants), total - 1)
    return np.vstack([x0, states.T]), jerk
