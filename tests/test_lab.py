"""The lab's loop (``realtime.lab``) on a fake clock: each session steps exactly as a lone run of its own log, at its
own pace, and what one session does (a command, a divergence, an error) reaches no other; the lab process
(``realtime.lab_process``) keeps each session's commands and rings to itself."""

from __future__ import annotations

import numpy as np
import pytest

from wvc_sim.params import Params
from wvc_sim.realtime import Pause, Reset, SetRate, replay, set_params_command
from wvc_sim.realtime.lab import CHUNK, LEAD, Lab
from wvc_sim.signals import INDEX

from .browser import wait_for

P = Params(structure="wvc", k_p=0.5, k_f=2.0)


class FakeTime:
    """clock() reads fake time; sleep(s) advances it, runs the hooks due ({at: fn}) and stops the lab at ``end``."""

    def __init__(self, end: float, hooks=None):
        self.t, self.end, self.hooks = 0.0, end, dict(hooks or {})
        self.lab: Lab | None = None

    def clock(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += max(s, 0.0)
        for at in [a for a in self.hooks if self.t >= a]:
            self.hooks.pop(at)(self.lab)
        if self.t >= self.end:
            self.lab.stop()


def make_lab(end: float, hooks=None) -> tuple[Lab, FakeTime]:
    fake = FakeTime(end, hooks)
    lab = fake.lab = Lab(clock=fake.clock, sleep=fake.sleep, cpu_clock=lambda: 0.0)
    return lab, fake


def rows_of(r) -> np.ndarray:
    rows, first = r.ring.read(0)
    assert first == 0
    return rows


def test_each_session_steps_exactly_as_a_lone_run_of_its_own_log():
    """Three sessions, each changed at its own times (k_p, a Reset with new parameters, a pause): every row of each
    equals a lone offline run of that session's log (``replay``), bit for bit; their logs share nothing."""
    hooks = {
        0.2: lambda lab: lab.sessions["a"].submit(set_params_command(P, k_p=0.9)),
        0.35: lambda lab: lab.sessions["b"].submit(Reset(P.replace(structure="wvt", b=20.0))),
        0.5: lambda lab: lab.sessions["c"].submit(Pause()),
    }
    lab, _ = make_lab(1.0, hooks)
    for sid, p in (("a", P), ("b", P.replace(k_f=1.0)), ("c", P.replace(structure="tdpa"))):
        lab.add(sid, lab.runner(p))
    lab.run()
    ended = dict(lab.ended)
    assert set(ended) == {"a", "b", "c"}  # a stopped lab ends every session (their rings complete)
    for sid, r in ended.items():
        got = rows_of(r)
        want = replay(r.initial_params, r.log, r.steps)
        assert got.shape == want.shape and np.array_equal(got, want), sid
    a, b, c = ended["a"], ended["b"], ended["c"]
    assert [type(cmd).__name__ for _, cmd in a.log] == ["SetParams"]
    assert [type(cmd).__name__ for _, cmd in b.log] == ["Reset"] and b.lane.p.structure == "wvt"
    assert [type(cmd).__name__ for _, cmd in c.log] == ["Pause"] and c.snapshot.paused
    assert a.lane.p.k_p == 0.9 and b.lane.p.k_p == 0.5 and c.lane.p.k_p == 0.5
    assert c.steps < a.steps == b.steps  # the paused one stopped stepping, the others did not


def test_sessions_step_in_chunks_at_the_same_wakes_and_never_late():
    """At real time every session's chunk falls due at the lab's tick: one wake steps them all, ``CHUNK`` steps each,
    the first at most ``LEAD`` periods early; none is late on a fake clock."""
    lab, _ = make_lab(0.5)
    runners = {sid: lab.runner(P) for sid in ("a", "b", "c", "d")}
    calls: list[tuple[float, str, int]] = []
    for sid, r in runners.items():
        advance = r.lane.advance

        def spy(n, rows=None, advance=advance, sid=sid, r=r):
            done = advance(n, rows)
            calls.append((r._clock(), sid, done))
            return done

        r.lane.advance = spy
        lab.add(sid, r)
    lab.run()
    assert {done for _, _, done in calls} == {CHUNK}
    by_time: dict[float, set[str]] = {}
    for t, sid, _ in calls:
        by_time.setdefault(t, set()).add(sid)
    assert all(sids == set(runners) for sids in by_time.values())  # every wake that steps steps all four
    assert lab.wakes <= 2 * len(by_time) + 2  # a wake that steps, one that finds the next chunk's time
    for r in runners.values():
        assert r.stats()["lateness_max_ms"] == 0.0 and r.overruns == 0
        first = r.lane.p.dt * LEAD  # its first chunk ran that early at the most
        assert r.steps * r.lane.p.dt >= 0.5 - first


def test_each_session_keeps_its_own_pace():
    """A session at 2x steps twice as many steps as one at 1x over the same (fake) wall time; one at 0.5x half."""
    lab, _ = make_lab(
        2.0,
        {0.0: lambda lab: (lab.sessions["fast"].submit(SetRate(2.0)), lab.sessions["slow"].submit(SetRate(0.5)))},
    )
    for sid in ("fast", "real", "slow"):
        lab.add(sid, lab.runner(P))
    lab.run()
    steps = {sid: r.steps for sid, r in lab.ended}
    assert abs(steps["fast"] - 2 * steps["real"]) <= 2 * CHUNK
    assert abs(steps["slow"] - steps["real"] / 2) <= CHUNK


def test_a_diverging_session_pauses_alone():
    """Direct force feedback at 200 ms diverges (the paper's Fig. 6: here past a 2 N force limit); it pauses itself,
    the WVC session beside it keeps stepping to the end."""
    lab, _ = make_lab(30.0)
    lab.add("direct", lab.runner(Params(structure="direct", force_limit=2.0)))
    lab.add("wvc", lab.runner(P))
    lab.run()
    ended = dict(lab.ended)
    d, w = ended["direct"], ended["wvc"]
    assert d.lane.diverged is not None and d.snapshot.paused
    assert w.lane.diverged is None and not w.snapshot.paused
    assert w.steps >= round(30.0 / P.dt) - CHUNK and d.steps < w.steps


def test_a_session_that_fails_ends_alone():
    """A session whose step raises is ended with its error said; the other keeps stepping."""
    lab, _ = make_lab(0.5)
    bad, good = lab.runner(P), lab.runner(P)

    def broken(n, rows=None):
        raise RuntimeError("a bug in one session")

    bad.lane.advance = broken
    lab.add("bad", bad)
    lab.add("good", good)
    lab.run()
    order = [sid for sid, _ in lab.ended]
    assert order[0] == "bad" and bad.error == "RuntimeError: a bug in one session"
    assert good.error is None and good.steps >= 400


def test_removing_a_session_ends_it_with_every_step_in_its_rings():
    lab, _ = make_lab(0.6, {0.3: lambda lab: lab.remove("a")})
    lab.add("a", lab.runner(P))
    lab.add("b", lab.runner(P))
    lab.run()
    ended = dict(lab.ended)
    a = ended["a"]
    assert a.finished.is_set() and a.ring.count == a.steps and 280 <= a.steps <= 320
    assert ended["b"].steps > a.steps
    assert lab.stats()["steps"] == a.steps + ended["b"].steps  # ended sessions' steps still count


@pytest.fixture(scope="module")
def sim():
    from wvc_sim.realtime.lab_process import LabProcess

    lab = LabProcess()
    lab.start()
    yield lab
    lab.close()


def test_the_lab_process_keeps_each_session_to_itself(sim):
    """Two sessions in the sim process: a command sent to one changes it alone; each has its own rings; a removed one
    ends (its last message mirrored) while the other keeps stepping."""
    a, b = sim.add(P), sim.add(P)
    a.start()
    b.start()
    a.set_params(k_p=0.8)
    assert wait_for(lambda: a.snapshot.params.k_p == 0.8)
    assert b.snapshot.params.k_p == 0.5 and [type(c).__name__ for _, c in b.log] == []
    assert wait_for(lambda: a.ring.count > 500 and b.ring.count > 500)
    rows_a, _ = a.ring.read(a.ring.count - 1)
    rows_b, _ = b.ring.read(b.ring.count - 1)
    assert rows_a.shape == rows_b.shape == (1, len(INDEX))
    a.close()
    assert a.finished.is_set() and a.sid not in sim.sessions
    n = b.snapshot.steps
    assert wait_for(lambda: b.snapshot.steps > n + 100)
    b.close()
