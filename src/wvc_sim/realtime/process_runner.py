"""The 1 kHz runner in a process of its own, so no thread of the UI can hold its GIL.

In one process, a busy publisher (viser's serialisation, numpy over a plot window) holds the interpreter
lock for a millisecond or more at a time and the sim thread's wake-ups wait behind it (docs/performance.md).
Here the ``Runner`` runs in a child process; the parent keeps the same surface the app and
the recorder use:

- ``ring``, ``ghost_ring``: ``SignalRing``s over shared memory (the child is their one writer, parent threads read);
- ``log``, ``snapshot``, ``stats()``: mirrored from messages the child sends every ``SEND_EVERY_S`` (the log is
  complete and in order: every entry the child appended, with its step index);
- ``submit``, ``set_params``, ``set_rate``: validated here, then piped to the child, applied at a step
  boundary there.

The child ignores SIGINT (the parent decides when to stop) and stops by itself when the parent goes away. It is a
fresh interpreter that imports this module alone (``python -c``, its end of a socket pair passed as a file
descriptor), not ``multiprocessing``'s spawn: that imports the parent's ``__main__`` in the child first, which for
``wvc-demo`` is the whole UI with viser (0.5 s of a core at the start, for nothing).
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from multiprocessing import resource_tracker, shared_memory
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from .. import warmup
from ..params import Params
from ..signals import NAMES
from .commands import Command, CommandSender
from .compiling import LOAD_AFTER_S, Compiling
from .ghosts import GHOST_WIDTH
from .ring import SignalRing
from .runner import Runner, say
from .snapshot import Snapshot

SEND_EVERY_S = 0.02  # child -> parent: snapshot and new log entries (a ``ChildState``)
GO = "go"  # parent -> child: start stepping (the child is started, and loads its loops, at construction)
STATS_EVERY_S = 1.0


@dataclasses.dataclass(frozen=True)
class ChildState:
    """The child's message to the parent, every ``SEND_EVERY_S`` and once at the end (``final``)."""

    final: bool
    snapshot: Snapshot
    log: list[tuple[int, Command]]  # the entries appended since the last message
    stats: dict[str, float | int] | None  # ``Runner.stats()``, every ``STATS_EVERY_S``
    error: str | None = None  # final: the exception that stopped the sim (``Runner.error``), else None
    good_params: Params | None = None  # final: the parameters of the last steps that ran (``Runner.good_params``)
    good_rate: float | None = None  # final: their real-time factor (``Runner.good_rate``)


def raise_priority() -> str:
    """Ask the OS to run the sim ahead of the UI: a real-time (SCHED_FIFO) policy that the sim's threads
    inherit, else nice -10, else the default, as privileges allow. The loop sleeps between steps, so it
    never starves the machine. Returns what was granted."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        return "SCHED_FIFO"
    except (OSError, AttributeError):
        pass
    try:
        os.setpriority(os.PRIO_PROCESS, 0, -10)
        return "nice -10"
    except (OSError, AttributeError):
        return "default"


def pin() -> int | None:
    """With two or more CPUs, keep the sim on the last one (others stay free for the UI and the browser):
    no migrations between cores, so its caches stay warm and its step time steady. Returns the CPU or None."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
        if len(cpus) < 2:
            return None
        os.sched_setaffinity(0, {cpus[-1]})
        return cpus[-1]
    except (OSError, AttributeError):
        return None


@dataclasses.dataclass(frozen=True)
class ChildStart:
    """The parent's first message to the child: what ``_child`` runs."""

    params: Params
    shm_name: str
    capacity: int  # rows of each ring
    kwargs: dict[str, Any]  # ``Runner``'s other arguments


def final_state(runner: Runner, log: list[tuple[int, Command]]) -> ChildState:
    """A runner's last message: its snapshot, the rest of its log, its figures, and how it ended."""
    return ChildState(True, runner.snapshot, log, runner.stats(), runner.error, runner.good_params, runner.good_rate)


def child_main(fd: int) -> None:
    """The child's entry (``ProcessRunner._spawn``): its end of the pipe is file descriptor ``fd``."""
    conn = Connection(fd)
    start: ChildStart = conn.recv()
    _child(conn, start)


