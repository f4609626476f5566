"""Lessons: a prepared teaching sequence (a TOML file) and the plan that steps a live session through it.

A lesson file (shipped in ``wvc_sim.assets``, folder ``lessons``, or any path)::

    title = "Why delay breaks force feedback"
    summary = "one line for the lesson list"
    preset = "paper_fig12_direct"       # optional: the set-up the lesson starts from
    [params]                            # optional: field overrides on top of the preset
    delay_s = 0.2

    [[step]]
    title = "Direct force feedback at 200 ms"
    caption = '''A few lines of markdown (equations in Unicode), shown to every viewer.'''
    set = { structure = "direct" }      # parameter changes (any field of ``params.FIELDS``)
    reset = true                        # restart at t = 0 with the parameters so far (else: changes mid-run)
    ghosts = ["wvt", "wvc"]             # ghost lanes from this step on ([] clears them)
    rate = 1.0                          # real-time factor from this step on
    pause = false                       # pause when the step is shown (needs advance = "next")
    advance = 8.0                       # after 8 s of sim time, or "next": when the presenter presses Next

A malformed lesson is refused with one ``ParamError`` line naming the file, the step (1-based) and the problem.

``LessonRun`` turns a lesson into runner commands: ``start``, ``next``, ``back`` return the commands of the step
they go to (the caption as a ``Note``, after the step's Reset if it has one, so the recording holds it at the step
it was shown, at t = 0 of a run the step restarts), and ``tick``
advances a timed step once the sim has run its ``advance`` seconds since the step's caption was applied (sim
steps, so time paused does not count). Going back restarts the earlier step from t = 0 with its parameters.
``prepare`` holds a session at step 1's set-up, paused at t = 0, until the presenter's Start (``wvc-demo --lesson``).

``play`` runs a lesson offline as ``wvc-demo --headless --lesson`` plays it (each step's commands from
``LessonRun``, each step held its sim time), so a test can check what each caption claims.
"""

from __future__ import annotations

import array
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import resources
from .params import ParamError, Params, field_table
from .presets import make_params
from .realtime import (
    GHOST_WIDTH,
    Command,
    Ghosts,
    Note,
    Pause,
    Reset,
    Resume,
    SetParams,
    SignalRing,
    apply_to_lane,
    note_command,
    set_ghosts_command,
    set_params_command,
    set_rate_command,
)
from .signals import NAMES
from .simulate import Lane
from .userfiles import read_toml

MAX_STEPS = 200
MAX_ADVANCE_S = 3600.0
TOP_KEYS = ("title", "summary", "preset", "params", "step")
STEP_KEYS = ("title", "caption", "set", "reset", "ghosts", "rate", "pause", "advance")
NEXT = "next"


@dataclass(frozen=True)
class Step:
    title: str
    caption: str  # markdown
    changes: tuple[tuple[str, Any], ...]  # the ``set`` table
    reset: bool
    ghosts: tuple[str, ...] | None  # None: unchanged
    rate: float | None  # None: unchanged
    pause: bool
    advance: float | None  # sim seconds; None: on Next

    @property
    def text(self) -> str:
        """The caption as shown and recorded: a bold title line, then the markdown."""
        return f"**{self.title}**\n\n{self.caption}"


@dataclass(frozen=True)
class Lesson:
    name: str
    title: str
    summary: str
    params: Params  # the set-up at the start
    steps: tuple[Step, ...]

    def params_at(self, i: int) -> Params:
        """The lesson's parameters while step i is shown (the start's, with every ``set`` up to step i)."""
        p = self.params
        for s in self.steps[: i + 1]:
            if s.changes:
                p = p.replace(**dict(s.changes))
        return p

    def ghosts_at(self, i: int) -> tuple[str, ...]:
        return next((s.ghosts for s in reversed(self.steps[: i + 1]) if s.ghosts is not None), ())

    def rate_at(self, i: int) -> float | None:
        return next((s.rate for s in reversed(self.steps[: i + 1]) if s.rate is not None), None)

    def sim_seconds(self, next_after: float) -> float:
        """Sim time the whole lesson takes when every Next step is held ``next_after`` s (a headless run)."""
        return sum(next_after if s.advance is None else s.advance for s in self.steps)


def lesson_names() -> list[str]:
    """The shipped lessons, by name."""
    return resources.names("lessons")


