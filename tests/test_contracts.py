"""Contract suites every cueing algorithm and every platform must pass.

Add new implementations to the CUEING / PLATFORMS lists; the suites run against each.
"""

import numpy as np
import pytest

from conftest import PAPER_STUDY
from workbench.cueing.base import CueingAlgorithm, PlatformMotion
from workbench.cueing.classical import ClassicalWashout
from workbench.cueing.cylindrical import CylindricalWashout
from workbench.platforms.base import Platform
from workbench.platforms.pneumatic_3dof import Pneumatic3Dof
from workbench.sources.motion import MotionSignal
from workbench.study import load_study

CUEING = {
    "classical-default": lambda: ClassicalWashout(),
    "classical-paper": lambda: load_study(PAPER_STUDY).make_cueing(),
    "cylindrical-default": lambda: CylindricalWashout(),
}
PLATFORMS = {"pneumatic_3dof": lambda: Pneumatic3Dof()}


def _busy_signal(n=1500, dt=0.01):
    """Smooth multi-sine cues on every axis with seeded random frequencies and phases."""
    rng = np.random.default_rng(7)
    t = np.arange(n) * dt
    freq = rng.uniform(0.2, 3.0, size=(2, 3, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(2, 3, 3))
    waves = np.sin(t[:, None, None, None] * freq + phase).sum(axis=-1) * (1 - np.exp(-t))[:, None, None]
    return MotionSignal(t, 1.5 * waves[:, 0] + [0, 0, 9.81], 0.1 * waves[:, 1])


@pytest.mark.parametrize("make", CUEING.values(), ids=CUEING.keys())
class TestCueingContract:
    def test_is_a_cueing_algorithm(self, make):
        assert isinstance(make(), CueingAlgorithm)

    def test_shapes_and_finite_output(self, make):
        sig = _busy_signal()
        res = make().run(sig)
        m = res.motion
        for arr in (m.position_m, m.velocity_mps, m.acceleration_mps2, m.euler_rad, m.euler_rate_radps,
                    m.euler_acc_radps2, res.scaled_specific_force_mps2, res.scaled_angular_velocity_radps):
            assert arr.shape == (sig.n_samples, 3)
            assert np.isfinite(arr).all()
        np.testing.assert_array_equal(m.t_s, sig.t_s)

    def test_neutral_at_rest(self, make):
        m = make().run(MotionSignal.at_rest(5.0, 0.01)).motion
        assert max(np.abs(a).max() for a in (m.position_m, m.euler_rad, m.velocity_mps, m.euler_rate_radps)) < 1e-12

    def test_velocity_and_acceleration_are_derivatives_of_position(self, make):
        m = make().run(_busy_signal()).motion
        dt = 0.01
        for pos, vel, acc in ((m.position_m, m.velocity_mps, m.acceleration_mps2),
                              (m.euler_rad, m.euler_rate_radps, m.euler_acc_radps2)):
            np.testing.assert_allclose(np.gradient(pos, dt, axis=0)[1:-1], vel[1:-1], atol=2e-3 * np.abs(vel).max() + 1e-9)
            np.testing.assert_allclose(np.gradient(vel, dt, axis=0)[1:-1], acc[1:-1], atol=5e-2 * np.abs(acc).max() + 1e-9)


@pytest.mark.parametrize("make", PLATFORMS.values(), ids=PLATFORMS.keys())
class TestPlatformContract:
    def _motion(self, n=200):
        t = np.arange(n) * 0.01
        z = np.zeros((n, 3))
        pos = z.copy()
        pos[:, 2] = 0.02 * np.sin(t)
        vel = z.copy()
        vel[:, 2] = 0.02 * np.cos(t)
        acc = z.copy()
        acc[:, 2] = -0.02 * np.sin(t)
        ang = np.column_stack([0.05 * np.sin(2 * t), 0.04 * np.cos(t), 0.0 * t])
        dang = np.column_stack([0.1 * np.cos(2 * t), -0.04 * np.sin(t), 0.0 * t])
        ddang = np.column_stack([-0.2 * np.sin(2 * t), -0.04 * np.cos(t), 0.0 * t])
        return PlatformMotion(t, pos, vel, acc, ang, dang, ddang)

    def test_is_a_platform(self, make):
        p = make()
        assert isinstance(p, Platform)
        assert len(p.actuator_names) == p.rest_actuator_m.size

    def test_neutral_command_gives_rest_actuators(self, make):
        p = make()
        n = 5
        z = np.zeros((n, 3))
        tr = p.realise(PlatformMotion(np.arange(n) * 0.01, z, z, z, z, z, z))
        np.testing.assert_allclose(tr.actuator_m, np.tile(p.rest_actuator_m, (n, 1)), atol=1e-14)
        assert np.abs(tr.actuator_mps).max() == 0 and np.abs(tr.actuator_mps2).max() < 1e-14

    def test_finite_output_and_fk_inverts_ik(self, make):
        p = make()
        m = self._motion()
        tr = p.realise(m)
        assert all(np.isfinite(a).all() for a in (tr.actuator_m, tr.actuator_mps, tr.actuator_mps2))
        x = p.forward_kinematics(tr.actuator_m)
        np.testing.assert_allclose(p.realise(PlatformMotion(m.t_s, *(_expand(x)))).actuator_m, tr.actuator_m, atol=1e-10)

    def test_actuator_rates_are_derivatives(self, make):
        tr = make().realise(self._motion())
        np.testing.assert_allclose(np.gradient(tr.actuator_m, 0.01, axis=0)[1:-1], tr.actuator_mps[1:-1], atol=1e-4)
        np.testing.assert_allclose(np.gradient(tr.actuator_mps, 0.01, axis=0)[1:-1], tr.actuator_mps2[1:-1], atol=1e-3)

    def test_at_rest_rider_feels_one_g_up(self, make):
        p = make()
        z = np.zeros((3, 3))
        tr = p.realise(PlatformMotion(np.arange(3) * 0.01, z, z, z, z, z, z))
        np.testing.assert_allclose(tr.felt_specific_force_mps2(9.81), [[0, 0, 9.81]] * 3, atol=1e-12)


def _expand(x):
    """(heave, roll, pitch) positions -> PlatformMotion fields with zero derivatives."""
    n = x.shape[0]
    z = np.zeros((n, 3))
    pos = z.copy()
    pos[:, 2] = x[:, 0]
    ang = np.column_stack([x[:, 1], x[:, 2], np.zeros(n)])
    return pos, z, z, ang, z, z
