"""Contract suites that every registered cueing algorithm and platform must pass.

They run over ``workbench.registry``: a new algorithm or platform is covered by adding its
registry line, nothing here.
"""

import dataclasses

import numpy as np
import pytest
from conftest import PAPER_STUDY

from workbench import registry
from workbench.chain import run_study
from workbench.cueing.base import CueingAlgorithm, PlatformMotion
from workbench.errors import InputError
from workbench.platforms.base import Platform
from workbench.platforms.parallel import ParallelPlatform
from workbench.sources.motion import MotionSignal
from workbench.study import Study, load_study

G = 9.81


def _default_spec(kind: str):
    return registry.platform_class(kind).parse({}, {}, "contract")


def _busy_signal(n=1500, dt=0.01, amplitude=1.0):
    """Smooth multi-sine cues on every axis with seeded random frequencies and phases."""
    rng = np.random.default_rng(7)
    t = np.arange(n) * dt
    freq = rng.uniform(0.2, 3.0, size=(2, 3, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(2, 3, 3))
    waves = np.sin(t[:, None, None, None] * freq + phase).sum(axis=-1) * (1 - np.exp(-t))[:, None, None]
    return MotionSignal(t, amplitude * 1.5 * waves[:, 0] + [0, 0, G], amplitude * 0.1 * waves[:, 1])


def _cueing(name: str):
    """Algorithm ``name`` with its defaults, built as a study builds it: for the first platform
    whose default it is (else the paper study's), in the paper study (whose perception models
    and objective an MPC takes)."""
    study = dataclasses.replace(load_study(PAPER_STUDY), cueing=registry.cueing_class(name)())
    kind = next((k for k in registry.PLATFORMS if registry.platform_class(k).default_cueing == name), None)
    platform = (study.platform if kind is None else _default_spec(kind)).build()
    return study.cueing.build(platform, study)


CUEING = {name: (lambda name=name: _cueing(name)) for name in registry.CUEING}
CUEING["classical-paper"] = lambda: load_study(PAPER_STUDY).cueing.build()


@pytest.mark.parametrize("make", CUEING.values(), ids=CUEING.keys())
class TestCueingContract:
    def test_is_a_cueing_algorithm_with_resolved_parameters(self, make):
        algorithm = make()
        assert isinstance(algorithm, CueingAlgorithm)
        assert algorithm.params.algorithm in registry.CUEING and algorithm.params.slowest_decay_radps() > 0

    def test_shapes_and_finite_output(self, make):
        sig = _busy_signal()
        res = make().run(sig)
        m = res.motion
        for arr in (m.position_m, m.velocity_mps, m.acceleration_mps2, m.euler_rad, m.euler_rate_radps,
                    m.euler_acc_radps2, res.channels["tilt_euler_rate_radps"]):
            assert arr.shape == (sig.n_samples, 3)
            assert np.isfinite(arr).all()
        assert res.desired_cues.shape == (sig.n_samples, 6) and np.isfinite(res.desired_cues).all()
        assert all(col.shape == (sig.n_samples,) for col in res.columns.values())
        np.testing.assert_array_equal(m.t_s, sig.t_s)

    def test_blocks_carry_on_into_the_whole_run_s_command(self, make):
        """An algorithm that cues in blocks gives the whole run's command, sample for sample."""
        sig = _busy_signal(n=1001)
        algorithm = make()
        blocks = algorithm.blocks(sig, 300)
        if blocks is None:
            return
        blocks, whole = list(blocks), algorithm.run(sig)
        assert [len(b.motion.t_s) for b in blocks] == [300, 300, 300, 101]
        for name in ("t_s", "position_m", "velocity_mps", "acceleration_mps2", "euler_rad",
                     "euler_rate_radps", "euler_acc_radps2"):
            np.testing.assert_array_equal(np.concatenate([getattr(b.motion, name) for b in blocks]),
                                          getattr(whole.motion, name), err_msg=name)
        np.testing.assert_array_equal(np.vstack([b.desired_cues for b in blocks]), whole.desired_cues)
        for name, channel in whole.channels.items():
            np.testing.assert_array_equal(np.concatenate([b.channels[name] for b in blocks]), channel)

    def test_neutral_at_rest_and_the_rest_cue_desired(self, make):
        res = make().run(MotionSignal.at_rest(5.0, 0.01))
        m = res.motion
        assert max(np.abs(a).max()
                   for a in (m.position_m, m.euler_rad, m.velocity_mps, m.euler_rate_radps)) < 1e-12
        np.testing.assert_allclose(res.desired_cues, [[0, 0, G, 0, 0, 0]] * len(m.t_s), atol=1e-9)

    def test_velocity_and_acceleration_are_derivatives_of_position(self, make):
        m = make().run(_busy_signal()).motion
        dt = 0.01
        for pos, vel, acc in ((m.position_m, m.velocity_mps, m.acceleration_mps2),
                              (m.euler_rad, m.euler_rate_radps, m.euler_acc_radps2)):
            # central differences of a motion whose jerk j steps between samples (an MPC's) are
            # off by up to dt^2 max|j| / 6 (velocity) and dt max|j| / 2 (acceleration)
            jerk = np.abs(np.diff(acc, axis=0)).max() / dt
            np.testing.assert_allclose(np.gradient(pos, dt, axis=0)[1:-1], vel[1:-1],
                                       atol=2e-3 * np.abs(vel).max() + dt**2 * jerk / 6 + 1e-9)
            np.testing.assert_allclose(np.gradient(vel, dt, axis=0)[1:-1], acc[1:-1],
                                       atol=5e-2 * np.abs(acc).max() + dt * jerk / 2 + 1e-9)


def _command(platform: Platform, seconds: float, scale: float) -> PlatformMotion:
    """A smooth command: heave, roll and pitch sines of ``scale`` x (2 cm, 0.05 rad, 0.04 rad)."""
    dt = platform.control_period_s or 0.01
    t = np.arange(int(round(seconds / dt)) + 1) * dt
    z = np.zeros((t.size, 3))
    s = np.sin(np.pi * t / seconds) ** 2   # starts and ends at rest
    ds = np.pi / seconds * np.sin(2 * np.pi * t / seconds)
    dds = 2 * (np.pi / seconds) ** 2 * np.cos(2 * np.pi * t / seconds)
    amp = scale * np.array([0.02, 0.05, 0.04])
    pos, vel, acc = z.copy(), z.copy(), z.copy()
    pos[:, 2], vel[:, 2], acc[:, 2] = amp[0] * s, amp[0] * ds, amp[0] * dds
    ang = np.column_stack([amp[1] * s, amp[2] * s, 0 * t])
    dang = np.column_stack([amp[1] * ds, amp[2] * ds, 0 * t])
    ddang = np.column_stack([amp[1] * dds, amp[2] * dds, 0 * t])
    return PlatformMotion(t, pos, vel, acc, ang, dang, ddang)


def _still(platform: Platform, n=25) -> PlatformMotion:
    dt = platform.control_period_s or 0.01
    z = np.zeros((n, 3))
    return PlatformMotion(np.arange(n) * dt, z, z, z, z, z, z)


@pytest.fixture(scope="module", params=list(registry.PLATFORMS))
def platform(request) -> Platform:
    return _default_spec(request.param).build()


class TestPlatformContract:
    def test_is_a_platform_with_axes_in_si_units(self, platform):
        assert isinstance(platform, Platform) and platform.axes
        assert all(a.unit in ("m", "rad") and a.limits.min_position < a.rest < a.limits.max_position
                   for a in platform.axes)
        assert platform.neutral_position_m.shape == (3,)

    def test_neutral_command_keeps_every_axis_at_rest_and_the_rider_feels_one_g(self, platform):
        real = platform.realise(_still(platform), G)
        n = len(platform.axes)
        rest = [a.rest for a in platform.axes]
        assert real.motion.position.shape == (25, n)
        np.testing.assert_allclose(real.motion.position, np.tile(rest, (25, 1)), atol=1e-9)
        assert np.abs(real.motion.velocity).max() < 1e-9 and np.abs(real.motion.acceleration).max() < 1e-9
        np.testing.assert_allclose(real.felt_cues, [[0, 0, G, 0, 0, 0]] * 25, atol=1e-9)
        np.testing.assert_allclose(real.pose.position_m, np.tile(platform.neutral_position_m, (25, 1)),
                                   atol=1e-9)

    def test_a_blockwise_platform_realises_each_block_alone(self, platform):
        """``Platform.blockwise``: the blocks of a command, realised one by one, make the whole
        command's motion, its figures over the run merged from theirs, and nothing else over it."""
        if not platform.blockwise:
            return
        command = _command(platform, 4.0, 0.2)
        whole = platform.realise(command, G)
        parts = []
        for i0 in range(0, len(command.t_s), 150):
            fields = dataclasses.fields(command)
            part = PlatformMotion(*(getattr(command, f.name)[i0:i0 + 150] for f in fields))
            parts.append(platform.realise(part, G))
        assert not any(p.phases or p.deviations or p.reference is not None for p in parts)
        assert platform.merged_diagnostics([p.diagnostics for p in parts]) == whole.diagnostics
        for get in (lambda r: r.motion.position, lambda r: r.motion.velocity, lambda r: r.motion.acceleration,
                    lambda r: r.felt_cues, lambda r: r.pose.position_m, lambda r: r.pose.euler_rad):
            np.testing.assert_array_equal(np.vstack([get(p) for p in parts]), get(whole))

    def test_a_small_command_is_realised_inside_every_limit(self, platform):
        command = _command(platform, 4.0, 0.2)
        real = platform.realise(command, G)
        for arr in (real.motion.position, real.motion.velocity, real.motion.acceleration, real.felt_cues):
            assert np.isfinite(arr).all()
        from workbench.evaluation.limits import check_axes

        m = real.motion
        assert check_axes(m.t_s, platform.axes, m.position, m.velocity, m.acceleration).passed
        # The heave, roll and pitch asked for are made (every platform here realises them).
        np.testing.assert_allclose(real.pose.position_m[:, 2] - platform.neutral_position_m[2],
                                   command.position_m[:, 2], atol=2e-3)
        np.testing.assert_allclose(real.pose.euler_rad[:, :2], command.euler_rad[:, :2], atol=2e-3)
        np.testing.assert_allclose(real.commanded_pose.euler_rad, command.euler_rad, atol=0)


PAIRS = [(p, c) for p in registry.PLATFORMS for c in registry.CUEING]


@pytest.mark.parametrize("kind,algorithm", PAIRS, ids=[f"{c}-on-{p}" for p, c in PAIRS])
def test_every_algorithm_on_every_platform_runs_or_says_why(kind, algorithm):
    """Through the whole chain: a run, or one clear InputError (never a traceback)."""
    spec = _default_spec(kind)
    study = Study("pair", "", PAPER_STUDY, load_study(PAPER_STUDY).input,
                  registry.cueing_class(algorithm)(), spec)
    signal = _busy_signal(n=301, amplitude=0.3)
    try:
        result = run_study(study, signal)
    except InputError as exc:
        assert str(PAPER_STUDY) in str(exc)
        return
    assert np.isfinite(result.felt_cues).all() and len(result.limits.axes) == len(result.platform.axes)


@pytest.mark.parametrize("kind", [k for k in registry.PLATFORMS
                                  if isinstance(_default_spec(k).build(), ParallelPlatform)])
class TestLegKinematicsContract:
    def test_forward_kinematics_inverts_inverse_kinematics(self, kind):
        platform = _default_spec(kind).build()
        kin = platform.kinematics
        tr = kin.inverse_kinematics(_command(platform, 2.0, 1.0))
        x = kin.forward_kinematics(tr.actuator_m)
        again = kin.follow(tr.t_s, tr.actuator_m, tr.actuator_mps, tr.actuator_mps2)
        assert x.shape[0] == tr.t_s.size
        np.testing.assert_allclose(again.actuator_m, tr.actuator_m, atol=1e-10)
        np.testing.assert_allclose(again.euler_rad, tr.euler_rad, atol=1e-10)
        np.testing.assert_allclose(again.acceleration_mps2, tr.acceleration_mps2, atol=1e-7)

    def test_actuator_rates_are_derivatives(self, kind):
        platform = _default_spec(kind).build()
        tr = platform.kinematics.inverse_kinematics(_command(platform, 2.0, 1.0))
        dt = tr.t_s[1] - tr.t_s[0]
        np.testing.assert_allclose(np.gradient(tr.actuator_m, dt, axis=0)[1:-1], tr.actuator_mps[1:-1],
                                   atol=1e-4)
        np.testing.assert_allclose(np.gradient(tr.actuator_mps, dt, axis=0)[1:-1], tr.actuator_mps2[1:-1],
                                   atol=1e-3)
