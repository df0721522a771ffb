"""CasADi model of a parallel platform's chain (classical washout -> platform legs -> felt
cues), for gradient refinement of tuned parameters with IPOPT and, compiled, for long runs.

The model is the numpy simulation's recursion, sample by sample, with the tuned parameters as
symbols:
- the filters' exact first-order-hold matrices Phi(p), Gamma(p) come from a scaling-and-squaring
  Taylor matrix exponential (``expm``; CasADi has no symbolic expm), equal to scipy's to round-off;
- the tilt coordination uses the same jet functions as the simulation (``cueing.classical``);
- the rotational channel repeats the simulation's implicit Euler-rate solve exactly;
- the platform is its kinematics' own ``symbolic`` model of one sample (the 3-DOF platform: the
  joint-plane constraints by a fixed number of Newton steps and their exact derivatives; the
  hexapod: the very leg formulas its numpy run evaluates).
tests/test_refine.py and tests/test_compiled_chain.py check that model and simulation agree.

Scope (``covers``): the classical washout on a parallel platform whose kinematics have a
symbolic model (pneumatic 3-DOF, Stewart hexapod), ideal tracking, no tilt-rate limit, no input
limiting; objectives ``*.rms_error``. The serial robot's chain has no model here: its IK solves
a bounded least-squares problem every period and brakes joints jerk-limited, so the run is not a
smooth function of the parameters.
"""

from __future__ import annotations

import math
import shutil
from dataclasses import dataclass

import casadi as ca
import numpy as np

from workbench import native
from workbench.cueing.classical import tilt_jets
from workbench.errors import InputError
from workbench.evaluation.perception import PerceptionModel
from workbench.ops import CasadiOps
from workbench.rotations import euler_rates_sx, rotation_zyx_sx
from workbench.sources.motion import MotionSignal
from workbench.steps import InPlaceCall
from workbench.study import Study

__all__ = ["ChainModel", "CompiledChain", "PARAMETER_PATHS", "covers", "expm"]


def covers(study: Study) -> str | None:
    """None if the model covers ``study``, else the reason why not (for the user)."""
    kinematics = getattr(study.platform.build(), "kinematics", None)
    if study.cueing.algorithm != "classical" or not hasattr(kinematics, "symbolic"):
        return (f"the CasADi model covers the classical washout on a parallel platform (pneumatic 3-DOF, "
                f"Stewart hexapod), not '{study.cueing.algorithm}' cueing on '{study.platform.type}' (a "
                "serial robot's IK solves a bounded least-squares problem every period and brakes joints "
                "jerk-limited: no gradient to follow)")
    c = study.cueing
    if math.isfinite(c.tilt.max_rate_radps) or study.platform.tracking.tracker != "ideal":
        return "the CasADi model covers ideal tracking without a tilt-rate limit"
    limits = np.concatenate([c.specific_force.limit_mps2.as_array(),
                             c.angular_velocity.limit_radps.as_array()])
    if np.isfinite(limits).any():
        return "the CasADi model covers unlimited (only scaled) input cues"
    return None


def expm(m, squarings: int = 8, order: int = 12):
    """exp(M) by scaling and squaring with a Taylor series; numpy arrays or CasADi matrices.

    Accurate to round-off for ||M|| up to ~2^squarings / 4 (the washout filters' M = A dt have
    norms well below 1 at any sensible sample rate)."""
    mm = ca.mtimes if isinstance(m, (ca.SX, ca.MX, ca.DM)) else np.matmul
    n = m.shape[0]
    eye = ca.DM.eye(n) if isinstance(m, (ca.SX, ca.MX, ca.DM)) else np.eye(n)
    a = m / 2.0**squarings
    term, total = eye, eye
    for k in range(1, order + 1):
        term = mm(term, a) / k
        total = total + term
    for _ in range(squarings):
        total = mm(total, total)
    return total


def _foh(a, b, dt):
    """(Phi, Gamma) of ``filters.FirstOrderHold`` for one input, symbolic or numeric."""
    n = a.shape[0]
    big = ca.SX.zeros(n + 2, n + 2)
    big[:n, :n] = a
    big[:n, n] = b
    big[n, n + 1] = 1.0
    e = expm(big * dt)
    return e[: n + 1, : n + 1], e[: n + 1, n + 1]


