"""The paced 1 kHz runner: one simulated lane stepped against the wall clock in its own thread.

Sim time is exact (``dt`` per step, the delay line counts steps); only *when* a step runs follows the wall
clock. Step n is due at ``anchor_t + (n - anchor_n) * dt / rate`` (absolute deadlines, never ``sleep(dt)``).
A late wake runs every due step, at most ``max_catchup`` per wake; past ``resync_s`` behind, the runner
counts an overrun and re-anchors to now instead of chasing the lag.

Thread boundary (no viser here, nothing slow in the loop):

- in: frozen commands (``SetParams``, ``Reset``, ``Pause``, ``Resume``, ``SetRate``, ``SetGhosts``, ``Note``) queued
  by any thread, applied between steps and appended to ``log`` as ``(step, command)``; ``replay`` re-simulates a log
  exactly (a ``Note`` changes nothing but the log).
- out: ``ring`` (a preallocated numpy ring of signal rows with a monotonically increasing write counter,
  single writer) and ``snapshot`` (an immutable ``Snapshot``, published by rebinding one reference).

Ghosts (side by side, live): ``SetGhosts`` runs extra lanes in lockstep with the main one, one per chosen
structure, on the same parameters (``ghost_params``: only ``structure`` differs, and ``b`` where the paper uses its
own, bate2011 at b = 600) and the same commands. A ghost added mid-run starts as a copy of the main lane switched
to its structure (plant state kept, channel restarted: what a structure switch does to the main lane); a ghost
added at step 0 is exactly ``run(ghost_params(p, s))``. Each step writes ``GHOST_SIGNALS`` of every structure's
slot into ``ghost_ring`` (row r belongs to main ring row r; NaN where a structure is not a ghost or has diverged).
Ghosts step in chunks of ``GHOST_CHUNK`` steps, and both rings are published together then (``Runner._publish``).
A diverged ghost freezes; the main lane goes on. Reset resets (and revives) the ghosts too.

Clock and sleep are injected, so tests drive the loop with a fake clock.
"""

from __future__ import annotations

import array
import collections
import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import kernel
from .params import STRUCTURES, ParamError, Params, check_value
from .signals import NAMES
from .simulate import Lane

# --- commands -----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SetParams:
    """Change fields between steps (plant state kept; a new delay or structure restarts the channel)."""

    changes: tuple[tuple[str, Any], ...]
    restart_channel: bool = False


@dataclass(frozen=True)
class Reset:
    """Back to t = 0, optionally with a whole new parameter set (a preset)."""

    params: Params | None = None


@dataclass(frozen=True)
class Pause:
    pass


@dataclass(frozen=True)
class Resume:
    pass


@dataclass(frozen=True)
class SetRate:
    """Real-time factor: sim seconds per wall second."""

    factor: float


@dataclass(frozen=True)
class SetGhosts:
    """The set of ghost lanes (structures run side by side with the main lane); see the module docstring."""

    structures: tuple[str, ...]


@dataclass(frozen=True)
class Note:
    """A text event at a step boundary: a teacher's note or bookmark, or a lesson caption as it is shown.
    It changes nothing in the physics; it goes in the command log (so a recording holds it at its exact step)."""

    kind: str  # one of NOTE_KINDS
    text: str


Command = SetParams | Reset | Pause | Resume | SetRate | SetGhosts | Note
RATE_RANGE = (0.05, 20.0)
NOTE_KINDS = ("note", "bookmark", "caption")
NOTE_MAX_CHARS = 4000


def set_params_command(current: Params, restart_channel: bool = False, **changes: Any) -> SetParams:
    """Validate now, each field and the combination with ``current`` (raises ``ParamError`` naming the field
    and its allowed range), and build the command."""
    for name, value in changes.items():
        check_value(name, value)
    current.replace(**changes)  # cross-field checks (e.g. loss_burst against loss, a readable delay trace)
    return SetParams(tuple(changes.items()), restart_channel)


