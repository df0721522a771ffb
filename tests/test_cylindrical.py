"""Cylindrical washout (seed 000 §II): the lateral-step simulation of §II-C, Figs. 3-5."""

import numpy as np
import pytest

from workbench.cueing.cylindrical import CylindricalChannels, CylindricalWashout, CylindricalWashoutParams
from workbench.cueing.filters import HighPass3
from workbench.rotations import rotation_zyx
from workbench.sources.motion import MotionSignal

G = 9.81
DT = 0.01


def _lateral_step(compensation: bool, frame: str = "cabin"):
    """Seed 000 §II-C: P_a = (0, 4, 0) m/s^2 constant, w_n = 0.5, zeta = 1, w_b = 1.2 on all three
    channels, no tilt-rate limit, head starting at (2.5, 0); P_aS expressed in F_W as the seed
    prints it (``frame`` "cabin") unless asked otherwise."""
    hp = HighPass3(1.0, 0.5, 1.2)
    t = np.arange(0, 20 + DT / 2, DT)
    signal = MotionSignal(t, np.tile([0.0, 4.0, G], (t.size, 1)), np.zeros((t.size, 3)))
    params = CylindricalWashoutParams(translational=CylindricalChannels(hp, hp, hp),
                                      inertial_compensation=compensation, translation_frame=frame)
    res = CylindricalWashout(params).run(signal)
    m = res.motion
    felt = np.einsum("nji,nj->ni", rotation_zyx(m.euler_rad), m.acceleration_mps2 + [0.0, 0.0, G])
    return t, res, felt


@pytest.fixture(scope="module")
def compensated():
    return _lateral_step(True)


def test_fig3a_arc_out_to_0_8_rad_and_back(compensated):
    t, res, _ = compensated
    xi = res.channels["cylindrical"]
    # Fig. 3(a): alpha_max ~ 0.8 rad (measured 0.797 at 100 Hz); the radius stays near 2.5 m.
    assert xi[:, 1].max() == pytest.approx(0.8, abs=0.03)
    assert np.abs(xi[:, 0] - 2.5).max() < 0.05
    # Washout: back along the arc to the start.
    assert abs(xi[-1, 1]) < 0.01
    np.testing.assert_allclose(res.channels["head_position_m"][0], [2.5, 0.0, 0.0], atol=1e-12)


def test_fig3b_felt_specific_force_reproduces_the_input(compensated):
    t, _, felt = compensated
    after = t > 0.05  # the first samples carry the step onset
    # Fig. 3(b): lateral ~ the 4 m/s^2 input, forward ~ 0 (measured 3.98..4.06 and -0.01..0.04).
    assert np.abs(felt[after, 1] - 4.0).max() < 0.1
    assert np.abs(felt[after, 0]).max() < 0.05


def test_fig4_high_pass_forward_peak_is_cancelled_by_the_low_pass(compensated):
    t, res, _ = compensated
    hp = res.channels["high_pass_acceleration_mps2"][:, 0]
    k = int(np.argmin(hp))
    # Fig. 4(a): negative peak of about -0.6 m/s^2 at 0.76 s (measured -0.60 at 0.76 s), the
    # centripetal acceleration of the arc; Fig. 4(b): the low-pass channel's matching positive peak.
    assert hp[k] == pytest.approx(-0.6, abs=0.05)
    assert t[k] == pytest.approx(0.76, abs=0.03)
    lp = res.channels["tilt_acceleration_mps2"][:, 0]
    assert lp[k] == pytest.approx(-hp[k], abs=0.05)


def test_fig5_pitch_compensates_and_without_it_a_forward_dip_appears(compensated):
    _, res, _ = compensated
    tilt = res.channels["tilt_euler_rad"]
    assert tilt[:, 0].max() > 0.4  # roll carries the sustained lateral cue
    assert tilt[:, 1].min() < -0.03  # pitch compensates the centripetal term (Fig. 5(a))
    t, res_nc, felt_nc = _lateral_step(False)
    assert np.abs(res_nc.channels["tilt_euler_rad"][:, 1]).max() < 1e-12
    # Fig. 5(b): the uncompensated forward specific force dips by the centripetal -0.6 m/s^2.
    assert felt_nc[t > 0.05, 0].min() == pytest.approx(-0.6, abs=0.05)


def test_untilted_translation_keeps_the_head_at_its_height_and_the_felt_cues():
    """The seed's P_aS -> F_W through the whole orientation eta_W feeds the sustained lateral 4
    m/s^2, rotated by the 0.42 rad roll, into HP_A's vertical channel as 4 sin(0.42) = 1.6 m/s^2:
    the head rises about 1 m (beyond a KR 500's reach, see test_serial_robot). Rotated by eta_HP
    only (the default), the head stays at its height and the desired motion's felt cues are as
    close to the input (measured: lateral 3.99..4.09, forward -0.00..0.00 m/s^2)."""
    t, res_seed, _ = _lateral_step(True)
    t, res, felt = _lateral_step(True, "untilted")
    assert res_seed.motion.position_m[:, 2].max() > 0.9
    assert np.abs(res.motion.position_m[:, 2]).max() < 1e-9
    after = t > 0.05
    assert np.abs(felt[after, 1] - 4.0).max() < 0.1
    assert np.abs(felt[after, 0]).max() < 0.01
    assert CylindricalWashoutParams().translation_frame == "untilted"


def test_tilt_arcsin_identities(compensated):
    # Tilt orients gravity so its x, y components in F_P equal -a_T (seed 000 §II-B).
    _, res, _ = compensated
    eta = res.channels["tilt_euler_rad"]
    a_t = res.channels["tilt_acceleration_mps2"]
    g_p = np.einsum("nji,j->ni", rotation_zyx(eta), [0.0, 0.0, -G])
    np.testing.assert_allclose(g_p[:, :2], -a_t[:, :2], atol=1e-9)


def test_desired_angular_velocity_is_the_rotation_rate_of_the_desired_orientation_over_a_lap():
    """Over the whole Monza lap of `studies/cms_f1_lap.toml` (4 ms period), the washout's desired
    angular velocity (head frame) equals the rotation rate of its own desired orientation, taken
    by central differences of the rotation matrices: skew(w) = R^T dR/dt. Its fast tilt swings
    (pitch rates up to ~13 rad/s where a braking onset passes LP = 1 - HP_A, whose bandwidth is
    about omega_b + 2 zeta omega_n = 21 rad/s in x) are the orientation's own, not a wrong rate."""
    from pathlib import Path

    from workbench.study import load_study

    study = load_study(Path(__file__).resolve().parents[1] / "studies" / "cms_f1_lap.toml")
    signal = study.load_signal()
    result = study.cueing.build().run(signal)
    r = rotation_zyx(result.motion.euler_rad)
    dr = (r[2:] - r[:-2]) / (2 * signal.period_s)
    skew = np.einsum("nji,njk->nik", r[1:-1], dr)              # R^T dR/dt, head frame
    w_fd = 0.5 * np.stack([skew[:, 2, 1] - skew[:, 1, 2], skew[:, 0, 2] - skew[:, 2, 0],
                           skew[:, 1, 0] - skew[:, 0, 1]], axis=1)
    w_desired = result.desired_cues[1:-1, 3:]
    assert np.abs(w_desired).max() > 10.0           # the fast swings are there ...
    np.testing.assert_allclose(w_desired, w_fd, atol=0.02)   # ... and are the pose's own rate
