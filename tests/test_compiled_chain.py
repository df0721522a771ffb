"""The compiled 3-DOF chain (CasADi step, JIT-compiled C) against the simulation."""

import dataclasses

import numpy as np
import pytest

from workbench.errors import InputError
from workbench.pipeline import run_study
from workbench.sources.motion import MotionSignal
from workbench.tuning.casadi_model import CompiledChain


@pytest.fixture(scope="module")
def paper(paper_study):
    signal = paper_study.load_signal()
    return paper_study, signal, CompiledChain(paper_study, signal.period_s)


def test_compiled_chain_reproduces_the_simulation(paper):
    study, signal, chain = paper
    out = chain.run(signal)
    r = run_study(study, signal)
    np.testing.assert_allclose(out[:, 0:3], r.trajectory.actuator_m, atol=1e-9)
    np.testing.assert_allclose(out[:, 3:6], r.trajectory.actuator_mps, atol=1e-9)
    np.testing.assert_allclose(out[:, 6:9], r.trajectory.actuator_mps2, atol=1e-8)
    np.testing.assert_allclose(out[:, 9:15], r.felt_cues, atol=1e-9)
    np.testing.assert_allclose(out[:, 15:21], r.desired_cues, atol=1e-12)


def test_streaming_in_chunks_gives_the_one_shot_result(paper):
    study, signal, chain = paper
    whole = CompiledChain(study, signal.period_s, jit=False, chunk=signal.n_samples).run(signal)
    np.testing.assert_allclose(CompiledChain(study, signal.period_s, jit=False, chunk=777).run(signal), whole,
                               rtol=0, atol=1e-13)
    # A signal twice as long: its first half is the first signal's run, sample for sample.
    doubled = MotionSignal(np.arange(2 * signal.n_samples) * signal.period_s,
                           np.vstack([signal.specific_force_mps2] * 2), np.vstack([signal.angular_velocity_radps] * 2))
    np.testing.assert_allclose(chain.run(doubled)[: signal.n_samples - 1], whole[:-1], rtol=0, atol=1e-12)


def test_compiled_chain_scope(paper_study):
    limited = dataclasses.replace(paper_study, cueing=dataclasses.replace(
        paper_study.cueing, tilt=dataclasses.replace(paper_study.cueing.tilt, max_rate_radps=0.1)))
    with pytest.raises(InputError, match="tilt-rate limit"):
        CompiledChain(limited, 0.01)
    chain = CompiledChain(paper_study, 0.01, jit=False)
    with pytest.raises(InputError, match="built for 0.01 s"):
        chain.run(MotionSignal.at_rest(1.0, 0.02))
