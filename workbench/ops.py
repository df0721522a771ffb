"""Array namespaces for formulas written once and evaluated on numpy arrays or CasADi symbols.

A formula that takes ``ops`` (the tilt coordination's jets, a hexapod's leg lengths) computes
with numpy arrays by default (``NumpyOps``) and builds the CasADi model of the same arithmetic
with ``CasadiOps`` (``workbench.tuning.casadi_model``, compiled for long runs).
"""

from __future__ import annotations

import casadi
import numpy as np

from workbench.rotations import rotation_zyx, rotation_zyx_sx

__all__ = ["CasadiOps", "NumpyOps"]


class NumpyOps:
    where = staticmethod(np.where)
    abs = staticmethod(np.abs)
    sign = staticmethod(np.sign)
    tanh = staticmethod(np.tanh)
    sqrt = staticmethod(np.sqrt)
    asin = staticmethod(np.arcsin)
    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    atan2 = staticmethod(np.arctan2)
    fmax = staticmethod(np.fmax)

    @staticmethod
    def rotation(euler):
        """R = Rz(yaw) Ry(pitch) Rx(roll) of (roll, pitch, yaw) arrays (N,): R[i][j] (N,) each."""
        r = rotation_zyx(np.stack(euler, axis=-1))
        return tuple(tuple(r[:, i, j] for j in range(3)) for i in range(3))


class CasadiOps:
    where = staticmethod(casadi.if_else)
    abs = staticmethod(casadi.fabs)
    sign = staticmethod(casadi.sign)
    tanh = staticmethod(casadi.tanh)
    sqrt = staticmethod(casadi.sqrt)
    asin = staticmethod(casadi.asin)
    sin = staticmethod(casadi.sin)
    cos = staticmethod(casadi.cos)
    atan2 = staticmethod(casadi.atan2)
    fmax = staticmethod(casadi.fmax)

    @staticmethod
    def rotation(euler):
        """R = Rz(yaw) Ry(pitch) Rx(roll) of (roll, pitch, yaw) scalars: R[i][j] each."""
        r = rotation_zyx_sx(*euler)
        return tuple(tuple(r[i, j] for j in range(3)) for i in range(3))
