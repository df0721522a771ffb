"""Roll-pitch-yaw (ZYX) rotations, vectorised over samples.

Convention everywhere in workbench: R = Rz(yaw) Ry(pitch) Rx(roll) maps body-frame vectors into
the base/world frame; euler arrays are (..., 3) = (roll, pitch, yaw) [rad].
"""

from __future__ import annotations

import numpy as np

__all__ = ["euler_rates_from_body_rates", "euler_rates_sx", "rotation_zyx", "rotation_zyx_sx",
           "world_omega_from_euler_rates"]


def rotation_zyx(euler_rad: np.ndarray) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), shape (..., 3, 3) (seed 001 eq. 6)."""
    e = np.asarray(euler_rad, dtype=float)
    sa, sb, sg = np.sin(e[..., 0]), np.sin(e[..., 1]), np.sin(e[..., 2])
    ca, cb, cg = np.cos(e[..., 0]), np.cos(e[..., 1]), np.cos(e[..., 2])
    r = np.empty(e.shape[:-1] + (3, 3))
    r[..., 0, 0] = cg * cb
    r[..., 0, 1] = cg * sb * sa - sg * ca
    r[..., 0, 2] = cg * sb * ca + sg * sa
    r[..., 1, 0] = sg * cb
    r[..., 1, 1] = sg * sb * sa + cg * ca
    r[..., 1, 2] = sg * sb * ca - cg * sa
    r[..., 2, 0] = -sb
    r[..., 2, 1] = cb * sa
    r[..., 2, 2] = cb * ca
    return r


def euler_rates_from_body_rates(euler_rad: np.ndarray, omega_body_radps: np.ndarray) -> np.ndarray:
    """Euler-angle rates from body angular velocity (seed 001 eq. 19, T_B).

    roll' = p + sin(roll) tan(pitch) q + cos(roll) tan(pitch) r
    pitch' = cos(roll) q - sin(roll) r
    yaw' = (sin(roll) q + cos(roll) r) / cos(pitch)
    """
    e = np.asarray(euler_rad, dtype=float)
    w = np.asarray(omega_body_radps, dtype=float)
    sa, ca = np.sin(e[..., 0]), np.cos(e[..., 0])
    tb, cb = np.tan(e[..., 1]), np.cos(e[..., 1])
    p, q, r = w[..., 0], w[..., 1], w[..., 2]
    return np.stack([p + sa * tb * q + ca * tb * r, ca * q - sa * r, (sa * q + ca * r) / cb], axis=-1)


def world_omega_from_euler_rates(euler_rad: np.ndarray, euler_rate_radps: np.ndarray) -> np.ndarray:
    """World-frame angular velocity yaw' e_z + pitch' Rz e_y + roll' Rz Ry e_x, shape (..., 3)."""
    e = np.asarray(euler_rad, dtype=float)
    d = np.asarray(euler_rate_radps, dtype=float)
    sb, cb = np.sin(e[..., 1]), np.cos(e[..., 1])
    sg, cg = np.sin(e[..., 2]), np.cos(e[..., 2])
    da, db, dg = d[..., 0], d[..., 1], d[..., 2]
    return np.stack([-sg * db + cg * cb * da, cg * db + sg * cb * da, dg - sb * da], axis=-1)


def rotation_zyx_sx(roll, pitch, yaw):
    """``rotation_zyx`` of one sample for CasADi expressions: a 3x3 matrix."""
    import casadi

    sa, ca, sb = casadi.sin(roll), casadi.cos(roll), casadi.sin(pitch)
    cb, sg, cg = casadi.cos(pitch), casadi.sin(yaw), casadi.cos(yaw)
    return casadi.vertcat(
        casadi.horzcat(cg * cb, cg * sb * sa - sg * ca, cg * sb * ca + sg * sa),
        casadi.horzcat(sg * cb, sg * sb * sa + cg * ca, sg * sb * ca - cg * sa),
        casadi.horzcat(-sb, cb * sa, cb * ca),
    )


def euler_rates_sx(roll, pitch, w):
    """``euler_rates_from_body_rates`` of one sample for CasADi expressions (seed 001 eq. 19)."""
    import casadi

    sa, c = casadi.sin(roll), casadi.cos(roll)
    cb = casadi.cos(pitch)
    tb = casadi.sin(pitch) / cb
    return casadi.vertcat(w[0] + sa * tb * w[1] + c * tb * w[2], c * w[1] - sa * w[2],
                          (sa * w[1] + c * w[2]) / cb)
