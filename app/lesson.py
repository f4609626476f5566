"""The Lesson tab: choose a lesson, Start, Back, Next; the caption shown at the top of every viewer's panel.

The sequencing is ``wvc_sim.lessons.LessonRun``; this panel only sends its commands to the runner and shows
where the lesson is. The caption is one ``server.gui`` markdown, so every connected page sees it change as the
presenter advances. The controls are ordinary GUI inputs (a viewer role can disable them).
"""

from __future__ import annotations

import threading

import viser

from wvc_sim.lessons import LessonRun, lesson_names, load_lesson
from wvc_sim.params import ParamError

NONE = "(no lessons shipped)"
CHOOSE = "Choose a lesson and press Start: its captions appear at the top."


class LessonPanel:
    """``caption`` at the top of the panel (made first); ``add_controls`` fills the Lesson tab."""

    def __init__(self, gui: viser.GuiApi, runner):
        self.runner = runner
        self.run: LessonRun | None = None
        self._lock = threading.Lock()  # callbacks (viser's pool) and tick (the publisher) share the run
        self._shown: tuple[str, int] | None = None
        self.caption = gui.add_markdown("", visible=False)

    def add_controls(self, gui: viser.GuiApi) -> None:
        names = lesson_names()
        self.choice = gui.add_dropdown("Lesson", names or (NONE,), disabled=not names)
        self.start_button = gui.add_button("Start lesson (resets)", icon=viser.Icon.SCHOOL, disabled=not names)
        self.back_button = gui.add_button("Back", icon=viser.Icon.PLAYER_TRACK_PREV, disabled=True)
        self.next_button = gui.add_button("Next", icon=viser.Icon.PLAYER_TRACK_NEXT, disabled=True)
        self.progress = gui.add_markdown(CHOOSE)
        self.start_button.on_click(lambda e: self._act(e.client, lambda: self.start(self.choice.value)))
        self.back_button.on_click(lambda e: self._act(e.client, self.back))
        self.next_button.on_click(lambda e: self._act(e.client, self.next))

    # --- actions (any thread; also ``wvc-demo --lesson``) ------------------------------------------------

    def start(self, lesson: str, next_after: float | None = None) -> LessonRun:
        """Load ``lesson`` (a shipped name or a TOML path; ``ParamError`` if malformed) and show its first step."""
        run = LessonRun(load_lesson(lesson), next_after)
        with self._lock:
            self.run = run
            self._send(run.start(self.runner.snapshot, len(self.runner.log)))
        self.show()
        return run

    def next(self) -> None:
        with self._lock:
            if self.run is not None:
                self._send(self.run.next(self.runner.snapshot, len(self.runner.log)))
        self.show()

    def back(self) -> None:
        with self._lock:
            if self.run is not None:
                self._send(self.run.back(self.runner.snapshot, len(self.runner.log)))
        self.show()

    def stop(self) -> None:
        """End the lesson where it is: its caption goes, the session keeps its parameters."""
        with self._lock:
            self.run, self._shown = None, None
        self.caption.visible = False
        self.back_button.disabled = self.next_button.disabled = True
        self.progress.content = CHOOSE

    def tick(self, snap) -> None:
        """Publisher thread, a few times a second: advance a timed step whose time is up."""
        if self.run is None:
            return
        with self._lock:
            self._send(self.run.tick(snap, self.runner.log))
        self.show()

    @property
    def done(self) -> bool:
        return self.run is not None and self.run.done

    def _send(self, cmds) -> None:
        for c in cmds:
            self.runner.submit(c)

    def _act(self, client, action) -> None:
        try:
            action()
        except ParamError as e:
            if client is not None:
                client.add_notification("Lesson refused", str(e), color="red", auto_close_seconds=10.0)

    # --- display ------------------------------------------------------------------------------------------

    def show(self) -> None:
        """Caption, progress and button states, when the step changed."""
        run = self.run
        if run is None or run.step is None:
            return
        key = (run.lesson.name, run.index, run.done)
        if key == self._shown:
            return
        self._shown = key
        L, i, n = run.lesson, run.index, len(run.lesson.steps)
        if run.done:
            how = "the lesson is over: Back or Start again"
        elif run.step.advance is None:
            how = "press **Next**" + (" to end" if i == n - 1 else "")
        else:
            how = f"{'ends' if i == n - 1 else 'next step'} after {run.step.advance:g} s of sim time"
        self.caption.content = f"### 🎓 {L.title} — step {i + 1}/{n}\n\n{run.step.text}"
        self.caption.visible = True
        lines = [f"{'▶' if j == i else '·'} {j + 1}. {s.title}" for j, s in enumerate(L.steps)]
        self.progress.content = f"**{L.title}** ({how})  \n" + "  \n".join(lines)
        self.back_button.disabled = False
        self.next_button.disabled = run.done
