"""The benchmark baseline computes the same numbers as the library (to 1e-9); no timings here."""

import dataclasses

import numpy as np

from benchmarks.baseline import run_chain
from conftest import PAPER_STUDY, ROOT
from workbench.pipeline import run_study
from workbench.study import load_study


def test_per_sample_baseline_matches_the_library():
    study = load_study(PAPER_STUDY)
    sig = study.load_signal()
    n = 400  # 4 s: includes the start of the first acceleration
    k0 = 300
    short = type(sig)(sig.t_s[k0:k0 + n] - sig.t_s[k0], sig.specific_force_mps2[k0:k0 + n], sig.angular_velocity_radps[k0:k0 + n])
    legs, rates, accs, peaks = run_chain(study.cueing, study.make_platform(), short)
    result = run_study(study, short)
    np.testing.assert_allclose(legs, result.trajectory.actuator_m, atol=1e-9)
    np.testing.assert_allclose(rates, result.trajectory.actuator_mps, atol=1e-9)
    np.testing.assert_allclose(accs, result.trajectory.actuator_mps2, atol=1e-9)
    np.testing.assert_allclose(peaks[1], [a.peak_velocity_mps for a in result.limits.actuators], atol=1e-9)


def test_per_sample_cylindrical_washout_matches_the_library():
    from benchmarks.baseline import PerSampleCylindricalWashout
    from workbench.cueing.cylindrical import CylindricalWashout

    study = load_study(ROOT / "studies" / "cms_f1_lap.toml")
    lap = study.load_signal()   # the Monza lap at the robot's period: braking, corners, kerbs
    short = type(lap)(lap.t_s[:3000], lap.specific_force_mps2[:3000], lap.angular_velocity_radps[:3000])
    for params in (study.cueing, dataclasses.replace(study.cueing, inertial_compensation=False)):
        ref, got = PerSampleCylindricalWashout(params).run(short), CylindricalWashout(params).run(short)
        for name in ("position_m", "velocity_mps", "acceleration_mps2", "euler_rad", "euler_rate_radps"):
            np.testing.assert_allclose(getattr(got.motion, name), getattr(ref.motion, name), rtol=0, atol=1e-9)
        for name, channel in ref.channels.items():
            np.testing.assert_allclose(got.channels[name], channel, rtol=0, atol=1e-9, err_msg=name)
