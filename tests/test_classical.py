"""Classical washout (seed 001 §3): washout to neutral, tilt coordination, limits, convergence."""

import dataclasses
import math
import re

import numpy as np
import pytest
from conftest import with_input

from workbench.chain import run_study
from workbench.cueing.classical import (
    Axes,
    ClassicalWashout,
    ClassicalWashoutParams,
    SpecificForceShaping,
    TiltCoordination,
)
from workbench.cueing.filters import LowPass2
from workbench.errors import InputError
from workbench.sources.motion import MotionSignal

G = 9.81


def _step_signal(f_dev=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0), duration_s=60.0, period_s=0.01, start_s=1.0):
    """Vehicle at rest, then a sustained step of specific force deviation and angular velocity."""
    t = np.arange(int(round(duration_s / period_s)) + 1) * period_s
    on = (t >= start_s)[:, None]
    f = np.array([0.0, 0.0, G]) + on * np.array(f_dev)
    return MotionSignal(t, f, on * np.array(w, dtype=float))


def _params(mode="exact", scale=1.0, **tilt):
    return ClassicalWashoutParams(
        specific_force=SpecificForceShaping(scale=Axes(scale, scale, scale)),
        tilt=TiltCoordination(mode=mode, **tilt),
    )


def test_vehicle_at_rest_keeps_the_platform_neutral():
    out = ClassicalWashout(_params()).run(MotionSignal.at_rest(10.0, 0.01)).motion
    for arr in (out.position_m, out.velocity_mps, out.acceleration_mps2, out.euler_rad, out.euler_rate_radps):
        assert np.abs(arr).max() < 1e-15


@pytest.mark.parametrize("axis, f_dev", [(0, 2.0), (0, -3.0), (1, 2.5), (1, -1.0)])
def test_sustained_step_washes_out_while_tilt_converges_to_asin(axis, f_dev):
    dev = [0.0, 0.0, 0.0]
    dev[axis] = f_dev
    out = ClassicalWashout(_params()).run(_step_signal(dev)).motion
    # Washout: after 59 s the translational channel is back at neutral and at rest.
    assert np.abs(out.position_m[-1]).max() < 1e-4
    assert np.abs(out.velocity_mps[-1]).max() < 1e-5
    # Tilt: pitch = -asin(f_x / g) for surge, roll = asin(f_y / g) for sway (cos pitch = 1).
    expected = -math.asin(f_dev / G) if axis == 0 else math.asin(f_dev / G)
    angle = out.euler_rad[-1, 1 if axis == 0 else 0]
    assert angle == pytest.approx(expected, abs=1e-6)
    assert abs(out.euler_rad[-1, 0 if axis == 0 else 1]) < 1e-9


def test_scaling_acts_on_the_deviation_from_the_rest_cue():
    out = ClassicalWashout(_params(scale=0.5)).run(_step_signal((3.0, 0.0, 0.0)))
    np.testing.assert_allclose(out.desired_cues[-1, :3], [1.5, 0.0, G])
    assert out.motion.euler_rad[-1, 1] == pytest.approx(-math.asin(1.5 / G), abs=1e-6)


def test_exact_tilt_reproduces_combined_sustained_specific_force():
    # Exact arcsin identities: R^T (0, 0, g) has x, y components (f_x, f_y) for combined steps.
    fx, fy = 3.0, -4.0
    out = ClassicalWashout(_params()).run(_step_signal((fx, fy, 0.0))).motion
    roll, pitch = out.euler_rad[-1, 0], out.euler_rad[-1, 1]
    felt = G * np.array([-math.sin(pitch), math.cos(pitch) * math.sin(roll)])
    np.testing.assert_allclose(felt, [fx, fy], atol=1e-5)


def test_small_angle_tilt_is_linear_in_specific_force():
    out = ClassicalWashout(_params(mode="small_angle")).run(_step_signal((3.0, -4.0, 0.0))).motion
    np.testing.assert_allclose(out.euler_rad[-1, :2], [-4.0 / G, -3.0 / G], atol=1e-6)


def test_tilt_angle_limit_is_smooth_and_never_exceeded():
    lim = math.radians(8)
    slow = LowPass2(1.0, 2.0)  # slow enough that 100 Hz resolves the passage through the knee
    res = ClassicalWashout(_params(max_angle_rad=lim, x=slow, y=slow)).run(
        _step_signal((4.0, 4.0, 0.0), duration_s=20))
    tilt = res.channels["tilt_euler_rad"]
    assert np.abs(tilt).max() <= lim
    assert np.abs(tilt[-1, :2]).min() > 0.99 * lim  # saturated, approaching the limit
    # Smooth: the reported angular acceleration is the true one. A hard clip would stop the tilt
    # rate within one sample, an impulse that finite differences show and the jets would miss.
    m = res.motion
    dd = np.diff(m.euler_rad[:, :2], 2, axis=0) / 0.01**2
    away_from_step = np.abs(m.t_s[1:-1] - 1.0) > 0.03  # the input itself steps at t = 1 s
    np.testing.assert_allclose(dd[away_from_step], m.euler_acc_radps2[1:-1][away_from_step, :2], atol=0.05)


