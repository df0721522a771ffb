"""Which trials of a tuning count toward its total, and whether a new one may start.

A storage may be shared by any number of worker processes on any number of machines (a journal
on one machine, PostgreSQL or the gRPC proxy across several), so the total must be exact without
any counter outside the storage. The trials themselves are the counter: Optuna numbers them in
the order they are created (the RDB storage locks the study row to do so, the journal appends
under a file lock), and a trial, once created, is admitted only if fewer than ``total`` *live*
trials precede it; otherwise it is pruned at once as surplus, before it samples or simulates.

- **counted**: COMPLETE, or FAIL other than by an interrupt (a finished trial);
- **void**: pruned (surplus: admitted too late, or a second copy of the baseline), or FAIL by an
  interrupt, a kill or a lost heartbeat — such a trial is *replaced*: its parameters are queued
  again in a trial that names it (user attribute ``INTERRUPTED``);
- **live**: counted, or still to finish (RUNNING, WAITING).

Every counted trial was live from its creation on, so when it was admitted every counted trial
before it was among the live ones it saw: no more than ``total`` trials can ever count. A worker
stops once ``total`` trials count, and waits while the live ones already fill the total (one may
still fail and be queued again).

A running trial shows it is alive by a counter it advances every ``HEARTBEAT_S`` (user attribute
``heartbeat``, through the storage's public API, so every storage has it); a trial whose counter
stands still for ``STALE_S`` (measured on the observer's own clock: machines' clocks may differ),
or whose worker process on this host is gone, is replaced.
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
import threading
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass

import optuna

__all__ = ["HEARTBEAT_S", "INTERRUPTED", "STALE_S", "SURPLUS", "WORKER", "Census", "StaleWatch",
           "abandon", "admitted", "census", "heartbeat", "interrupted", "worker_id"]

INTERRUPTED = "interrupted"
"""User attribute of a trial queued in place of one that was cut short: that trial's number."""
SURPLUS = "surplus"
"""User attribute of a trial pruned before it ran: why (the total was reached, a second baseline)."""
WORKER = "worker"
"""User attribute: ``pid@host`` of the process running the trial."""
HEARTBEAT = "heartbeat"


def _seconds(variable: str, default: float) -> float:
    """``default``, or the positive number of seconds the environment ``variable`` gives (a
    warning and the default for anything else)."""
    text = os.environ.get(variable)
    if text is None:
        return default
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        warnings.warn(f"workbench: {variable}={text!r} is not a positive number of seconds; using "
                      f"{default:g}", RuntimeWarning, stacklevel=2)
        return default
    return value


HEARTBEAT_S = _seconds("WORKBENCH_TUNE_HEARTBEAT_S", 5.0)
"""How often a running trial advances its heartbeat counter [s] (environment
WORKBENCH_TUNE_HEARTBEAT_S; the tests shorten it)."""
STALE_S = _seconds("WORKBENCH_TUNE_STALE_S", 60.0)
"""How long a running trial's heartbeat may stand still before it is taken as dead [s]
(environment WORKBENCH_TUNE_STALE_S; at least a few heartbeats, give both together)."""

_State = optuna.trial.TrialState


def worker_id() -> str:
    """``pid@host`` of this process."""
    return f"{os.getpid()}@{socket.gethostname()}"


def interrupted(trials) -> set[int]:
    """Numbers of the trials that were cut short and replaced (each is named by its replacement)."""
    return {t.user_attrs[INTERRUPTED] for t in trials if INTERRUPTED in t.user_attrs}


@dataclass(frozen=True)
class Census:
    """The trials of a study sorted by the rules above (lists of FrozenTrial, by number)."""

    counted: list
    live: list
    waiting: list
    running: list


def census(trials) -> Census:
    cut = interrupted(trials)
    counted = [t for t in trials if t.state == _State.COMPLETE
               or (t.state == _State.FAIL and t.number not in cut)]
    waiting = [t for t in trials if t.state == _State.WAITING]
    running = [t for t in trials if t.state == _State.RUNNING]
    live = sorted(counted + waiting + running, key=lambda t: t.number)
    return Census(counted, live, waiting, running)


def admitted(trials, number: int, total: int) -> str | None:
    """None if trial ``number`` may run toward ``total``; else why it is surplus."""
    live = census(trials).live
    before = [t for t in live if t.number < number]
    if len(before) >= total:
        return f"the total of {total} trials was reached before it started"
    me = next((t for t in trials if t.number == number), None)
    if me is not None and me.user_attrs.get("baseline") and any(t.user_attrs.get("baseline") for t in before):
        return "the baseline is already queued by another worker"
    return None


def abandon(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
    """Mark ``trial`` (cut short) failed and queue its parameters again in a trial that names it
    (Optuna's public API only); nothing if it finished meanwhile."""
    try:
        study.tell(trial.number, state=_State.FAIL)
    except (RuntimeError, ValueError):  # finished or failed meanwhile (another process marked it)
        return
    keep = {k: v for k, v in trial.user_attrs.items() if k in ("baseline", "refined_from")}
    study.enqueue_trial(dict(trial.params), user_attrs={**keep, INTERRUPTED: trial.number})


@contextlib.contextmanager
def heartbeat(trial: optuna.Trial) -> Iterator[None]:
    """Advance ``trial``'s heartbeat counter every ``HEARTBEAT_S`` while the block runs."""
    trial.set_user_attr(WORKER, worker_id())
    trial.set_user_attr(HEARTBEAT, 0)
    done = threading.Event()

    def beat():
        n = 0
        while not done.wait(HEARTBEAT_S):
            n += 1
            with contextlib.suppress(Exception):  # a storage hiccup must not end the trial
                trial.set_user_attr(HEARTBEAT, n)

    thread = threading.Thread(target=beat, name=f"heartbeat-{trial.number}", daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join()


class StaleWatch:
    """Finds running trials that are dead: their worker process on this host is gone, or their
    heartbeat stood still for ``stale_s`` of this process's clock."""

    def __init__(self, stale_s: float = STALE_S):
        self.stale_s = stale_s
        self._seen: dict[int, tuple[object, float]] = {}

    def dead(self, running) -> list:
        now, host, found = time.monotonic(), socket.gethostname(), []
        for t in running:
            pid, _, where = str(t.user_attrs.get(WORKER, "")).partition("@")
            if where == host and pid.isdigit() and not _alive(int(pid)):
                found.append(t)
                continue
            beat = t.user_attrs.get(HEARTBEAT)
            seen = self._seen.get(t.number)
            if seen is None or seen[0] != beat:
                self._seen[t.number] = (beat, now)
            elif now - seen[1] > self.stale_s:
                found.append(t)
        return found


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
