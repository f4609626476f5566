"""The runner in its own process: the shared ring, the mirrored command log, exact replay, a clean stop."""

from __future__ import annotations

import time

import numpy as np
import pytest

from wvc_sim.params import ParamError, Params
from wvc_sim.realtime import Pause, Resume, SetParams, replay
from wvc_sim.realtime.process_runner import ProcessRunner


def test_commands_reach_the_child_and_the_session_replays_exactly():
    r = ProcessRunner(Params(k_p=0.5, k_f=2.0), rate=4.0, max_steps=4000)
    try:
        r.start()
        deadline = time.monotonic() + 20
        while r.snapshot.steps < 500 and time.monotonic() < deadline:
            time.sleep(0.01)
        r.set_params(k_p=0.3)
        r.submit(Pause())
        r.submit(Resume())
        with pytest.raises(ParamError, match=r"k_f=-1 refused"):
            r.set_params(k_f=-1)
        with pytest.raises(ParamError, match="real-time factor"):
            r.set_rate(0.0)
        assert r.finished.wait(30)
        r.stop()
        assert r.snapshot.steps == 4000 and r.ring.count == 4000
        assert [type(c) for _, c in r.log] == [SetParams, Pause, Resume]
        assert r.snapshot.params.k_p == 0.3
        rows, first = r.ring.read(0)
        assert first == 0
        np.testing.assert_array_equal(rows, replay(r.initial_params, r.log, 4000))
        stats = r.stats()
        assert stats["steps"] == 4000 and 0 <= stats["overruns"] <= 4000 and stats["cpu_percent"] > 0
    finally:
        r.close()


def test_stop_before_the_end_keeps_every_row_written():
    r = ProcessRunner(Params())
    try:
        r.start()
        deadline = time.monotonic() + 60
        while r.snapshot.steps <= 100 and time.monotonic() < deadline:
            time.sleep(0.01)
        r.stop()
        n = r.ring.count
        assert n == r.snapshot.steps > 100
        assert r._proc.returncode == 0  # the child has ended: nothing writes the ring any more
        assert r.ring.count == n
    finally:
        r.close()


def test_an_invalid_combination_is_refused_when_sent_and_never_stops_the_sim():
    from wvc_sim.realtime import Runner

    r = Runner(Params(), max_steps=300)
    with pytest.raises(ParamError, match="loss_burst"):
        r.set_params(loss=0.8, loss_burst=2.0)  # each value fine alone, not together
    r.submit(SetParams((("loss", 0.8), ("loss_burst", 2.0))))  # as if validated against an older snapshot
    r.set_params(k_p=0.7)
    r.run()  # synchronous, real clock: 0.3 s
    assert r.steps == 300 and r.snapshot.params.k_p == 0.7 and r.snapshot.params.loss == 0.0
    assert [c for _, c in r.log] == [SetParams((("k_p", 0.7),))]
