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

__all__ = ["InPlaceCall", "StepLoop", "held_pairs", "run_steps", "step_body"]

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


def held_pairs(table: np.ndarray) -> np.ndarray:
    """(N, 2 w) rows (table[k], table[k + 1]) of a C-contiguous (N + 1, w) table whose first N rows
    hold a run's inputs, its last row set here to the one before (the last sample's next is
    itself): each sample's inputs and the next's, as overlapping views of the table
    (``StepLoop.run`` reads them where they lie; the caller fills the table in place, no copy)."""
    table[-1] = table[-2]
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


# How each SX operation of a step is written in C++: the expression CasADi's virtual machine
# evaluates, so that the compiled loop gives its very numbers (a step using another operation is
# compiled from CasADi's own generated code instead).
_BINARY_OPS = {ca.OP_ADD: "{0}+{1}", ca.OP_SUB: "{0}-{1}", ca.OP_MUL: "{0}*{1}", ca.OP_DIV: "{0}/{1}",
               ca.OP_POW: "std::pow({0},{1})", ca.OP_ATAN2: "std::atan2({0},{1})",
               # the VM's fmin and fmax keep the first of two zeros (std::fmin(0., -0.) is -0.)
               ca.OP_FMIN: "{1}<{0}||{0}!={0}?{1}:{0}", ca.OP_FMAX: "{1}>{0}||{0}!={0}?{1}:{0}",
               ca.OP_COPYSIGN: "std::copysign({0},{1})", ca.OP_FMOD: "std::fmod({0},{1})",
               ca.OP_HYPOT: "std::hypot({0},{1})", ca.OP_LT: "{0}<{1}", ca.OP_LE: "{0}<={1}",
               ca.OP_EQ: "{0}=={1}", ca.OP_NE: "{0}!={1}", ca.OP_AND: "{0}&&{1}", ca.OP_OR: "{0}||{1}",
               ca.OP_IF_ELSE_ZERO: "{0}==0?0.:{1}"}
_UNARY_OPS = {ca.OP_NEG: "-{0}", ca.OP_SQ: "{0}*{0}", ca.OP_TWICE: "2.*{0}", ca.OP_INV: "1./{0}",
              ca.OP_NOT: "!{0}", ca.OP_SIGN: "{0}<0?-1.:{0}>0?1.:{0}", ca.OP_FABS: "std::fabs({0})",
              **{op: f"std::{name}({{0}})" for op, name in (
                  (ca.OP_SQRT, "sqrt"), (ca.OP_EXP, "exp"), (ca.OP_LOG, "log"), (ca.OP_SIN, "sin"),
                  (ca.OP_COS, "cos"), (ca.OP_TAN, "tan"), (ca.OP_ASIN, "asin"), (ca.OP_ACOS, "acos"),
                  (ca.OP_ATAN, "atan"), (ca.OP_SINH, "sinh"), (ca.OP_COSH, "cosh"), (ca.OP_TANH, "tanh"),
                  (ca.OP_ASINH, "asinh"), (ca.OP_ACOSH, "acosh"), (ca.OP_ATANH, "atanh"),
                  (ca.OP_FLOOR, "floor"), (ca.OP_CEIL, "ceil"), (ca.OP_ERF, "erf"),
                  (ca.OP_EXPM1, "expm1"), (ca.OP_LOG1P, "log1p"))}}


def _literal(value: float) -> str:
    """``value`` as a C++ double literal (``repr`` round-trips; inf and NaN by <cmath>'s macros)."""
    if np.isnan(value):
        return "NAN"
    return ("-HUGE_VAL" if value < 0 else "HUGE_VAL") if np.isinf(value) else repr(value)


