"""The compiled 3-DOF chain (CasADi step, JIT-compiled C) against the simulation."""

import dataclasses

import numpy as np
import pytest

from workbench.chain import run_study
from workbench.cueing.classical import Axes
from workbench.errors import InputError
from workbench.platforms.pneumatic_3dof import Pneumatic3Dof
from workbench.sources.motion import MotionSignal
from workbench.tuning.casadi_model import ChainModel, CompiledChain


@pytest.fixture(scope="module")
def paper(paper_study):
    signal = paper_study.load_signal()
    return paper_study, signal, CompiledChain(paper_study, signal.period_s)


def test_compiled_chain_reproduces_the_simulation(paper):
    study, signal, chain = paper
    out = chain.run(signal)
    r = run_study(study, signal)
    np.testing.assert_allclose(out[:, 0:3], r.realisation.motion.position, atol=1e-9)
    np.testing.assert_allclose(out[:, 3:6], r.realisation.motion.velocity, atol=1e-9)
    np.testing.assert_allclose(out[:, 6:9], r.realisation.motion.acceleration, atol=1e-8)
    np.testing.assert_allclose(out[:, 9:15], r.felt_cues, atol=1e-9)
    np.testing.assert_allclose(out[:, 15:21], r.desired_cues, atol=1e-12)


def test_streaming_in_chunks_gives_the_one_shot_result(paper):
    study, signal, chain = paper
    whole = CompiledChain(study, signal.period_s, chunk=signal.n_samples).run(signal)
    np.testing.assert_allclose(CompiledChain(study, signal.period_s, chunk=777).run(signal), whole,
                               rtol=0, atol=1e-13)
    # A signal twice as long: its first half is the first signal's run, sample for sample.
    doubled = MotionSignal(np.arange(2 * signal.n_samples) * signal.period_s,
                           np.vstack([signal.specific_force_mps2] * 2),
                           np.vstack([signal.angular_velocity_radps] * 2))
    np.testing.assert_allclose(chain.run(doubled)[: signal.n_samples - 1], whole[:-1], rtol=0, atol=1e-12)


def test_compiled_chain_covers_rate_and_input_limits_and_takes_parameters_as_inputs(paper_study):
    """The compiled chain's whole scope equals the run: the tilt-rate limit, the input limits, and
    a parameter set other than the study's passed to the same build."""
    from workbench.cueing import classical_step as cs

    c = paper_study.cueing
    limited = dataclasses.replace(paper_study, cueing=dataclasses.replace(
        c, tilt=dataclasses.replace(c.tilt, max_rate_radps=0.05),
        specific_force=dataclasses.replace(c.specific_force, limit_mps2=Axes(1.0, 1.0, 1.5))))
    signal = limited.load_signal()
    chain = CompiledChain(limited, signal.period_s)
    r = run_study(limited, signal)
    assert np.max(np.abs(r.cueing.channels["tilt_euler_rate_radps"])) <= 0.05 + 1e-9
    np.testing.assert_allclose(chain.run(signal)[:, 9:15], r.felt_cues, atol=1e-9)
    # Other parameters through the same build: the study with them, run.
    other = dataclasses.replace(limited.cueing,
                                tilt=dataclasses.replace(limited.cueing.tilt, max_rate_radps=0.02))
    out = chain.run(signal, cs.parameter_vector(other, signal.period_s))
    r2 = run_study(dataclasses.replace(limited, cueing=other), signal)
    np.testing.assert_allclose(out[:, 9:15], r2.felt_cues, atol=1e-9)
    assert np.max(np.abs(out[:, 9:15] - r.felt_cues)) > 1e-3
    with pytest.raises(InputError, match="built for 0.01 s"):
        chain.run(MotionSignal.at_rest(1.0, 0.02))
    tracked = dataclasses.replace(paper_study, platform=dataclasses.replace(
        paper_study.platform, tracking=dataclasses.replace(paper_study.platform.tracking, tracker="ruckig")))
    with pytest.raises(InputError, match="ideal tracking"):
        CompiledChain(tracked, 0.01)


def test_model_newton_solve_converges_over_the_tilt_range(paper_study):
    """The model's fixed Newton steps give the platform's leg lengths (converged to 1e-14) for
    heave +-5 cm and roll/pitch up to 0.35 rad, well past the platform's range."""
    import casadi as ca

    model = ChainModel(paper_study, MotionSignal.at_rest(0.01, 0.01, paper_study.cueing.gravity_mps2), ())
    q = ca.SX.sym("q", 9)   # heave, roll, pitch, their rates and accelerations
    z = ca.DM.zeros(1)
    h, a, b, dh, da, db, ddh, dda, ddb = ca.vertsplit(q)
    legs, _ = model.kinematics.symbolic(ca.vertcat(z, z, h), ca.vertcat(z, z, dh), ca.vertcat(z, z, ddh),
                                        ca.vertcat(a, b, z), ca.vertcat(da, db, z), ca.vertcat(dda, ddb, z),
                                        paper_study.cueing.gravity_mps2)
    fn = ca.Function("legs", [q], [legs[:3]])
    rng = np.random.default_rng(3)
    poses = np.column_stack([rng.uniform(-0.05, 0.05, 200), rng.uniform(-0.35, 0.35, (200, 2))])
    got = np.asarray(fn(np.hstack([poses, np.zeros((200, 6))]).T)).T
    np.testing.assert_allclose(got, Pneumatic3Dof(paper_study.platform.geometry).legs(poses),
                               rtol=0, atol=1e-13)