def _child(conn: Connection, start: ChildStart) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # the first time on this machine a process compiles the loops (over both cores) while the sim runs them as plain
    # Python (``realtime.compiling``): started before the sim takes its core and priority, which it must not inherit
    helper = warmup.start_compiling(say=say, after_s=LOAD_AFTER_S)
    raise_priority()
    pin()
    gc.freeze()  # everything imported so far is permanent: a full collection never walks it mid-session
    shm = attach(start.shm_name)
    ring, ghost_ring = shared_rings(shm, start.capacity)
    try:
        # a device feels a load's stall (``realtime.compiling``): on disk, the loops load before the first step;
        # else the session keeps the plain loops
        with_device = start.kwargs.get("device") is not None
        compiling = None if with_device and helper is None else Compiling(helper, load=not with_device)
        runner = Runner(start.params, ring=ring, ghost_ring=ghost_ring, compiling=compiling, **start.kwargs)
        while (msg := conn.recv()) != GO:  # loaded and waiting for ``start``; commands sent before it queue
            if msg is None:
                return
            runner.submit(msg)
        stop = threading.Event()

        def receive() -> None:  # blocked in recv (GIL released) until a command arrives
            try:
                while True:
                    msg = conn.recv()
                    if msg is None:
                        break
                    runner.submit(msg)
            except (EOFError, OSError):  # the parent went away
                pass
            stop.set()

        threading.Thread(target=receive, name="wvc-commands", daemon=True).start()
        runner.start()
        sent, next_stats = 0, 0.0
        while not (stop.is_set() or runner.finished.is_set()):
            time.sleep(SEND_EVERY_S)
            now = time.monotonic()
            stats = runner.stats() if now >= next_stats else None
            if stats is not None:
                next_stats = now + STATS_EVERY_S
            log = runner.log[sent:]
            sent += len(log)
            conn.send(ChildState(False, runner.snapshot, log, stats))
        runner.stop()
        last = runner.log[sent:]
        conn.send(final_state(runner, last))
    except (BrokenPipeError, EOFError, OSError):
        pass
    finally:
        del ring, ghost_ring
        shm.close()


def attach(name: str) -> shared_memory.SharedMemory:
    """The parent's shared block ``name``, in the child. Python < 3.13 registers an attached block with this process's
    own resource tracker, which would unlink the parent's block (and warn of a leak) when the child ends: the parent
    owns it."""
    shm = shared_memory.SharedMemory(name=name)
    resource_tracker.unregister(shm._name, "shared_memory")
    return shm


COUNTERS = np.dtype([("main", np.int64), ("ghosts", np.int64)])
"""The head of the shared block: the two rings' row counters (``SignalRing``'s), before their rows."""


def shm_size(capacity: int) -> int:
    return COUNTERS.itemsize + capacity * (len(NAMES) + GHOST_WIDTH) * np.dtype(np.float64).itemsize


def shared_rings(shm: shared_memory.SharedMemory, capacity: int) -> tuple[SignalRing, SignalRing]:
    """Layout of the shared block: its head (``COUNTERS``), capacity rows of float64 signals, then capacity rows
    of ghost signals."""
    head = np.ndarray((1,), dtype=COUNTERS, buffer=shm.buf)
    buf = np.ndarray((capacity, len(NAMES)), dtype=np.float64, buffer=shm.buf, offset=COUNTERS.itemsize)
    gbuf = np.ndarray((capacity, GHOST_WIDTH), dtype=np.float64, buffer=shm.buf, offset=COUNTERS.itemsize + buf.nbytes)
    return (
        SignalRing(capacity, buf=buf, counter=head["main"]),
        SignalRing(capacity, GHOST_WIDTH, buf=gbuf, counter=head["ghosts"]),
    )


class SharedRings:
    """The parent's side of a shared block: it creates and owns it (the child ``attach``es); ``ring`` and
    ``ghost_ring`` read it, their counters at 0 until the child writes."""

    def __init__(self, capacity: int):
        self.capacity = capacity
        self.shm = shared_memory.SharedMemory(create=True, size=shm_size(capacity))
        self.ring, self.ghost_ring = shared_rings(self.shm, capacity)
        self.zero()

    @property
    def name(self) -> str:
        return self.shm.name

    def zero(self) -> None:
        """Both rings empty (only while no child writes)."""
        self.ring._counter[0] = self.ghost_ring._counter[0] = 0

    def close(self) -> None:
        """Free the block (once); the rings keep their counts over private rows (a late reader finds nothing new)."""
        if self.shm is None:
            return
        for ring in (self.ring, self.ghost_ring):  # drop the views before the shared block goes
            ring.buf = np.zeros((1, ring.buf.shape[1]))
            ring._counter = np.array([ring.count], dtype=np.int64)
        self.shm.close()
        self.shm.unlink()
        self.shm = None