def step_body(step: ca.Function) -> str | None:
    """``step``'s instructions written out as one C++ function, ``wb_step(x, u, c, x_next, y, n,
    k)`` (output j of sample k at ``y[j * n + k]``), for ``step_loop.cpp``; None where the step is
    not an SX function of dense arguments or uses an operation ``_BINARY_OPS`` and ``_UNARY_OPS``
    do not write. Inlined into the loop, it needs no work arrays nor a call per sample: the 3-DOF
    sample model 9.7 -> 6.3 ms and the classical washout 18.8 -> 15.2 ms at 1 kHz, against
    CasADi's generated code in the same loop."""
    if not step.is_a("SXFunction") or (step.n_in(), step.n_out()) != (3, 2) or not all(
            step.sparsity_in(i).is_dense() for i in range(3)) or not all(
            step.sparsity_out(i).is_dense() for i in range(2)):
        return None
    lines, written = [], 0
    for k in range(step.n_instructions()):
        op, i, o = step.instruction_id(k), step.instruction_input(k), step.instruction_output(k)
        if op == ca.OP_INPUT:
            lines.append(f"w{o[0]}={'xuc'[i[0]]}[{i[1]}];")
        elif op == ca.OP_OUTPUT:
            lines.append(f"xn[{o[1]}]=w{i[0]};" if o[0] == 0 else f"y[{o[1]}*n+k]=w{i[0]};")
            written += 1
        elif op == ca.OP_CONST:
            lines.append(f"w{o[0]}={_literal(float(step.instruction_constant(k)))};")
        elif op in _BINARY_OPS:
            lines.append(f"w{o[0]}=" + _BINARY_OPS[op].format(f"w{i[0]}", f"w{i[1]}") + ";")
        elif op in _UNARY_OPS:
            lines.append(f"w{o[0]}=" + _UNARY_OPS[op].format(f"w{i[0]}") + ";")
        else:
            return None
    if written != step.numel_out(0) + step.numel_out(1):
        return None
    names = ",".join(f"w{j}" for j in range(step.sz_w())) or "unused"
    return (f"// {step.name()}: its SX instructions, written out by workbench/steps.py\n"
            "static inline void wb_step(const double* __restrict x, const double* __restrict u,\n"
            "                           const double* __restrict c, double* __restrict xn,\n"
            "                           double* __restrict y, int64_t n, int64_t k) {\n"
            f"  double {names};\n  " + "\n  ".join(lines) + "\n}\n")


@functools.lru_cache(maxsize=32)
def _build_loop(source: str, name: str, emitted: bool) -> ctypes.CDLL | None:
    """The loop over ``source``: ``step_body``'s function where ``emitted``, else CasADi's
    generated code of the step ``name``."""
    folder = native.write_source(source, "step_body.h" if emitted else "step_generated.c")
    if folder is None:
        return None
    # for this CPU: the classical washout's step 12 % and the 3-DOF sample model 10 % faster; no
    # contraction into fused multiply-adds, so the very numbers of CasADi's virtual machine (the
    # serial robot's best-feasible IK turns round-off into visible differences)
    cpu_args, cpu_key = native.for_this_cpu()
    step = ("-DWB_STEP_BODY",) if emitted else (f"-DWB_STEP={name}", f"-DWB_STEP_WORK={name}_work")
    lib = native.build(_LOOP_SOURCE, (f"-I{folder}", *step, *cpu_args, "-ffp-contract=off"),
                       key=source.encode() + cpu_key, name=f"steps_{name}")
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
        body = step_body(step)
        self.emitted = body is not None
        if body is None:
            generator = ca.CodeGenerator("step_generated.c", {"with_header": False})
            generator.add(step)
            body = generator.dump()
        self._lib = _build_loop(body, step.name(), self.emitted)

    @property
    def compiled(self) -> bool:
        return self._lib is not None

    @property
    def code_path(self) -> str:
        """Which implementation runs the step, for reports."""
        if not self.compiled:
            return "CasADi's virtual machine (no C++ compiler)"
        return "compiled (step_loop.cpp)" + ("" if self.emitted else ", CasADi's generated code")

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
