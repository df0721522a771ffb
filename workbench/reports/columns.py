"""Named numeric columns written as CSV (timeseries.csv, lap.csv): compiled where a C++ compiler
is found (``csv_rows.cpp``, blocks of rows formatted on every core), else numpy's ``savetxt``; the
same bytes either way, written a block of rows at a time (no (N, columns) copy of a long run's
series). And the names of timeseries.csv's columns, which its writer and the plots share."""

from __future__ import annotations

import ctypes
import functools
import os
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from workbench import native
from workbench.evaluation.fidelity import AXES
from workbench.platforms.base import DOFS

__all__ = ["DIGITS", "append_columns", "axis_names", "cue_names", "pose_names", "write_columns",
           "write_header"]

DIGITS = 10
"""Significant digits of every value ("%.10g")."""
BLOCK_ROWS = 4096
_SOURCE = Path(__file__).with_name("csv_rows.cpp")


@functools.cache
def _library() -> ctypes.CDLL | None:
    lib = native.build(_SOURCE)
    if lib is not None:
        lib.wb_csv_rows.restype = ctypes.c_int64
        lib.wb_csv_rows.argtypes = [ctypes.c_int64, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64,
                                    ctypes.c_int64, ctypes.c_int, ctypes.c_char_p, ctypes.c_int64]
    return lib


def cue_names(tag: str) -> list[str]:
    """timeseries.csv's names of the cues ``tag``, ``AXES`` order: f{x,y,z}_{tag}_mps2 [m/s^2],
    w{x,y,z}_{tag}_radps [rad/s]."""
    return [f"{a}_{tag}_{'mps2' if a[0] == 'f' else 'radps'}" for a in AXES]


def pose_names(tag: str) -> list[str]:
    """timeseries.csv's names of the pose ``tag`` ("": the pose made), in DOF order: x{_tag}_m,
    y, z [m], roll{_tag}_rad, pitch, yaw [rad]."""
    suffix = f"_{tag}" if tag else ""
    return [f"{d}{suffix}_{'m' if j < 3 else 'rad'}" for j, d in enumerate(DOFS)]


def axis_names(axis, tag: str) -> tuple[str, str, str]:
    """timeseries.csv's names of an ``evaluation.limits.Axis``'s position, velocity and
    acceleration ``tag`` ("": the motion made), e.g. l1_m, l1_mps, l1_mps2 or q1_ref_rad, ..."""
    stem = f"{axis.symbol}_{tag}" if tag else axis.symbol
    return tuple(f"{stem}_{axis.unit}{rate}" for rate in ("", "ps", "ps2"))


def write_columns(path: Path, columns: dict[str, np.ndarray]) -> None:
    """Write named (N,) columns to ``path`` as CSV: a header line of the names, then one row per
    sample, each value with ``DIGITS`` significant digits."""
    with open(path, "wb") as fh:
        write_header(fh, columns)
        append_columns(fh, columns)


def write_header(fh, columns: dict[str, np.ndarray]) -> None:
    """The header line of ``columns``' names into the binary file ``fh``."""
    fh.write((",".join(columns) + "\n").encode())


def append_columns(fh, columns: dict[str, np.ndarray]) -> None:
    """The rows of named (N,) columns (``write_columns``, no header) into the binary file ``fh``."""
    values = [np.asarray(v, dtype=np.float64) for v in columns.values()]
    n = len(values[0]) if values else 0
    if any(v.shape != (n,) for v in values):
        raise ValueError(f"{getattr(fh, 'name', 'CSV')}: columns of different lengths or not 1-D")
    lib = _library()
    if lib is None or not values:
        for k0 in range(0, n, BLOCK_ROWS):
            np.savetxt(fh, np.column_stack([v[k0:k0 + BLOCK_ROWS] for v in values]), delimiter=",",
                       fmt=f"%.{DIGITS}g")
        return
    values = [v if v.strides[0] % 8 == 0 else np.ascontiguousarray(v) for v in values]
    pointers = (ctypes.c_void_p * len(values))(*(v.ctypes.data for v in values))
    strides = np.array([v.strides[0] // 8 for v in values], dtype=np.int64)
    capacity = BLOCK_ROWS * len(values) * 32   # a value takes at most 24 bytes and its separator

    def block(k0: int) -> bytes:   # ctypes lets go of the GIL: blocks format on every core
        buffer = ctypes.create_string_buffer(capacity)
        size = lib.wb_csv_rows(len(values), pointers, strides.ctypes.data, k0, min(BLOCK_ROWS, n - k0),
                               DIGITS, buffer, capacity)
        if size < 0:
            raise RuntimeError(f"{getattr(fh, 'name', 'CSV')}: a block of rows did not fit its buffer")
        return ctypes.string_at(buffer, size)

    workers = min(os.cpu_count() or 1, 8)
    with ThreadPoolExecutor(workers) as pool:
        pending: deque = deque()
        for k0 in range(0, n, BLOCK_ROWS):
            pending.append(pool.submit(block, k0))
            if len(pending) > 2 * workers:   # a few blocks in flight: memory stays bounded
                fh.write(pending.popleft().result())
        while pending:
            fh.write(pending.popleft().result())