def _text(where: str, d: dict, key: str, required: bool = True) -> str:
    v = d.get(key, "")
    if not isinstance(v, str) or (required and not v.strip()):
        raise ParamError(f"{where}: {key!r} must be a non-empty string")
    return v.strip()


def _step(where: str, d: Any, p: Params) -> tuple[Step, Params]:
    """One checked step, and the lesson's parameters once it is applied to ``p``."""
    if not isinstance(d, dict):
        raise ParamError(f"{where}: must be a table ([[step]])")
    unknown = sorted(set(d) - set(STEP_KEYS))
    if unknown:
        raise ParamError(f"{where}: unknown key {unknown[0]!r}: allowed {', '.join(STEP_KEYS)}")
    title, caption = _text(where, d, "title"), _text(where, d, "caption")
    changes = field_table(f"{where}: set", d.get("set", {}))
    try:
        if changes:
            set_params_command(p, **changes)  # each field and the combination, as the runner would
            p = p.replace(**changes)
    except ParamError as e:
        raise ParamError(f"{where}: set: {e}") from None
    try:
        note_command("caption", f"**{title}**\n\n{caption}")
    except ParamError as e:
        raise ParamError(f"{where}: caption: {e}") from None
    flags = {}
    for key in ("reset", "pause"):
        flags[key] = d.get(key, False)
        if not isinstance(flags[key], bool):
            raise ParamError(f"{where}: {key}={flags[key]!r} refused: allowed true|false")
    ghosts = d.get("ghosts")
    if ghosts is not None:
        if not isinstance(ghosts, list) or not all(isinstance(g, str) for g in ghosts):
            raise ParamError(f"{where}: ghosts must be a list of structure names")
        try:
            ghosts = set_ghosts_command(ghosts).structures
        except ParamError as e:
            raise ParamError(f"{where}: {e}") from None
    rate = d.get("rate")
    if rate is not None:
        try:
            rate = set_rate_command(rate).factor
        except ParamError as e:
            raise ParamError(f"{where}: {e}") from None
    if "advance" not in d:
        raise ParamError(f"{where}: 'advance' missing: allowed \"next\" or sim seconds in (0, {MAX_ADVANCE_S:g}]")
    advance = d["advance"]
    if advance == NEXT:
        advance = None
    elif isinstance(advance, bool) or not isinstance(advance, (int, float)) or not 0 < advance <= MAX_ADVANCE_S:
        allowed = f'"next" or sim seconds in (0, {MAX_ADVANCE_S:g}]'
        raise ParamError(f"{where}: advance={advance!r} refused: allowed {allowed}")
    else:
        advance = float(advance)
    if flags["pause"] and advance is not None:
        raise ParamError(f"{where}: pause with advance={advance:g} s never advances (paused sim time stands still)")
    step = Step(title, caption, tuple(changes.items()), flags["reset"], ghosts, rate, flags["pause"], advance)
    return step, p


def load_lesson(lesson: str) -> Lesson:
    """A checked lesson (a shipped name or a path to a TOML file); ``ParamError`` naming file, step, problem."""
    name, label, data = read_toml("lessons", lesson)
    unknown = sorted(set(data) - set(TOP_KEYS))
    if unknown:
        raise ParamError(f"{label}: unknown top-level key {unknown[0]!r}: allowed {', '.join(TOP_KEYS)}")
    title = _text(label, data, "title")
    summary = _text(label, data, "summary", required=False)
    preset = data.get("preset")
    if preset is not None and not isinstance(preset, str):
        raise ParamError(f"{label}: preset must be a preset name")
    try:
        p = make_params(preset, field_table(f"{label}: params", data.get("params", {})))
    except ParamError as e:
        raise ParamError(f"{label}: {e}") from None
    steps = data.get("step")
    if not isinstance(steps, list) or not steps:
        raise ParamError(f"{label}: no steps: add at least one [[step]] table")
    if len(steps) > MAX_STEPS:
        raise ParamError(f"{label}: {len(steps)} steps, allowed at most {MAX_STEPS}")
    out, start = [], p
    for i, d in enumerate(steps):
        s, p = _step(f"{label}: step {i + 1}", d, p)
        out.append(s)
    return Lesson(name, title, summary, start, tuple(out))


