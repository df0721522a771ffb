"""One sample period of a parallel platform's chain as a CasADi function: the model that the
offline optimum (``problem``) and the MPC cueing (``cueing.mpc``) both optimise over.

State x = (q, q', q'' of the platform's degrees of freedom (``realised_dofs``, n_dofs each), the
six perception sensors' states); control u = q''' (the jerk, constant over the period, so q, q'
and q'' follow exactly). The sensors' states are their filters', shifted by each input's direct
share (``SensorModel.shifted_step``: one state fewer per sensor than holding its input, 24
instead of 30 on the 3-DOF), except in the MPC's stage (``derivatives="none"``): its QP takes the
perceived cues as a linear map of the state, so each sensor there also holds its last input.
The legs come from the platform's own one-sample model (``kinematics.symbolic``, the model
``run`` evaluates; a platform planned in its joints gives ``symbolic_joints``: its degrees of
freedom are the joints' offsets from home, its legs the joints, its felt cues by forward
kinematics); the sensors are the step
``perception.sensor_model`` gives ``perceive``, fed with the felt cues' deviation from those at
rest in the neutral pose (the run's start, as ``perceive`` settles them on the first sample).

The period and the sensors' coefficients are inputs (``constants``), so one compiled library
serves every sample rate and perception model, and a grid of unequal periods (the MPC's) is one
map of the same function.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from workbench import native
from workbench.cueing.base import PlatformMotion
from workbench.evaluation.limits import AxisLimits
from workbench.evaluation.perception import sensor_model
from workbench.platforms.base import DOFS

__all__ = ["LIMIT_SHRINK", "TRACKED_MARGIN", "Stage", "braking_rate", "chain_stage", "has_stage",
           "jerk_limits", "jets_command", "limit_bounds", "planned_command", "planned_in_joints",
           "planning_limits"]

LIMIT_SHRINK = 1e-7
"""The limits the solvers hold, inside the platform's by this share of each (the evaluation
counts a sample beyond a limit from 1e-9 of it; a solution meets its constraints to round-off)."""

TRACKED_MARGIN = 0.01
"""The share of every limit the optimum keeps free behind a jerk-limited tracker (the MPC keeps
``limit_margin`` at its later nodes): at a limit the tracker changes its own target (no
acceleration at the velocity limit, a stop at the range's ends), so a plan that rides a limit is
followed with a gap. On a 4 s test drive (50 Hz, 20 m/s^3): gaps up to 1.8 cm with the limits
held exactly, 1e-8 m with 1, 2 or 5 % kept free."""


@dataclass(frozen=True, eq=False)
class Stage:
    """The chain over one sample period.

    step(x, u, constants) -> (x_next, legs (``n_legs``): lengths, rates, accelerations at the
    period's end (3 n_axes), and for a jerk-limited stage (``jerk_mps3``) each axis' mean jerk over
    the period and its braking rate at the end, v + a |a| / 2j (the rate once the acceleration is
    brought to zero at the jerk limit): 5 n_axes), ``constants`` = (period [s], the sensors'
    coefficients, the jerk limits of a jerk-limited stage), compiled where a
    compiler is found (``compiled``); ``step_sx``: the same as an SX function (for derivatives);
    pose(z) -> (legs, felt cues (6,)) of the jets z = (q, q', q''), the stage's kinematics, and
    ``felt_at_rest`` (6,) its felt cues at rest in the neutral pose (what the sensors subtract);
    ``constants_at(period_s)``: the constants of another period;
    ``perceived_map``: in the MPC's stage (its sensors holding their inputs) the rider's
    perceived cues (6,) as a linear map of the state, perceived_map @ x; None in the others,
    whose perceived cues also depend on the felt cues of x;
    cost(x, u, constants, ref (6), weight (1), error_factors (6), jerk_weight (1)) and
    terminal(x, constants, ref, weight, error_factors): a sample's terms of the cost;
    jacobian(x, u, constants) -> the nonzeros of d(x_next, legs)/d(x, u) (pattern
    ``jacobian_pattern``), hessian(x, u, constants, multipliers (n_states + n_legs), cost
    multiplier, ref, weight, error_factors, jerk_weight) -> the nonzeros of the upper triangle
    of the Hessian in (x, u) of multipliers . (x_next, legs) + cost multiplier x cost (pattern
    ``hessian_pattern``): the stage's part of an NLP's derivatives; ``ocp``: the same functions in
    the layout of fatrop's optimal-control interface (``_ocp_functions``; built for
    ``derivatives="ocp"`` only)."""

    step: ca.Function
    step_sx: ca.Function
    pose: ca.Function
    felt_at_rest: np.ndarray
    constants: np.ndarray
    perceived_map: np.ndarray | None
    cost: ca.Function
    terminal: ca.Function
    jacobian: ca.Function
    jacobian_pattern: ca.Sparsity
    hessian: ca.Function
    hessian_pattern: ca.Sparsity
    n_dofs: int
    n_states: int
    n_legs: int
    compiled: bool
    perception: object
    jerk_mps3: tuple[float, ...] | None = None
    ocp: tuple[ca.Function, ...] = ()

    def constants_at(self, period_s: float) -> np.ndarray:
        """The ``constants`` input of a stage of ``period_s`` [s]."""
        return np.r_[period_s, sensor_model(self.perception, period_s).coefficients, self.jerk_mps3 or ()]


def planned_in_joints(kinematics) -> bool:
    """Whether a platform's stage plans its joints (``symbolic_joints``, the serial robot's
    ``JointSpace``) rather than its pose (``symbolic``, the parallel platforms)."""
    return hasattr(kinematics, "symbolic_joints")


def has_stage(kinematics) -> bool:
    """Whether a platform's kinematics give a stage (``_stage``) at all, in its pose or its joints."""
    return hasattr(kinematics, "symbolic") or planned_in_joints(kinematics)