def spawn(module: str, first: Any) -> tuple[subprocess.Popen, Connection]:
    """A fresh interpreter running ``module.child_main`` on its end of a socket pair, sent ``first``; (process, our
    end). Never a fork of a process that runs viser's threads."""
    ours, theirs = socket.socketpair()
    with theirs:
        code = f"from {module} import child_main; child_main({theirs.fileno()})"
        proc = subprocess.Popen([sys.executable, "-c", code], pass_fds=(theirs.fileno(),))
    conn = Connection(ours.detach())
    conn.send(first)
    return proc, conn


class ChildProcess:
    """A sim child's lifetime as its parent sees it: ``send`` (under a lock, from any thread; nothing once it has
    gone), ``stop``, and why it ended by itself (``why_ended``). The subclass spawns ``_proc`` and ``_conn``, runs
    ``_receiver`` and sets ``_final`` at the child's last message and ``finished`` when its messages end."""

    _proc: subprocess.Popen
    _conn: Connection
    _receiver: threading.Thread | None
    finished: threading.Event

    def __init__(self) -> None:
        self._send_lock = threading.Lock()
        self._stopping = self._final = False

    def send(self, msg: Any) -> None:
        with self._send_lock, contextlib.suppress(BrokenPipeError, OSError):  # the child may have stopped
            self._conn.send(msg)

    def why_ended(self) -> str | None:
        """Why the child ended by itself (e.g. "was killed by signal 9"), else None (running, or stopped by us)."""
        if self._stopping or self._final or not self.finished.is_set():
            return None
        code = self._wait(1.0)
        if code is None:
            return "stopped answering"
        return f"was killed by signal {-code}" if code < 0 else f"exited with status {code}"

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the child after its current step; every message it sent up to there is mirrored."""
        self._stopping = True
        if self._proc.poll() is None:
            self.send(None)
            if self._receiver is not None:
                self._receiver.join(timeout)
            if self._wait(timeout) is None:
                self._proc.kill()
                self._proc.wait()
        self.finished.set()

    def _wait(self, timeout: float) -> int | None:
        """The child's exit status (negative: the signal that ended it) once it ended within ``timeout``, else None."""
        with contextlib.suppress(subprocess.TimeoutExpired):
            return self._proc.wait(timeout)
        return None


class Mirror:
    """The parent's copy of a child's runner: ``log``, ``snapshot``, ``stats``, and at the end ``error``,
    ``good_params``, ``good_rate``, kept from its ``ChildState`` messages (``take``)."""

    snapshot: Snapshot
    log: list[tuple[int, Command]]

    def take(self, msg: ChildState) -> bool:
        """Mirror one message; True if it was the last."""
        self.log.extend(msg.log)
        snap = msg.snapshot
        if snap.params == self.snapshot.params:  # unpickled anew: keep the object, so `is` means unchanged
            snap = dataclasses.replace(snap, params=self.snapshot.params)
        self.snapshot = snap
        if msg.stats is not None:
            self._stats = msg.stats
        if msg.final:
            self._final, self.error = True, msg.error
            self.good_params, self.good_rate = msg.good_params, msg.good_rate
        return msg.final


NO_STATS: dict[str, float | int] = {
    "steps": 0,
    "sim_time_s": 0.0,
    "wall_time_s": 0.0,
    "lateness_p50_ms": 0.0,
    "lateness_p99_ms": 0.0,
    "lateness_max_ms": 0.0,
    "overruns": 0,
    "cpu_percent": 0.0,
}
"""A mirror's ``stats()`` before the child's first figures."""


