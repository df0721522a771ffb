"""Stopping a long command cleanly (a tuning, an optimisation): SIGINT and SIGTERM, worker
processes that die with their parent.

What follows is told for a tuning; ``run``, ``compare``, ``omct`` and ``optimize`` run their
computation as one trial, and ``tune --refine`` its IPOPT refinement (:func:`interruptible`:
CasADi may swallow a KeyboardInterrupt raised inside its calls).

A signal never lands inside Optuna's storage code (a journal write cut in half would corrupt or
lock the storage): while :class:`StopSignals` is active a signal only records itself, and inside
:meth:`StopSignals.trial` (the simulation of one trial, nothing else) it also ends the trial at
once; whatever the trial then raises or returns is discarded for :class:`TrialStopped`. That
exception is not an ``Exception`` (nor a ``KeyboardInterrupt``), so Optuna neither catches nor
logs it; the runner marks the trial failed
and interrupted (it does not count toward the requested total), queues its parameters again, and
raises :class:`Interrupted`, which the command turns into one line and exit code 128 + signal.

Worker processes (``--jobs J``) start with SIGINT and SIGTERM blocked, so that a signal during
their start-up waits for their handlers: SIGINT is then ignored (a Ctrl-C reaches the parent,
which stops every worker with SIGTERM), SIGTERM stops the worker like the parent. On Linux a
worker asks the kernel for SIGTERM when its parent dies (``PR_SET_PDEATHSIG``), and everywhere it
checks its parent between trials, so no worker outlives the command.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["STOP_SIGNALS", "Interrupted", "StopSignals", "TrialStopped", "block_stop_signals", "check_stop",
           "die_with_parent", "exit_code", "interruptible", "parent_alive", "unblock_stop_signals"]

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """The command was stopped by signal ``signum``; ``finished`` trials are kept (None: unknown)."""

    def __init__(self, signum: int, finished: int | None = None):
        super().__init__(signum, finished)
        self.signum, self.finished = signum, finished


class TrialStopped(BaseException):
    """Raised inside a trial's simulation by a stop signal; ``trial`` is the Optuna trial it ended."""

    trial = None


def exit_code(signum: int) -> int:
    """The shell's exit code of a command ended by ``signum``: 130 for SIGINT, 143 for SIGTERM."""
    return 128 + int(signum)


class StopSignals:
    """While active (``with``), SIGINT and SIGTERM (``handled``) set :attr:`signum`; inside
    :meth:`trial` they also raise :class:`TrialStopped`. Signals in ``ignored`` are ignored. Off the
    main thread it installs nothing (signals then act as they would without it)."""

    def __init__(self, handled=STOP_SIGNALS, ignored=()):
        self.handled, self.ignored = tuple(handled), tuple(ignored)
        self.signum: int | None = None
        self._in_trial = False
        self._previous: dict[int, object] = {}

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in self.handled:
                self._previous[sig] = signal.signal(sig, self._handle)
            for sig in self.ignored:
                self._previous[sig] = signal.signal(sig, signal.SIG_IGN)
        return self

    def __exit__(self, *exc) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous.clear()

    def request(self, signum: int) -> None:
        """Stop as if ``signum`` had arrived (the first signal is the one reported)."""
        if self.signum is None:
            self.signum = int(signum)

    def _handle(self, signum, frame) -> None:
        self.request(signum)
        if self._in_trial:
            self._in_trial = False
            raise TrialStopped

    def check(self) -> None:
        """Raise :class:`TrialStopped` if a signal arrived (where its first raise was swallowed)."""
        if self.signum is not None:
            raise TrialStopped

    @contextmanager
    def trial(self, trial=None) -> Iterator[None]:
        """The part of a trial a signal may cut short (the simulation, no storage access). Once a
        signal arrived, whatever the part then raises (a compiled library may turn the signal's
        exception into its own) or returns is discarded: :class:`TrialStopped` is raised."""
        if self.signum is None:
            self._in_trial = True
            try:
                yield
            except BaseException:
                if self.signum is None:
                    raise
            finally:
                self._in_trial = False
        if self.signum is not None:
            stopped = TrialStopped()
            stopped.trial = trial
            raise stopped from None


_COMPUTING: list[StopSignals] = []
"""The :func:`interruptible` computations under way, innermost last."""


@contextmanager
def interruptible() -> Iterator[None]:
    """A command's computation, much of which runs inside CasADi, as one :meth:`StopSignals.trial`.
    A KeyboardInterrupt raised inside a CasADi call may be swallowed (SWIG takes it for an argument
    that does not convert and tries the next overload) or come out as another error; here a stop
    signal raises at once, ends the computation at its next :func:`check_stop` where that raise was
    swallowed, and whatever the computation raised or returned after it becomes
    :class:`Interrupted`."""
    with StopSignals() as stop:
        _COMPUTING.append(stop)
        try:
            with stop.trial():
                yield
        except TrialStopped:
            raise Interrupted(stop.signum) from None
        finally:
            _COMPUTING.remove(stop)


def check_stop() -> None:
    """Raise :class:`TrialStopped` if a stop signal reached the innermost :func:`interruptible`
    computation (whose first raise something swallowed); nothing outside one. Called where a
    computation may stop cleanly (between an optimisation's windows, before each MPC step)."""
    if _COMPUTING:
        _COMPUTING[-1].check()


@contextmanager
def block_stop_signals() -> Iterator[None]:
    """Block SIGINT and SIGTERM in this thread, and ignore SIGINT, while children are started: a
    spawned child does not inherit the mask (multiprocessing's spawn clears it) but does inherit
    an ignored SIGINT, which Python keeps at start-up, so a Ctrl-C to the process group cannot
    interrupt a worker's imports with a traceback (a worker ignores SIGINT anyway, and stops on
    its parent's SIGTERM). A signal that arrives meanwhile stays pending (blocked, it is not
    discarded) and reaches this process's handler when the block ends."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    handler = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, handler)
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def unblock_stop_signals() -> None:
    """Unblock SIGINT and SIGTERM in a child (where a start method kept the parent's mask)."""
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)


_PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int) -> None:
    """Have the kernel send this process SIGTERM when its parent dies (Linux), and stop at once
    if the parent ``parent_pid`` is already gone."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if not parent_alive(parent_pid):
        os.kill(os.getpid(), signal.SIGTERM)


def parent_alive(parent_pid: int) -> bool:
    """True while the process that started this one (``parent_pid``) is still its parent."""
    return os.getppid() == parent_pid
