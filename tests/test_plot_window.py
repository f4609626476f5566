"""wvc_demo.plots: min/max buckets keep every extreme of the window; fed frame by frame, the window equals the
buckets of a direct read of the rings."""

from __future__ import annotations

import numpy as np

from wvc_demo.plots import PlotWindow, minmax_buckets
from wvc_sim.realtime import SignalRing


def test_buckets_hold_each_buckets_min_and_max_in_time_order():
    rng = np.random.default_rng(3)
    idx = np.arange(5, 1000)  # a window starting mid-bucket
    values = rng.normal(size=(idx.size, 3))
    values[17, 1] = np.nan  # a non-finite sample is ignored
    width = 40
    firsts, t, out = minmax_buckets(idx, idx * 1e-3, values, width)
    ids = firsts // width
    assert list(ids) == sorted(set(idx // width)) and firsts[0] == 5
    for j, k in enumerate(ids):
        rows = values[idx // width == k]
        pts = out[2 * j : 2 * j + 2]
        for c in range(3):
            col = rows[:, c][np.isfinite(rows[:, c])]
            assert sorted(pts[:, c]) == sorted((col.min(), col.max()))
            first = pts[0, c]
            assert first == (col.min() if np.argmin(col) <= np.argmax(col) else col.max())
        sel = idx[idx // width == k]
        assert (t[2 * j], t[2 * j + 1]) == (sel[0] * 1e-3, sel[-1] * 1e-3)


def test_every_local_extreme_survives():
    """A smooth wave with one-sample spikes (up and down): no local max or min of the signal lies outside the
    line drawn through its bucket's points, and every spike and every peak of the wave is one of those points."""
    n, width = 10_000, 67
    idx = np.arange(n)
    y = np.sin(idx * 2e-3)
    spikes = np.arange(150, n, 333)
    y[spikes] += np.where(np.arange(spikes.size) % 2, 2.0, -2.0)
    firsts, _, out = minmax_buckets(idx, idx.astype(float), y[:, None], width)
    ids = firsts // width
    inner = y[1:-1]
    local_max = 1 + np.flatnonzero((inner > y[:-2]) & (inner > y[2:]))
    local_min = 1 + np.flatnonzero((inner < y[:-2]) & (inner < y[2:]))
    drawn = out[:, 0].reshape(-1, 2)  # per bucket
    j = np.searchsorted(ids, idx // width)
    assert np.all(y[local_max] <= drawn[j[local_max]].max(axis=1))
    assert np.all(y[local_min] >= drawn[j[local_min]].min(axis=1))
    peaks = np.round((np.pi / 2 + np.pi * np.arange(4)) / 2e-3).astype(int)
    for i in (*spikes, *peaks):
        assert y[i] in drawn[j[i]], i


def test_all_nan_bucket_is_nan():
    _, _, out = minmax_buckets(np.arange(4), np.arange(4.0), np.array([[np.nan], [np.nan], [1.0], [2.0]]), 2)
    assert np.isnan(out[:2]).all() and list(out[2:, 0]) == [1.0, 2.0]


def test_window_fed_frame_by_frame_equals_the_ring():
    rng = np.random.default_rng(1)
    ring, gring = SignalRing(512, 3), SignalRing(512, 5)
    win = PlotWindow((1, 2), (0, 3))
    written, first = 0, 0
    for frame in range(120):
        n = int(rng.integers(0, 40))
        t = np.arange(written, written + n, dtype=float)
        rows = np.stack([t, rng.normal(size=n), rng.normal(size=n)], 1)
        gring.write(rng.normal(size=(n, 5)))
        ring.write(rows)
        written += n
        if frame == 60:
            first = written  # a reset: the window starts again at the new epoch
        width = 8 if frame < 90 else 13  # a new dt: new buckets
        a = max(first, written - 300)
        t_got, main, ghost = win.update(ring, gring, a, written, width)
        if written == a:
            assert t_got.size == 0
            continue
        # the stored buckets began where the window was when they were filled: compare from the first full one
        idx = np.arange(a, written)
        want_firsts, want_t, want = minmax_buckets(
            idx,
            ring.buf[idx % 512, 0],
            np.hstack([ring.buf[idx % 512][:, [1, 2]], gring.buf[idx % 512][:, [0, 3]]]),
            width,
        )
        k = want_firsts.size - 1  # all but the oldest bucket (it may hold rows from before the window)
        np.testing.assert_array_equal(t_got[-2:], want_t[-2:])
        np.testing.assert_array_equal(main[-2 * k :], want[-2 * k :, :2])
        np.testing.assert_array_equal(ghost[-2 * k :], want[-2 * k :, 2:])
        assert t_got.size <= 2 * (300 // width + 2)
        assert t_got[0] >= a  # nothing from before the window (or before a reset)