class LessonRun:
    """Where a live session is in a lesson, and the commands that move it (see the module docstring).

    ``next_after``: hold a Next step this many sim seconds and then advance (a run with no presenter); it
    also advances at once if the sim is paused or diverged then, as nobody is there to resume it."""

    def __init__(self, lesson: Lesson, next_after: float | None = None):
        self.lesson = lesson
        self.next_after = next_after
        self.index = -1  # not started
        self.waiting = False  # prepared: step 1's set-up, paused at t = 0, until Start
        self.began: int | None = None  # runner step at which the shown caption was applied
        self.done = False  # the last step's time is up (a timed step or next_after)
        self._caption: Note | None = None
        self._log_pos = 0  # where to look for the caption in the log; then: the log length the step reaches
        self._n_cmds = self._caption_at = 0  # the step's commands, and where its caption is among them
        self._held = False  # prepared: its pause is in the log

    @property
    def step(self) -> Step | None:
        return self.lesson.steps[self.index] if self.index >= 0 else None

    def prepare(self, log_len: int = 0) -> list[Command]:
        """Before Start: step 1's set-up (parameters, ghosts, rate) at t = 0, paused, so nothing runs until the
        presenter starts the lesson (Start, Next, or Resume: see ``tick``). No caption goes to the log: the lesson's
        first caption is Start's."""
        L = self.lesson
        self.index, self.waiting, self.done = -1, True, False
        self._log_pos, self._held = log_len, False
        cmds: list[Command] = [Reset(L.params_at(0)), set_ghosts_command(L.ghosts_at(0))]
        if L.rate_at(0) is not None:
            cmds.append(set_rate_command(L.rate_at(0)))
        cmds.append(Pause())
        return cmds

    def start(self, snap, log_len: int) -> list[Command]:
        """The commands of step 1, from t = 0 with the lesson's set-up (the Reset also resumes a prepared run)."""
        return self._go(0, snap, log_len, restart=True)

    def goto(self, i: int, snap, log_len: int) -> list[Command]:
        """Step i's commands, from t = 0 with its set-up (a teacher's push to a lab's sessions: ``app/lab.py``)."""
        if not 0 <= i < len(self.lesson.steps):
            raise ParamError(f"step={i + 1} refused: {self.lesson.name} has steps 1..{len(self.lesson.steps)}")
        return self._go(i, snap, log_len, restart=True)

    def next(self, snap, log_len: int) -> list[Command]:
        if self.index < 0:
            return self.start(snap, log_len)
        if self.index + 1 >= len(self.lesson.steps):
            self.done = True
            return []
        return self._go(self.index + 1, snap, log_len, restart=False)

    def back(self, snap, log_len: int) -> list[Command]:
        """The previous step again, from t = 0 with its parameters (step 1: the lesson from the start)."""
        if self.index < 0:
            return []
        return self._go(max(self.index - 1, 0), snap, log_len, restart=True)

    def _go(self, i: int, snap, log_len: int, restart: bool) -> list[Command]:
        L, s = self.lesson, self.lesson.steps[i]
        self.index, self.began, self.done, self._log_pos = i, None, False, log_len
        self.waiting = False
        self._caption = Note("caption", s.text)
        cmds: list[Command] = []
        if restart or s.reset:  # the caption after its Reset: at t = 0 of the run it opens (``realtime.clock``)
            cmds.append(Reset(L.params_at(i)))
        cmds.append(self._caption)
        if not (restart or s.reset) and s.changes:
            cmds.append(set_params_command(snap.params, **dict(s.changes)))
        if restart:
            cmds.append(set_ghosts_command(L.ghosts_at(i)))
            if L.rate_at(i) is not None:
                cmds.append(set_rate_command(L.rate_at(i)))
        else:
            if s.ghosts is not None:
                cmds.append(set_ghosts_command(s.ghosts))
            if s.rate is not None:
                cmds.append(set_rate_command(s.rate))
        if s.pause:
            cmds.append(Pause())
        elif snap.paused and not snap.diverged and not any(isinstance(c, Reset) for c in cmds):
            cmds.append(Resume())
        self._n_cmds, self._caption_at = len(cmds), cmds.index(self._caption)
        return cmds

    def tick(self, snap, log) -> list[Command]:
        """Called a few times a second with the runner's snapshot and command log: the commands of the next step
        once the shown one's time is up, else []. A sim that stopped (paused, or diverged) waits for the presenter;
        with ``next_after`` (nobody presenting) it moves on at once."""
        if self.waiting:
            return self._resumed(snap, log)
        s = self.step
        if s is None or self.done:
            return []
        if self.began is None:
            for j in range(self._log_pos, len(log)):
                at, cmd = log[j]
                if isinstance(cmd, Note) and cmd == self._caption:  # the snapshot is fresh past the step's last
                    self.began, self._log_pos = at, j - self._caption_at + self._n_cmds
                    break
            else:
                return []
        if snap.n_commands < self._log_pos:
            return []  # the snapshot is older than this step's commands
        if snap.diverged or snap.paused:
            return self.next(snap, len(log)) if self.next_after is not None else []
        hold = s.advance if s.advance is not None else self.next_after
        if hold is not None and snap.steps - self.began >= round(hold / snap.params.dt):
            return self.next(snap, len(log))
        return []

    def _resumed(self, snap, log) -> list[Command]:
        """A prepared lesson whose paused sim was resumed (the Session folder's Resume): that is Start."""
        for j in range(self._log_pos, len(log)):
            cmd = log[j][1]
            if isinstance(cmd, Pause):
                self._held = True  # the prepared pause (or a later one) is applied
            elif isinstance(cmd, Resume) and self._held:
                return self.start(snap, len(log))
        self._log_pos = len(log)
        return []