def _jets(values, dofs: tuple[str, ...]):
    """The platform's degree-of-freedom vector -> (linear (3,), angular (3,)) with zeros elsewhere."""
    full = [ca.SX(0)] * 6
    for j, dof in enumerate(dofs):
        full[DOFS.index(dof)] = values[j]
    return ca.vertcat(*full[:3]), ca.vertcat(*full[3:])


def _stage(name: str, kinematics, perception, gravity_mps2: float, period_s: float,
           derivatives: str, jerk_mps3: tuple[float, ...] | None) -> Stage:
    dofs = tuple(kinematics.realised_dofs)
    sensors = sensor_model(perception, period_s)
    held = derivatives == "none"      # the MPC's QP takes the perceived cues linear in the state
    n, nc = len(dofs), sensors.coefficients.size
    ns = sensors.n_states if held else sum(sensors.orders)
    x, u = ca.SX.sym("x", 3 * n + ns), ca.SX.sym("u", n)
    constants = ca.SX.sym("constants", 1 + nc + len(jerk_mps3 or ()))
    dt, coefficients = constants[0], constants[1:1 + nc]
    values = np.r_[period_s, sensors.coefficients, jerk_mps3 or ()]
    q, dq, ddq, xs = x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:]
    qn = q + dt * dq + dt**2 / 2 * ddq + dt**3 / 6 * u
    dqn = dq + dt * ddq + dt**2 / 2 * u
    ddqn = ddq + dt * u
    z = ca.SX.sym("z", 3 * n)
    if planned_in_joints(kinematics):
        legs, felt = kinematics.symbolic_joints(z[:n], z[n:2 * n], z[2 * n:], gravity_mps2)
    else:
        (p, e), (v, w), (a, wd) = (_jets(z[k * n:(k + 1) * n], dofs) for k in range(3))
        legs, felt = kinematics.symbolic(p, v, a, e, w, wd, gravity_mps2)
    pose = ca.Function(f"{name}_pose", [z], [ca.densify(legs), felt])
    f0 = np.array(pose(np.zeros(3 * n))[1]).ravel()
    jets_next = ca.vertcat(qn, dqn, ddqn)
    z_next = ca.SX.sym("z_next", 3 * n)                 # stands for jets_next until differentiated
    legs, felt = pose(z_next)
    legs_now, felt_now = pose(x[:3 * n])
    if jerk_mps3 is not None:
        na = legs.numel() // 3
        acc_now, rate, acc = legs_now[2 * na:], legs[na:2 * na], legs[2 * na:]
        legs = ca.vertcat(legs, (acc - acc_now) / dt, braking_rate(rate, acc, constants[1 + nc:]))
    perceived_map = None
    if held:
        inputs = sensors.held(xs)
        xs_next, _ = sensors.step(xs, ca.vertcat(inputs, felt - f0), coefficients)
        _, perceived = sensors.step(xs, ca.vertcat(inputs, inputs), coefficients)
        perceived_map = np.array(ca.evalf(ca.substitute(ca.jacobian(perceived, x), constants, ca.DM(values))))
    else:
        xs_next, perceived = sensors.shifted_step(xs, felt_now - f0, coefficients)
    lifted = ca.vertcat(qn, dqn, ddqn, xs_next, ca.densify(legs))   # in (x, u, z_next)
    through = _Through(z_next, jets_next)
    outputs = through.substitute(lifted)
    nx = x.numel()
    step = ca.Function(name, [x, u, constants], [outputs[:nx], outputs[nx:]])
    ref, weight, factors, jerk_weight = (ca.SX.sym(s, k) for s, k in
                                         (("ref", 6), ("weight", 1), ("factors", 6), ("jerk_weight", 1)))
    error = weight * ca.dot(factors, (perceived - ref) ** 2)
    stage_cost = error + jerk_weight * ca.sumsqr(u)
    cost = ca.Function("stage_cost", [x, u, constants, ref, weight, factors, jerk_weight], [stage_cost])
    terminal = ca.Function("terminal_cost", [x, constants, ref, weight, factors], [error])
    xu = ca.vertcat(x, u)
    jac = through.jacobian(lifted, xu)
    jacobian = ca.Function(f"{name}_jacobian", [x, u, constants], [jac.nz[:]])
    multipliers, cost_multiplier = ca.SX.sym("multipliers", outputs.numel()), ca.SX.sym("cost_multiplier")
    lagrangian = ca.dot(multipliers, lifted) + cost_multiplier * stage_cost
    hess = ca.triu(through.hessian(lagrangian, xu)[0])
    hessian = ca.Function(f"{name}_hessian", [x, u, constants, multipliers, cost_multiplier, ref, weight,
                                              factors, jerk_weight], [hess.nz[:]])
    ocp = ()
    if derivatives == "map":      # built only here: the Jacobian of the reverse mode is large
        library = (step, step.jacobian(), step.forward(1), step.reverse(1), step.reverse(1).jacobian())
    elif derivatives == "ocp":
        ocp = _ocp_functions(x, u, constants, lifted, outputs, through, stage_cost, error, lagrangian,
                             (multipliers, cost_multiplier), (ref, weight, factors, jerk_weight))
        library = (step,)
    else:
        library = {"stage": (step, jacobian, hessian), "none": (step,)}[derivatives]
    compiled = compile_functions(name, library)
    external = (lambda f: f) if compiled is None else (lambda f: compiled.get(f.name(), f))
    return Stage(external(step), step, pose, f0, values, perceived_map, cost, terminal, external(jacobian),
                 jac.sparsity(), external(hessian), hess.sparsity(), n, nx, legs.numel(),
                 compiled is not None, perception, jerk_mps3, ocp)