def first_snapshot(params: Params, rate: float) -> Snapshot:
    """What a mirror shows before its child's first message."""
    return Snapshot(
        steps=0,
        params=params,
        paused=False,
        rate=rate,
        diverged=None,
        overruns=0,
        row=None,
        ring_count=0,
        epoch_start=0,
        n_commands=0,
        loops="loading",  # until the child's first message says
    )


class ProcessRunner(ChildProcess, Mirror, CommandSender):
    """``Runner`` in a child process with the same interface for readers and command senders."""

    def __init__(self, params: Params, *, ring_capacity: int = 1 << 16, rate: float = 1.0, **kwargs: Any):
        super().__init__()
        self.initial_params = params
        self.dt = params.dt
        self.log: list[tuple[int, Command]] = []
        self.finished = threading.Event()
        self._shared = SharedRings(ring_capacity)
        self.ring, self.ghost_ring = self._shared.ring, self._shared.ghost_ring
        self.snapshot = first_snapshot(params, rate)
        self._stats: dict[str, float | int] = {}
        self.error: str | None = None  # ``ChildState.error`` of the child's last message
        self.good_params: Params | None = None  # ``ChildState.good_params`` of the child's last message
        self.good_rate: float | None = None  # ``ChildState.good_rate`` of the child's last message
        kwargs["rate"] = rate
        self._kwargs, self._capacity = kwargs, ring_capacity
        self._receiver: threading.Thread | None = None
        self._running = threading.Event()
        self._t0 = self._cpu0 = 0.0
        self._spawn(params)

    def _spawn(self, params: Params) -> None:
        """Start the child process: it loads its loops meanwhile (``warmup.warm``) and steps from ``start``."""
        self._proc, self._conn = spawn(
            "wvc_sim.realtime.process_runner", ChildStart(params, self._shared.name, self._capacity, dict(self._kwargs))
        )

    # --- commands (any thread) -------------------------------------------------------------------------

    def submit(self, cmd: Command) -> None:
        self.send(cmd)  # the child may have stopped: then nothing runs any more

    # --- lifetime ----------------------------------------------------------------------------------------

    def start(self, timeout: float = 60.0) -> None:
        """Let the child step and wait until it is (its first message), so a caller can say it runs."""
        self._t0, self._cpu0 = time.perf_counter(), time.process_time()
        self.submit(GO)
        self._receiver = threading.Thread(target=self._receive, name="wvc-sim-mirror", daemon=True)
        self._receiver.start()
        self._running.wait(timeout)

    def _receive(self) -> None:
        try:
            while not self.take(self._conn.recv()):
                self._running.set()
        except (EOFError, OSError):
            pass
        self._running.set()
        self.finished.set()

    @property
    def died(self) -> str | None:
        """Why the child ended by itself before its last step (e.g. "was killed by signal 9", or the exception that
        stopped its sim), else None."""
        if self.error is not None:
            return f"stopped on an error in the simulation ({self.error})"
        return self.why_ended()

    def restart(self, params: Params, rate: float, ghosts=()) -> None:
        """After ``died``: a fresh child from ``params`` at ``rate`` with these ghost lanes (``Snapshot.ghosts``),
        as a new session (rings, log and step count from zero)."""
        from .commands import set_ghosts_command

        self._wait(1.0)
        self._conn.close()
        self._shared.zero()  # no writer now: the old child is gone
        self.initial_params, self.log, self._final, self.error = params, [], False, None
        self._kwargs["rate"] = rate
        self.finished.clear()
        self._running.clear()
        self._spawn(params)
        self.start()
        if ghosts:
            self.submit(set_ghosts_command([s for s, _ in ghosts]))

    def close(self) -> None:
        self.stop()
        self._shared.close()

    def stats(self) -> dict[str, float | int]:
        """The child's pacing figures; ``cpu_percent`` counts both processes (sim + UI) of one core,
        ``sim_cpu_percent`` the sim process alone and ``ui_cpu_percent`` this one."""
        out = dict(self._stats) or dict(NO_STATS)
        wall = time.perf_counter() - self._t0 if self._t0 else 0.0
        sim = float(out["cpu_percent"])
        ui = 100.0 * (time.process_time() - self._cpu0) / wall if wall > 0 else 0.0
        out["cpu_percent"], out["sim_cpu_percent"], out["ui_cpu_percent"] = sim + ui, sim, ui
        return out
