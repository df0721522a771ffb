"""The tracker's safety filter compiled against Ruckig's C++ library (``ruckig_filter.cpp``).

The ruckig wheel ships its headers and static library; the filter is built against them on
first use (about 2 s, ``workbench.native``). ``load()`` returns None where that is not possible
(no g++, no headers, a failed build), and ``RuckigTracker`` then runs its Python
implementation, which computes the same states (tests/test_tracking.py).
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import numpy as np

from workbench import native

__all__ = ["NativeFilter", "load"]

_SOURCE = Path(__file__).with_name("ruckig_filter.cpp")
_DOUBLES = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
_BYTES = np.ctypeslib.ndpointer(dtype=np.uint8, flags="C_CONTIGUOUS")


@functools.cache
def load() -> ctypes.CDLL | None:
    """The compiled filter library, built if needed; None when it cannot be built here."""
    args = native.ruckig_build_args()
    if args is None:
        return None
    lib = native.build(_SOURCE, args, key=_SOURCE.with_suffix(".hpp").read_bytes() + native.ruckig_key())
    if lib is None:
        return None
    lib.wb_filter_new.restype = ctypes.c_void_p
    lib.wb_filter_new.argtypes = [ctypes.c_int, _DOUBLES, ctypes.c_double, ctypes.c_double]
    lib.wb_filter_free.argtypes = [ctypes.c_void_p]
    lib.wb_filter_step.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    lib.wb_filter_track_axis.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int64, _DOUBLES, _DOUBLES,
                                         _DOUBLES, _BYTES]
    return lib


class NativeFilter:
    """One compiled filter for n axes (limits (n, 5): p_min, p_max, v_max, a_max, j_max)."""

    def __init__(self, lib: ctypes.CDLL, limits: np.ndarray, period_s: float, preview_s: float):
        limits = np.ascontiguousarray(limits, dtype=np.float64)
        self._lib, self._n = lib, len(limits)
        self._handle = ctypes.c_void_p(lib.wb_filter_new(self._n, limits, period_s, preview_s))
        # Fixed buffers for step(): their addresses are taken once, each call only copies values.
        self._state, self._refs = np.zeros((self._n, 3)), np.zeros((self._n, 3))
        self._braked = np.zeros(self._n, dtype=np.uint8)
        self._pointers = (self._handle, self._state.ctypes.data, self._refs.ctypes.data,
                          self._braked.ctypes.data)

    def __del__(self):
        if getattr(self, "_handle", None):
            self._lib.wb_filter_free(self._handle)

    def step(self, p, v, a, p_ref, v_ref, a_ref):
        """One period of every axis from the state (p, v, a) towards the reference state, all
        (n,): the next (p, v, a) and which axes braked, or None if a stop could not be planned."""
        state, refs = self._state, self._refs
        state[:, 0], state[:, 1], state[:, 2] = p, v, a
        refs[:, 0], refs[:, 1], refs[:, 2] = p_ref, v_ref, a_ref
        if self._lib.wb_filter_step(*self._pointers) != 0:
            return None
        return state[:, 0].copy(), state[:, 1].copy(), state[:, 2].copy(), self._braked.astype(bool)

    def track_axis(self, j: int, start: np.ndarray, targets: np.ndarray):
        """Axis j from ``start`` (p, v, a) over ``targets`` (N, 3): states (N, 3), braked (N,);
        raises RuntimeError with the sample whose stop could not be planned."""
        n = len(targets)
        out, braked = np.empty((n, 3)), np.zeros(n, dtype=np.uint8)
        status = self._lib.wb_filter_track_axis(self._handle, j, n,
                                                np.ascontiguousarray(start, dtype=np.float64),
                                                np.ascontiguousarray(targets, dtype=np.float64), out, braked)
        if status != 0:
            raise RuntimeError(f"ruckig could not stop axis {j} at sample {-1 - status}")
        return out, braked.astype(bool)
