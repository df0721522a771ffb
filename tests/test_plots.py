"""Plot helpers: lines thinned for drawing keep every peak."""

import numpy as np

from workbench.reports.plots import thinned


def test_thinning_keeps_the_ends_every_extreme_and_time_order():
    t = np.arange(20001) * 0.004
    y = np.sin(3 * t)
    y[12345], y[777] = 5.0, -4.0   # one-sample spikes must survive
    tt, yy = thinned(t, y, max_points=1000)
    assert len(tt) <= 1000 + 2 and np.all(np.diff(tt) > 0)
    assert (tt[0], tt[-1]) == (t[0], t[-1])
    assert yy.max() == 5.0 and yy.min() == -4.0
    short = np.arange(10.0)
    assert thinned(short, short)[0] is short