def _companion_sym(den):
    """``filters.companion`` for a symbolic monic denominator (list highest power first)."""
    n = len(den) - 1
    a = ca.SX.zeros(n, n)
    for i in range(n - 1):
        a[i, i + 1] = 1.0
    for j in range(n):
        a[n - 1, j] = -den[n - j]
    b = ca.SX.zeros(n, 1)
    b[n - 1] = 1.0
    return a, b


# Parameters the model can take as symbols (paths as in study files and [tune] sections).
PARAMETER_PATHS = tuple(
    [f"cueing.specific_force.scale.{a}" for a in "xyz"]
    + [f"cueing.angular_velocity.scale.{a}" for a in "xyz"]
    + [f"cueing.translational.{a}.{f}" for a in "xyz" for f in ("zeta", "omega_n_radps", "omega_b_radps")]
    + [f"cueing.tilt.{a}.{f}" for a in "xy" for f in ("zeta", "omega_n_radps")]
    + [f"cueing.rotational.{a}.{f}" for a in "xyz" for f in ("zeta", "omega_n_radps")]
)


@dataclass
class _Values:
    """The cueing parameters, each a CasADi symbol expression or a number."""

    kf: list
    kw: list
    trans: list  # [(zeta, wn, wb)] x, y, z
    tilt: list   # [(zeta, wn)] x, y
    rot: list    # [(zeta, wn)] x, y, z