def set_rate_command(factor: float) -> SetRate:
    lo, hi = RATE_RANGE
    if not (isinstance(factor, (int, float)) and math.isfinite(factor) and lo <= factor <= hi):
        raise ParamError(f"real-time factor={factor!r} refused: allowed [{lo:g}, {hi:g}]")
    return SetRate(float(factor))


def set_ghosts_command(structures) -> SetGhosts:
    """Validate the structure names (``ParamError`` naming the allowed ones); canonical order, no repeats."""
    chosen = set(structures)
    bad = sorted(chosen - set(STRUCTURES))
    if bad:
        raise ParamError(f"ghost structure {bad[0]!r} refused: allowed {', '.join(STRUCTURES)}")
    return SetGhosts(tuple(s for s in STRUCTURES if s in chosen))


def note_command(kind: str, text: str) -> Note:
    """Validate a note (``ParamError`` naming the field and what is allowed) and build the command."""
    if kind not in NOTE_KINDS:
        raise ParamError(f"note kind={kind!r} refused: allowed one of {'|'.join(NOTE_KINDS)}")
    if not isinstance(text, str) or not text.strip() or len(text) > NOTE_MAX_CHARS:
        raise ParamError(f"note text refused: allowed 1..{NOTE_MAX_CHARS} characters, not blank")
    return Note(kind, text.strip())


# --- ghosts ---------------------------------------------------------------------------------------------

PAPER_B = {"bate2011": 600.0}
"""Wave impedance the paper uses for a structure, where it differs from the main set-up (Fig. 17: [36] at b = 600)."""
GHOST_SIGNALS = ("x_s", "xm_dot", "xsd_dot", "f_s", "f_md", "fp_md", "E_ch")
"""What each ghost writes per step: the tool pose, the shifted-RMSE partners, peak force, channel energy."""
GHOST_K = len(GHOST_SIGNALS)
GHOST_WIDTH = GHOST_K * len(STRUCTURES)  # one slot of GHOST_K columns per structure, in STRUCTURES order
GHOST_SLOT = {s: i * GHOST_K for i, s in enumerate(STRUCTURES)}
GHOST_INDEX = {name: i for i, name in enumerate(GHOST_SIGNALS)}
GHOST_CHUNK = 20
"""With ghosts on, the runner steps them (and publishes both rings) every this many steps: 20 ms at 1x
(a frame is 33 ms); a call per ghost per 1 ms wake would cost more than the ghosts' physics."""
_NAN = float("nan")


def ghost_params(p: Params, structure: str) -> Params:
    """The parameters of a ghost lane: the main lane's, with its own structure (and the paper's b for it)."""
    b = PAPER_B.get(structure)
    return p.replace(structure=structure) if b is None else p.replace(structure=structure, b=b)


class Ghosts:
    """The ghost lanes of a session, stepped after the main lane by the same number of steps."""

    def __init__(self) -> None:
        self.lanes: dict[str, Lane] = {}
        self._slots: list[tuple[int, Lane]] = []

    def set(self, main: Lane, structures: tuple[str, ...]) -> None:
        """Keep the ghosts still chosen, spawn new ones from the main lane, drop the rest."""
        lanes = {}
        for s in STRUCTURES:
            if s in structures:
                g = self.lanes.get(s)
                lanes[s] = g if g is not None else main.fork(ghost_params(main.p, s), GHOST_SIGNALS)
        self.lanes = lanes
        self._slots = [(GHOST_SLOT[s], g) for s, g in lanes.items()]

    def apply(self, main: Lane, cmd: Command) -> None:
        """What a command does to the ghosts, after ``apply_to_lane`` did it to the main lane."""
        if isinstance(cmd, SetGhosts):
            self.set(main, cmd.structures)
        elif isinstance(cmd, SetParams):
            for s, g in self.lanes.items():
                g.set_params(ghost_params(main.p, s), restart_channel=cmd.restart_channel)
        elif isinstance(cmd, Reset):
            for s, g in self.lanes.items():
                if cmd.params is not None:
                    g.set_params(ghost_params(main.p, s))
                g.reset()

    def advance(self, n: int, ring: SignalRing) -> None:
        """Step every live ghost n steps and write the n rows into ``ring`` (NaN outside live ghosts' slots,
        and in a ghost's slot from the step it diverged; all NaN with no ghosts)."""
        parts = []
        for o, g in self._slots:
            buf = array.array("d")
            g.advance(n, buf)
            parts.append((o, np.frombuffer(buf).reshape(-1, GHOST_K)))
        ring.write_slots(n, parts)

    def state(self) -> tuple[tuple[str, str | None], ...]:
        return tuple((s, g.diverged) for s, g in self.lanes.items())


