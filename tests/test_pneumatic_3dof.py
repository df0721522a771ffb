"""3-DOF heave/roll/pitch platform kinematics (seed 001 §2 and §5)."""

import math

import numpy as np
import pytest

from workbench.errors import InputError
from workbench.platforms.pneumatic_3dof import Pneumatic3Dof

P = Pneumatic3Dof()


def _grid(n=7):
    """Seeded grid of poses: heave +-5 cm, roll and pitch +-12 deg, plus random jitter."""
    rng = np.random.default_rng(42)
    h, r, p = np.meshgrid(np.linspace(-0.05, 0.05, n), np.linspace(-0.21, 0.21, n),
                          np.linspace(-0.21, 0.21, n))
    x = np.column_stack([h.ravel(), r.ravel(), p.ravel()])
    return x + rng.uniform(-0.005, 0.005, size=x.shape)


def test_rest_leg_lengths_match_seed_001():
    # Seed 001 §5: at p_z = 0.74 m the legs are 0.7411, 0.7843, 0.7843 m.
    np.testing.assert_allclose(P.rest_actuator_m, [0.7411, 0.7843, 0.7843], atol=1e-4)


def test_ik_output_satisfies_the_joint_plane_constraints_eqs_3_to_5():
    x = _grid()
    p, e = P.pose(x)
    a, b, g = e[:, 0], e[:, 1], e[:, 2]
    ux, uy = np.cos(g) * np.cos(b), np.sin(g) * np.cos(b)
    vx = np.cos(g) * np.sin(b) * np.sin(a) - np.sin(g) * np.cos(a)
    vy = np.sin(g) * np.sin(b) * np.sin(a) + np.cos(g) * np.cos(a)
    px, py = p[:, 0], p[:, 1]
    k = 0.25 / 0.6
    np.testing.assert_allclose(py + 0.5 * uy, 0, atol=1e-13)  # eq. 3
    np.testing.assert_allclose(py - 0.5 * uy + 0.15 * vy, -k * (px - 0.5 * ux + 0.15 * vx),  # eq. 4
                               atol=1e-13)
    np.testing.assert_allclose(py - 0.5 * uy - 0.15 * vy, k * (px - 0.5 * ux - 0.15 * vx),  # eq. 5
                               atol=1e-13)


def test_printed_closed_forms_eqs_7_to_9_and_leg_formulas_eqs_11_to_13_hold():
    # Checked before use: eqs. 7-9 follow from eqs. 3-5 for the printed geometry (no typo), and
    # eqs. 11-13 give the same leg lengths as |P + R B_i - A_i|.
    x = _grid()
    p, e = P.pose(x)
    a, b, g = e[:, 0], e[:, 1], e[:, 2]
    sa, ca, sb, cb, sg, cg = np.sin(a), np.cos(a), np.sin(b), np.cos(b), np.sin(g), np.cos(g)
    px, py, pz = p.T
    np.testing.assert_allclose(py, 0.5 * sg * cb - 0.0625 * cg * sb * sa + 0.0625 * sg * ca,  # eq. 7
                               atol=1e-13)
    np.testing.assert_allclose(px, 0.5 * cg * cb - 0.36 * cg * ca - 0.36 * sg * sb * sa,  # eq. 8
                               atol=1e-13)
    np.testing.assert_allclose(g, np.arcsin(-2 * py / cb), atol=1e-12)  # eq. 9
    l1 = np.sqrt((px + 0.5 * cg * cb - 0.6) ** 2 + (py + 0.5 * sg * cb) ** 2 + (pz - 0.5 * sb) ** 2)
    l2 = np.sqrt((px - 0.5 * cg * cb + 0.15 * cg * sb * sa - 0.15 * sg * ca + 0.6) ** 2
                 + (py - 0.5 * sg * cb + 0.15 * sg * sb * sa + 0.15 * cg * ca - 0.25) ** 2
                 + (pz + 0.5 * sb + 0.15 * cb * sa) ** 2)
    l3 = np.sqrt((px - 0.5 * cg * cb - 0.15 * cg * sb * sa + 0.15 * sg * ca + 0.6) ** 2
                 + (py - 0.5 * sg * cb - 0.15 * sg * sb * sa - 0.15 * cg * ca + 0.25) ** 2
                 + (pz + 0.5 * sb - 0.15 * cb * sa) ** 2)
    np.testing.assert_allclose(P.legs(x), np.column_stack([l1, l2, l3]), atol=1e-13)


def test_ik_fk_round_trip_on_a_seeded_grid():
    x = _grid()
    back = P.forward_kinematics(P.legs(x))
    np.testing.assert_allclose(back, x, atol=1e-9)
    np.testing.assert_allclose(P.legs(back), P.legs(x), atol=1e-10)


def test_forward_kinematics_refuses_unreachable_lengths():
    with pytest.raises(InputError, match="not reachable"):
        P.forward_kinematics(np.array([[0.1, 2.0, 0.1]]))


