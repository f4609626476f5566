"""The paced 1 kHz runner: one simulated lane stepped against the wall clock in its own thread.

Sim time is exact (``dt`` per step, the delay line counts steps); only *when* a step runs follows the wall clock. Step n
is due at ``anchor_t + (n - anchor_n) * dt / rate`` (absolute deadlines, never ``sleep(dt)``). A late wake runs every
due step, at most ``max_catchup`` per wake; past ``resync_s`` behind, the runner counts an overrun and re-anchors to now
instead of chasing the lag. A lab's session (``realtime.lab``) runs its steps ``chunk`` at a time, the first up to
``lead`` periods ahead of its deadline: a compiled call costs ~25 µs whatever its length, so one call per step of 30
sessions would take most of a core. Commands (``commands``) are applied between steps and appended to ``log`` as
``(step, command)``; the ghosts (``ghosts``) step after the main lane. With a ``Compiling``, the lanes start on the
plain-Python loops and switch to the compiled ones between two steps once they are loaded (``realtime.compiling``);
without, the runner loads (or compiles) them before it starts.

With a ``DevicePort``, a master device drives the main lane and its ghosts (``realtime.bridge``): each wake takes its
newest sample before stepping and answers it after; a device gone silent pauses the session.

Clock and sleep are injected, so tests drive the loop with a fake clock.
"""

from __future__ import annotations

import array
import collections
import sys
import threading
import time
from collections.abc import Callable

import numpy as np

from .. import compiler, warmup
from ..params import ParamError, Params
from ..signals import INDEX, NAMES
from ..simulate import Lane
from .bridge import CONNECTED, LOST, Bridge, DevicePort
from .commands import Command, CommandSender, DeviceMaster, Pause, Reset, Resume, SetRate, apply_to_lane
from .compiling import Compiling
from .ghosts import GHOST_CHUNK, GHOST_WIDTH, Ghosts
from .ring import SignalRing
from .snapshot import Snapshot

_T, _FP_MD = INDEX["t"], INDEX["fp_md"]
_BIN_S = 1e-5  # lateness histogram: 10 µs bins up to 0.2 s
_N_BINS = 20000
_SAME_S = 1e-12  # a wake this close before its time is on time (a sleep to it may land a rounding short of it)


def lateness(hist: np.ndarray, late_max: float) -> dict[str, float]:
    """The lateness percentiles of a histogram of ``_BIN_S`` bins (each at most the largest lateness seen), ms."""
    cum = np.cumsum(hist)
    total = int(cum[-1])

    def pct(q: float) -> float:
        return float(np.searchsorted(cum, q * total) + 1) * _BIN_S * 1e3 if total else 0.0

    return {
        "lateness_p50_ms": min(pct(0.5), late_max * 1e3),
        "lateness_p99_ms": min(pct(0.99), late_max * 1e3),
        "lateness_max_ms": late_max * 1e3,
    }


def say(text: str) -> None:
    print(f"wvc-sim: {text}", file=sys.stderr, flush=True)


