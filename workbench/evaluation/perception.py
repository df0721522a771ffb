"""Vestibular perception models and perception-based fidelity metrics.

Models (docs/reference.md §2):
- semicircular canals, angular velocity -> perceived angular velocity,
  T_A T_L s^2 / ((T_A s + 1)(T_L s + 1)(T_S s + 1)), T_L = 6.1 s roll, 5.3 s pitch, 10.2 s yaw,
  T_S = 0.1 s, T_A = 30 s (the form used after Reid & Nahon);
- otoliths, specific force -> perceived specific force (Young & Meiry),
  K (T_A s + 1) / ((T_L s + 1)(T_S s + 1)), K = 0.4, T_A = 13.2 s, T_L = 5.33 s, T_S = 0.66 s.
Thresholds (commonly quoted, unverified): 0.17 m/s^2 (x, y), 0.28 m/s^2 (z); 3.0, 3.6, 2.6 deg/s.

Both sensors start settled on the first sample (a rider sitting still before the run starts).
Perceived signals keep the sensors' gains, so a sustained 1 m/s^2 is perceived as 0.4 m/s^2 by
the vehicle's occupant and the simulator's rider alike: errors compare like with like.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from workbench.config import check_positive
from workbench.cueing.classical import Axes
from workbench.cueing.filters import FirstOrderHold, foh_advance_sx
from workbench.errors import InputError
from workbench.evaluation.fidelity import AXES, AxisFidelity, pearson
from workbench.steps import StepLoop, held_pairs

__all__ = ["CanalModel", "OtolithModel", "PerceptionMetrics", "PerceptionModel", "PerceptionResult",
           "Perceiver", "SensorModel", "evaluate_perception", "false_cues", "perceive",
           "perception_code_path", "perception_metrics", "sensor_model", "tilt_rate_above"]


@dataclass(frozen=True)
class CanalModel:
    """Semicircular canal of one axis: T_A T_L s^2 / ((T_A s + 1)(T_L s + 1)(T_S s + 1))."""

    t_l_s: float = 6.1    # T_L, the long time constant: factor T_L s / (T_L s + 1)
    t_s_s: float = 0.1    # T_S, the short time constant: factor 1 / (T_S s + 1)
    t_a_s: float = 30.0   # T_A, the adaptation time constant: factor T_A s / (T_A s + 1)

    def __post_init__(self) -> None:
        check_positive(self, "t_l_s", "t_s_s", "t_a_s")

    def transfer_function(self) -> tuple[np.ndarray, np.ndarray]:
        den = np.polymul(np.polymul([self.t_a_s, 1.0], [self.t_l_s, 1.0]), [self.t_s_s, 1.0])
        return np.array([self.t_a_s * self.t_l_s, 0.0, 0.0]), den


@dataclass(frozen=True)
class OtolithModel:
    """Otolith of one axis: K (T_A s + 1) / ((T_L s + 1)(T_S s + 1))."""

    gain: float = 0.4     # K, the steady-state gain (a sustained cue is perceived times K)
    t_a_s: float = 13.2   # T_A, the lead time constant: numerator T_A s + 1
    t_l_s: float = 5.33   # T_L, the long time constant: lag 1 / (T_L s + 1)
    t_s_s: float = 0.66   # T_S, the short time constant: lag 1 / (T_S s + 1)

    def __post_init__(self) -> None:
        check_positive(self, "gain", "t_a_s", "t_l_s", "t_s_s")

    def transfer_function(self) -> tuple[np.ndarray, np.ndarray]:
        return self.gain * np.array([self.t_a_s, 1.0]), np.polymul([self.t_l_s, 1.0], [self.t_s_s, 1.0])


@dataclass(frozen=True)
class CanalAxes:
    x: CanalModel = CanalModel(t_l_s=6.1)
    y: CanalModel = CanalModel(t_l_s=5.3)
    z: CanalModel = CanalModel(t_l_s=10.2)


@dataclass(frozen=True)
class OtolithAxes:
    x: OtolithModel = OtolithModel()
    y: OtolithModel = OtolithModel()
    z: OtolithModel = OtolithModel()


@dataclass(frozen=True)
class PerceptionModel:
    """Sensor models and perception thresholds per axis (x forward, y left, z up)."""

    canal: CanalAxes = field(default_factory=CanalAxes)   # semicircular canals per axis (angular velocity)
    otolith: OtolithAxes = field(default_factory=OtolithAxes)   # otoliths per axis (specific force)
    threshold_specific_force_mps2: Axes = Axes(0.17, 0.17, 0.28)
    threshold_angular_velocity_radps: Axes = Axes(math.radians(3.0), math.radians(3.6), math.radians(2.6))

    def __post_init__(self) -> None:
        for name in ("threshold_specific_force_mps2", "threshold_angular_velocity_radps"):
            if not all(v > 0 and math.isfinite(v) for v in getattr(self, name).as_array()):
                raise InputError(f"perception.{name} must be positive finite numbers")

    def sensors(self):
        """Transfer function of each cue axis, in ``AXES`` order."""
        o, c = self.otolith, self.canal
        return tuple(m.transfer_function() for m in (o.x, o.y, o.z, c.x, c.y, c.z))

    @property
    def thresholds(self) -> np.ndarray:
        """(6,) thresholds in ``AXES`` order [m/s^2, rad/s]."""
        return np.concatenate([self.threshold_specific_force_mps2.as_array(),
                               self.threshold_angular_velocity_radps.as_array()])


@dataclass(frozen=True, eq=False)
class SensorModel:
    """The six sensors of a perception model at one sample period, as one step function:
    ``step(x, (v_k, v_k+1) (12,), c) -> (x_next, y_k (6,))`` for the cues' deviations v from
    their first sample (inputs linear between samples, each sensor advanced exactly), with
    ``coefficients`` c (the sensors' first-order-hold matrices and output maps) and the static
    gains ``dc`` (6,) that add the settled response to the first sample. Sensor j's state is
    ``orders[j] + 1`` entries, its filter's and, last, the input it was last advanced to."""

    step: ca.Function
    coefficients: np.ndarray
    dc: np.ndarray
    n_states: int
    orders: tuple[int, ...]

    def held(self, x):
        """(6,) the input each sensor was last advanced to, in the (symbolic) state ``x``."""
        return ca.vertcat(*[x[int(i)] for i in np.cumsum([n + 1 for n in self.orders]) - 1])

    def shifted_step(self, xi, v, coefficients):
        """The step in states that hold no input: (xi_next, y_k (6,)) from xi_k (``sum(orders)``,
        symbolic) and the cues' deviations v_k (6,). Sensor j's filter state s advances as
        s_k+1 = Phi s_k + G0 v_k + G1 v_k+1 (inputs linear between samples), y_k = c s_k + d v_k;
        in xi_k = s_k - G1 v_k that is xi_k+1 = Phi xi_k + (Phi G1 + G0) v_k, y_k = c xi_k +
        (c G1 + d) v_k: the same sensors (``step``, evaluated here with v_k+1 = 0, on which xi_k+1
        does not depend), one state fewer each, at rest both zero."""
        zero, i, a = ca.DM.zeros(6), 0, 0
        g1, _ = self.step(ca.DM.zeros(self.n_states), ca.vertcat(zero, ca.DM.ones(6)), coefficients)
        states, filters = [], []
        for j, n in enumerate(self.orders):
            states += [xi[i:i + n] + g1[a:a + n] * v[j], v[j]]
            filters.append(slice(a, a + n))
            i, a = i + n, a + n + 1
        x_next, y = self.step(ca.vertcat(*states), ca.vertcat(v, zero), coefficients)
        return ca.vertcat(*[x_next[f] for f in filters]), y


@functools.lru_cache(maxsize=32)
def _sensor_step(orders: tuple[int, ...]) -> ca.Function:
    """The step of six sensors of state orders ``orders`` (their matrices are its inputs)."""
    x = ca.SX.sym("x", sum(n + 1 for n in orders))
    u = ca.SX.sym("u", 12)
    c = ca.SX.sym("c", sum((n + 1) ** 2 + 2 * n + 3 for n in orders))
    nxt, out, i, k = [], [], 0, 0
    for j, n in enumerate(orders):
        m = n + 1
        phi = ca.reshape(c[k:k + m * m], m, m)
        gam = c[k + m * m:k + m * m + m]
        cc = c[k + m * m + m:k + m * m + m + n]
        d, inv_dt = c[k + m * m + m + n], c[k + m * m + m + n + 1]
        k += m * m + 2 * n + 3
        xs = x[i:i + m]
        i += m
        nxt.append(foh_advance_sx(phi, gam, xs, u[j], u[6 + j], inv_dt))
        out.append(ca.dot(cc, xs[:-1]) + d * u[j])
    return ca.Function(f"sensors_{'_'.join(map(str, orders))}", [x, u, c],
                       [ca.vertcat(*nxt), ca.densify(ca.vertcat(*out))])


@functools.lru_cache(maxsize=32)
def sensor_model(model: PerceptionModel, period_s: float) -> SensorModel:
    """``SensorModel`` of ``model`` at ``period_s``."""
    from scipy.signal import tf2ss

    orders, coefficients, dc = [], [], []
    for num, den in model.sensors():
        num, den = np.atleast_1d(np.asarray(num, float)), np.atleast_1d(np.asarray(den, float))
        a, b, c, d = tf2ss(num, den)
        foh = FirstOrderHold(a, b[:, 0], period_s)
        orders.append(a.shape[0])
        coefficients += [foh.phi.ravel(order="F"), foh.gamma[:, 0], c[0], [d[0, 0], 1.0 / period_s]]
        dc.append(num[-1] / den[-1] if den[-1] != 0 else 0.0)
    step = _sensor_step(tuple(orders))
    return SensorModel(step, np.concatenate(coefficients), np.array(dc), step.numel_in(0), tuple(orders))


@functools.lru_cache(maxsize=32)
def _sensor_loop(step: ca.Function):
    return StepLoop(step)


def perception_code_path(model: PerceptionModel, period_s: float) -> str:
    """Which implementation runs the sensors (``steps.StepLoop.code_path``)."""
    return f"sensor step, {_sensor_loop(sensor_model(model, period_s).step).code_path}"


def perceive(model: PerceptionModel, cues: np.ndarray, period_s: float) -> np.ndarray:
    """(N, 6) cues (fx, fy, fz [m/s^2], wx, wy, wz [rad/s]) -> (N, 6) perceived cues, each sensor
    settled on the first sample (compiled, ``SensorModel``)."""
    cues = np.asarray(cues, dtype=float)
    return Perceiver(model, period_s, cues[0])(cues, last=True)


class Perceiver:
    """The six sensors of ``model`` at ``period_s`` over a run given block by block, settled on
    the run's ``first`` sample (6,): ``perceiver(block (n, 6), last) -> (n, 6)`` perceived cues.
    The sensors advance from a sample to the next with both (inputs linear between samples), so
    a block's last sample is perceived now and advanced past with the next block."""

    def __init__(self, model: PerceptionModel, period_s: float, first: np.ndarray):
        self.sensors = sensor_model(model, period_s)
        self.loop = _sensor_loop(self.sensors.step)
        self.first = np.array(first, dtype=float)
        self._x, self._held = np.zeros(self.sensors.n_states), None

    def __call__(self, cues: np.ndarray, last: bool) -> np.ndarray:
        """(n, 6) perceived cues of the run's next n samples ``cues``; ``last``: the run ends here."""
        held = self._held is not None
        n = len(cues) + held
        deviations = np.empty((n + 1, 6))   # from the first sample; row k with row k + 1: held_pairs
        if held:
            deviations[0] = self._held
        np.subtract(cues, self.first, out=deviations[held:n])
        u = held_pairs(deviations)          # row k: (v_k, v_k+1), the last (v_n-1, v_n-1)
        c = self.sensors.coefficients
        if last:
            _, y = self.loop.run(self._x, u, c)
        else:   # the block's last sample's output now, its advance with the next block's first
            self._x, y_ahead = self.loop.run(self._x, u[:-1], c)
            y = np.vstack([y_ahead, self.loop.run(self._x, u[-1:], c)[1]])
            self._held = deviations[n - 1].copy()
        y = y[held:]
        y += self.sensors.dc * self.first
        return y


@dataclass(frozen=True)
class PerceptionMetrics(AxisFidelity):
    """``AxisFidelity`` of the simulator's perceived cue (reproduced) against the vehicle's
    (desired), per axis, and two shares of the samples:

    error_above_threshold_share: where |perceived error| > threshold.
    false_cue_share: where the simulator cue is perceived (above threshold) while the vehicle's
    is not, or both are perceived with opposite signs.
    """

    error_above_threshold_share: float
    false_cue_share: float

    def as_dict(self) -> dict:   # of any object with these figures (evaluation.running's too)
        return {**AxisFidelity.as_dict(self), "error_above_threshold_share": self.error_above_threshold_share,
                "false_cue_share": self.false_cue_share}


def perception_metrics(model: PerceptionModel, vehicle_perceived: np.ndarray, sim_perceived: np.ndarray,
                       period_s: float) -> tuple[PerceptionMetrics, ...]:
    """Metrics per axis. Specific-force axes compare deviations from the first sample (the rest
    cue), so gravity does not count as a perceived cue."""
    out = []
    thresholds = model.thresholds
    for j, axis in enumerate(AXES):
        v, s = vehicle_perceived[:, j], sim_perceived[:, j]
        # the delay, computed when read, from the cues as perceived: a constant shift does not
        # move a centred cross-correlation, so no shifted copy is kept
        signals = (v, s, period_s)
        if j < 3:
            v, s = v - v[0], s - s[0]
        th = thresholds[j]
        err = s - v
        out.append(PerceptionMetrics(
            axis, float(np.sqrt(np.mean(err**2))), pearson(v, s),
            signals=signals, error_above_threshold_share=float(np.mean(np.abs(err) > th)),
            false_cue_share=float(np.mean(false_cues(v, s, th)))))
    return tuple(out)


def false_cues(vehicle: np.ndarray, simulator: np.ndarray, threshold) -> np.ndarray:
    """Where the simulator's perceived cue is above ``threshold`` while the vehicle's is not, or
    both are with opposite signs (bool, the cues' shape)."""
    sim_felt, veh_felt = np.abs(simulator) > threshold, np.abs(vehicle) > threshold
    return sim_felt & (~veh_felt | (np.sign(simulator) != np.sign(vehicle)))


def tilt_rate_above(model: PerceptionModel, tilt_rate_radps: np.ndarray) -> np.ndarray:
    """(N, 2) where the tilt-coordination rate (roll, pitch) exceeds the canal threshold."""
    th = model.threshold_angular_velocity_radps
    return np.abs(tilt_rate_radps[:, :2]) > np.array([th.x, th.y])


def tilt_rate_above_threshold_share(model: PerceptionModel, tilt_rate_radps: np.ndarray) -> dict[str, float]:
    """Share of samples where the tilt-coordination rate exceeds the canal threshold (roll, pitch)."""
    above = tilt_rate_above(model, tilt_rate_radps)
    return {"roll": float(np.mean(above[:, 0])), "pitch": float(np.mean(above[:, 1]))}


@dataclass(frozen=True, eq=False)
class PerceptionResult:
    """Perceived cues (N, 6) of the vehicle's occupant (unscaled vehicle cues) and of the rider
    (cues felt on the simulator's motion), their metrics, and the share of time the tilt rate is
    above the canal threshold."""

    vehicle: np.ndarray
    simulator: np.ndarray
    metrics: tuple[PerceptionMetrics, ...]
    tilt_rate_above_threshold_share: dict[str, float]


def evaluate_perception(model: PerceptionModel, vehicle_cues: np.ndarray, felt_cues: np.ndarray,
                        tilt_rate_radps: np.ndarray, period_s: float,
                        vehicle_perceived: np.ndarray | None = None) -> PerceptionResult:
    """Both sets of cues (N, 6) through the perception model, compared (``perception_metrics``);
    ``vehicle_perceived``: the vehicle's perceived cues where already known."""
    pv = perceive(model, vehicle_cues, period_s) if vehicle_perceived is None else vehicle_perceived
    ps = perceive(model, felt_cues, period_s)
    return PerceptionResult(pv, ps, perception_metrics(model, pv, ps, period_s),
                            tilt_rate_above_threshold_share(model, tilt_rate_radps))