def test_follow_finds_the_pose_of_legs_that_jump():
    """Each sample's Newton starts from the previous pose; where the legs jump farther than that
    converges from, the pose is found afresh: still the pose of the legs, to round-off."""
    x = _grid()[:40]
    legs = P.legs(x)   # a grid: every sample far from the one before
    zero = np.zeros_like(legs)
    got = P.follow(np.arange(len(x)) * 0.01, legs, zero, zero)
    np.testing.assert_allclose(got.actuator_m, legs, atol=1e-11)
    np.testing.assert_allclose(np.column_stack([got.position_m[:, 2] - P.geometry.rest_heave_m,
                                                got.euler_rad[:, :2]]), x, atol=1e-9)
    with pytest.raises(InputError, match="not reachable"):
        P.follow([0.0, 0.01], np.vstack([legs[0], [0.1, 2.0, 0.1]]), zero[:2], zero[:2])


def test_follow_stays_linear_in_the_samples_when_the_legs_jump_now_and_then(monkeypatch):
    """Legs held at two far-apart poses in turn, 50 samples each, jump 99 times in 5000; each
    jump restarts the compiled loop, which must not run over the rest of the input again (that
    would be about N^2 / 2 = 125,000 samples here)."""
    from workbench.platforms import pneumatic_3dof

    x = np.repeat(np.tile([[0.04, 0.2, -0.2], [-0.04, -0.2, 0.2]], (50, 1)), 50, axis=0)
    legs = P.legs(x)
    zero = np.zeros_like(legs)
    loop = pneumatic_3dof._follow_loop(P.geometry)
    runs = []

    class Counting:
        def run(self, x0, inputs, c):
            runs.append(len(inputs))
            return loop.run(x0, inputs, c)

    monkeypatch.setattr(pneumatic_3dof, "_follow_loop", lambda geometry: Counting())
    got = P.follow(np.arange(len(x)) * 0.001, legs, zero, zero)
    np.testing.assert_allclose(got.actuator_m, legs, atol=1e-11)
    assert len(runs) >= 90   # the jumps did restart it
    assert sum(runs) <= 2 * len(x) + P.FOLLOW_MIN_RUN * len(runs)


def _smooth_pose(t):
    """A smooth multi-sine pose and its exact first and second derivatives."""
    amp = np.array([0.03, 0.12, 0.1])
    w = np.array([1.3, 2.1, 0.7])
    ph = np.array([0.2, 1.0, -0.5])
    s = np.sin(np.outer(t, w) + ph)
    c = np.cos(np.outer(t, w) + ph)
    return amp * s, amp * w * c, -amp * w * w * s


def test_exact_leg_rates_and_accelerations_match_finite_differences():
    h = 1e-4
    t = np.linspace(0, 6, 61)
    x, dx, ddx = _smooth_pose(t)
    tr = P.trajectory(t, x, dx, ddx)
    lp = P.legs(_smooth_pose(t + h)[0])
    lm = P.legs(_smooth_pose(t - h)[0])
    l0 = P.legs(x)
    np.testing.assert_allclose(tr.actuator_m, l0, atol=1e-14)
    np.testing.assert_allclose(tr.actuator_mps, (lp - lm) / (2 * h), atol=1e-8)
    np.testing.assert_allclose(tr.actuator_mps2, (lp - 2 * l0 + lm) / h**2, atol=1e-5)


def test_dependent_motion_derivatives_match_finite_differences():
    h = 1e-4
    t = np.linspace(0, 6, 31)
    tr = P.trajectory(t, *_smooth_pose(t))
    pp, ep = P.pose(_smooth_pose(t + h)[0])
    pm, em = P.pose(_smooth_pose(t - h)[0])
    p0, _ = P.pose(_smooth_pose(t)[0])
    np.testing.assert_allclose(tr.velocity_mps, (pp - pm) / (2 * h), atol=1e-9)
    np.testing.assert_allclose(tr.acceleration_mps2, (pp - 2 * p0 + pm) / h**2, atol=1e-5)
    # Angular velocity from the rotation matrices: skew(omega) = R' R^T.
    from workbench.rotations import rotation_zyx

    rdot = (rotation_zyx(ep) - rotation_zyx(em)) / (2 * h)
    skew = np.einsum("nij,nkj->nik", rdot, rotation_zyx(tr.euler_rad))
    omega = np.column_stack([skew[:, 2, 1], skew[:, 0, 2], skew[:, 1, 0]])
    np.testing.assert_allclose(tr.angular_velocity_radps, omega, atol=1e-8)


def test_leg_jacobian_matches_finite_differences():
    x = _grid(3)
    h = 1e-6
    jac = P.leg_jacobian(x)
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        np.testing.assert_allclose(jac[:, :, j], (P.legs(x + e) - P.legs(x - e)) / (2 * h), atol=1e-8)


def test_pitch_forward_shortens_the_front_leg():
    # Positive pitch about y (left) lowers the nose: the front leg A1 shortens, rear legs lengthen.
    legs = P.legs(np.array([[0.0, 0.0, math.radians(5)]]))[0]
    assert (legs[0] < P.rest_actuator_m[0] and legs[1] > P.rest_actuator_m[1]
            and legs[2] > P.rest_actuator_m[2])
