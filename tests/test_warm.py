"""Nothing compiles on the 1 kHz path: the runner loads every structure's loop before the sim starts, so live
structure switches and ghosts add no compiled specialisation (counted, not timed)."""

from __future__ import annotations

import time

import pytest

from wvc_sim import Params
from wvc_sim.params import STRUCTURES
from wvc_sim.realtime.process_runner import ProcessRunner

from .browser import wait_for

pytestmark = pytest.mark.slow


def _stats_after(r: ProcessRunner, steps: int, timeout: float = 60.0) -> dict:
    """The child's stats once it has stepped past ``steps`` (stats arrive every STATS_EVERY_S)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        s = r.stats()
        if s["steps"] > steps and "compiled_loops" in s:
            return s
        time.sleep(0.05)
    raise AssertionError(f"the sim did not pass step {steps} in {timeout} s")


def _applied(r: ProcessRunner, timeout: float = 60.0, **values) -> int:
    """The step count once the sim runs with ``values`` (its snapshot says so)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        snap = r.snapshot
        if all(getattr(snap.params, k) == v for k, v in values.items()):
            return snap.steps
        time.sleep(0.01)
    raise AssertionError(f"the sim did not apply {values} in {timeout} s")


def test_live_structure_switches_and_ghosts_compile_nothing():
    r = ProcessRunner(Params(structure="wvc"))
    try:
        r.start(timeout=600)
        # the loops load from the disk cache a few seconds in (600 s: a hang guard)
        assert wait_for(lambda: r.snapshot.loops == "compiled", 600)
        before = _stats_after(r, r.snapshot.steps)
        assert before["compiled_loops"] == 2 * len(STRUCTURES)  # constant and network lane loops, all structures
        for structure in (*STRUCTURES, "wvc"):
            r.set_params(structure=structure)
            _stats_after(r, _applied(r, structure=structure) + 100)  # stepped a while with it
        r.set_params(jitter_model="uniform", jitter_s=0.005, loss=0.1)  # the network channel, live
        _stats_after(r, _applied(r, loss=0.1) + 300)
        r.set_ghosts(("wvt", "tdpa", "direct"))
        after = _stats_after(r, before["steps"] + 1500)
        assert r.snapshot.params.structure == "wvc" and r.snapshot.params.network and r.snapshot.diverged is None
        assert after["compiled_loops"] == before["compiled_loops"]
    finally:
        r.close()
