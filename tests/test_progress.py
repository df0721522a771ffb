"""A computation deep in a chain tells the command how far it is (``workbench.progress``)."""

from test_mpc import _study

from workbench import progress
from workbench.chain import run_study
from workbench.progress import Ticker, listening
from workbench.study import load_study


class _Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_a_ticker_is_silent_at_first_then_tells_at_most_every_interval_and_hundredth():
    told, clock = [], _Clock()
    with listening(lambda *a: told.append(a)):
        tick = Ticker(1000, "samples", clock=clock)
    for done in range(1, 1001):
        clock.now += 0.25          # 4 samples a second: 250 s in all
        tick(done)
    dones = [d for d, _, _ in told]
    assert dones[0] == 4                        # once the work has taken 1 s (QUIET_S)
    assert all(b - a >= 10 for a, b in zip(dones, dones[1:-1]))   # a hundredth of 1000 apart ...
    assert all(b - a >= 4 for a, b in zip(dones, dones[1:]))      # ... and 1 s (INTERVAL_S)
    assert told[-1] == (1000, 1000, "samples")  # the end, the line closed
    assert told[0][2] == "samples, about 4 min left"    # 996 samples at 4 a second
    assert told[-2][2] == f"samples, about {(1000 - told[-2][0]) / 4:.0f} s left"


def test_a_short_run_and_a_run_nobody_listens_to_tell_nothing():
    told, clock = [], _Clock()
    with listening(lambda *a: told.append(a)):
        tick = Ticker(10, "samples", clock=clock)
    for done in range(1, 11):
        clock.now += 0.05                       # 0.5 s in all: within QUIET_S
        tick(done)
    assert told == []
    unheard = Ticker(10, "samples", clock=clock)   # made outside ``listening``
    clock.now += 10.0
    unheard(5)
    assert told == []


def test_the_mpc_tells_how_many_samples_it_has_cued(tmp_path, monkeypatch):
    """`workbench run` of an MPC study (a QP every sample: minutes for a long horizon in fine
    stages) shows its progress on stderr; here without the quiet second."""
    monkeypatch.setattr(progress, "QUIET_S", 0.0)
    monkeypatch.setattr(progress, "INTERVAL_S", 0.0)
    told = []
    with listening(lambda *a: told.append(a)):
        run = run_study(load_study(_study(tmp_path)))
    n = run.signal.n_samples
    assert told[0][:2] == (1, n) and told[-1] == (n, n, "samples cued by MPC")
    assert [d for d, _, _ in told] == sorted({d for d, _, _ in told})
