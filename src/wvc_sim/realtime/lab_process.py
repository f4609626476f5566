"""The lab's sessions in one sim process: a ``Lab`` loop in a child, a ``SessionRunner`` per session in the parent.

``LabProcess`` starts the child (as ``process_runner`` does: a fresh interpreter, real-time priority and a core of
its own where the OS allows, the compiled loops made ready while plain ones step, ``realtime.compiling``) and
``add``s sessions to it while it runs. Each session's rings are a shared block of its own (``SharedRings``), created
and owned here; the child attaches it while the session lives. The parent's side of a session, ``SessionRunner``,
has the surface the app and the recorder use of a ``ProcessRunner`` (``ring``, ``ghost_ring``, ``log``,
``snapshot``, ``stats()``, ``submit``, ``set_params``, ``finished``, ``died``), mirrored from the child's messages
(one ``LabState`` every ``SEND_EVERY_S`` for every session).

A session's commands reach its runner alone (``ToSession``). A session ended by the child (its error) is said in
its own ``died``; the child's death ends every session, and ``restart`` starts a new child with each from its last
good parameters.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import gc
import itertools
import secrets
import signal
import threading
import time
from multiprocessing.connection import Connection
from typing import Any

from .. import warmup
from ..params import Params
from .commands import Command, CommandSender, set_ghosts_command
from .compiling import LOAD_AFTER_S, Compiling
from .lab import Lab
from .process_runner import (
    GO,
    NO_STATS,
    SEND_EVERY_S,
    STATS_EVERY_S,
    ChildProcess,
    ChildState,
    Mirror,
    SharedRings,
    attach,
    final_state,
    first_snapshot,
    pin,
    raise_priority,
    shared_rings,
    spawn,
)
from .runner import Runner, say


@dataclasses.dataclass(frozen=True)
class LabStart:
    """The parent's first message to the child."""

    dt: float


@dataclasses.dataclass(frozen=True)
class AddSession:
    """Step a new session ``sid`` from ``params`` at ``rate``, its rings in the shared block ``shm_name``."""

    sid: str
    params: Params
    shm_name: str
    capacity: int
    rate: float


@dataclasses.dataclass(frozen=True)
class RemoveSession:
    sid: str


@dataclasses.dataclass(frozen=True)
class ToSession:
    """A command for session ``sid``'s runner alone."""

    sid: str
    command: Command


@dataclasses.dataclass(frozen=True)
class LabState:
    """The child's message: each session's ``ChildState`` (``final`` for one that ended), the lab's pacing."""

    final: bool
    sessions: dict[str, ChildState]
    stats: dict[str, float | int] | None  # ``Lab.stats()``, every ``STATS_EVERY_S``


def child_main(fd: int) -> None:
    """The child's entry (``process_runner.spawn``)."""
    conn = Connection(fd)
    start: LabStart = conn.recv()
    _child(conn, start)


class _Child:
    """The child's sessions: their runners, shared blocks, and what of each log was sent."""

    def __init__(self, lab: Lab, compiling: Compiling | None):
        self.lab, self.compiling = lab, compiling
        self.runners: dict[str, Runner] = {}
        self.blocks: dict[str, Any] = {}
        self.sent: dict[str, int] = {}

    def handle(self, msg: Any) -> None:
        if isinstance(msg, AddSession):
            shm = attach(msg.shm_name)
            ring, ghost_ring = shared_rings(shm, msg.capacity)
            r = self.lab.runner(msg.params, rate=msg.rate, ring=ring, ghost_ring=ghost_ring, compiling=self.compiling)
            self.runners[msg.sid], self.blocks[msg.sid], self.sent[msg.sid] = r, shm, 0
            self.lab.add(msg.sid, r)
        elif isinstance(msg, RemoveSession):
            self.lab.remove(msg.sid)
        elif isinstance(msg, ToSession):
            r = self.runners.get(msg.sid)
            if r is not None:
                r.submit(msg.command)

    def state(self, sid: str, r: Runner, stats: bool, final: bool = False) -> ChildState:
        log = r.log[self.sent[sid] :]
        self.sent[sid] += len(log)
        if not final:
            return ChildState(False, r.snapshot, log, r.stats() if stats else None)
        return final_state(r, log)

    def message(self, stats: bool) -> LabState:
        """Every live session's state, and the final one of each the loop ended (its block then let go)."""
        out = {}
        while self.lab.ended:
            sid, r = self.lab.ended.popleft()
            out[sid] = self.state(sid, r, True, final=True)
            self._let_go(sid)
        for sid, r in list(self.runners.items()):
            out[sid] = self.state(sid, r, stats)
        return LabState(False, out, self.lab.stats() if stats else None)

    def _let_go(self, sid: str) -> None:
        r = self.runners.pop(sid)
        del self.sent[sid]
        r.ring = r.ghost_ring = None  # the views into the block go before it is closed
        with contextlib.suppress(BufferError):  # a view still held: the block goes with the process
            self.blocks.pop(sid).close()


