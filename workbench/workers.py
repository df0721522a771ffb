"""Worker processes on this machine: what every command that spreads work over processes shares."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

from workbench.errors import InputError

__all__ = ["MAX_JOBS", "WORKER_MEMORY_B", "check_jobs", "one_blas_thread"]

MAX_JOBS = 64
WORKER_MEMORY_B = 256 * 2**20
"""What one worker process may need (about 130 MB measured on the reference studies), x2."""

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def check_jobs(jobs: int) -> None:
    """One ``InputError`` unless ``--jobs`` is in 1 .. what this machine's cores and memory take
    (at most ``MAX_JOBS``, four per core, ``WORKER_MEMORY_B`` each)."""
    from workbench.budget import available_memory_bytes

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    most = max(1, min(MAX_JOBS, 4 * cores, available_memory_bytes() // WORKER_MEMORY_B))
    if not 1 <= jobs <= most:
        raise InputError(f"--jobs must be in 1..{most} on this machine ({cores} cores; each worker "
                         f"needs up to {WORKER_MEMORY_B >> 20} MB), got {jobs}")


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """Processes started inside run their BLAS single-threaded: the workers are the parallelism
    (spawned children read these variables at start-up; the parent's are restored after)."""
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    os.environ.update({k: "1" for k in _THREAD_VARS})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