def apply_to_lane(lane: Lane, cmd: Command) -> None:
    """What a command does to the physics (pacing commands do nothing here); shared by runner and replay."""
    if isinstance(cmd, SetParams):
        lane.set_params(lane.p.replace(**dict(cmd.changes)), restart_channel=cmd.restart_channel)
    elif isinstance(cmd, Reset):
        if cmd.params is not None:
            lane.set_params(cmd.params)
        lane.reset()


def replay(initial: Params, log: list[tuple[int, Command]], steps: int) -> np.ndarray:
    """Re-simulate a live session offline from its initial parameters and command log: (steps, len(NAMES))."""
    return replay_session(initial, log, steps)[0]


def replay_session(initial: Params, log: list[tuple[int, Command]], steps: int) -> tuple[np.ndarray, np.ndarray]:
    """``replay`` with the ghosts: (main rows (n, len(NAMES)), ghost rows (n, GHOST_WIDTH), NaN where no ghost)."""
    lane = Lane(initial)
    ghosts = Ghosts()
    rows = array.array("d")
    gring = SignalRing(max(steps, 1), GHOST_WIDTH)
    n = 0
    for at, cmd in list(log) + [(steps, None)]:
        end = min(at, steps)
        while n < end:
            done = lane.advance(end - n, rows)
            if not done:
                break
            ghosts.advance(done, gring)
            n += done
        if cmd is not None:
            apply_to_lane(lane, cmd)
            ghosts.apply(lane, cmd)
    return np.frombuffer(rows).reshape(n, len(NAMES)).copy(), gring.buf[:n]


# --- outputs ------------------------------------------------------------------------------------------


class SignalRing:
    """Preallocated ring of signal rows. One writer; readers copy and then check they were not overrun.

    ``buf`` and ``counter`` may live in shared memory (``process_runner``): the writer and its readers can then
    be in different processes."""

    def __init__(
        self, capacity: int, width: int = len(NAMES), buf: np.ndarray | None = None, counter: np.ndarray | None = None
    ):
        self.capacity = capacity
        self.buf = np.zeros((capacity, width)) if buf is None else buf
        self._counter = np.zeros(1, dtype=np.int64) if counter is None else counter

    @property
    def count(self) -> int:
        """Rows ever written; row r lives at buf[r % capacity]."""
        return int(self._counter[0])

    def write(self, rows: list) -> None:
        n = len(rows)
        if n == 0:
            return
        i = self.count % self.capacity
        if i + n <= self.capacity:
            self.buf[i : i + n] = rows
        else:
            cut = self.capacity - i
            self.buf[i:] = rows[:cut]
            self.buf[: n - cut] = rows[cut:]
        self._counter[0] += n  # publish after the data is in place

    def write_slots(self, n: int, parts: list[tuple[int, np.ndarray]]) -> None:
        """Write n rows, NaN but for ``parts``: (first column, rows (m <= n, width)) each, from the first row."""
        i = self.count % self.capacity

        def at(m: int):
            return slice(i, i + m) if i + m <= self.capacity else (i + np.arange(m)) % self.capacity

        self.buf[at(n)] = _NAN
        for o, rows in parts:
            if rows.shape[0]:
                self.buf[at(rows.shape[0]), o : o + rows.shape[1]] = rows
        self._counter[0] += n

    def fill(self, n: int, value: float = _NAN) -> None:
        """Write n rows of one value (cheaper than building them)."""
        i = self.count % self.capacity
        if i + n <= self.capacity:
            self.buf[i : i + n] = value
        else:
            self.buf[i:] = value
            self.buf[: n - (self.capacity - i)] = value
        self._counter[0] += n

    def read(self, start: int, end: int | None = None, step: int = 1) -> tuple[np.ndarray, int]:
        """Copy of rows [start, end) (end defaults to the current count), clipped to what is still held;
        with ``step`` > 1 every step-th row, the newest always included.

        Returns (rows, index of the first returned row)."""
        end = self.count if end is None else min(end, self.count)
        start = max(start, end - self.capacity, 0)
        rows = np.arange(end - 1, start - 1, -step)[::-1]
        out = self.buf[rows % self.capacity]
        # Rows overwritten while copying belong to the next lap: drop them.
        keep = rows >= self.count - self.capacity
        if not keep.all():
            out, rows = out[keep], rows[keep]
        return out, int(rows[0]) if rows.size else end


