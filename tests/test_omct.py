"""OMCT through the whole chain against the analytic response of the washout filters."""

import math

import numpy as np
import pytest
from conftest import PAPER_STUDY, ROOT

from workbench.omct import OMCT_FREQUENCIES_RADPS, OMCT_TESTS, analytic_omct, fundamental, run_omct
from workbench.study import load_study


def test_frequencies_are_the_twelve_of_the_standard():
    np.testing.assert_allclose(OMCT_FREQUENCIES_RADPS, [10 ** (k / 5) for k in range(-5, 7)])
    assert (OMCT_FREQUENCIES_RADPS[0] == pytest.approx(0.1)
            and OMCT_FREQUENCIES_RADPS[-1] == pytest.approx(15.849, abs=1e-3))
    assert [t.number for t in OMCT_TESTS] == list(range(1, 11))


def test_fourier_projection_recovers_amplitude_and_phase():
    t = np.arange(0, 40, 0.01)
    y = 3.0 + 0.7 * np.sin(2.0 * t + 0.4)
    c = fundamental(t, y, 2.0, 5.0, 10 * math.pi)
    # The window is whole periods only to the nearest sample (< dt / 2 off): leakage of order
    # dt / (2 window) = 1.6e-4 here, far below the 1 % / 1 deg the OMCT checks need.
    assert abs(c) == pytest.approx(0.7, rel=1e-3)
    assert np.angle(c / -1j) == pytest.approx(0.4, abs=1e-3)  # sin -> -j in the e^{jwt} convention


def _compare(study, tests, frequencies):
    sim = run_omct(study, frequencies=frequencies, tests=tests)
    ana = analytic_omct(study, frequencies=frequencies, tests=tests)
    for s, a in zip(sim, ana):
        assert (s.test, s.frequency_radps) == (a.test, a.frequency_radps)
        assert s.gain == pytest.approx(a.gain, rel=0.01), (s.test.name, s.frequency_radps)
        dphi = (s.phase_deg - a.phase_deg + 180) % 360 - 180
        assert abs(dphi) < 1.0, (s.test.name, s.frequency_radps, s.phase_deg, a.phase_deg)


@pytest.fixture(scope="module")
def paper():
    return load_study(PAPER_STUDY)


def test_pure_high_pass_channels_match_the_analytic_response(paper):
    """Tests 1 (pitch: rotational HP2) and 6 (heave: translational HP3) at all 12 frequencies."""
    tests = [t for t in OMCT_TESTS if t.number in (1, 6)]
    _compare(paper, tests, OMCT_FREQUENCIES_RADPS)


def test_tilt_and_translational_tests_match_the_linear_washout(paper):
    """Tests 4-6 and 9-10 (ideal actuators, small amplitudes) at every other frequency."""
    tests = [t for t in OMCT_TESTS if t.number in (4, 5, 9, 10)]
    _compare(paper, tests, OMCT_FREQUENCIES_RADPS[::2])


def test_yaw_is_not_reproduced_by_the_3dof_platform(paper):
    (point,) = run_omct(paper, frequencies=(1.0,), tests=[OMCT_TESTS[2]])
    assert point.gain < 1e-9 and math.isnan(point.phase_deg)


def test_the_serial_robot_reproduces_yaw_and_surge():
    """Through the robot's chain (cylindrical washout, IK at 250 Hz): yaw and surge, which the
    3-DOF platform drops, reach the rider. Yaw at 1 rad/s is the rotational high-pass
    s^2 / (s^2 + 2 s + 1) of the study (zeta 1, w_n 1 rad/s) at its corner: gain 1/2, phase +90
    deg. Surge is the radial high-pass plus its complement through tilt coordination, so the
    whole (linearised) channel passes 1 at 0 deg."""
    study = load_study(ROOT / "studies" / "cms_lateral_step.toml")
    yaw, surge = run_omct(study, frequencies=(1.0,), tests=[OMCT_TESTS[2], OMCT_TESTS[3]])
    assert yaw.gain == pytest.approx(0.5, abs=0.01) and yaw.phase_deg == pytest.approx(90.0, abs=1.0)
    assert surge.gain == pytest.approx(1.0, abs=0.01) and surge.phase_deg == pytest.approx(0.0, abs=1.0)
    assert analytic_omct(study) == ()   # the cylindrical washout has no linearised twin here


def test_the_report_says_when_the_platform_cannot_move_the_output(paper, tmp_path):
    """The 3-DOF platform has no yaw: test 3's page and panel say so instead of an empty table."""
    from workbench.reports.omct_report import write_omct

    points = run_omct(paper, frequencies=(0.5, 2.0), tests=[OMCT_TESTS[2], OMCT_TESTS[5]])
    write_omct(paper, points, analytic_omct(paper, frequencies=(0.5, 2.0)), tmp_path / "omct")
    text = (tmp_path / "omct" / "omct.md").read_text()
    assert text.count("No response: the platform does not move in yaw.") == 1
    assert (tmp_path / "omct" / "omct.png").stat().st_size > 0
