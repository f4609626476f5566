"""The paced runner driven by a fake clock: pacing, catch-up cap, re-sync, commands at step boundaries, pause."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wvc_sim.params import ParamError, Params
from wvc_sim.realtime import Pause, Reset, Resume, Runner, SignalRing, replay
from wvc_sim.signals import INDEX

P = Params(structure="wvc", k_p=0.5, k_f=2.0)


class FakeClock:
    """clock() reads fake time; sleep(s) advances it. ``stalls`` {after this time: extra seconds} adds one
    late wake each; ``hooks`` {at this time: fn(runner)} runs once, e.g. to submit a command."""

    def __init__(self, stalls=None, hooks=None):
        self.t = 0.0
        self.stalls = dict(stalls or {})
        self.hooks = dict(hooks or {})
        self.runner: Runner | None = None

    def clock(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += max(s, 0.0)
        for at in [a for a in self.stalls if self.t >= a]:
            self.t += self.stalls.pop(at)
        for at in [a for a in self.hooks if self.t >= a]:
            self.hooks.pop(at)(self.runner)


def make(steps, p=P, **kw):
    fake = FakeClock(kw.pop("stalls", None), kw.pop("hooks", None))
    r = Runner(p, clock=fake.clock, sleep=fake.sleep, cpu_clock=lambda: 0.0, max_steps=steps, **kw)
    fake.runner = r
    wakes = []  # (fake time, steps run) per call of lane.advance
    advance = r.lane.advance

    def spy(n, rows=None):
        done = advance(n, rows)
        wakes.append((fake.t, done))
        return done

    r.lane.advance = spy
    return r, fake, wakes


def test_absolute_deadlines_exact_rate():
    r, _fake, wakes = make(1000)
    r.run()
    assert r.steps == 1000 and r.ring.count == 1000
    assert all(done == 1 for _, done in wakes)
    # step k runs at exactly t0 + k*dt: no drift
    assert np.allclose([t for t, _ in wakes], np.arange(1000) * 1e-3, atol=1e-12)
    s = r.stats()
    assert s["lateness_max_ms"] == 0.0 and s["overruns"] == 0
    assert s["sim_time_s"] == pytest.approx(1.0)


def test_catch_up_is_capped_and_recovers_the_schedule():
    r, fake, wakes = make(500, stalls={0.1: 0.030}, max_catchup=20)
    r.run()
    big = [done for _, done in wakes if done > 1]
    assert big[0] == 20  # 31 steps were due; at most 20 run per wake
    assert sum(big) >= 30
    assert r.overruns == 0
    assert fake.t == pytest.approx(0.499 + 0.0, abs=2e-3)  # back on the original schedule
    assert r.stats()["lateness_max_ms"] == pytest.approx(30.0, abs=1.1)


def test_far_behind_resyncs_and_counts_an_overrun():
    r, fake, wakes = make(500, stalls={0.1: 0.2}, resync_s=0.05)
    r.run()
    assert r.overruns == 1
    assert max(done for _, done in wakes) == 1  # no burst: the lost 0.2 s is skipped, not chased
    assert fake.t == pytest.approx(0.499 + 0.2, abs=2e-3)
    assert r.steps == 500


def test_commands_apply_at_step_boundaries_and_replay_exactly():
    hooks = {
        0.2505: lambda r: r.set_params(k_f=4.0),
        0.4005: lambda r: r.set_params(delay_s=0.1),  # restarts the channel
        0.6005: lambda r: r.submit(Reset()),
        0.7005: lambda r: r.set_params(hand_k=200.0, hand_b=5.0, amplitude=0.0, hand_x=0.02),
    }
    r, _fake, _ = make(1000, hooks=hooks)
    r.run()
    steps = [s for s, _ in r.log]
    assert steps == [251, 401, 601, 701]
    rows, start = r.ring.read(0)
    assert start == 0 and rows.shape == (1000, len(INDEX))
    ratio = rows[:, INDEX["fp_md"]] / np.where(rows[:, INDEX["f_md"]] == 0, np.nan, rows[:, INDEX["f_md"]])
    assert np.nanmax(np.abs(ratio[200:251] - 2.0)) < 1e-12 and np.nanmax(np.abs(ratio[251:400] - 4.0)) < 1e-12
    assert rows[601, INDEX["t"]] == 0.0  # reset: sim time restarts
    assert r.snapshot.epoch_start == 601
    again = replay(P, r.log, 1000)
    assert np.array_equal(again, rows)


def test_pause_holds_and_resume_does_not_burst():
    seen = {}
    hooks = {
        0.3: lambda r: r.submit(Pause()),
        0.5: lambda r: seen.setdefault("paused", r.snapshot.paused),
        0.8: lambda r: r.submit(Resume()),
    }
    r, _fake, wakes = make(600, hooks=hooks)
    r.run()
    assert r.steps == 600 and r.overruns == 0
    assert max(done for _, done in wakes) == 1
    ts = np.array([t for t, _ in wakes])
    assert np.diff(ts).max() == pytest.approx(0.5, abs=0.01)  # one gap: the pause
    assert r.stats()["lateness_max_ms"] < 6.0  # idle poll granularity, not 500 ms of debt
    assert seen["paused"] and not r.snapshot.paused  # the snapshot showed the pause while it lasted


def test_rate_factor_slows_the_wall_clock_only():
    r, fake, _ = make(100, rate=0.1)
    r.run()
    assert fake.t == pytest.approx(0.099 * 10, abs=1e-9)
    assert r.snapshot.sim_time == pytest.approx(0.1)


def test_divergence_pauses_and_only_reset_recovers():
    p = Params(structure="direct", force_limit=2.0)
    state = {}

    def after(r):
        state["diverged"] = r.snapshot.diverged
        state["steps"] = r.steps
        r.submit(Resume())  # ignored while diverged

    def reset(r):
        state["still"] = r.steps
        r.submit(Reset())

    r, _fake, _ = make(None, p, hooks={30.0: after, 31.0: reset, 32.0: lambda r: setattr(r, "_stop", True)})
    r.run()
    assert state["diverged"] and "limit" in state["diverged"]
    assert state["still"] == state["steps"]  # paused itself, Resume did nothing
    assert r.snapshot.diverged is None and not r.snapshot.paused
    assert r.steps > state["steps"]
    assert all(np.isfinite(r.ring.read(0)[0]).all(axis=1)[-10:])


def test_bad_values_are_refused_before_queueing():
    r = Runner(P)
    for bad in ({"k_p": 0.0}, {"k_p": math.nan}, {"b": -1.0}, {"structure": "nope"}):
        with pytest.raises(ParamError, match=next(iter(bad))):
            r.set_params(**bad)
    with pytest.raises(ParamError, match="real-time factor"):
        r.set_rate(0.0)
    assert not r._queue


def test_ring_wraps_and_drops_overwritten_rows():
    ring = SignalRing(8, width=1)
    for i in range(3):
        ring.write([(float(5 * i + j),) for j in range(5)])
    rows, start = ring.read(0)
    assert start == 7 and rows[:, 0].tolist() == [7.0 + j for j in range(8)]
    rows, start = ring.read(12, 14)
    assert start == 12 and rows[:, 0].tolist() == [12.0, 13.0]