def read_with_ghosts(ring: SignalRing, gring: SignalRing, start: int, end: int | None = None):
    """Rows [start, end) of the main ring and the ghost ring's rows of the same steps: (rows, ghost rows, index
    of the first row); ghost rows None if the ghost ring lapped between the two reads."""
    rows, first = ring.read(start, end)
    g, gfirst = gring.read(first, first + rows.shape[0])
    return rows, (g if gfirst == first and g.shape[0] == rows.shape[0] else None), first


@dataclass(frozen=True)
class Snapshot:
    """What the UI reads: the runner's state at one step boundary."""

    steps: int  # steps run since start (monotonic, the command log's index)
    sim_time: float  # since the last reset
    params: Params
    paused: bool
    rate: float
    diverged: str | None
    overruns: int
    row: tuple[float, ...] | None
    ring_count: int
    epoch_start: int  # ring index of the first row after the last reset
    n_commands: int
    ghosts: tuple[tuple[str, str | None], ...] = ()  # (structure, why it diverged or None) per ghost lane


_BIN_S = 1e-5  # lateness histogram: 10 µs bins up to 0.2 s
_N_BINS = 20000


class CommandSender:
    """Validated commands, shared by ``Runner`` and ``process_runner.ProcessRunner`` (each gives ``submit``
    and ``snapshot``): a refused value raises ``ParamError`` here, in the caller's thread, never in the sim."""

    def set_params(self, restart_channel: bool = False, **changes: Any) -> None:
        self.submit(set_params_command(self.snapshot.params, restart_channel, **changes))

    def set_rate(self, factor: float) -> None:
        self.submit(set_rate_command(factor))

    def set_ghosts(self, structures) -> None:
        self.submit(set_ghosts_command(structures))

    def note(self, kind: str, text: str) -> None:
        self.submit(note_command(kind, text))


