"""What a run may cost before it starts: refuse a study whose samples cannot fit in memory.

A run keeps every sample of its signals (the vehicle cues, the command, every axis' motion, the
felt and perceived cues, the report's timeseries): about ``BYTES_PER_SAMPLE`` per sample (the
peak of ``run_study`` and ``write_run`` on long runs: 1.7 kB per sample for `workbench run
--no-plots` of a 1 M-sample 3-DOF study, 2.1 kB with plots and tracking at 1 kHz, 2.6 kB on the
tracked hexapod). A run in blocks (``workbench.blocks``) keeps only its input whole: about
``IN_BLOCKS_BYTES_PER_SAMPLE`` (``in_blocks``). A study asking for more than ``MEMORY_SHARE`` of
the memory this machine has available is refused with one message that says what to change.
"""

from __future__ import annotations

import contextlib
import contextvars
import os

from workbench.errors import InputError

__all__ = ["BYTES_PER_SAMPLE", "IN_BLOCKS_BYTES_PER_SAMPLE", "MEMORY_SHARE", "available_memory_bytes",
           "check_samples", "in_blocks"]

BYTES_PER_SAMPLE = 2800
IN_BLOCKS_BYTES_PER_SAMPLE = 300
"""A run in blocks: the input's 7 numbers a sample, twice while a CSV file is read (its values
and line numbers, then the signal), and room; a block's own arrays (about 80 MB) are not per
sample."""
MEMORY_SHARE = 0.8
_PER_SAMPLE = contextvars.ContextVar("bytes_per_sample", default=BYTES_PER_SAMPLE)


@contextlib.contextmanager
def in_blocks():
    """Within: ``check_samples`` budgets a run in blocks (``IN_BLOCKS_BYTES_PER_SAMPLE``)."""
    token = _PER_SAMPLE.set(IN_BLOCKS_BYTES_PER_SAMPLE)
    try:
        yield
    finally:
        _PER_SAMPLE.reset(token)


def available_memory_bytes() -> int:
    """Memory available to a new process [bytes]: MemAvailable of /proc/meminfo, else all RAM."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def check_samples(duration_s: float, period_s: float, where: str, change: str) -> None:
    """InputError naming ``where`` if ``duration_s`` sampled every ``period_s`` cannot be run in
    the memory available; ``change`` says what the user can change (e.g. "lower sample_rate_hz")."""
    samples = duration_s / period_s + 1
    need = samples * _PER_SAMPLE.get()
    have = MEMORY_SHARE * available_memory_bytes()
    if not need <= have:
        raise InputError(f"{where}: {duration_s:g} s every {period_s:g} s is {samples:.3g} samples, about "
                         f"{_size(need)} of memory for a run; this machine has {_size(have)} for it; "
                         f"{change}")


def _size(n_bytes: float) -> str:
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n_bytes >= scale:
            return f"{n_bytes / scale:.3g} {unit}"
    return f"{n_bytes / 1e3:.3g} kB"
