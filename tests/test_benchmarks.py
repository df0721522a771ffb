"""The benchmark baseline computes the same numbers as the library (to 1e-9); no timings here."""

import dataclasses
from unittest import mock

import numpy as np
import pytest
from conftest import PAPER_STUDY, ROOT

from benchmarks.baseline import PerSampleCylindricalWashout, run_chain
from workbench.chain import run_study
from workbench.cueing import cylindrical
from workbench.study import load_study


def _hexapod_without_tracking_or_limiting():
    """The hobby hexapod study on ideal legs, its specific force only scaled (as the baseline)."""
    from workbench.cueing.classical import SpecificForceShaping
    from workbench.tracking.spec import TrackingSpec

    study = load_study(ROOT / "studies" / "hexapod_hobby.toml")
    scaled_only = SpecificForceShaping(study.cueing.specific_force.scale)
    cueing = dataclasses.replace(study.cueing, specific_force=scaled_only)
    return dataclasses.replace(study, cueing=cueing,
                               platform=dataclasses.replace(study.platform, tracking=TrackingSpec()))


@pytest.mark.parametrize("make", [lambda: load_study(PAPER_STUDY), _hexapod_without_tracking_or_limiting],
                         ids=["3dof", "hexapod"])
def test_per_sample_baseline_matches_the_library(make):
    study = make()
    sig = study.load_signal()
    n = 400  # 4 s: includes the start of the first acceleration
    k0 = 300
    short = type(sig)(sig.t_s[k0:k0 + n] - sig.t_s[k0], sig.specific_force_mps2[k0:k0 + n],
                      sig.angular_velocity_radps[k0:k0 + n])
    legs, rates, accs, peaks = run_chain(study.cueing, study.platform.build().kinematics, short)
    result = run_study(study, short)
    motion = result.realisation.motion
    np.testing.assert_allclose(legs, motion.position, atol=1e-9)
    np.testing.assert_allclose(rates, motion.velocity, atol=1e-9)
    np.testing.assert_allclose(accs, motion.acceleration, atol=1e-9)
    axes = result.limits.axes
    np.testing.assert_allclose(peaks[0], [a.peak_excursion for a in axes], atol=1e-9)
    np.testing.assert_allclose(peaks[1], [a.peaks["velocity"] for a in axes], atol=1e-9)
    np.testing.assert_allclose(peaks[2], [a.peaks["acceleration"] for a in axes], atol=1e-9)


def test_per_sample_cylindrical_washout_matches_the_library():
    study = load_study(ROOT / "studies" / "cms_f1_lap.toml")
    platform = study.platform.build()
    lap = study.load_signal()   # the Monza lap at the robot's period: braking, corners, kerbs
    assert abs(lap.period_s - platform.control_period_s) < 1e-12
    short = lap.head(3000)
    for params in (study.cueing, dataclasses.replace(study.cueing, inertial_compensation=False),
                   dataclasses.replace(study.cueing, translation_frame="cabin")):
        got = params.build(platform).run(short)   # what run_study runs
        ref = PerSampleCylindricalWashout(params.resolved(platform.neutral_position_m)).run(short)
        for name in ("position_m", "velocity_mps", "acceleration_mps2", "euler_rad", "euler_rate_radps"):
            np.testing.assert_allclose(getattr(got.motion, name), getattr(ref.motion, name),
                                       rtol=0, atol=1e-9, err_msg=name)
        np.testing.assert_allclose(got.desired_cues, ref.desired_cues, rtol=0, atol=1e-9)
        for name, channel in ref.channels.items():
            np.testing.assert_allclose(got.channels[name], channel, rtol=0, atol=1e-9, err_msg=name)


def test_the_benchmark_patch_puts_the_per_sample_washout_into_run_study():
    """The serial-robot baseline patches ``cylindrical.CylindricalWashout``: the study's cueing
    must then build the per-sample washout (and only then)."""
    study = load_study(ROOT / "studies" / "cms_f1_lap.toml")
    platform = study.platform.build()
    with mock.patch.object(cylindrical, "CylindricalWashout", PerSampleCylindricalWashout):
        assert type(study.cueing.build(platform)) is PerSampleCylindricalWashout
    assert type(study.cueing.build(platform)) is cylindrical.CylindricalWashout
