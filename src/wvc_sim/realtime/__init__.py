"""The live session: one simulated lane stepped at 1 kHz against the wall clock, with ghost lanes beside it.

Thread boundary (no viser here, nothing slow in the loop):

- in: frozen commands (``SetParams``, ``Reset``, ``Pause``, ``Resume``, ``SetRate``, ``SetGhosts``, ``Note``; the
  runner's own ``DeviceMaster``) queued
  by any thread, applied between steps and appended to ``log`` as ``(step, command)``; ``replay`` re-simulates a log
  exactly (a ``Note`` changes nothing but the log).
- out: ``ring`` (a preallocated numpy ring of signal rows with a monotonically increasing write counter,
  single writer) and ``snapshot`` (an immutable ``Snapshot``, published by rebinding one reference).

One job per module: ``commands`` (the command records, their validation, what each does to a lane), ``ghosts``
(the ghost lanes and their ring slots), ``ring`` (the output rings), ``snapshot`` (the published state),
``runner`` (the paced loop), ``replay`` (a session re-simulated offline from its log), ``clock`` (the session clock:
t and the step count since the last Reset, for any log step), ``compiling`` (the live lane's compiled loops, made
ready while it runs as plain Python), ``bridge`` (a master device over UDP, docs/device.md). The names below are
re-exported from them.
"""

from __future__ import annotations

from .commands import (
    NOTE_KINDS,
    NOTE_MAX_CHARS,
    RATE_RANGE,
    Command,
    CommandSender,
    DeviceMaster,
    Note,
    Pause,
    Reset,
    Resume,
    SetGhosts,
    SetParams,
    SetRate,
    apply_to_lane,
    note_command,
    set_ghosts_command,
    set_params_command,
    set_rate_command,
)
from .ghosts import (
    GHOST_CHUNK,
    GHOST_INDEX,
    GHOST_K,
    GHOST_SIGNALS,
    GHOST_SLOT,
    GHOST_WIDTH,
    PAPER_B,
    Ghosts,
    ghost_params,
)
from .replay import replay, replay_session
from .ring import SignalRing, read_with_ghosts
from .runner import Runner
from .snapshot import Snapshot

__all__ = [
    "GHOST_CHUNK",
    "GHOST_INDEX",
    "GHOST_K",
    "GHOST_SIGNALS",
    "GHOST_SLOT",
    "GHOST_WIDTH",
    "NOTE_KINDS",
    "NOTE_MAX_CHARS",
    "PAPER_B",
    "RATE_RANGE",
    "Command",
    "CommandSender",
    "DeviceMaster",
    "Ghosts",
    "Note",
    "Pause",
    "Reset",
    "Resume",
    "Runner",
    "SetGhosts",
    "SetParams",
    "SetRate",
    "SignalRing",
    "Snapshot",
    "apply_to_lane",
    "ghost_params",
    "note_command",
    "read_with_ghosts",
    "replay",
    "replay_session",
    "set_ghosts_command",
    "set_params_command",
    "set_rate_command",
]
