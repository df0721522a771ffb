"""fatrop on a window's optimal-control problem through its C interface, fed the stage's own
compiled derivatives (``stage.Stage.ocp``, generated into the library with ``fatrop_ocp.cpp``).

CasADi's fatrop plugin differentiates the whole NLP itself (the Jacobian of a map of the step with
respect to every input, then the Hessian of that): 70 s to build a window of 1,500 samples of the
3-DOF lap and 0.18 ms per sample and iteration to evaluate. Here each period's blocks come from
the stage's functions in the layout fatrop asks for, as IPOPT's come from ``stage.jacobian`` and
``stage.hessian`` (16 us per sample and iteration); fatrop's Riccati recursion does the rest.

That recursion spends most of its time in BLASFEO's small dense kernels, which the casadi wheel
ships in their generic (scalar C) build; ``blasfeo_kernels.cpp`` builds the three that dominate
for this CPU and is loaded before the wheel's BLASFEO (``kernel_library``), so BLASFEO's own calls
run them: the 3-DOF Monza lap's optimum 25-37 s instead of 44-54 s (in the same minutes), in the
same iterations.
"""

from __future__ import annotations

import ctypes
import functools
import json
import os
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from workbench import native

__all__ = ["FLAGS", "FatropWindow", "kernel_calls", "kernel_library", "library"]

FLAGS = ("Success", "MaxIterExceeded", "StopAtTinyStep", "StopAtAcceptablePoint", "LocalInfeasibility",
         "FeasiblePointFound", "DivergingIterates", "ErrorInStepComputation", "InvalidOption",
         "InternalError", "Unknown")
"""fatrop's return flags, by value."""

_DOUBLES = ctypes.POINTER(ctypes.c_double)


class _Window(ctypes.Structure):
    _fields_ = [("K", ctypes.c_int), ("nx", ctypes.c_int), ("nu", ctypes.c_int), ("nh", ctypes.c_int),
                ("constants", _DOUBLES), ("factors", _DOUBLES), ("jerk_weight", ctypes.c_double),
                ("ref", _DOUBLES), ("weight", _DOUBLES), ("start", _DOUBLES), ("lower", _DOUBLES),
                ("upper", _DOUBLES), ("x_guess", _DOUBLES), ("u_guess", _DOUBLES)]


class _Stats(ctypes.Structure):
    _fields_ = [("iterations", ctypes.c_int), ("primal_infeasibility", ctypes.c_double),
                ("dual_infeasibility", ctypes.c_double), ("search_direction_s", ctypes.c_double),
                ("evaluation_s", ctypes.c_double)]


def _casadi_folder() -> Path:
    return Path(ca.__file__).resolve().parent


def library(functions: tuple[ca.Function, ...]) -> ctypes.CDLL | None:
    """The solver built over the stage's ``ocp`` functions (cached by their generated code), or
    None where it cannot be built (no compiler, or a casadi wheel without fatrop's headers)."""
    if not functions or native.mode() == "off":
        return None
    generator = ca.CodeGenerator("optimal_ocp_stage.c", {"with_header": False})
    for function in functions:
        generator.add(function)
    return _built(generator.dump())


@functools.lru_cache(maxsize=4)
def _built(code: str) -> ctypes.CDLL | None:
    casadi = _casadi_folder()
    if not (casadi / "include" / "fatrop" / "ocp" / "OCPCInterface.h").is_file():
        return None
    folder = native.write_source(code, "optimal_ocp_stage.c")
    if folder is None:
        return None
    kernel_library()   # first: BLASFEO's calls to those kernels then reach it
    # fatrop's library finds blasfeo beside it (its rpath); loaded first, so this one does too
    for dependency in ("libblasfeo.so", "libfatrop.so"):
        if (casadi / dependency).is_file():
            ctypes.CDLL(str(casadi / dependency), mode=ctypes.RTLD_GLOBAL)
    # for this CPU: the stage's derivatives 28 % (Hessian) and 40 % (Jacobian) faster, a window of
    # the 3-DOF lap 13 % (5.36 s against 6.15 s, same iterations and cost)
    cpu_args, cpu_key = native.for_this_cpu()
    args = (f"-I{folder}", f"-I{casadi / 'include'}", f"-L{casadi}", "-lfatrop", "-lblasfeo", *cpu_args,
            f"-Wl,-rpath,{casadi}")
    lib = native.build(Path(__file__).with_name("fatrop_ocp.cpp"), args,
                       key=code.encode() + _fatrop_version(casadi) + cpu_key, name="fatrop_ocp")
    if lib is None:
        return None
    lib.wb_fatrop_solve.argtypes = [ctypes.POINTER(_Window), ctypes.c_double, ctypes.c_double, ctypes.c_int,
                                    ctypes.c_int, ctypes.c_int, ctypes.POINTER(ctypes.c_char_p), _DOUBLES,
                                    _DOUBLES, _DOUBLES, ctypes.POINTER(_Stats)]
    lib.wb_fatrop_solve.restype = ctypes.c_int
    lib.wb_watch_stop_signals.restype = lib.wb_unwatch_stop_signals.restype = None
    return lib