def plan_log(lesson: Lesson, next_after: float) -> tuple[Params, list[tuple[int, Command]], int]:
    """The lesson as an offline command log with every step held exactly its time (Next steps ``next_after``):
    (initial parameters, log, steps), for ``realtime.replay_session``. Pause steps are left running."""
    log: list[tuple[int, Command]] = []
    p = lesson.params
    at = 0
    for i, s in enumerate(lesson.steps):
        cmds = LessonRun(lesson)._go(i, _Snap(p), 0, restart=i == 0)
        for c in cmds:
            if isinstance(c, Pause):
                continue
            log.append((at, c))
            if isinstance(c, Reset):
                p = c.params
            elif isinstance(c, SetParams):
                p = p.replace(**dict(c.changes))
        dt = p.dt
        at += round((s.advance if s.advance is not None else next_after) / dt)
    return lesson.params, log, at


@dataclass(frozen=True)
class _Snap:
    params: Params
    paused: bool = False
    diverged: str | None = None


@dataclass(frozen=True)
class Played:
    """One step of a lesson played offline (``play``)."""

    step: Step
    params: Params  # the parameters the step ran with
    start_s: float  # the lane's sim time when the step was shown
    rows: np.ndarray  # (steps run, len(NAMES)): every signal at every step the step ran
    ghosts: np.ndarray  # (steps run, GHOST_WIDTH): the ghost lanes' signals, NaN outside live ghosts
    diverged: str | None  # why the run stopped during the step (then ``rows`` ends there)


def play(lesson: Lesson, next_after: float = 8.0) -> list[Played]:
    """The lesson played offline as ``wvc-demo --headless --lesson`` plays it: each step's commands (``LessonRun``,
    the caption with them) applied to one lane and its ghosts, then the step held its sim time (a Next step
    ``next_after`` s) or until the run diverges (a live lesson then waits for Next; a headless one moves on at
    once). A pause step is held running, as ``plan_log`` does."""
    lane, ghosts, run = Lane(lesson.params), Ghosts(), LessonRun(lesson)
    out = []
    for i, s in enumerate(lesson.steps):
        snap = _Snap(lane.p, paused=lane.diverged is not None, diverged=lane.diverged)
        for c in run.start(snap, 0) if i == 0 else run.next(snap, 0):
            if not isinstance(c, Pause):
                apply_to_lane(lane, c)
                ghosts.apply(lane, c)
        start_s = lane.k * lane.p.dt
        n = round((s.advance if s.advance is not None else next_after) / lane.p.dt)
        rows, gring = array.array("d"), SignalRing(max(n, 1), GHOST_WIDTH)
        done = lane.advance(n, rows)
        ghosts.advance(done, gring)
        main = np.frombuffer(rows).reshape(done, len(NAMES)).copy()
        out.append(Played(s, lane.p, start_s, main, gring.buf[:done].copy(), lane.diverged))
    return out