@dataclass(frozen=True)
class _Through:
    """Derivatives in the stage's variables v of expressions in (v, z_next), where the symbol
    z_next stands for the jets at the period's end, ``jets_next`` (linear in v): the kinematics
    are differentiated in their 3 n_dofs jets, then mapped by d jets_next / dv, instead of
    through every variable of v (the 3-DOF's Lagrangian Hessian: 19,000 operations instead of
    32,000), and z_next is substituted in the results."""

    z_next: ca.SX
    jets_next: ca.SX

    def substitute(self, expressions):
        return ca.substitute(expressions, self.z_next, self.jets_next)

    def jacobian(self, f, v):
        """d f / d v."""
        return self.substitute(ca.jacobian(f, v) + ca.mtimes(ca.jacobian(f, self.z_next),
                                                               ca.jacobian(self.jets_next, v)))

    def hessian(self, f, v):
        """(Hessian, gradient) in v of the scalar f."""
        jn = ca.jacobian(self.jets_next, v)
        h_vv, g_v = ca.hessian(f, v)
        h_nn, g_n = ca.hessian(f, self.z_next)
        cross = ca.mtimes(ca.jacobian(g_v, self.z_next), jn)
        hess = h_vv + cross + cross.T + ca.mtimes([jn.T, h_nn, jn])
        return self.substitute(hess), self.substitute(g_v + ca.mtimes(jn.T, g_n))