_KERNELS: list[ctypes.CDLL] = []
"""``blasfeo_kernels.cpp``'s library, once loaded (``kernel_library``)."""


def kernel_library() -> ctypes.CDLL | None:
    """``blasfeo_kernels.cpp`` built for this CPU and loaded into the process' global scope: the
    wheel's BLASFEO, loaded after it, then runs its kernels (None where it cannot be built). Only
    after it: ctypes loads a library with RTLD_NOW, binding its calls as it loads, so a BLASFEO
    loaded before keeps its own kernels for the process' life."""
    if not _KERNELS:
        cpu_args, cpu_key = native.for_this_cpu()
        path = native.shared_library(Path(__file__).with_name("blasfeo_kernels.cpp"), cpu_args, cpu_key)
        if path is None:
            return None
        lib = ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
        lib.wb_blasfeo_kernel_calls.restype = ctypes.c_long
        _KERNELS.append(lib)
    return _KERNELS[0]


def kernel_calls() -> int:
    """How often ``blasfeo_kernels.cpp``'s kernel_dgemm_nt_4x4_lib4 has run in this process (0 where
    it is not loaded). Once it is loaded every BLASFEO user in the process runs it, the CasADi
    plugins too; none does where BLASFEO was loaded before it (its calls then stay its own)."""
    return _KERNELS[0].wb_blasfeo_kernel_calls() if _KERNELS else 0


def _fatrop_version(casadi: Path) -> bytes:
    return " ".join(sorted(p.name for p in casadi.glob("libfatrop.so*"))).encode()


def _pointer(a: np.ndarray):
    return a.ctypes.data_as(_DOUBLES)


@dataclass(frozen=True)
class FatropWindow:
    """One window's problem for ``wb_fatrop_solve``: K samples, nx states, nu controls, nh legs;
    the stage's constants, the error factors and jerk weight as the cost takes them, the legs'
    bounds."""

    lib: ctypes.CDLL
    n_samples: int
    n_states: int
    n_controls: int
    n_legs: int
    constants: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    def solve(self, start: np.ndarray, ref: np.ndarray, weight: np.ndarray, factors: np.ndarray,
              jerk_weight: float, x_guess: np.ndarray, u_guess: np.ndarray, tolerance: float,
              max_iterations: int, options: dict[str, float] | None = None
              ) -> tuple[np.ndarray, np.ndarray, str, int, float, float, tuple[float, float]]:
        """(x (K, nx), u (K - 1, nu), fatrop's flag, iterations, primal and dual infeasibility, its
        time [s] in search directions and in the stage's functions and derivatives) from
        ``start`` for references ``ref`` (K, 6) of weight ``weight`` (K,); ``factors`` and
        ``jerk_weight`` as each stage's cost takes them; ``options``: further fatrop options (numbers
        by name), then those of $WORKBENCH_FATROP_OPTIONS (a JSON object, for diagnosis)."""
        k, nx, nu = self.n_samples, self.n_states, self.n_controls
        arrays = [np.ascontiguousarray(a, dtype=float) for a in
                  (self.constants, factors, ref, weight, start, self.lower, self.upper, x_guess, u_guess)]
        constants, factors, ref, weight, start, lower, upper, x_guess, u_guess = arrays
        window = _Window(k, nx, nu, self.n_legs, _pointer(constants), _pointer(factors), float(jerk_weight),
                         _pointer(ref), _pointer(weight), _pointer(start), _pointer(lower), _pointer(upper),
                         _pointer(x_guess), _pointer(u_guess))
        x, u, stats = np.empty((k, nx)), np.empty((k - 1, nu)), _Stats()
        # fatrop's log on stderr, for diagnosis: 5 every iteration and where the time went, 1 errors
        shown = int(os.environ.get("WORKBENCH_FATROP_PRINT", "0"))
        extra = {**(options or {}), **json.loads(os.environ.get("WORKBENCH_FATROP_OPTIONS", "{}"))}
        names = (ctypes.c_char_p * max(1, len(extra)))(*[k.encode() for k in extra])
        values = np.array(list(extra.values()) or [0.0], dtype=float)
        # a signal before the watch starts reaches Python's handler as the call returns (CPython
        # checks for signals after each call), one after it ends the solve
        self.lib.wb_watch_stop_signals()
        try:
            flag = self.lib.wb_fatrop_solve(ctypes.byref(window), tolerance, tolerance, max_iterations,
                                            shown, len(extra), names, _pointer(values), _pointer(x),
                                            _pointer(u), ctypes.byref(stats))
        finally:
            self.lib.wb_unwatch_stop_signals()
        name = FLAGS[flag] if 0 <= flag < len(FLAGS) else "Exception" if flag == -1 else f"flag {flag}"
        return (x, u, name, stats.iterations, stats.primal_infeasibility, stats.dual_infeasibility,
                (stats.search_direction_s, stats.evaluation_s))
