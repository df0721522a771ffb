"""Running CasADi step functions fast: over a long input (``run_steps``) and call by call on
fixed numpy buffers (``InPlaceCall``).

``f.mapaccum(N)`` costs time to build that grows faster than N (0.04 s for 4096 steps, 0.5 s
for 20,000 with the cylindrical washout's step), so long runs are cut into chunks of one
mapaccum each, the state carried from chunk to chunk: the same arithmetic, the same numbers.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["InPlaceCall", "run_steps"]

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
