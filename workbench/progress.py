"""Progress of a long computation deep in a chain, told to whoever listens.

The commands' own loops (blocks, trials, windows) take a ``progress(done, total, what)``
argument. A computation inside the chain, such as the MPC's QP at every sample, is reached
through interfaces that take none (``CueingAlgorithm.run``): it asks for a ``Ticker`` instead,
which tells the listener that the command set (``listening``; none: nobody) how far it is.
"""

from __future__ import annotations

import contextlib
import contextvars
import time
from collections.abc import Callable, Iterator

__all__ = ["INTERVAL_S", "QUIET_S", "Ticker", "listening"]

Listener = Callable[[int, int, str], None]
_LISTENER: contextvars.ContextVar[Listener | None] = contextvars.ContextVar("progress_listener", default=None)


@contextlib.contextmanager
def listening(listener: Listener) -> Iterator[None]:
    """Within: every ``Ticker`` tells ``listener(done, total, what)``."""
    token = _LISTENER.set(listener)
    try:
        yield
    finally:
        _LISTENER.reset(token)


QUIET_S = 1.0
"""A ``Ticker`` tells nothing before its work has taken this long [s] (a short run stays silent)."""
INTERVAL_S = 1.0
"""... and then at most this often [s]."""


class Ticker:
    """``tick(done)`` of ``total`` units of work, called as it goes: the listener is told once the
    work has taken ``QUIET_S``, then at most every ``INTERVAL_S`` and every hundredth of the
    work, with the time left at the rate so far, and at the end if it was told before (a line
    overwritten on a terminal is closed)."""

    def __init__(self, total: int, what: str, clock: Callable[[], float] = time.monotonic):
        self.total, self.what, self.clock = total, what, clock
        self.listener = _LISTENER.get()
        self.start, self.interval_s = clock(), INTERVAL_S
        self.next_s, self.next_done, self.told = self.start + QUIET_S, 0, False

    def __call__(self, done: int) -> None:
        if self.listener is None:
            return
        if done >= self.total:
            if self.told:
                self.listener(self.total, self.total, self.what)
            return
        now = self.clock()
        if now < self.next_s or done < self.next_done:
            return
        self.next_s, self.next_done, self.told = now + self.interval_s, done + max(1, self.total // 100), True
        left = f", about {_duration((now - self.start) * (self.total - done) / done)} left" if done else ""
        self.listener(done, self.total, self.what + left)


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"