class ChainModel:
    """Symbolic run of ``study`` on ``signal``; parameter p[i] sets every path of ``groups[i]``."""

    def __init__(self, study: Study, signal: MotionSignal, groups):
        groups = tuple((g,) if isinstance(g, str) else tuple(g) for g in groups)
        for path in (p for g in groups for p in g):
            if path not in PARAMETER_PATHS:
                raise InputError(f"refine: parameter '{path}' is not in the CasADi model "
                                 "(supported: cueing filter frequencies, dampings and scale factors)")
        reason = covers(study)
        if reason is not None:
            raise InputError(f"refine: {reason}")
        self.study, self.signal, self.groups = study, signal, groups
        self.kinematics = study.platform.build().kinematics
        self.n_legs = len(self.kinematics.actuator_names)
        self.p = ca.SX.sym("p", len(groups))
        self.values = self._values()
        self._build()

    def _value(self, path, default):
        for i, group in enumerate(self.groups):
            if path in group:
                return self.p[i]
        return default

    def _values(self) -> _Values:
        c = self.study.cueing
        v = lambda path, default: self._value(path, default)
        kf = [v(f"cueing.specific_force.scale.{a}", getattr(c.specific_force.scale, a)) for a in "xyz"]
        kw = [v(f"cueing.angular_velocity.scale.{a}", getattr(c.angular_velocity.scale, a)) for a in "xyz"]
        trans = [tuple(v(f"cueing.translational.{a}.{f}", getattr(getattr(c.translational, a), f))
                       for f in ("zeta", "omega_n_radps", "omega_b_radps")) for a in "xyz"]
        tilt = [tuple(v(f"cueing.tilt.{a}.{f}", getattr(getattr(c.tilt, a), f))
                      for f in ("zeta", "omega_n_radps")) for a in "xy"]
        rot = [tuple(v(f"cueing.rotational.{a}.{f}", getattr(getattr(c.rotational, a), f))
                     for f in ("zeta", "omega_n_radps")) for a in "xyz"]
        return _Values(kf, kw, trans, tilt, rot)

    # -- the model --------------------------------------------------------------------------

    def _build(self) -> None:
        s, val = self.study, self.values
        dt = self.signal.period_s
        g = s.cueing.gravity_mps2
        # Filters: (Phi, Gamma) per channel from the symbolic parameters.
        self._tilt_foh = [_foh(*_companion_sym([1.0, 2 * z * w, w * w]), dt) for z, w in val.tilt]
        self._rot_foh = [_foh(*_companion_sym([1.0, 2 * z * w, w * w]), dt) for z, w in val.rot]
        trans_dens = [[1.0, 2 * z * w + wb, w * w + 2 * z * w * wb, w * w * wb] for z, w, wb in val.trans]
        self._trans_dens = trans_dens
        self._trans_foh = [_foh(*_companion_sym(d), dt) for d in trans_dens]

        # One step k -> k+1. State: tilt (2x3), rot (3x3), v_prev (3), trans (3x4).
        xt = [ca.SX.sym(f"xt{j}", 3) for j in range(2)]
        xr = [ca.SX.sym(f"xr{j}", 3) for j in range(3)]
        vprev = ca.SX.sym("vprev", 3)
        xa = [ca.SX.sym(f"xa{j}", 4) for j in range(3)]
        f0, f1n, w0, w1n = (ca.SX.sym(n, 3) for n in ("f0", "f1", "w0", "w1"))
        first, last = ca.SX.sym("first"), ca.SX.sym("last")
        g_rest = ca.DM([0.0, 0.0, g])

        def shaped(f, w):
            fs = ca.vertcat(*[g_rest[i] + val.kf[i] * (f[i] - g_rest[i]) for i in range(3)])
            ws = ca.vertcat(*[val.kw[i] * w[i] for i in range(3)])
            return fs, ws

        fs0, ws0 = shaped(f0, w0)
        fs1, ws1 = shaped(f1n, w1n)

        def tilt_at(states, fs):
            jets = []
            for j, (z_, w_) in enumerate(val.tilt):
                z, dz = states[j][0], states[j][1]
                w2 = w_ * w_
                ddz = fs[j] - 2 * z_ * w_ * dz - w2 * z
                jets.append((w2 * z / g, w2 * dz / g, w2 * ddz / g))
            return tilt_jets(*jets, s.cueing.tilt, CasadiOps)  # (roll, pitch) jets

        def foh_next(foh, x, u_next, u_now):
            phi, gam = foh
            nxt = ca.mtimes(phi, x) + gam * ((u_next - u_now) / dt)
            return ca.vertcat(nxt[:-1], u_next)

        roll0, pitch0 = tilt_at(xt, fs0)
        xt_next = [foh_next(self._tilt_foh[j], xt[j], fs1[j], fs0[j]) for j in range(2)]
        roll1, pitch1 = tilt_at(xt_next, fs1)

        # Rotational channel, exactly as ClassicalWashout._rotational_high_pass.
        dz = ca.vertcat(*[xr[j][1] for j in range(3)])
        u = ca.vertcat(*[xr[j][2] for j in range(3)])
        two_zw = ca.vertcat(*[2 * z_ * w_ for z_, w_ in val.rot])
        w2 = ca.vertcat(*[w_ * w_ for _, w_ in val.rot])
        rate = u - two_zw * dz - w2 * ca.vertcat(*[xr[j][0] for j in range(3)])
        guess = dz + dt * rate
        u_next = euler_rates_sx(roll1[0] + guess[0], pitch1[0] + guess[1], ws1)
        for _ in range(2):
            x_next = [foh_next(self._rot_foh[j], xr[j], u_next[j], u[j]) for j in range(3)]
            u_next = euler_rates_sx(roll1[0] + x_next[0][1], pitch1[0] + x_next[1][1], ws1)
        v = (u_next - u) / dt
        xr_next = [foh_next(self._rot_foh[j], xr[j], u_next[j], u[j]) for j in range(3)]
        v_mid = ca.if_else(last > 0.5, vprev, ca.if_else(first > 0.5, v, 0.5 * (vprev + v)))
        acc_h = v_mid - w2 * dz - two_zw * rate

        euler = ca.vertcat(roll0[0] + dz[0], pitch0[0] + dz[1], dz[2])
        euler_rate = ca.vertcat(roll0[1] + rate[0], pitch0[1] + rate[1], rate[2])
        euler_acc = ca.vertcat(roll0[2] + acc_h[0], pitch0[2] + acc_h[1], acc_h[2])
        euler1 = ca.vertcat(roll1[0] + xr_next[0][1], pitch1[0] + xr_next[1][1], xr_next[2][1])

        a2_0 = ca.mtimes(rotation_zyx_sx(euler[0], euler[1], euler[2]), fs0) - g_rest
        a2_1 = ca.mtimes(rotation_zyx_sx(euler1[0], euler1[1], euler1[2]), fs1) - g_rest
        pos, vel, acc = [], [], []
        xa_next = []
        for j in range(3):
            x = xa[j]
            den = trans_dens[j]
            pos.append(x[1])
            vel.append(x[2])
            acc.append(a2_0[j] - (den[3] * x[0] + den[2] * x[1] + den[1] * x[2]))
            xa_next.append(foh_next(self._trans_foh[j], x, a2_1[j], a2_0[j]))

        legs, felt = self.kinematics.symbolic(ca.vertcat(*pos), ca.vertcat(*vel), ca.vertcat(*acc), euler,
                                              euler_rate, euler_acc, g)
        state = ca.vertcat(*xt, *xr, vprev, *xa)
        state_next = ca.vertcat(*xt_next, *xr_next, v, *xa_next)
        inputs = ca.vertcat(f0, f1n, w0, w1n, first, last)
        out = ca.vertcat(legs, felt, fs0, ws0)
        step = ca.Function("step", [state, inputs, self.p], [state_next, out])
        self.step = step
        n = self.signal.n_samples
        f, w = self.signal.specific_force_mps2, self.signal.angular_velocity_radps
        nxt = lambda arr: np.vstack([arr[1:], arr[-1:]])
        flags = np.zeros((n, 2))
        flags[0, 0] = 1.0
        flags[-1, 1] = 1.0
        self._inputs = ca.DM(np.hstack([f, nxt(f), w, nxt(w), flags]).T)
        # Initial state: rest filters holding the first inputs (as FirstOrderHold.run starts).
        f_first, w_first = ca.SX.sym("f_first", 3), ca.SX.sym("w_first", 3)
        fs_init, ws_init = shaped(f_first, w_first)
        roll_t, pitch_t = tilt_at([ca.vertcat(0, 0, fs_init[0]), ca.vertcat(0, 0, fs_init[1])], fs_init)
        u_init = euler_rates_sx(roll_t[0], pitch_t[0], ws_init)
        a2_init = ca.mtimes(rotation_zyx_sx(roll_t[0], pitch_t[0], 0.0), fs_init) - g_rest
        x0 = ca.vertcat(0, 0, fs_init[0], 0, 0, fs_init[1],
                        *[ca.vertcat(0, 0, u_init[j]) for j in range(3)], ca.SX.zeros(3),
                        *[ca.vertcat(0, 0, 0, a2_init[j]) for j in range(3)])
        self.initial_state = ca.Function("x0", [f_first, w_first, self.p], [x0])
        self._x0 = self.initial_state(f[0], w[0], self.p)
        # The horizon is one mapaccum node over an MX parameter vector (an SX graph of N steps
        # would be N times the step's size).
        x0_fn = ca.Function("x0", [self.p], [self._x0])
        self.pm = ca.MX.sym("p", len(self.groups))
        _, outputs = step.mapaccum("run", n)(x0_fn(self.pm), self._inputs, ca.repmat(self.pm, 1, n))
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
        vehicle = np.hstack([self.signal.specific_force_mps2, self.signal.angular_velocity_radps]).T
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
        """Perceived simulator cues less their settled start value, (6, N): the sensors' response
        C x + D (u - u0) to the felt cue's deviation (``filters.simulate_transfer_function``)."""
        from scipy.signal import tf2ss

        from workbench.cueing.filters import FirstOrderHold

        dt = self.signal.period_s
        n = self.signal.n_samples
        rows = []
        for j, (num, den) in enumerate(model.sensors()):
            a, b, c, d = tf2ss(num, den)
            foh = FirstOrderHold(a, b[:, 0], dt)
            phi, gam = ca.DM(foh.phi), ca.DM(foh.gamma)
            x = ca.SX.sym("x", a.shape[0] + 1)
            uu = ca.SX.sym("u", 2)  # (u[k], u[k+1])
            nxt = ca.mtimes(phi, x) + gam * ((uu[1] - uu[0]) / dt)
            step = ca.Function("sensor", [x, uu], [ca.vertcat(nxt[:-1], uu[1]), ca.mtimes(ca.DM(c), x[:-1])])
            u = felt[j, :] - felt[j, 0]
            _, y = step.mapaccum("sensor_run", n)(ca.DM.zeros(a.shape[0] + 1),
                                                  ca.vertcat(u, ca.horzcat(u[:, 1:], u[:, -1])))
            rows.append(y + float(d[0, 0]) * u)
        return ca.vertcat(*rows)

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