class Runner(CommandSender):
    """Steps one ``Lane`` at fixed ``dt`` paced to the wall clock; see the module docstring."""

    def __init__(
        self,
        params: Params,
        *,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
        cpu_clock: Callable[[], float] = time.process_time,
        rate: float = 1.0,
        max_catchup: int = 20,
        resync_s: float = 0.05,
        max_steps: int | None = None,
        ring_capacity: int = 1 << 16,
        snapshot_every: int = 10,
        idle_s: float = 0.005,
        switch_interval: float = 5e-4,
        ring: SignalRing | None = None,
        ghost_ring: SignalRing | None = None,
        compiling: Compiling | None = None,
        device: DevicePort | None = None,
        align: Callable[[float], float] | None = None,
        chunk: int = 1,
        lead: float = 0.0,
    ):
        self.initial_params = params
        self.align = align  # a lab's tick at or after a time (``realtime.lab``): its sessions' steps fall due together
        self.chunk, self.lead = chunk, lead  # steps a wake runs at least; how many periods ahead the first may run
        self.compiling = compiling
        if compiling is None:  # every structure's loop loaded now: a live switch never compiles
            warmup.warm(batch=False, say=say)
        self.lane = Lane(params, compiled=compiling is None)  # else plain Python until ``compiling.ready``
        self.ghosts = Ghosts()
        self.dt = params.dt
        self.ring = SignalRing(ring_capacity) if ring is None else ring
        self.ghost_ring = SignalRing(self.ring.capacity, GHOST_WIDTH) if ghost_ring is None else ghost_ring
        self.log: list[tuple[int, Command]] = []  # append-only
        self.max_catchup, self.resync_s, self.max_steps = max_catchup, resync_s, max_steps
        self.snapshot_every, self.idle_s, self.switch_interval = snapshot_every, idle_s, switch_interval
        self._clock, self._sleep, self._cpu = clock, sleep, cpu_clock
        self._queue: collections.deque[Command] = collections.deque()
        self._rate = rate
        self._paused = False
        self._stop = False
        self._thread: threading.Thread | None = None
        self.finished = threading.Event()
        self.error: str | None = None  # the exception that stopped the loop, if one did (type: message)
        self.good_params, self.good_rate = params, rate  # of the last steps that ran (what a restart goes back to)
        self.steps = 0
        self.run_number = 1  # the session clock's run (``realtime.clock``): one more at each Reset
        self.overruns = 0
        self._hist = np.zeros(_N_BINS, np.int64)
        self._late_max = 0.0
        self._epoch_start = 0
        self._pending = array.array("d")  # main rows stepped but not yet in the ring (see _publish)
        self._unpublished = 0
        self._t_start = self._cpu_start = self._t_end = self._cpu_end = None
        self._since_snap = 0
        self.bridge = Bridge(device, say) if device is not None else None
        self.snapshot = self._make_snapshot()

    # --- any thread -------------------------------------------------------------------------------------

    def submit(self, cmd: Command) -> None:
        """Queue a command for the next step boundary (validate first: see ``set_params``)."""
        self._queue.append(cmd)

    def start(self) -> None:
        """Run the loop in a daemon thread. Lowers the interpreter's switch interval (process-wide)."""
        sys.setswitchinterval(self.switch_interval)
        self._thread = threading.Thread(target=self.run, name="wvc-sim-1kHz", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop = True
        if self._thread is not None:
            self._thread.join(timeout)
        if self.compiling is not None:
            self.compiling.close()

    def close(self) -> None:
        """``stop``; the interface of ``ProcessRunner.close``, which also frees the shared rings."""
        self.stop()

    died: str | None = None
    """Why a sim process ended by itself (``ProcessRunner.died``); never for a thread of this process: an error in it
    is raised in that thread and said in ``error``, and there is nothing to restart."""

    def stats(self) -> dict[str, float | int]:
        """Pacing figures since start: the keys of ``wvc-demo --stats-json``."""
        t_end = self._t_end if self._t_end is not None else self._clock()
        cpu_end = self._cpu_end if self._cpu_end is not None else self._cpu()
        wall = (t_end - self._t_start) if self._t_start is not None else 0.0
        cpu = (cpu_end - self._cpu_start) if self._cpu_start is not None else 0.0
        return {
            "steps": self.steps,
            "sim_time_s": self.steps * self.dt,
            "wall_time_s": wall,
            **lateness(self._hist, self._late_max),
            "overruns": self.overruns,
            "cpu_percent": 100.0 * cpu / wall if wall > 0 else 0.0,
            "compiled_loops": compiler.signatures(),  # constant after the start: nothing compiles while it runs
            **(self.snapshot.device.counters() if self.snapshot.device is not None else {}),
        }

    # --- the sim thread ---------------------------------------------------------------------------------

    def run(self) -> None:
        """The loop (blocking). ``start`` runs it in a thread; tests call it directly with a fake clock. A lab
        (``realtime.lab``) runs many runners' ``service`` in one loop instead."""
        self.begin()
        try:
            while not self._stop:
                wait = self.service()
                if wait > 0.0:
                    self._sleep(wait)
        except Exception as e:  # a bug or an input no check caught: said, then raised (the thread prints it)
            self.fail(e)
            raise
        finally:
            self.end()

    def begin(self) -> None:
        """The pacing starts now (before the first ``service``)."""
        self._t_start, self._cpu_start = self._clock(), self._cpu()
        self._anchor(self._t_start)
        self._since_snap = 0

    @property
    def stopping(self) -> bool:
        """Asked to stop (``stop``), or its ``max_steps`` run: ``service`` has nothing more to do."""
        return self._stop

    def service(self) -> float:
        """One wake of the loop: commands, the device, every step due (at most ``max_catchup``), the rings and the
        snapshot. Returns how long to sleep before the next wake (0: at once)."""
        clock, lane, hist = self._clock, self.lane, self._hist
        if not lane.compiled and self.compiling.ready.is_set():
            self._use_compiled()
        if self._queue:
            self._drain()
            self._since_snap = self.snapshot_every
        if self.bridge is not None and self._poll_device(clock()):
            self._since_snap = self.snapshot_every
        if self._paused:
            if self.bridge is not None:
                self._answer_device(clock())
            if self._since_snap >= self.snapshot_every:  # readers see the pause (and any command) at once
                self.snapshot = self._make_snapshot()
                self._since_snap = 0
            return self.idle_s
        now = clock()
        period = self._period
        deadline = self._anchor_t + (self.steps - self._anchor_n) * period
        start = deadline - self.lead * period  # the chunk's first step may run from here
        if now < start - _SAME_S:
            return start - now
        late = now - deadline
        if late > self.resync_s:  # too far behind: skip the lost wall time instead of chasing it
            self.overruns += 1
            self._anchor(now)
            due = 1
        else:  # every step due by now (and ``lead`` ahead), then up to the end of its chunk (counted from the anchor)
            due = max(1, int((now - deadline) / period + self.lead) + 1)
            if self.chunk > 1:
                due += -(self.steps - self._anchor_n + due) % self.chunk
        n = min(due, self.max_catchup)
        if self.max_steps is not None:
            n = min(n, self.max_steps - self.steps)
        done = lane.advance(n, self._pending)
        if self.bridge is not None:
            self._answer_device(clock())
        self.good_params, self.good_rate = lane.p, self._rate
        self._unpublished += done
        if not self.ghosts.lanes or self._unpublished >= GHOST_CHUNK or lane.diverged:
            self._publish()
        for i in range(done):
            lat = late - i * period
            if lat < 0.0:
                lat = 0.0
            hist[min(int(lat / _BIN_S), _N_BINS - 1)] += 1
            if lat > self._late_max:
                self._late_max = lat
        self.steps += done
        self._since_snap += done
        if lane.diverged:  # unstable is a lesson: stop and wait for Reset
            self._paused = True
            self._since_snap = self.snapshot_every
        if self.max_steps is not None and self.steps >= self.max_steps:
            self._stop = True
        if self._since_snap >= self.snapshot_every:
            self.snapshot = self._make_snapshot()
            self._since_snap = 0
        return 0.0

    def fail(self, e: Exception) -> None:
        """Say the exception that stopped the loop (``error``)."""
        self.error = f"{type(e).__name__}: {' '.join(str(e).split())}"[:300]

    def end(self) -> None:
        """The loop is over: the rings get every step, the device is let go, the last snapshot published."""
        self._publish()
        if self.bridge is not None:
            self._let_device_go(self._clock())
        self._t_end, self._cpu_end = self._clock(), self._cpu()
        self.snapshot = self._make_snapshot()
        self.finished.set()

    def _poll_device(self, now: float) -> bool:
        """Take the device's newest sample as the master's state (``Lane.drive``, the ghosts too: they step up to the
        main lane first); a device that connects becomes the master, one lost pauses the session. True when the
        session's state changed (a connection or a loss)."""
        got = self.bridge.poll(now)
        if got.event is not None:
            self._publish()
            self._apply(DeviceMaster(got.event == CONNECTED))
            if got.event == LOST:
                self._paused = True
        if got.sample is not None and self.lane.device:
            if self.ghosts.lanes and self._unpublished:
                self._publish()
            x, v = got.sample.x_m, got.sample.xm_dot
            for g in (self.lane, *self.ghosts.lanes.values()):
                g.drive(x, v)
        return got.event is not None

    def _answer_device(self, now: float) -> None:
        """Answer the samples taken with the newest step's F'_md (ramped to 0 while the session does not step)."""
        row = self.lane.last_row
        t, f = (row[_T], row[_FP_MD]) if row is not None else (0.0, 0.0)
        self.bridge.answer(now, t, f, running=not (self._paused or self._stop or self.lane.diverged))

    def _let_device_go(self, now: float) -> None:
        """At the end of the loop: the device's force ramped to 0 (``Bridge.answer``), then the socket closed."""
        end = now + self.bridge.ramp_s
        while True:
            now = self._clock()
            self.bridge.poll(now)
            self._answer_device(now)
            if now >= end:
                break
            self._sleep(self.idle_s / 5)
        self.bridge.close()

    def _use_compiled(self) -> None:
        """The main lane and the ghosts on their compiled loops from the next step (``Lane.use_compiled``)."""
        self.lane.use_compiled()
        for g in self.ghosts.lanes.values():
            g.use_compiled()

    def _publish(self) -> None:
        """Step the ghosts up to the main lane and write both rings: ghost rows first, so a reader that sees
        main row r also finds ghost row r. With ghosts on, this runs every GHOST_CHUNK steps (and before any
        command, at divergence and at the end): ghosts step in chunks, not one call per ghost per wake."""
        m = self._unpublished
        if not m:
            return
        self.ghosts.advance(m, self.ghost_ring)
        self.ring.write(np.frombuffer(self._pending).reshape(m, len(NAMES)))
        del self._pending[:]
        self._unpublished = 0

    def _anchor(self, now: float) -> None:
        """Step ``steps`` is due at ``now`` (a lab's: at its next tick, ``align``), the next ones at the new pace."""
        self._anchor_t, self._anchor_n = (now if self.align is None else self.align(now)), self.steps
        self._period = self.dt / self._rate

    def _drain(self) -> None:
        self._publish()  # commands apply at a step boundary the ghosts and rings have reached
        while self._queue:
            cmd = self._queue.popleft()
            if isinstance(cmd, Resume) and self.lane.diverged:
                continue  # only Reset recovers a diverged run
            try:
                self._apply(cmd)
            except ParamError:
                continue  # checked when sent, but against a snapshot a step or two old: the sim keeps going
            was_paused = self._paused
            if isinstance(cmd, Reset):
                self._paused = False
                self._epoch_start = self.ring.count
                self.run_number += 1
            elif isinstance(cmd, Pause):
                self._paused = True
            elif isinstance(cmd, Resume):
                self._paused = False
            elif isinstance(cmd, SetRate):
                self._rate = cmd.factor
            if isinstance(cmd, SetRate) or (was_paused and not self._paused):
                self._anchor(self._clock())  # new pace, or no debt for the time spent paused

    def _apply(self, cmd: Command) -> None:
        """A command to the main lane, then the ghosts, logged at this step (``ParamError`` before any of it)."""
        apply_to_lane(self.lane, cmd)
        self.log.append((self.steps, cmd))
        self.ghosts.apply(self.lane, cmd)

    def _make_snapshot(self) -> Snapshot:
        lane = self.lane
        return Snapshot(
            steps=self.steps,
            params=lane.p,
            paused=self._paused,
            rate=self._rate,
            diverged=lane.diverged,
            overruns=self.overruns,
            row=lane.last_row,
            ring_count=self.ring.count,
            epoch_start=self._epoch_start,
            n_commands=len(self.log),
            ghosts=self.ghosts.state(),
            energy=lane.energy(),
            k=lane.k,
            run=self.run_number,
            loops="compiled" if lane.compiled else self.compiling.state,
            device=self.bridge.state() if self.bridge is not None else None,
        )
