"""The commands of a live session: frozen records queued by any thread, applied by the sim between steps.

Each is validated where it is built (``set_params_command`` & co., ``CommandSender``): a refused value raises
``ParamError`` naming the field and its allowed range in the caller's thread, never in the sim. ``apply_to_lane``
is what a command does to the physics, shared by the runner and ``replay``; a ``Note`` changes nothing but the log.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..inputs import check_files
from ..params import STRUCTURES, ParamError, Params, check_value
from ..simulate import Lane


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
    """The set of ghost lanes (structures run side by side with the main lane); see ``realtime.ghosts``."""

    structures: tuple[str, ...]


@dataclass(frozen=True)
class DeviceMaster:
    """A master device drives the master from the next step (``on``: ``Lane.set_device``), or no longer does. The
    runner logs it when a device connects or is lost (``realtime.bridge``), so a recording knows which steps a device
    drove, and a replay drives them with the recorded motion (``replay_session``)."""

    on: bool


@dataclass(frozen=True)
class Note:
    """A text event at a step boundary: a teacher's note or bookmark, or a lesson caption as it is shown.
    It changes nothing in the physics; it goes in the command log (so a recording holds it at its exact step)."""

    kind: str  # one of NOTE_KINDS
    text: str


Command = SetParams | Reset | Pause | Resume | SetRate | SetGhosts | DeviceMaster | Note
RATE_RANGE = (0.05, 20.0)
NOTE_KINDS = ("note", "bookmark", "caption")
NOTE_MAX_CHARS = 4000


def set_params_command(current: Params, restart_channel: bool = False, **changes: Any) -> SetParams:
    """Validate now (``checked``) and build the command."""
    checked(current, changes)
    return SetParams(tuple(changes.items()), restart_channel)


def checked(current: Params, changes: dict[str, Any]) -> Params:
    """``current`` with ``changes``, validated: each field (its name and range), the rules between fields (e.g.
    loss_burst against loss) and the files it names; ``ParamError`` naming the field and its allowed range."""
    for name, value in changes.items():
        check_value(name, value)  # a name that is no field is refused with the list of fields
    return check_files(current.replace(**changes))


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


class CommandSender:
    """Validated commands, shared by ``Runner`` and ``process_runner.ProcessRunner`` (each gives ``submit``
    and ``snapshot``): a refused value raises ``ParamError`` here, in the caller's thread, never in the sim."""

    def set_params(self, restart_channel: bool = False, **changes: Any) -> Params:
        """Validate the changes once (``checked``) and queue them; returns the parameters they were checked as
        (the current ones changed), which the sim runs once it applies them."""
        p = checked(self.snapshot.params, changes)
        self.submit(SetParams(tuple(changes.items()), restart_channel))
        return p

    def set_rate(self, factor: float) -> None:
        self.submit(set_rate_command(factor))

    def set_ghosts(self, structures) -> None:
        self.submit(set_ghosts_command(structures))

    def note(self, kind: str, text: str) -> None:
        self.submit(note_command(kind, text))


def apply_to_lane(lane: Lane, cmd: Command) -> None:
    """What a command does to the physics (pacing commands do nothing here); shared by runner and replay."""
    if isinstance(cmd, SetParams):
        lane.set_params(lane.p.replace(**dict(cmd.changes)), restart_channel=cmd.restart_channel)
    elif isinstance(cmd, Reset):
        if cmd.params is not None:
            lane.set_params(cmd.params)
        lane.reset()
    elif isinstance(cmd, DeviceMaster):
        lane.set_device(cmd.on)