def _ocp_functions(x, u, constants, lifted, outputs, through, stage_cost, error, lagrangian,
                   lagrangian_inputs, cost_inputs) -> tuple[ca.Function, ...]:
    """The stage in the layout of fatrop's optimal-control interface (``fatrop_ocp.cpp``), each
    stage's variables ordered z = (u, x), every matrix dense and column-major:
    optimal_ocp_step(x, u, constants) -> (x_next, legs); optimal_ocp_jacobian(x, u, constants)
    -> ((x_next, legs), their Jacobian in z); optimal_ocp_hessian(x, u, constants, multipliers,
    cost multiplier s, ref, weight, factors, jerk_weight) -> (the Hessian in z of multipliers .
    (x_next, legs) + s cost, its gradient); optimal_ocp_cost(x, u, constants, ref, weight,
    factors, jerk_weight, s) -> (s cost, its gradient in z); optimal_ocp_terminal(x, constants,
    ref, weight, factors, s) -> (s terminal cost, its gradient and Hessian in x)."""
    ref, weight, factors, _ = cost_inputs
    z, scale = ca.vertcat(u, x), ca.SX.sym("scale")
    hess, grad = through.hessian(lagrangian, z)
    terminal_hess, terminal_grad = ca.hessian(scale * error, x)
    dense = ca.densify
    return (
        ca.Function("optimal_ocp_step", [x, u, constants], [outputs[:x.numel()], outputs[x.numel():]]),
        ca.Function("optimal_ocp_jacobian", [x, u, constants], [outputs, dense(through.jacobian(lifted, z))]),
        ca.Function("optimal_ocp_hessian", [x, u, constants, *lagrangian_inputs, *cost_inputs],
                    [dense(hess), dense(grad)]),
        ca.Function("optimal_ocp_cost", [x, u, constants, *cost_inputs, scale],
                    [scale * stage_cost, dense(ca.gradient(scale * stage_cost, z))]),
        ca.Function("optimal_ocp_terminal", [x, constants, ref, weight, factors, scale],
                    [scale * error, dense(terminal_grad), dense(terminal_hess)]),
    )


def compile_functions(name: str, functions) -> dict[str, ca.Function] | None:
    """``functions`` compiled into one library (cached on disk by its generated code), each loaded
    as an external function, by name (an external finds its derivatives in the library by their
    names: CasADi's ``jac_``, ``fwd1_``, ``adj1_`` functions); None without a compiler
    (``native.mode() == "off"`` included)."""
    if native.mode() == "off":
        return None
    generator = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for function in functions:
        generator.add(function)
    # native builds C++: the generated C's symbols keep C linkage for ``external`` to find them
    source = native.write_source(f'extern "C" {{\n{generator.dump()}\n}}\n', f"{name}.c")
    if source is None:
        return None
    library = native.shared_library(source / f"{name}.c", ("-O1",), name=name)
    return None if library is None else {f.name(): ca.external(f.name(), str(library)) for f in functions}


_STAGES: dict[str, Stage] = {}


def chain_stage(platform_spec, kinematics, perception, gravity_mps2: float, period_s: float,
                derivatives: str = "stage", jerk_mps3: tuple[float, ...] | None = None) -> Stage:
    """The stage of a platform (its spec ``platform_spec``, built as ``kinematics``) with the
    rider's ``perception`` models at ``period_s`` [s], built once per process for each.
    ``derivatives``: what its compiled library holds beside the step: "stage" its ``jacobian`` and
    ``hessian`` (IPOPT's derivatives, assembled by ``problem``), "map" the derivatives CasADi's
    differentiation of a map of the step asks for (its Jacobian, first-order forward and reverse
    modes and the Jacobian of the reverse mode: fatrop's), "none" nothing (the MPC differentiates
    its kinematics apart), "ocp" the step and, uncompiled, ``Stage.ocp`` (``fatrop_native`` builds
    them into its solver). ``jerk_mps3``: each axis' jerk limit [units/s^3] (inf: none), for a
    stage whose legs also give their mean jerks and braking rates."""
    if derivatives not in ("stage", "map", "ocp", "none"):
        raise ValueError(f"derivatives: 'stage', 'map', 'ocp' or 'none', not {derivatives!r}")
    jerk_mps3 = None if jerk_mps3 is None else tuple(float(j) for j in jerk_mps3)
    key = repr((platform_spec, perception, gravity_mps2, period_s, derivatives, jerk_mps3))
    if key not in _STAGES:
        if len(_STAGES) >= 8:
            _STAGES.clear()
        name = f"optimal_stage_{platform_spec.type}_{derivatives}{'' if jerk_mps3 is None else '_jerk'}"
        _STAGES[key] = _stage(name, kinematics, perception, gravity_mps2, period_s, derivatives, jerk_mps3)
    return _STAGES[key]


def planning_limits(platform) -> tuple[AxisLimits, ...]:
    """Per axis, the limits a planned motion keeps: the axis' own and, where a jerk-limited
    tracker follows the plan (``[tracking] tracker = "ruckig"``), the tracker's (the tighter of
    each, and its jerk limit): a plan inside them is one the tracker follows without a gap."""
    own = tuple(a.limits for a in platform.axes)
    if not _tracked(platform):
        return own
    tracking = platform.tracking
    jerks = lambda *values: min((j for j in values if j is not None), default=None)
    return tuple(AxisLimits(max(a.min_position, t.min_position), min(a.max_position, t.max_position),
                            min(a.max_velocity, t.max_velocity), min(a.max_acceleration, t.max_acceleration),
                            jerks(a.max_jerk, t.max_jerk)) for a, t in zip(own, tracking.limits, strict=True))


