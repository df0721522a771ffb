"""Box-constrained least squares, argmin 0.5 x'Hx - g'x over lo <= x <= hi (H positive
definite): the serial robot's per-period IK problem.

An exact active-set iteration, in Python (``box_least_squares_py``) and the same steps in C++
(``box_qp.cpp``, built on first use by ``workbench.native``); ``BoxSolver`` runs the
compiled one where it can be built. tests/test_serial_robot.py holds both equal to each other
and to scipy's BVLS.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import numpy as np

from workbench import native

__all__ = ["BoxSolver", "box_least_squares_py"]


def box_least_squares_py(h: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, iterations: int = 50):
    """The minimiser (n,), or None if not found within ``iterations`` active-set changes (the
    primal active set of ``box_qp.hpp``, step for step)."""
    x = np.linalg.solve(h, g)
    if np.all(x >= lo) and np.all(x <= hi):   # the unconstrained minimum is inside: no bound is active
        return x
    held = (x < lo) | (x > hi)
    x = np.clip(x, lo, hi)
    tol = 1e-9 * (np.abs(g).max() + 1.0)
    for _ in range(iterations):
        free = ~held
        y = np.linalg.solve(h[np.ix_(free, free)], g[free] - h[np.ix_(free, held)] @ x[held])
        d = y - x[free]
        room = np.where(d < 0, lo[free] - x[free], hi[free] - x[free])
        step, blocking = 1.0, -1
        for r, i in enumerate(np.flatnonzero(free)):   # the longest step toward y inside the box
            if d[r] != 0.0 and room[r] / d[r] < step:
                step, blocking = max(room[r] / d[r], 0.0), i
        x[free] = y if blocking < 0 else x[free] + step * d
        if blocking >= 0:   # onto its bound exactly, and held there
            near_lo = abs(x[blocking] - lo[blocking]) <= abs(x[blocking] - hi[blocking])
            x[blocking] = lo[blocking] if near_lo else hi[blocking]
            held[blocking] = True
            continue
        grad = h @ x - g   # the held variables' multipliers: +grad at lo, -grad at hi
        wrong = np.where(held, np.where(x <= lo, -grad, grad), -np.inf)
        release = int(np.argmax(wrong))
        if not wrong[release] > tol:
            return x
        held[release] = False
    return None


@functools.cache
def _library():
    source = Path(__file__).with_name("box_qp.cpp")
    lib = native.build(source, key=source.with_suffix(".hpp").read_bytes())
    if lib is not None:
        lib.wb_box_least_squares.argtypes = ([ctypes.c_int] + [ctypes.c_void_p] * 4
                                             + [ctypes.c_int, ctypes.c_void_p])
    return lib


class BoxSolver:
    """The problem held in fixed arrays h (n, n), g, lo, hi (n,), solved for their contents at
    each call (compiled where possible, else ``box_least_squares_py``): x (n,) or None.

    h must hold a symmetric matrix: the compiled solver reads it row-major whatever its order."""

    def __init__(self, h: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, iterations: int = 50,
                 compiled: bool | None = None):
        for a in (h, g, lo, hi):
            if a.dtype != np.float64 or not (a.flags.c_contiguous or a.flags.f_contiguous):
                raise ValueError("BoxSolver needs contiguous float64 arrays")
        self._arrays, self._iterations = (h, g, lo, hi), iterations
        self._lib = _library() if compiled is not False else None
        if compiled and self._lib is None:
            raise RuntimeError("the compiled box least squares cannot be built here (needs g++)")
        self._x = np.empty(len(g))
        self._args = (len(g), h.ctypes.data, g.ctypes.data, lo.ctypes.data, hi.ctypes.data, iterations,
                      self._x.ctypes.data)

    def __call__(self) -> np.ndarray | None:
        if self._lib is None:
            return box_least_squares_py(*self._arrays, self._iterations)
        return self._x.copy() if self._lib.wb_box_least_squares(*self._args) else None
