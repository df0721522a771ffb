"""How a workbench process allocates memory: glibc's malloc kept from faulting in fresh pages for
every large array.

A chain's arrays (a 1 kHz minute's washout output is 18 MB, an FFT block's spectra 0.3 MB) are
allocated and freed again and again. glibc serves blocks above its mmap threshold (128 kB at
start, raised only as large blocks are freed) with fresh mappings, and gives back the heap's top
beyond its trim threshold, so each new array is faulted in and zeroed by the kernel page by page:
about 1,900 page faults and a tenth of the time of the default study's run at 1 kHz. Raising
both thresholds once lets freed blocks be reused; the heap keeps up to ``TRIM_THRESHOLD_B`` of
freed memory at its top for that.
"""

from __future__ import annotations

import ctypes
import functools

__all__ = ["MMAP_THRESHOLD_B", "TRIM_THRESHOLD_B", "keep_freed_memory"]

MMAP_THRESHOLD_B = 32 * 2**20
"""Blocks up to this size come from the heap (glibc's dynamic threshold stops here too)."""
TRIM_THRESHOLD_B = 64 * 2**20
"""Free memory at the heap's top beyond this goes back to the system."""

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3   # glibc's malloc.h


@functools.cache
def keep_freed_memory() -> bool:
    """Set glibc's thresholds for this process, once (the commands and their worker processes
    call it first); False where there is no glibc (macOS, musl: nothing changed)."""
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return all(mallopt(option, value) == 1 for option, value in
               ((_M_MMAP_THRESHOLD, MMAP_THRESHOLD_B), (_M_TRIM_THRESHOLD, TRIM_THRESHOLD_B)))