def _child(conn: Connection, start: LabStart) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    helper = warmup.start_compiling(say=say, after_s=LOAD_AFTER_S)  # before the priority and the core, as the runner's
    raise_priority()
    pin()
    lab = Lab(start.dt)
    # the loops on disk are loaded before the first step (a second of a core): thirty sessions on the plain loops
    # would need more than a core, and a load mid-session stalls every session for up to ~50 ms
    # (``realtime.compiling``); on a first start they step as plain Python until compiled
    if helper is None:
        warmup.warm(batch=False, spread=False)
    gc.freeze()  # the modules and loaded loops are permanent: a full collection never walks them (~40 ms) mid-session
    child = _Child(lab, Compiling(helper) if helper is not None else None)
    stop = threading.Event()
    lock = threading.Lock()  # the receiver's handling and the sender's message, one at a time

    def receive() -> None:
        try:
            while (msg := conn.recv()) is not None:
                with lock:
                    child.handle(msg)
        except (EOFError, OSError):  # the parent went away
            pass
        stop.set()

    try:
        while (msg := conn.recv()) != GO:  # sessions added before ``start`` wait for it
            if msg is None:
                return
            child.handle(msg)
        threading.Thread(target=receive, name="wvc-lab-commands", daemon=True).start()
        lab.start()
        next_stats = 0.0
        while not stop.is_set():
            time.sleep(SEND_EVERY_S)
            now = time.monotonic()
            stats = now >= next_stats
            if stats:
                next_stats = now + STATS_EVERY_S
            with lock:
                msg = child.message(stats)
            conn.send(msg)
        lab.stop()
        with lock:
            last = child.message(True)
        conn.send(dataclasses.replace(last, final=True))
    except (BrokenPipeError, EOFError, OSError):
        pass
    finally:
        if child.compiling is not None:
            child.compiling.close()


class SessionRunner(Mirror, CommandSender):
    """One session of a ``LabProcess``, as the app sees a runner (see the module docstring)."""

    def __init__(self, lab: LabProcess, sid: str, params: Params, rate: float, capacity: int):
        self.lab, self.sid = lab, sid
        self.initial_params, self.dt = params, params.dt
        self.log: list[tuple[int, Command]] = []
        self.finished = threading.Event()
        self._shared = SharedRings(capacity)
        self.ring, self.ghost_ring = self._shared.ring, self._shared.ghost_ring
        self.snapshot = first_snapshot(params, rate)
        self._stats: dict[str, float | int] = {}
        self._final = False
        self.error: str | None = None
        self.good_params: Params | None = None
        self.good_rate: float | None = None
        self.first = threading.Event()  # the child's first message of it arrived
        self._rate = rate

    def submit(self, cmd: Command) -> None:
        self.lab.send(ToSession(self.sid, cmd))

    def start(self, timeout: float = 60.0) -> None:
        """Wait until the session steps (the child's first message of it)."""
        self.first.wait(timeout)

    @property
    def died(self) -> str | None:
        """Why the session ended by itself: its own error, or the sim process's end."""
        if self.error is not None:
            return f"stopped on an error in the simulation ({self.error})"
        return self.lab.died

    def stop(self) -> None:
        """End the session in the child (its rings keep every step it ran)."""
        self.lab.remove(self.sid)

    def close(self) -> None:
        """``stop``, wait for the session's last message, free its rings."""
        self.stop()
        self.finished.wait(5.0)
        self._shared.close()

    def stats(self) -> dict[str, float | int]:
        """The session's own pacing (``Runner.stats``, in the child), every ``STATS_EVERY_S``."""
        return dict(self._stats) or dict(NO_STATS)

    def _add_message(self) -> AddSession:
        p, rate = self.good_params or self.snapshot.params, self.good_rate or self.snapshot.rate
        return AddSession(self.sid, p, self._shared.name, self._shared.capacity, rate)