def test_tilt_rate_limit_holds_and_the_tilt_still_arrives():
    rate = math.radians(3)
    res = ClassicalWashout(_params(max_rate_radps=rate)).run(_step_signal((2.0, 0.0, 0.0), duration_s=30))
    tilt = res.channels["tilt_euler_rad"]
    dtilt = np.diff(tilt[:, 1]) / 0.01
    assert np.abs(dtilt).max() <= rate * (1 + 1e-9)
    assert tilt[-1, 1] == pytest.approx(-math.asin(2.0 / G), abs=1e-4)


def test_sustained_cue_beyond_one_g_asks_for_a_tilt_limit():
    with pytest.raises(InputError, match="max_angle_rad"):
        ClassicalWashout(_params()).run(_step_signal((12.0, 0.0, 0.0), duration_s=10))


def test_rotational_channel_washes_out_a_sustained_rate():
    out = ClassicalWashout(_params()).run(_step_signal(w=(0.2, -0.1, 0.3), duration_s=40)).motion
    assert np.abs(out.euler_rad[-1]).max() < 1e-5
    # Onset: the high-pass passes the step (input linear over the one period before t = 1 s), so
    # the Euler rate rises to T(phi) omega ~ omega, less the ~2 zeta w_n dt = 2 % it decays in a period.
    np.testing.assert_allclose(out.euler_rate_radps[100], [0.2, -0.1, 0.3], rtol=0.02)


def test_results_converge_with_the_sample_period(paper_study):
    """100 Hz and 1 kHz runs of the same continuous drive agree, and the gap shrinks as dt^2.

    Tolerances at 100 Hz versus 1 kHz (about 5x the measured gaps of 1.8e-5 m, 1.3e-4 m/s,
    1.1e-3 m/s^2 on the full default drive): leg length 1e-4 m (0.1 % of the 0.1 m stroke limit),
    leg rate 1e-3 m/s (0.5 % of 0.2 m/s), leg acceleration 1e-2 m/s^2 (0.5 % of 2 m/s^2).
    """
    drive = dataclasses.replace(paper_study.input.drive, maneuvers=paper_study.input.drive.maneuvers[:8])
    runs = {hz: run_study(with_input(paper_study, drive=drive, sample_rate_hz=float(hz)))
            for hz in (100, 200, 1000)}
    ref = runs[1000].realisation.motion
    gaps = {}
    for hz in (100, 200):
        tr, step = runs[hz].realisation.motion, 1000 // hz
        np.testing.assert_allclose(tr.t_s, ref.t_s[::step], atol=1e-12)
        gaps[hz] = [np.abs(getattr(tr, f) - getattr(ref, f)[::step]).max()
                    for f in ("position", "velocity", "acceleration")]
    assert gaps[100][0] < 1e-4 and gaps[100][1] < 1e-3 and gaps[100][2] < 1e-2
    ratios = np.array(gaps[100]) / np.array(gaps[200])
    # Second order: gap(dt) ~ dt^2 - dt_ref^2, so (0.01^2 - 0.001^2) / (0.005^2 - 0.001^2) = 4.1.
    assert np.all((ratios > 3.0) & (ratios < 6.0)), ratios


def test_a_sustained_forward_cue_beyond_1_g_is_refused_naming_the_horizontal_cue():
    """Forward 0.995 g and lateral 0.2 g, 1.015 g together: pitch's argument stays below 1, roll's,
    the lateral cue over g cos(pitch), reaches 2; the message says the horizontal cue as a whole
    is too large (the lateral one alone is not)."""
    signal = _step_signal(f_dev=(0.995 * G, 0.2 * G, 0.0), duration_s=10.0)
    with pytest.raises(InputError, match=r"roll needs asin\(.*\) at sample (\d+) \(t = (.*) s\): the "
                       r"sustained horizontal cue \(forward and lateral together\) is beyond 1 g") as refused:
        ClassicalWashout(_params()).run(signal)
    sample, t_s = re.search(r"at sample (\d+) \(t = (.*) s\)", str(refused.value)).groups()
    assert t_s == f"{signal.t_s[int(sample)]:.3f}"   # where in the drive
