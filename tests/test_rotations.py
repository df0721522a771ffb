"""ZYX rotation helpers: orthonormality and consistency of the Euler-rate maps."""

import numpy as np

from workbench.rotations import euler_rates_from_body_rates, rotation_zyx, world_omega_from_euler_rates


def test_rotation_is_orthonormal_and_matches_elementary_product():
    rng = np.random.default_rng(1)
    e = rng.uniform(-1, 1, size=(20, 3))
    r = rotation_zyx(e)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", r, r), np.tile(np.eye(3), (20, 1, 1)), atol=1e-14)
    a, b, g = e[0]
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(g), -np.sin(g), 0], [np.sin(g), np.cos(g), 0], [0, 0, 1]])
    np.testing.assert_allclose(r[0], rz @ ry @ rx, atol=1e-15)


def test_euler_rate_transform_inverts_the_body_rate_map():
    rng = np.random.default_rng(2)
    e = rng.uniform(-1, 1, size=(50, 3))
    w_body = rng.normal(size=(50, 3))
    rates = euler_rates_from_body_rates(e, w_body)
    w_world = world_omega_from_euler_rates(e, rates)
    back = np.einsum("nji,nj->ni", rotation_zyx(e), w_world)
    np.testing.assert_allclose(back, w_body, atol=1e-12)


def test_world_omega_matches_differentiated_rotation():
    e0 = np.array([0.3, -0.2, 0.5])
    de = np.array([0.4, 0.1, -0.7])
    h = 1e-6
    rdot = (rotation_zyx(e0 + h * de) - rotation_zyx(e0 - h * de)) / (2 * h)
    skew = rdot @ rotation_zyx(e0).T
    w = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
    np.testing.assert_allclose(world_omega_from_euler_rates(e0, de), w, atol=1e-8)


def test_casadi_twins_equal_the_numpy_functions():
    import casadi as ca

    from workbench.rotations import euler_rates_sx, rotation_zyx_sx

    e, w = ca.SX.sym("e", 3), ca.SX.sym("w", 3)
    rot = ca.Function("rot", [e], [rotation_zyx_sx(e[0], e[1], e[2])])
    rates = ca.Function("rates", [e, w], [euler_rates_sx(e[0], e[1], w)])
    rng = np.random.default_rng(2)
    for euler, omega in zip(rng.uniform(-1.2, 1.2, (50, 3)), rng.normal(size=(50, 3))):
        np.testing.assert_allclose(np.asarray(rot(euler)), rotation_zyx(euler), rtol=0, atol=1e-15)
        np.testing.assert_allclose(np.asarray(rates(euler, omega)).ravel(),
                                   euler_rates_from_body_rates(euler, omega), rtol=0, atol=1e-14)
