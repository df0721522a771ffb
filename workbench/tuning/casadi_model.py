"""CasADi model of a parallel platform's chain (classical washout -> platform legs -> felt
cues), for gradient refinement of tuned parameters with IPOPT.

The model is the chain's own definition, sample by sample, with the tuned parameters as
symbols:
- the washout is its one recursion (``cueing.classical_step``: exact first-order-hold filters
  whose matrices are Taylor matrix exponentials of the parameters, the tilt coordination with its
  angle and rate limits, the implicit Euler-rate solve, the input limits);
- the platform is its kinematics' own ``symbolic`` model of one sample (the 3-DOF platform: the
  joint-plane constraints solved in closed form and their exact derivatives; the
  hexapod: the very leg formulas its numpy run evaluates).
tests/test_refine.py and tests/test_compiled_chain.py check that model and simulation agree.

Scope (``covers``): the classical washout on a parallel platform whose kinematics have a
symbolic model (pneumatic 3-DOF, Stewart hexapod), ideal tracking; objectives ``*.rms_error``.
The serial robot's chain has no model here: its IK solves a bounded least-squares problem every
period and brakes joints jerk-limited, so the run is not a smooth function of the parameters.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from workbench.cueing import classical_step as cs
from workbench.errors import InputError
from workbench.evaluation.perception import PerceptionModel
from workbench.sources.motion import MotionSignal
from workbench.study import Study

__all__ = ["ChainModel", "PARAMETER_PATHS", "chain_functions", "covers"]


def covers(study: Study) -> str | None:
    """None if the model covers ``study``, else the reason why not (for the user)."""
    kinematics = getattr(study.platform.build(), "kinematics", None)
    if study.cueing.algorithm != "classical" or not hasattr(kinematics, "symbolic"):
        return (f"the CasADi model covers the classical washout on a parallel platform (pneumatic 3-DOF, "
                f"Stewart hexapod), not '{study.cueing.algorithm}' cueing on '{study.platform.type}' (a "
                "serial robot's IK solves a bounded least-squares problem every period and brakes joints "
                "jerk-limited: no gradient to follow)")
    if study.platform.tracking.tracker != "ideal":
        return "the CasADi model covers ideal tracking (the legs follow their references)"
    return None


# Parameters the model can take as symbols (paths as in study files and [tune] sections).
PARAMETER_PATHS = tuple(f"cueing.{path}" for path in cs.PARAMETERS[:-1])


def chain_functions(study: Study):
    """(coefficients, initial, step) of the chain on ``study``'s platform: the washout's
    (``classical_step.washout_functions``) with the step extended by the kinematics,
    step(x, u, c) -> (x_next, (legs: lengths, rates, accelerations (3 n), felt cues (6), shaped
    vehicle cues (6)))."""
    tilt = study.cueing.tilt
    coefficients, initial, washout = cs.washout_functions(tilt.mode, np.isfinite(tilt.max_angle_rad),
                                                          np.isfinite(tilt.max_rate_radps))
    kinematics = study.platform.build().kinematics
    x, u, c = (ca.SX.sym(name, washout.numel_in(i)) for i, name in enumerate(("x", "u", "c")))
    x_next, y = washout(x, u, c)
    o = cs.OUTPUTS
    jets = ("position_m", "velocity_mps", "acceleration_mps2", "euler_rad", "euler_rate_radps",
            "euler_acc_radps2")
    legs, felt = kinematics.symbolic(*(y[o[k]] for k in jets), study.cueing.gravity_mps2)
    step = ca.Function(f"chain_{study.platform.type}_{washout.name()}", [x, u, c],
                       [x_next, ca.densify(ca.vertcat(legs, felt, y[o["shaped_cues"]]))])
    return coefficients, initial, step


def _parameters(study: Study, period_s: float) -> np.ndarray:
    return cs.parameter_vector(study.cueing, period_s)


class ChainModel:
    """Symbolic run of ``study`` on ``signal``; parameter p[i] sets every path of ``groups[i]``."""

    def __init__(self, study: Study, signal: MotionSignal, groups):
        groups = tuple((g,) if isinstance(g, str) else tuple(g) for g in groups)
        for path in (p for g in groups for p in g):
            if path not in PARAMETER_PATHS:
                raise InputError(f"refine: parameter '{path}' is not in the CasADi model "
                                 "(supported: the classical washout's scale factors, limits and filters)")
        reason = covers(study)
        if reason is not None:
            raise InputError(f"refine: {reason}")
        self.study, self.signal, self.groups = study, signal, groups
        self.kinematics = study.platform.build().kinematics
        self.n_legs = len(self.kinematics.actuator_names)
        self.p = ca.SX.sym("p", len(groups))
        self._build()

    def _build(self) -> None:
        defaults = _parameters(self.study, self.signal.period_s)
        entries = [next((self.p[i] for i, g in enumerate(self.groups) if path in g), defaults[k])
                   for k, path in enumerate(PARAMETER_PATHS)]
        coefficients, initial, step = chain_functions(self.study)
        c = coefficients(ca.vertcat(*entries, defaults[-1]))
        f, w = self.signal.specific_force_mps2, self.signal.angular_velocity_radps
        n = self.signal.n_samples
        start = ca.Function("start", [self.p], [initial(f[0], w[0], c), c])
        # The horizon is one mapaccum node over an MX parameter vector (an SX graph of N steps
        # would be N times the step's size).
        self.pm = ca.MX.sym("p", len(self.groups))
        x0, cm = start(self.pm)
        _, outputs = step.mapaccum("run", n)(x0, ca.DM(cs.step_inputs(f, w).T), ca.repmat(cm, 1, n))
        self.outputs = outputs  # (3 n_legs + 6 felt + 6 desired, N) in pm
        self.run = ca.Function("run_outputs", [self.pm], [outputs])

    # -- objective and constraints ---------------------------------------------------------

    def felt(self):
        n = 3 * self.n_legs
        return self.outputs[n:n + 6, :]

    def desired(self):
        n = 3 * self.n_legs
        return self.outputs[n + 6:n + 12, :]

    def legs(self):
        """(position, rate, acceleration) rows, each (n_legs, N)."""
        o, n = self.outputs, self.n_legs
        return o[0:n, :], o[n:2 * n, :], o[2 * n:3 * n, :]

    def rms_objective(self, metric: str, weights: dict[str, float],
                      perception: PerceptionModel | None = None):
        """Weighted per-axis RMS error, for metric 'vehicle.rms_error', 'fidelity.rms_error' or
        'perception.rms_error' (as ``tuning.evaluate.metric_values`` computes it)."""
        felt = self.felt()
        n = self.signal.n_samples
        vehicle = self.signal.cues.T
        if metric == "vehicle.rms_error":
            ref, got = ca.DM(vehicle), felt
        elif metric == "fidelity.rms_error":
            ref, got = self.desired(), felt
        elif metric == "perception.rms_error":
            from workbench.evaluation.perception import perceive

            model = perception or self.study.perception
            pv = perceive(model, vehicle.T, self.signal.period_s).T
            ref, got = ca.DM(pv - np.vstack([pv[:3, :1], np.zeros((3, 1))])), self._perceived(felt, model)
        else:
            raise InputError(f"refine: objective '{metric}' is not smooth; use an rms_error metric")
        axes = ("fx", "fy", "fz", "wx", "wy", "wz")
        total = 0
        for j, axis in enumerate(axes):
            wgt = weights.get(axis, 0.0)
            if wgt:
                total = total + wgt * ca.sqrt(ca.sum2((got[j, :] - ref[j, :]) ** 2) / n + 1e-30)
        return total

    def _perceived(self, felt, model: PerceptionModel):
        """Perceived simulator cues less their settled start value, (6, N): the sensors' step
        (``perception.sensor_model``, the one ``perceive`` runs) on the felt cues' deviation."""
        from workbench.evaluation.perception import sensor_model

        sensors = sensor_model(model, self.signal.period_s)
        n = self.signal.n_samples
        u = felt - ca.repmat(felt[:, 0], 1, n)
        _, y = sensors.step.mapaccum("sensor_run", n)(ca.DM.zeros(sensors.n_states),
                                                      ca.vertcat(u, ca.horzcat(u[:, 1:], u[:, -1])),
                                                      ca.repmat(ca.DM(sensors.coefficients), 1, n))
        return y

    def limit_aggregates(self, beta: float = 1000.0):
        """Smooth upper bounds of max |stroke| / limit, max |rate| / limit, max |acc| / limit per
        actuator: log-sum-exp with sharpness beta, >= the true maximum by at most ln(N) / beta
        (0.9 % for 6000 samples), so aggregate <= 1 implies every sample inside its limit."""
        pos, rate, acc = self.legs()
        rest = self.kinematics.rest_actuator_m
        out = []
        for j, lim in enumerate(self.study.platform.limits):
            for series, limit in ((pos[j, :] - rest[j], lim.half_range), (rate[j, :], lim.max_velocity),
                                  (acc[j, :], lim.max_acceleration)):
                y = ca.sqrt(series**2 + 1e-12) / limit
                top = ca.mmax(y)  # shift for overflow; the log-sum-exp's gradient is unchanged by it
                out.append(top + ca.log(ca.sum2(ca.exp(beta * (y - top)))) / beta)
        return ca.vertcat(*out)
