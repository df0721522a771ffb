"""Vestibular models (docs/reference.md §2) and perception metrics."""

import math

import casadi as ca
import numpy as np
import pytest
from scipy import signal as sps

from workbench.cueing.filters import simulate_transfer_function
from workbench.evaluation.fidelity import estimate_delay_s
from workbench.evaluation.perception import (
    CanalModel,
    OtolithModel,
    PerceptionModel,
    perceive,
    perception_metrics,
    sensor_model,
)
from workbench.omct import fundamental

DT = 0.01


def _sine_gain(model, omega, n_periods=20, settle_s=150.0):
    num, den = model.transfer_function()
    length = n_periods * 2 * np.pi / omega
    t = np.arange(0, settle_s + length + DT, DT)
    u = np.sin(omega * t)
    y = simulate_transfer_function(num, den, u, DT, settled=False)
    return abs(fundamental(t, y, omega, settle_s, length) / fundamental(t, u, omega, settle_s, length))


@pytest.mark.parametrize("model", [CanalModel(t_l_s=6.1), CanalModel(t_l_s=10.2), OtolithModel()],
                         ids=["canal-roll", "canal-yaw", "otolith"])
@pytest.mark.parametrize("omega", [0.05, 1.0, 10.0])
def test_simulated_sine_gain_equals_the_transfer_function(model, omega):
    # Tolerance 0.2 %: at 10 rad/s and 100 Hz, linear interpolation of the sampled sine alone
    # attenuates its fundamental by 1 - sinc^2(w dt / 2) = 0.08 %.
    num, den = model.transfer_function()
    expected = abs(np.polyval(num, 1j * omega) / np.polyval(den, 1j * omega))
    assert _sine_gain(model, omega) == pytest.approx(expected, rel=2e-3)


def test_steady_state_gains():
    # Otolith DC gain K = 0.4; canals do not sense a constant rate (s^2 in the numerator).
    m = PerceptionModel()
    n = int(400 / DT)
    cues = np.zeros((n, 6))
    cues[1:, 0] = 2.0  # step of 2 m/s^2 surge
    cues[1:, 3] = 0.5  # step of 0.5 rad/s roll rate
    p = perceive(m, cues, DT)
    assert p[-1, 0] == pytest.approx(0.4 * 2.0, rel=1e-4)
    assert abs(p[-1, 3]) < 1e-4
    # High-frequency limits: canal ~ 1/(T_S s) -> 0, otolith ~ K T_A / (T_L T_S s) -> 0.
    c, o = CanalModel(), OtolithModel()
    w = 1e4
    assert abs(np.polyval(*[c.transfer_function()[0]], 1j * w)
               / np.polyval(c.transfer_function()[1], 1j * w)) == pytest.approx(1 / (c.t_s_s * w), rel=1e-2)
    assert abs(np.polyval(o.transfer_function()[0], 1j * w)
               / np.polyval(o.transfer_function()[1], 1j * w)) == pytest.approx(
        o.gain * o.t_a_s / (o.t_l_s * o.t_s_s * w), rel=1e-2)


def test_sustained_rotation_decays_with_the_canal_time_constant():
    canal = CanalModel(t_l_s=6.1)
    num, den = canal.transfer_function()
    t = np.arange(0, 60, DT)
    y = simulate_transfer_function(num, den, np.ones_like(t), DT, settled=False)
    # Independent reference: scipy's step response of the same transfer function.
    _, y_ref = sps.step((num, den), T=t)
    np.testing.assert_allclose(y, y_ref, atol=1e-6)
    # Neglecting T_S, y(t) = (T_A exp(-t/T_L) - T_L exp(-t/T_A)) / (T_A - T_L): the perceived rate
    # decays with T_L, less a slow adaptation term. Remove that term and the rest is exp(-t/T_L).
    ta, tl = canal.t_a_s, canal.t_l_s
    late = (t > 1.0) & (t < 20.0)  # after the T_S = 0.1 s rise
    z = (y[late] * (ta - tl) + tl * np.exp(-t[late] / ta)) / ta
    slope = np.polyfit(t[late], np.log(z), 1)[0]
    assert -1 / slope == pytest.approx(tl, rel=0.02)