def _tracked(platform) -> bool:
    """Whether a jerk-limited tracker follows the platform's plans (``[tracking]``)."""
    tracking = getattr(platform, "tracking", None)
    return tracking is not None and tracking.tracker != "ideal"


def limit_bounds(platform, jerk: bool = False, between_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of (lengths, rates, accelerations) of every axis (``planning_limits``), inside the
    limits by LIMIT_SHRINK; ``jerk``: for a jerk-limited platform, those of a jerk-limited stage's
    legs (``Stage``: the mean jerks and braking rates follow), every one TRACKED_MARGIN inside
    behind a jerk-limited tracker (a platform with jerk limits of its own, the serial robot, keeps
    LIMIT_SHRINK). ``between_s``: the plan's period where the platform runs at a finer one (a
    robot planned at 50 Hz, run every 4 ms): between two of the plan's samples a joint's velocity
    can overshoot its values there by up to j dt^2 / 2 and its position by a dt^2 / 2 (the
    extremum where the acceleration or velocity crosses zero), so those bounds are held that much
    further inside."""
    lim, jerks = planning_limits(platform), jerk_limits(platform)
    with_jerk = jerk and jerks is not None
    share = TRACKED_MARGIN if with_jerk and _tracked(platform) else LIMIT_SHRINK
    vel, acc = (np.array([getattr(x, k) for x in lim]) for k in ("max_velocity", "max_acceleration"))
    over_v = over_q = np.zeros(len(lim))                # what can overshoot between the plan's samples
    if between_s:
        jerk_max = np.inf if jerks is None else jerks
        over_v = np.minimum(jerk_max * between_s / 2, acc) * between_s
        over_q = acc * between_s**2 / 2
    rates = np.r_[(1 - share) * vel - over_v, (1 - share) * acc]
    upper = np.r_[[x.max_position - share * x.half_range for x in lim] - over_q, rates]
    lower = np.r_[[x.min_position + share * x.half_range for x in lim] + over_q, -rates]
    if with_jerk:
        velocity = slice(len(lim), 2 * len(lim))
        lower = np.r_[lower, -(1 - share) * jerks, lower[velocity]]
        upper = np.r_[upper, (1 - share) * jerks, upper[velocity]]
    return lower, upper


def braking_rate(rate, acceleration, jerk):
    """v + a |a| / 2j: the rate an axis at rate v and acceleration a reaches once a is brought to
    zero at the jerk limit j (what a jerk-limited tracker's safety filter checks); numpy arrays or
    CasADi expressions."""
    return rate + acceleration * abs(acceleration) / (2 * jerk)


def jerk_limits(platform) -> np.ndarray | None:
    """Every axis' limit on its mean jerk over a sample period, (a[k+1] - a[k]) / dt as the
    evaluation counts it (``planning_limits``; inf for an axis without one), or None where no
    axis has a jerk limit."""
    jerk = [x.max_jerk for x in planning_limits(platform)]
    return None if all(j is None for j in jerk) else np.array([np.inf if j is None else j for j in jerk])


def jets_command(t_s: np.ndarray, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
                 dofs: tuple[str, ...]) -> tuple[PlatformMotion, np.ndarray]:
    """A command that moves ``dofs`` as (q, q', q'') (N, n_dofs each) and no other, and its
    channel ``tilt_euler_rate_radps`` (N, 3): every rotation of an optimised motion is its own
    choice, none a filter's high-pass part."""
    full = [np.zeros((len(t_s), 6)) for _ in range(3)]
    for j, d in enumerate(dofs):
        for f, series in zip(full, (q, dq, ddq), strict=True):
            f[:, DOFS.index(d)] = series[:, j]
    (p, e), (v, w), (a, wd) = ((f[:, :3], f[:, 3:]) for f in full)
    tilt_rate = np.zeros((len(t_s), 3))
    tilt_rate[:, :2] = w[:, :2]
    return PlatformMotion(t_s, p, v, a, e, w, wd), tilt_rate


def planned_command(kinematics, t_s: np.ndarray, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray):
    """A plan of the stage's degrees of freedom ((N, n_dofs) q, q', q'') as (the command, its
    ``tilt_euler_rate_radps`` channel (N, 3), the axes' motion where the platform is planned in
    its joints (``JointSpace.planned``: the command is then the head path it makes), else None)."""
    if planned_in_joints(kinematics):
        return kinematics.planned(t_s, q, dq, ddq)
    return (*jets_command(t_s, q, dq, ddq, tuple(kinematics.realised_dofs)), None)
