"""A lab: many sessions, each a ``Runner`` of its own (lane, ghosts, commands, rings, pace), stepped by one loop.

``wvc-demo --lab`` gives every student's page a session (docs/teaching.md); their lanes are stepped here, in one thread
of one sim process (``realtime.lab_process``), not a process each. A session is exactly a ``Runner`` without its thread:
the loop calls each one's ``service`` (its commands, every step due, its rings and snapshot) and sleeps until the
earliest session's next chunk of steps (``CHUNK``, ``LEAD``). Every session's pace is anchored to the lab's tick
(``Runner.align``: a multiple of ``dt`` from the lab's start), so at real time all of them fall due at the same wake:
one wake per step for the whole lab, not one per session.

Isolation: a session's commands go to its own queue; a session that diverges pauses itself (``Runner``); one whose
``service`` raises is ended alone (its ``error`` says why) and the others keep stepping. Sessions are added and removed
from any thread; the loop applies that between two wakes.

Clock and sleep are injected, as the ``Runner``'s, so tests drive a lab with a fake clock.
"""

from __future__ import annotations

import collections
import math
import sys
import threading
import time
from collections.abc import Callable

import numpy as np

from .runner import _N_BINS, Runner, lateness

CHUNK = 8
"""Steps a session runs per wake (``Runner.chunk``): a wake of a session costs ~80 µs (measured: the compiled call, the
rings, the snapshot) whatever its length, so 30 sessions at one wake per step would need more than a core; in eights,
a third of one."""
LEAD = 4.0
"""Periods ahead of its deadline a session's chunk may start (``Runner.lead``): a wake that serves 30 sessions takes
two or three milliseconds, and the last of them is not late for it. Each step runs 0-11 ms ahead of its wall-clock
time, invisible at a page's 30 frames a second (its inputs, too, apply within a chunk)."""
SNAPSHOT_EVERY = 20
"""Steps between a session's snapshots (``Runner.snapshot_every``): 50 a second, more than the page's frames and the
sim process's messages (``lab_process``) read."""


class Lab:
    """Sessions stepped by one paced loop (see the module docstring). ``sessions`` maps an id to its runner."""

    def __init__(
        self,
        dt: float = 1e-3,
        *,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
        cpu_clock: Callable[[], float] = time.process_time,
        idle_s: float | None = None,
        switch_interval: float = 5e-4,
    ):
        """``idle_s``: the longest sleep (a new session waits for it at most), by default one chunk."""
        self.dt, self.switch_interval = dt, switch_interval
        self.idle_s = dt * CHUNK if idle_s is None else idle_s
        self._clock, self._sleep, self._cpu = clock, sleep, cpu_clock
        self._t0 = clock()
        self.sessions: dict[str, Runner] = {}
        self.ended: collections.deque[tuple[str, Runner]] = collections.deque()  # sessions the loop ended, for readers
        self._ops: collections.deque[tuple[str, str, Runner | None]] = collections.deque()
        self._stop = False
        self._thread: threading.Thread | None = None
        self.finished = threading.Event()
        self._retired_hist = np.zeros(_N_BINS, np.int64)  # lateness of the steps of sessions that ended
        self._retired = {"steps": 0, "overruns": 0, "late_max": 0.0}
        self._t_start = self._cpu_start = None
        self.wakes = 0

    def tick(self, t: float) -> float:
        """The lab's first tick (every ``CHUNK`` steps of ``dt``) at or after ``t``: sessions anchored there run their
        chunks at the same wakes."""
        period = self.dt * CHUNK
        return self._t0 + math.ceil((t - self._t0) / period - 1e-9) * period

    # --- any thread -------------------------------------------------------------------------------------

    def runner(self, params, **kwargs) -> Runner:
        """A session's runner, paced to this lab (``align``, the lab's clock) and ready to ``add``."""
        kwargs = {"chunk": CHUNK, "lead": LEAD, "snapshot_every": SNAPSHOT_EVERY, **kwargs}
        return Runner(params, clock=self._clock, sleep=self._sleep, cpu_clock=self._cpu, align=self.tick, **kwargs)

    def add(self, sid: str, runner: Runner) -> None:
        """Step ``runner`` from the loop's next wake on, as session ``sid``."""
        self._ops.append(("add", sid, runner))

    def remove(self, sid: str) -> None:
        """End session ``sid`` at the loop's next wake (its rings get every step it ran; then it is in ``ended``)."""
        self._ops.append(("remove", sid, None))

    def start(self) -> None:
        sys.setswitchinterval(self.switch_interval)
        self._thread = threading.Thread(target=self.run, name="wvc-lab-1kHz", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop = True
        if self._thread is not None:
            self._thread.join(timeout)

    def stats(self) -> dict[str, float | int]:
        """The loop's pacing over every session's steps (ended ones too), and its CPU."""
        hist = self._retired_hist.copy()
        steps, overruns, late_max = self._retired["steps"], self._retired["overruns"], self._retired["late_max"]
        for r in list(self.sessions.values()):
            hist += r._hist
            steps, overruns, late_max = steps + r.steps, overruns + r.overruns, max(late_max, r._late_max)
        wall = self._clock() - self._t_start if self._t_start is not None else 0.0
        cpu = self._cpu() - self._cpu_start if self._cpu_start is not None else 0.0
        return {
            "sessions": len(self.sessions),
            "steps": steps,
            "wakes": self.wakes,
            "wall_time_s": wall,
            **lateness(hist, late_max),
            "overruns": overruns,
            "cpu_percent": 100.0 * cpu / wall if wall > 0 else 0.0,
        }

    # --- the loop's thread ------------------------------------------------------------------------------

    def run(self) -> None:
        """The loop (blocking): each wake services every session, then sleeps until the earliest one is due."""
        self._t_start, self._cpu_start = self._clock(), self._cpu()
        try:
            while not self._stop:
                if self._ops:
                    self._apply_ops()
                wait = self.idle_s
                for sid, r in list(self.sessions.items()):
                    try:
                        w = r.service()
                    except Exception as e:  # that session alone ends, said in its ``error``
                        r.fail(e)
                        self._end(sid)
                        continue
                    if r.stopping:
                        self._end(sid)
                    elif w < wait:
                        wait = w
                self.wakes += 1
                if wait > 0.0:
                    self._sleep(wait)
        finally:
            for sid in list(self.sessions):
                self._end(sid)
            self.finished.set()

    def _apply_ops(self) -> None:
        while self._ops:
            op, sid, runner = self._ops.popleft()
            if op == "add" and sid not in self.sessions:
                runner.begin()
                self.sessions[sid] = runner
            elif op == "remove" and sid in self.sessions:
                self._end(sid)

    def _end(self, sid: str) -> None:
        r = self.sessions.pop(sid)
        try:
            r.end()
        except Exception as e:  # its rings or snapshot failed: said, the others go on
            r.fail(e)
            r.finished.set()
        self._retired_hist += r._hist
        self._retired["steps"] += r.steps
        self._retired["overruns"] += r.overruns
        self._retired["late_max"] = max(self._retired["late_max"], r._late_max)
        self.ended.append((sid, r))