def _say(text: str) -> None:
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
    ):
        self.initial_params = params
        kernel.warm(batch=False, say=_say)  # every structure's loop loaded now: a live switch never compiles
        self.lane = Lane(params)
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
        self.steps = 0
        self.overruns = 0
        self._hist = [0] * _N_BINS
        self._late_max = 0.0
        self._epoch_start = 0
        self._pending = array.array("d")  # main rows stepped but not yet in the ring (see _publish)
        self._unpublished = 0
        self._t_start = self._cpu_start = self._t_end = self._cpu_end = None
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

    def stats(self) -> dict[str, float | int]:
        """Pacing figures since start: the keys of ``wvc-demo --stats-json``."""
        counts = np.array(self._hist)  # list copy is atomic under the GIL
        total = int(counts.sum())
        cum = np.cumsum(counts)

        def pct(q: float) -> float:
            return float(np.searchsorted(cum, q * total) + 1) * _BIN_S * 1e3 if total else 0.0

        t_end = self._t_end if self._t_end is not None else self._clock()
        cpu_end = self._cpu_end if self._cpu_end is not None else self._cpu()
        wall = (t_end - self._t_start) if self._t_start is not None else 0.0
        cpu = (cpu_end - self._cpu_start) if self._cpu_start is not None else 0.0
        return {
            "steps": self.steps,
            "sim_time_s": self.steps * self.dt,
            "wall_time_s": wall,
            "lateness_p50_ms": min(pct(0.5), self._late_max * 1e3),
            "lateness_p99_ms": min(pct(0.99), self._late_max * 1e3),
            "lateness_max_ms": self._late_max * 1e3,
            "overruns": self.overruns,
            "cpu_percent": 100.0 * cpu / wall if wall > 0 else 0.0,
            "compiled_loops": kernel.signatures(),  # constant after the start: nothing compiles while it runs
        }

    # --- the sim thread ---------------------------------------------------------------------------------

    def run(self) -> None:
        """The loop (blocking). ``start`` runs it in a thread; tests call it directly with a fake clock."""
        clock, sleep, lane, hist = self._clock, self._sleep, self.lane, self._hist
        ghosts, pending = self.ghosts, self._pending
        self._t_start, self._cpu_start = clock(), self._cpu()
        self._anchor(self._t_start)
        since_snap = 0
        try:
            while not self._stop:
                if self._queue:
                    self._drain()
                    since_snap = self.snapshot_every
                if self._paused:
                    if since_snap >= self.snapshot_every:  # readers see the pause (and any command) at once
                        self.snapshot = self._make_snapshot()
                        since_snap = 0
                    sleep(self.idle_s)
                    continue
                now = clock()
                period = self._period
                deadline = self._anchor_t + (self.steps - self._anchor_n) * period
                if now < deadline:
                    sleep(deadline - now)
                    continue
                late = now - deadline
                if late > self.resync_s:  # too far behind: skip the lost wall time instead of chasing it
                    self.overruns += 1
                    self._anchor(now)
                    due = 1
                else:
                    due = int((now - deadline) / period) + 1
                n = min(due, self.max_catchup)
                if self.max_steps is not None:
                    n = min(n, self.max_steps - self.steps)
                done = lane.advance(n, pending)
                self._unpublished += done
                if not ghosts.lanes or self._unpublished >= GHOST_CHUNK or lane.diverged:
                    self._publish()
                for i in range(done):
                    lat = late - i * period
                    if lat < 0.0:
                        lat = 0.0
                    hist[min(int(lat / _BIN_S), _N_BINS - 1)] += 1
                    if lat > self._late_max:
                        self._late_max = lat
                self.steps += done
                since_snap += done
                if lane.diverged:  # unstable is a lesson: stop and wait for Reset
                    self._paused = True
                    since_snap = self.snapshot_every
                if self.max_steps is not None and self.steps >= self.max_steps:
                    self._stop = True
                if since_snap >= self.snapshot_every:
                    self.snapshot = self._make_snapshot()
                    since_snap = 0
        finally:
            self._publish()
            self._t_end, self._cpu_end = clock(), self._cpu()
            self.snapshot = self._make_snapshot()
            self.finished.set()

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
        self._anchor_t, self._anchor_n = now, self.steps
        self._period = self.dt / self._rate

    def _drain(self) -> None:
        self._publish()  # commands apply at a step boundary the ghosts and rings have reached
        while self._queue:
            cmd = self._queue.popleft()
            if isinstance(cmd, Resume) and self.lane.diverged:
                continue  # only Reset recovers a diverged run
            try:
                apply_to_lane(self.lane, cmd)
            except ParamError:
                continue  # checked when sent, but against a snapshot a step or two old: the sim keeps going
            self.log.append((self.steps, cmd))
            self.ghosts.apply(self.lane, cmd)
            was_paused = self._paused
            if isinstance(cmd, Reset):
                self._paused = False
                self._epoch_start = self.ring.count
            elif isinstance(cmd, Pause):
                self._paused = True
            elif isinstance(cmd, Resume):
                self._paused = False
            elif isinstance(cmd, SetRate):
                self._rate = cmd.factor
            if isinstance(cmd, SetRate) or (was_paused and not self._paused):
                self._anchor(self._clock())  # new pace, or no debt for the time spent paused

    def _make_snapshot(self) -> Snapshot:
        lane = self.lane
        return Snapshot(
            steps=self.steps,
            sim_time=lane.k * self.dt,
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
        )