def test_metrics_flag_a_false_cue():
    m = PerceptionModel()
    n = 2000
    vehicle = np.zeros((n, 6))
    vehicle[:, 2] = 9.81
    sim = vehicle.copy()
    # The simulator pitches at 10 deg/s for 1 s while the vehicle does not rotate: a false cue.
    sim[500:600, 4] = math.radians(10)
    # And rolls the wrong way while the vehicle rolls: opposite-sign false cue.
    vehicle[1000:1200, 3] = math.radians(8)
    sim[1000:1200, 3] = -math.radians(8)
    pv, ps = perceive(m, vehicle, DT), perceive(m, sim, DT)
    metrics = {x.axis: x for x in perception_metrics(m, pv, ps, DT)}
    assert metrics["wy"].false_cue_share > 0.03
    assert metrics["wx"].false_cue_share > 0.05
    assert metrics["wz"].false_cue_share == 0.0 and metrics["fx"].false_cue_share == 0.0
    assert metrics["wy"].error_above_threshold_share > 0.03


def test_identical_cues_have_no_error_and_no_false_cue():
    m = PerceptionModel()
    rng = np.random.default_rng(3)
    cues = np.cumsum(rng.normal(scale=0.01, size=(3000, 6)), axis=0) + [0, 0, 9.81, 0, 0, 0]
    p = perceive(m, cues, DT)
    for x in perception_metrics(m, p, p, DT):
        assert x.rms_error == 0.0 and x.false_cue_share == 0.0 and x.correlation == pytest.approx(1.0)
        assert x.delay_s == 0.0


def test_the_delays_are_those_of_the_shifted_cues_without_keeping_a_shifted_copy():
    m = PerceptionModel()
    rng = np.random.default_rng(4)
    vehicle = np.cumsum(rng.normal(scale=0.02, size=(3000, 6)), axis=0) + [0, 0, 9.81, 0, 0, 0]
    sim = np.vstack([np.repeat(vehicle[:1], 7, axis=0), vehicle[:-7]])   # 70 ms behind
    pv, ps = perceive(m, vehicle, DT), perceive(m, sim, DT)
    for j, x in enumerate(perception_metrics(m, pv, ps, DT)):
        assert np.shares_memory(x.signals[0], pv) and np.shares_memory(x.signals[1], ps)
        v, s = (pv[:, j] - pv[0, j], ps[:, j] - ps[0, j]) if j < 3 else (pv[:, j], ps[:, j])
        assert x.delay_s == estimate_delay_s(v, s, DT)
        assert x.delay_s is not None


def test_tilt_rate_limit_keeps_tilt_below_the_canal_threshold(paper_study):
    import dataclasses

    from workbench.chain import run_study

    drive = dataclasses.replace(paper_study.input.drive, maneuvers=paper_study.input.drive.maneuvers[:4])
    base = dataclasses.replace(paper_study, input=dataclasses.replace(paper_study.input, drive=drive))
    free = run_study(base).perception.tilt_rate_above_threshold_share
    limited_tilt = dataclasses.replace(base.cueing.tilt, max_rate_radps=math.radians(2.5))
    limited = run_study(dataclasses.replace(base, cueing=dataclasses.replace(base.cueing, tilt=limited_tilt)))
    assert free["pitch"] > 0.02  # the default study tilts faster than 3.6 deg/s at times
    assert limited.perception.tilt_rate_above_threshold_share == {"roll": 0.0, "pitch": 0.0}


def test_the_sensors_without_held_inputs_perceive_what_perceive_does():
    """SensorModel.shifted_step (the optimum's sensor states, one fewer per sensor) against the
    compiled ``perceive`` on a random drive from rest: the same perceived cues to round-off."""
    model, rng = PerceptionModel(), np.random.default_rng(7)
    sensors = sensor_model(model, DT)
    cues = np.vstack([np.zeros((1, 6)), np.cumsum(rng.normal(scale=0.05, size=(599, 6)), axis=0)])
    xi, v = ca.SX.sym("xi", sum(sensors.orders)), ca.SX.sym("v", 6)
    step = ca.Function("shifted", [xi, v], sensors.shifted_step(xi, v, sensors.coefficients))
    assert sum(sensors.orders) == sensors.n_states - 6
    state, perceived = np.zeros(sum(sensors.orders)), []
    for cue in cues:
        state, y = (np.asarray(a).ravel() for a in step(state, cue))
        perceived.append(y)
    np.testing.assert_allclose(perceived, perceive(model, cues, DT), rtol=0, atol=1e-12)
