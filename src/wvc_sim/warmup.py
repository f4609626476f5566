"""The compiled loops loaded from the disk cache, or compiled into it the first time on a machine, before a run
needs them: ``warm`` (every loop a session may use), ``load_batch`` (a map's), ``start_compiling`` (a background
process, for the live lane). What is on disk, and how the loops are compiled, is ``wvc_sim.compiler``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

from . import compiler
from .batch import run_batch
from .params import Params
from .simulate import Lane
from .structures import REGISTRY


def start_compiling(structures=tuple(REGISTRY), say=None, after_s: float = 0.0) -> subprocess.Popen | None:
    """A process that compiles the one-lane loops of ``structures`` into the disk cache (``warm``, spread over the
    cores), if any is not there yet; else None. It waits ``after_s`` before it imports anything (the live lane's
    first seconds belong to the browser building its page: ``realtime.compiling.LOAD_AFTER_S``), then runs at the
    lowest priority. Start it before this process raises its priority or pins its core (``process_runner``): it
    inherits both."""
    cold = [s for s in structures if not compiler.on_disk(s, batch=False)]
    if not cold:
        return None
    if say is not None:
        say("compiling the simulation loops for this machine in the background (once; cached on disk) ...")
    code = (
        f"import time; time.sleep({float(after_s)!r}); import os; os.nice(19); from wvc_sim import warmup; "
        f"warmup.warm({tuple(cold)!r}, batch=False)"
    )
    # a session of its own, so that a stop ends it and the helper it spreads to
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, start_new_session=True)


def warm(structures=tuple(REGISTRY), batch: bool = True, say=None, spread: bool = True) -> float:
    """Load (or, the first time on this machine, compile) the loops of ``structures`` with the argument types
    the runs use, so that no run compiles afterwards; ``batch=False``: the one-lane loops only, constant and
    network channel (what the live lane and its ghosts use). ``say(text)`` hears what is happening when
    something has to be compiled. When several structures are not on disk yet (a cold cache) and the machine
    has more than one core, a second process compiles every other one of them into the disk cache meanwhile
    (``spread``), and this one then loads them. Returns the seconds it took."""
    t0 = time.perf_counter()
    cold = [s for s in structures if not compiler.on_disk(s, False) or (batch and not compiler.on_disk(s, True))]
    if cold and say is not None:
        say("compiling the simulation loops for this machine (once; cached on disk for later starts) ...")
    helper, theirs = None, []
    if spread and len(cold) > 1 and (os.cpu_count() or 1) > 1:
        theirs = cold[1::2]
        code = f"from wvc_sim import warmup; warmup.warm({tuple(theirs)!r}, batch={batch!r}, spread=False)"
        helper = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL)
    for structure in structures:
        if structure not in theirs:
            _warm_one(structure, batch)
    if helper is not None:
        try:
            helper.wait(timeout=HELPER_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            helper.kill()
            helper.wait()
    for structure in theirs:  # from the disk cache, or compiled here if the helper failed
        _warm_one(structure, batch)
    wall = time.perf_counter() - t0
    if cold and say is not None:
        say(f"compiled loops ready in {wall:.1f} s")
    return wall


HELPER_TIMEOUT_S = 600.0
"""How long ``warm`` waits for its helper process: a hang guard, far longer than its share of the loops takes to
compile."""


def load_batch(structure: str) -> None:
    """Load (or compile) the batch loop of ``structure`` without kept signals, what a map runs: a thread can do
    it while the caller builds the map's cells (most of a load is numba's first-use set-up, which then overlaps
    the cells' Python work: docs/performance.md)."""
    run_batch([Params(structure=structure, duration_s=0.002)])


def _warm_one(structure: str, batch: bool) -> None:
    """Load or compile one structure's loops (``warm``)."""
    p = Params(structure=structure, duration_s=0.01)
    Lane(p, compiled=True).advance(2)
    Lane(p.replace(jitter_model="uniform"), compiled=True).advance(2)
    if batch:
        run_batch([p])
        run_batch([p], keep=("f_s",))
