"""wvc_demo.plots.PlotWindow: the plots' decimated window, fed incrementally, equals a direct read of the rings."""

from __future__ import annotations

import numpy as np

from wvc_demo.plots import PlotWindow
from wvc_sim.realtime import SignalRing


def expected(ring: SignalRing, first: int, end: int, step: int) -> np.ndarray:
    idx = [i for i in range(max(first, end - ring.capacity), end) if i % step == 0]
    if end - 1 not in idx and end > first:
        idx.append(end - 1)
    return ring.buf[np.array(idx, dtype=int) % ring.capacity]


def test_window_fed_frame_by_frame_equals_the_ring():
    rng = np.random.default_rng(1)
    ring, gring = SignalRing(512, 3), SignalRing(512, 5)
    win = PlotWindow()
    written, first = 0, 0
    for frame in range(120):
        n = int(rng.integers(0, 40))
        rows = np.arange(written, written + n, dtype=float)[:, None] * np.ones(3)
        gring.write(np.hstack([rows, -rows[:, :2]]))
        ring.write(rows)
        written += n
        if frame == 60:
            first = written  # a reset: the window starts again at the new epoch
        step = 4 if frame < 90 else 7  # a new dt: a new decimation
        a = max(first, written - 300)
        got, ggot = win.update(ring, gring, a, written, step)
        want = expected(ring, a, written, step)
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(ggot[:, 0], want[:, 0])
        assert got.shape[0] <= 300 // step + 2