RING_ROWS = 1 << 14
"""Rows of each session's rings: 16 s at 1 kHz, the plots' 10 s window and a recorder's slack (a session's block is
(20 + 56 ghost) columns of doubles: 9.5 MB, not the shared demo's 38)."""


class LabProcess(ChildProcess):
    """The sim process of a lab (see the module docstring)."""

    def __init__(self, dt: float = 1e-3, ring_capacity: int = RING_ROWS):
        super().__init__()
        self.dt, self.capacity = dt, ring_capacity
        self.sessions: dict[str, SessionRunner] = {}
        self.ended: collections.deque[SessionRunner] = collections.deque()  # sessions the child ended, for the app
        self._stats: dict[str, float | int] = {}
        self._lock = threading.Lock()
        self._receiver: threading.Thread | None = None
        self.finished = threading.Event()
        self._ids = (f"{n}{secrets.token_hex(2)}" for n in itertools.count(1))
        self._t0 = self._cpu0 = 0.0
        self._proc, self._conn = spawn("wvc_sim.realtime.lab_process", LabStart(dt))

    # --- sessions (any thread) ---------------------------------------------------------------------------

    def add(self, params: Params, rate: float = 1.0, sid: str | None = None) -> SessionRunner:
        """A new session, stepping from the child's next wake (``SessionRunner.start`` waits for it)."""
        sid = sid or next(self._ids)
        s = SessionRunner(self, sid, params, rate, self.capacity)
        with self._lock:
            self.sessions[sid] = s
        self.send(s._add_message())
        return s

    def remove(self, sid: str) -> None:
        self.send(RemoveSession(sid))

    # --- lifetime ------------------------------------------------------------------------------------------

    def start(self) -> None:
        self._t0, self._cpu0 = time.perf_counter(), time.process_time()
        self.send(GO)
        self._receiver = threading.Thread(target=self._receive, name="wvc-lab-mirror", daemon=True)
        self._receiver.start()

    def _receive(self) -> None:
        try:
            while True:
                msg: LabState = self._conn.recv()
                for sid, state in msg.sessions.items():
                    s = self.sessions.get(sid)
                    if s is None:
                        continue
                    if s.take(state):
                        with self._lock:
                            self.sessions.pop(sid, None)
                        s.finished.set()
                        self.ended.append(s)
                    s.first.set()
                if msg.stats is not None:
                    self._stats = msg.stats
                if msg.final:
                    self._final = True
                    break
        except (EOFError, OSError):
            pass
        for s in list(self.sessions.values()):
            s.first.set()
            s.finished.set()
        self.finished.set()

    @property
    def died(self) -> str | None:
        """Why the sim process ended by itself (``ChildProcess.why_ended``), else None."""
        return self.why_ended()

    def restart(self) -> None:
        """After ``died``: a new child, every session in it again from its last good parameters, rate and ghosts (its
        rings, log and steps from zero)."""
        self._wait(1.0)
        self._conn.close()
        sessions = list(self.sessions.values())
        self._final = False
        self.finished.clear()
        self._proc, self._conn = spawn("wvc_sim.realtime.lab_process", LabStart(self.dt))
        for s in sessions:
            ghosts = s.snapshot.ghosts
            s._shared.zero()
            s.log, s._final, s.error = [], False, None
            s.finished.clear()
            s.first.clear()
            self.send(s._add_message())
            if ghosts:
                s.submit(set_ghosts_command([g for g, _ in ghosts]))
        self.start()

    def close(self) -> None:
        """``stop``, then free every session's rings."""
        self.stop()
        for s in [*self.sessions.values(), *self.ended]:
            with contextlib.suppress(FileNotFoundError):
                s._shared.close()
        self.sessions.clear()
        self.ended.clear()

    def stats(self) -> dict[str, float | int]:
        """The lab loop's pacing (``Lab.stats``) and CPU: ``sim_cpu_percent`` the sim process, ``ui_cpu_percent``
        this one."""
        out = dict(self._stats)
        wall = time.perf_counter() - self._t0 if self._t0 else 0.0
        out["sim_cpu_percent"] = float(out.pop("cpu_percent", 0.0))
        out["ui_cpu_percent"] = 100.0 * (time.process_time() - self._cpu0) / wall if wall > 0 else 0.0
        return out