class CompiledChain:
    """The model's step for the study's own (fixed) parameters, run over a signal in chunks that
    carry the state, each chunk's loop compiled to C (CasADi JIT): the fast path of a parallel
    platform's chain.

    ``run(signal)`` returns (N, 3 n + 12) for n legs: leg positions (n) [m], velocities (n)
    [m/s], accelerations (n) [m/s^2], felt specific force and angular velocity (6), desired cues
    (6); ``n_legs`` and ``n_outputs`` say the sizes. Chunking only
    bounds memory; the result equals the one-shot run (and the simulation, to ~1e-12).
    Scope as ``ChainModel``: ideal tracking, no tilt-rate limit, no input limiting. ``jit=None``
    compiles when gcc is on the PATH (about 0.6 s once) and otherwise runs CasADi's virtual machine.

    The chunk function reads and writes numpy buffers in place (``steps.InPlaceCall``): CasADi's
    column-major (14, chunk) input matrix is a C-ordered (chunk, 14) array, one sample per row,
    and likewise the (chunk, n_outputs) outputs, so nothing is converted per chunk.
    """

    N_INPUTS = 14

    def __init__(self, study: Study, period_s: float, jit: bool | None = None, chunk: int = 4096):
        probe = MotionSignal.at_rest(period_s, period_s, study.cueing.gravity_mps2)
        model = ChainModel(study, probe, ())
        x = ca.MX.sym("x", model.step.size1_in(0))
        u = ca.MX.sym("u", self.N_INPUTS, chunk)
        states, outputs = model.step.mapaccum("run", chunk)(x, u, ca.DM.zeros(0, chunk))
        if jit is None:   # compile when there is a C compiler, else CasADi's virtual machine
            jit = native.mode() != "off" and shutil.which("gcc") is not None
        # Compiled, the whole chunk loop is C: no per-step call overhead.
        opts = ({"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O3"], "verbose": False}}
                if jit else {})
        run = ca.Function("run_chunk", [x, u], [states[:, -1], outputs], opts)
        self.compiled, self.period_s, self.chunk = jit, float(period_s), chunk
        self.initial_state = model.initial_state
        self.n_legs, self.n_outputs = model.n_legs, 3 * model.n_legs + 12
        self._run = InPlaceCall(run)

    def _chunks(self, signal: MotionSignal, out: np.ndarray | None = None):
        """Run chunk by chunk, yielding (first index, outputs view); into ``out`` (N, n_outputs)
        where given."""
        if abs(signal.period_s - self.period_s) > 1e-9 * self.period_s:
            raise InputError(f"compiled chain: built for {self.period_s} s, "
                             f"signal sampled every {signal.period_s} s")
        f, w = signal.specific_force_mps2, signal.angular_velocity_radps
        n, chunk, run = signal.n_samples, self.chunk, self._run
        (x, inputs), (x_next, outputs) = run.inputs, run.outputs
        u = inputs.T   # (chunk, 14): one sample per row
        x[:] = np.asarray(self.initial_state(f[0], w[0], np.zeros(0))).ravel()
        for k0 in range(0, n, chunk):
            m = min(chunk, n - k0)
            # Columns: f[k], f[k+1], w[k], w[k+1] (the last sample is its own successor), first, last;
            # a short last chunk repeats its last sample to fill the chunk.
            for col, arr in ((0, f), (6, w)):
                u[:m, col:col + 3] = arr[k0:k0 + m]
                u[:m - 1, col + 3:col + 6] = arr[k0 + 1:k0 + m]
                u[m - 1, col + 3:col + 6] = arr[min(k0 + m, n - 1)]
            u[m:] = u[m - 1]
            u[:, 12] = 0.0
            u[:, 13] = 0.0
            if k0 == 0:
                u[0, 12] = 1.0
            if k0 + m == n:
                u[m - 1:, 13] = 1.0
            direct = out is not None and m == chunk
            y = out[k0:k0 + chunk] if direct else outputs.T   # (chunk, n_outputs)
            run.bind_output(1, y.T)
            run()
            x[:] = x_next
            if out is not None and not direct:
                out[k0:k0 + m] = y[:m]
            yield k0, y[:m]

    def stream(self, signal: MotionSignal):
        """Yield (first sample index, outputs (n, n_outputs)) chunk by chunk; memory O(chunk). Each yielded
        array is a fresh copy."""
        for k0, part in self._chunks(signal):
            yield k0, part.copy()

    def run(self, signal: MotionSignal) -> np.ndarray:
        out = np.empty((signal.n_samples, self.n_outputs))
        for _ in self._chunks(signal, out):
            pass
        return out
