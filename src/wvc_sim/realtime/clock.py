"""The session clock: what the page shows as t and step, for any step of a session's command log.

The runner counts steps from its start without ever going back (``Runner.steps``, the log's index: exact replay and
pacing need one monotonic axis). A ``Reset`` starts a new *run*: t and the step count restart at 0 there (the
lane's own clock, ``Lane.k``). A step ``s`` of run ``r``, which began at log step ``s_r``, is at session step
``k = s - s_r`` and session time ``t = k * dt``. Runs are numbered from 1 (before the first Reset).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from .commands import Command, Reset


@dataclass(frozen=True)
class SessionTime:
    """A log step on the session clock."""

    run: int  # 1 before the first Reset, one more at each
    k: int  # steps since the run began (the page's step count)
    t: float  # k * dt [s] (the page's t)

    def label(self, digits: int = 3, sign: str = "=") -> str:
        """How the page, the recording's events and ``wvc-sim replay`` say it: "t = 2.500 s (run 2)"."""
        return f"t {sign} {self.t:.{digits}f} s" + (f" (run {self.run})" if self.run > 1 else "")


class SessionClock:
    """Folds a command log in order (the runner's order: a command logged before the step it acts at) and
    places each entry on the session clock."""

    def __init__(self, dt: float):
        self.dt = dt
        self.run, self.run_start = 1, 0

    def at(self, step: int, cmd: Command | None = None) -> SessionTime:
        """The session time of log entry ``(step, cmd)``, taking it into the clock (a ``Reset`` begins a run at
        its own step: it is at t = 0 of the new run). ``cmd=None`` places a step without changing the clock."""
        if isinstance(cmd, Reset):
            self.run, self.run_start = self.run + 1, step
        k = step - self.run_start
        return SessionTime(self.run, k, k * self.dt)


def session_times(log: Iterable[tuple[int, Command]], dt: float) -> list[SessionTime]:
    """Each entry of a command log on the session clock, in order."""
    clock = SessionClock(dt)
    return [clock.at(step, cmd) for step, cmd in log]
