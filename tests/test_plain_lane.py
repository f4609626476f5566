"""The live lane before its loops are compiled (issue 25): the same loops as plain Python give the compiled loops'
doubles bit for bit, and the runner's hand-over from plain to compiled between two steps is seamless: every row and
every ghost row equal a session compiled from its start."""

from __future__ import annotations

import array
import threading
from dataclasses import replace

import numpy as np
import pytest

from wvc_sim.params import STRUCTURES, Params
from wvc_sim.realtime import Reset, Runner, set_ghosts_command
from wvc_sim.signals import NAMES
from wvc_sim.simulate import Lane

from .test_realtime import FakeClock


@pytest.mark.parametrize("structure", STRUCTURES)
@pytest.mark.parametrize("channel", ["constant", "network"])
def test_plain_python_loops_give_the_compiled_doubles(structure, channel):
    p = Params(structure=structure, k_p=0.5, k_f=2.0, duration_s=1.5)
    if channel == "network":
        p = p.replace(jitter_model="uniform", jitter_s=0.004, loss=0.05)
    rows = {}
    for compiled in (True, False):
        lane, out = Lane(p, compiled=compiled), array.array("d")
        lane.advance(p.steps, out)
        rows[compiled] = np.frombuffer(out).reshape(-1, len(NAMES))
    assert rows[True].shape == (p.steps, len(NAMES))
    assert np.array_equal(rows[True], rows[False], equal_nan=True)


class HandOver:
    """A ``Compiling`` whose loops are ready when the test says (``realtime.compiling``)."""

    def __init__(self):
        self.ready, self.state = threading.Event(), "compiling"

    def go(self, runner) -> None:
        self.state = "compiled"
        self.ready.set()


def test_the_hand_over_between_two_steps_is_seamless():
    """Ghosts on, a parameter change and a Reset before it, another change after: the rows and the ghost rows of a
    session that started plain and switched at t = 0.6 s equal those of a session compiled from the start."""
    P = Params(structure="wvc", k_p=0.5, k_f=2.0)
    seen = {}
    runs = {}
    for mode in ("compiled", "handed over"):
        handover = HandOver() if mode == "handed over" else None
        hooks = {
            0.1005: lambda r: r.submit(set_ghosts_command(("wvt", "tdpa"))),
            0.3005: lambda r: r.set_params(k_f=3.0),
            0.4505: lambda r: r.submit(Reset()),
            0.8005: lambda r: r.set_params(delay_s=0.1),
        }
        if handover is not None:
            hooks[0.6005] = handover.go
            hooks[0.5005] = lambda r: seen.setdefault("before", (r.lane.compiled, r.snapshot.loops))
            hooks[0.7005] = lambda r: seen.setdefault("after", (r.lane.compiled, r.snapshot.loops))
        fake = FakeClock(hooks=hooks)  # not test_realtime.make: its spy on lane.advance would be forked into ghosts
        r = Runner(P, clock=fake.clock, sleep=fake.sleep, cpu_clock=lambda: 0.0, max_steps=1200, compiling=handover)
        fake.runner = r
        r.run()
        runs[mode] = (r.ring.read(0)[0], r.ghost_ring.read(0)[0], r.log)
    (a, ga, la), (b, gb, lb) = runs["compiled"], runs["handed over"]
    assert a.shape == (1200, len(NAMES)) and la == lb
    assert np.array_equal(a, b, equal_nan=True) and np.array_equal(ga, gb, equal_nan=True)
    assert np.isfinite(ga).any()  # the ghosts ran
    assert seen == {"before": (False, "compiling"), "after": (True, "compiled")}


def test_the_page_says_what_it_waits_for_while_the_loops_compile():
    """The status line names the compile (or the load) and that the sim runs as plain Python meanwhile."""
    from wvc_demo.ui import status_line
    from wvc_sim.realtime import Snapshot

    snap = Snapshot(0, Params(), False, 1.0, None, 0, None, 0, 0, 0, k=2500, loops="compiling")
    assert "**Compiling**" in status_line(snap) and "plain Python" in status_line(snap)
    assert "**Loading**" in status_line(replace(snap, loops="loading"))
    done = status_line(replace(snap, loops="compiled"))
    assert "plain Python" not in done and done.endswith("t = 2.5 s · running at 1× · step 2500")
