"""Running CasADi step functions fast: compiled over a whole input (``StepLoop``), over a long
input in CasADi's virtual machine (``run_steps``) and call by call on fixed numpy buffers
(``InPlaceCall``).

``f.mapaccum(N)`` costs time to build that grows faster than N (0.04 s for 4096 steps, 0.5 s
for 20,000 with the cylindrical washout's step), so long runs are cut into chunks of one
mapaccum each, the state carried from chunk to chunk: the same arithmetic, the same numbers.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import casadi as ca
import numpy as np

from workbench import native

__all__ = ["InPlaceCall", "StepLoop", "row_pairs", "run_steps"]

CHUNK = 4096


def run_steps(step: ca.Function, x0, inputs: tuple[np.ndarray, ...], n: int,
              chunk: int = CHUNK) -> list[np.ndarray]:
    """Iterate ``step(x_k, u1_k, u2_k, ...) -> (x_k+1, y1_k, ...)`` for n steps from ``x0``,
    inputs (n_ui, n) column by column; returns [X (n_x, n), Y1 (n_y1, n), ...], X holding the
    states after each step, as ``step.mapaccum(n)`` does."""
    runners: dict[int, ca.Function] = {}
    parts: list[list[np.ndarray]] = []
    x = x0
    for k0 in range(0, n, chunk):
        m = min(chunk, n - k0)
        if m not in runners:
            runners[m] = step.mapaccum(f"{step.name()}_steps", m)
        result = runners[m](x, *(u[:, k0:k0 + m] for u in inputs))
        result = [np.asarray(r) for r in (result if isinstance(result, (tuple, list)) else (result,))]
        x = result[0][:, -1]
        parts.append(result)
    return [np.hstack(column) for column in zip(*parts)]


def row_pairs(table: np.ndarray) -> np.ndarray:
    """(N, 2 w) rows (table[k], table[k + 1]) of a C-contiguous (N + 1, w) table, as overlapping
    views of it (``StepLoop.run`` reads them where they lie): a step's inputs at a sample and the
    next."""
    width = table.shape[1]
    return np.lib.stride_tricks.sliding_window_view(table.ravel(), 2 * width)[::width]


class InPlaceCall:
    """A CasADi function evaluated on fixed numpy buffers (``Function.buffer``), with no
    conversion per call: fill ``inputs``, call, read ``outputs`` (arrays of each result's shape,
    Fortran-ordered as CasADi stores them; ``bind_output`` points a result at another array)."""

    def __init__(self, fn: ca.Function):
        shaped = lambda rows, cols: np.zeros(rows) if cols == 1 else np.zeros((rows, cols), order="F")
        self.inputs = [shaped(*fn.size_in(i)) for i in range(fn.n_in())]
        self.outputs = [shaped(*fn.size_out(i)) for i in range(fn.n_out())]
        self._buffer, self._evaluate = fn.buffer()
        for i, x in enumerate(self.inputs):   # x.T: CasADi's column-major layout as a C-ordered view
            self._buffer.set_arg(i, memoryview(x.T))
        for i, x in enumerate(self.outputs):
            self.bind_output(i, x)

    def bind_output(self, i: int, array: np.ndarray) -> None:
        """Write result i into ``array`` (its shape, Fortran order) from the next call on."""
        self._buffer.set_res(i, memoryview(array.T))

    def __call__(self) -> None:
        self._evaluate()


_LOOP_SOURCE = Path(__file__).with_name("step_loop.cpp")


@functools.lru_cache(maxsize=32)
def _build_loop(generated: str, name: str) -> ctypes.CDLL | None:
    folder = native.write_source(generated, "step_generated.c")
    if folder is None:
        return None
    # for this CPU: the classical washout's step 12 % and the 3-DOF sample model 10 % faster; no
    # contraction into fused multiply-adds, so the very numbers of CasADi's virtual machine (the
    # serial robot's best-feasible IK turns round-off into visible differences)
    cpu_args, cpu_key = native.for_this_cpu()
    args = (f"-I{folder}", f"-DWB_STEP={name}", f"-DWB_STEP_WORK={name}_work", *cpu_args, "-ffp-contract=off")
    lib = native.build(_LOOP_SOURCE, args, key=generated.encode() + cpu_key, name=f"steps_{name}")
    if lib is not None:
        lib.wb_steps.restype = ctypes.c_int64
        lib.wb_steps.argtypes = [ctypes.c_int64] * 4 + [ctypes.c_void_p] * 4
    return lib


class StepLoop:
    """``step(x (nx,), u (nu,), c (nc,)) -> (x_next (nx,), y (ny,))`` iterated over a whole input:
    compiled (CasADi's generated C code of the step in a C++ loop, ``step_loop.cpp``, built once
    per step by ``workbench.native`` and cached on disk) where it can be built, else in CasADi's
    virtual machine (``run_steps``, the same arithmetic). ``c`` holds the coefficients that stay
    fixed over a run (parameters as inputs: one build serves every parameter set)."""

    def __init__(self, step: ca.Function):
        self.step = step
        self.nx, self.nu, self.nc = (step.numel_in(i) for i in range(3))
        self.ny = step.numel_out(1)
        generator = ca.CodeGenerator("step_generated.c", {"with_header": False})
        generator.add(step)
        self._lib = _build_loop(generator.dump(), step.name())

    @property
    def compiled(self) -> bool:
        return self._lib is not None

    @property
    def code_path(self) -> str:
        """Which implementation runs the step, for reports."""
        return "compiled (step_loop.cpp)" if self.compiled else "CasADi's virtual machine (no C++ compiler)"

    def run(self, x0: np.ndarray, u: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x after the last sample (nx,), y (n, ny)) for inputs u (n, nu) from state x0; y is
        column-major (each output one contiguous series, ``y[:, j]`` cheap to read). Rows of u
        that lie evenly apart, each contiguous, are read where they lie (they may overlap: a
        ``sliding_window_view``); other layouts are copied first."""
        u = np.asarray(u, dtype=np.float64).reshape(-1, self.nu)
        rows_apart = u.strides[0] // 8 if u.strides[1] == 8 and u.strides[0] % 8 == 0 else None
        if self._lib is None or rows_apart is None or rows_apart < 0:
            u, rows_apart = np.ascontiguousarray(u), self.nu
        c = np.ascontiguousarray(c, dtype=np.float64).ravel()
        x = np.array(x0, dtype=np.float64).ravel()
        if (x.size, c.size) != (self.nx, self.nc):
            raise ValueError(f"{self.step.name()}: state and coefficients of sizes ({x.size}, {c.size}), "
                             f"expected ({self.nx}, {self.nc})")
        n = len(u)
        if self._lib is None:
            if n == 0:
                return x, np.empty((0, self.ny))
            # c as an input, not folded into the step as constants: the very arithmetic compiled.
            repeated = np.broadcast_to(c[:, None], (self.nc, n))
            states, y = run_steps(self.step, x, (u.T, repeated), n)
            return states[:, -1].copy(), np.asfortranarray(y.T)
        y = np.empty((self.ny, n))
        done = self._lib.wb_steps(n, self.nx, rows_apart, self.ny, x.ctypes.data, u.ctypes.data,
                                  c.ctypes.data, y.ctypes.data)
        if done != n:
            raise RuntimeError(f"{self.step.name()}: the compiled step failed at sample {done}")
        return x, y.T
