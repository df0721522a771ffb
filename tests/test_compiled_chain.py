"""The chain's CasADi model (refinement) and the washout's compiled step against the run."""

import dataclasses

import numpy as np
import pytest

from workbench.chain import run_study
from workbench.cueing.classical import Axes
from workbench.cueing.filters import LowPass2
from workbench.errors import InputError
from workbench.platforms.pneumatic_3dof import Pneumatic3Dof
from workbench.sources.motion import MotionSignal
from workbench.tuning.casadi_model import ChainModel


def _model_outputs(study, signal):
    """(N, 3 n + 12) of the chain model (legs, felt cues, shaped vehicle cues) on ``signal``."""
    return np.asarray(ChainModel(study, signal, ()).run(np.zeros(0))).T


def test_chain_model_reproduces_the_run(paper_study):
    """The refinement's model is the run's arithmetic: the washout's one recursion and the
    platform's sample model, legs and felt cues to 1e-9."""
    signal = paper_study.load_signal()
    out = _model_outputs(paper_study, signal)
    r = run_study(paper_study, signal)
    np.testing.assert_allclose(out[:, 0:3], r.realisation.motion.position, atol=1e-9)
    np.testing.assert_allclose(out[:, 3:6], r.realisation.motion.velocity, atol=1e-9)
    np.testing.assert_allclose(out[:, 6:9], r.realisation.motion.acceleration, atol=1e-8)
    np.testing.assert_allclose(out[:, 9:15], r.felt_cues, atol=1e-9)
    np.testing.assert_allclose(out[:, 15:21], r.desired_cues, atol=1e-12)


def test_chain_model_covers_rate_and_input_limits(paper_study):
    """The model's scope is the run's: the tilt-rate limit and the input limits too."""
    c = paper_study.cueing
    limited = dataclasses.replace(paper_study, cueing=dataclasses.replace(
        c, tilt=dataclasses.replace(c.tilt, max_rate_radps=0.05),
        specific_force=dataclasses.replace(c.specific_force, limit_mps2=Axes(1.0, 1.0, 1.5))))
    signal = limited.load_signal()
    r = run_study(limited, signal)
    assert np.max(np.abs(r.cueing.channels["tilt_euler_rate_radps"])) <= 0.05 + 1e-9
    assert np.max(np.abs(r.desired_cues[:, :2])) <= 1.0 + 1e-12
    np.testing.assert_allclose(_model_outputs(limited, signal)[:, 9:15], r.felt_cues, atol=1e-9)
    tracked = dataclasses.replace(paper_study, platform=dataclasses.replace(
        paper_study.platform, tracking=dataclasses.replace(paper_study.platform.tracking, tracker="ruckig")))
    with pytest.raises(InputError, match="ideal tracking"):
        ChainModel(tracked, signal, ())


def test_washout_step_takes_its_parameters_as_inputs(paper_study):
    """One build of the washout's step serves every parameter set: another set through the same
    compiled loop gives that set's run."""
    from workbench.cueing import classical_step as cs

    c = paper_study.cueing
    signal = paper_study.load_signal()
    model = cs.washout_model(c.tilt.mode, True, False)
    other = dataclasses.replace(c, tilt=dataclasses.replace(c.tilt, x=LowPass2(0.8, 2.0)))
    y = model.run(signal.specific_force_mps2, signal.angular_velocity_radps,
                  cs.parameter_vector(other, signal.period_s))
    assert cs.washout_model(other.tilt.mode, True, False) is model
    r = run_study(dataclasses.replace(paper_study, cueing=other), signal)
    np.testing.assert_allclose(y[:, cs.OUTPUTS["euler_rad"]], r.cueing.motion.euler_rad, rtol=0, atol=1e-15)
    assert np.max(np.abs(y[:, 10] - run_study(paper_study, signal).cueing.motion.euler_rad[:, 1])) > 1e-3


def test_model_kinematics_give_the_platforms_legs_over_the_tilt_range(paper_study):
    """The model's closed-form dependent coordinates give the platform's leg lengths (to 1e-13 m)
    for heave +-5 cm and roll/pitch up to 0.35 rad, well past the platform's range."""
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
