"""The serial robot's IK loop compiled (``ik_loop.cpp``): CasADi's generated C code of the
per-period problem (``serial_robot._ik_period``), the box least squares and the Ruckig safety
filter, looped in C++. Built by ``workbench.native`` once per generated code (the robot and IK
parameters are constants in it, so tuning a washout reuses one build); ``load`` returns None
where that is not possible, and ``best_feasible_motion`` then runs its Python loop.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import casadi as ca
import numpy as np

from workbench import native

__all__ = ["CompiledIk", "load"]

_SOURCE = Path(__file__).with_name("ik_loop.cpp")
_TRACKING = Path(__file__).resolve().parents[1] / "tracking"


@functools.lru_cache(maxsize=8)
def _build(generated: str) -> ctypes.CDLL | None:
    args = native.ruckig_build_args()
    folder = None if args is None else native.write_source(generated, "ik_period_generated.c")
    if folder is None:
        return None
    headers = b"".join(p.read_bytes()
                       for p in (_SOURCE.with_name("box_qp.hpp"), _TRACKING / "ruckig_filter.hpp"))
    lib = native.build(_SOURCE, (f"-I{folder}", f"-I{_TRACKING}", *args), key=headers + native.ruckig_key(),
                       name="ik_loop")
    if lib is not None:
        lib.wb_ik_new.restype = ctypes.c_void_p
        lib.wb_ik_new.argtypes = [ctypes.c_void_p, ctypes.c_double]
        lib.wb_ik_free.argtypes = [ctypes.c_void_p]
        lib.wb_ik_run.restype = ctypes.c_int64
        lib.wb_ik_run.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64] + [ctypes.c_void_p] * 8
    return lib


_LOADED: dict[int, tuple[ca.Function, ctypes.CDLL | None]] = {}


def load(period_fn: ca.Function) -> ctypes.CDLL | None:
    """The compiled loop around ``period_fn``, built if needed; None when it cannot be built.
    Kept per function object (generating its code takes 10-20 ms; ``_ik_period`` gives a tuning's
    trials one object)."""
    if native.mode() == "off":
        return None
    hit = _LOADED.get(id(period_fn))
    if hit is not None and hit[0] is period_fn:
        return hit[1]
    generator = ca.CodeGenerator("ik_period_generated.c", {"with_header": False})
    generator.add(period_fn)
    lib = _build(generator.dump())
    if len(_LOADED) >= 16:
        _LOADED.clear()
    _LOADED[id(period_fn)] = (period_fn, lib)
    return lib


class CompiledIk:
    """One run of the compiled loop: limits (6, 5) rows (q_min, q_max, v_max, a_max, j_max)."""

    def __init__(self, lib: ctypes.CDLL, limits: np.ndarray, period_s: float):
        self._lib = lib
        self._handle = ctypes.c_void_p(
            lib.wb_ik_new(np.ascontiguousarray(limits, dtype=np.float64).ctypes.data, period_s))

    def __del__(self):
        if getattr(self, "_handle", None):
            self._lib.wb_ik_free(self._handle)

    def run(self, k0: int, state: np.ndarray, refs: np.ndarray, wish0: np.ndarray | None, out) -> int:
        """Periods k0.. (see ``wb_ik_run``): state (18,) and the (n, 6) arrays of ``out`` (q, dq,
        ddq, err, braked as uint8) are written in place; returns where it stopped."""
        q, dq, ddq, err, braked = out
        for a in (state, refs, q, dq, ddq, err, braked):
            assert a.flags.c_contiguous
        return self._lib.wb_ik_run(self._handle, k0, len(refs), state.ctypes.data, refs.ctypes.data,
                                   None if wish0 is None
                                   else np.ascontiguousarray(wish0, dtype=np.float64).ctypes.data,
                                   q.ctypes.data, dq.ctypes.data, ddq.ctypes.data, err.ctypes.data,
                                   braked.ctypes.data)
