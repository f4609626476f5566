"""The lesson: its caption and the Start / Back / Next row every page sees, and the Lesson tab (the lesson list).

The sequencing is ``wvc_sim.lessons.LessonRun``; this panel only sends its commands to the runner and shows where
the lesson is. ``wvc-demo --lesson NAME`` *prepares* the lesson: step 1's set-up at t = 0, paused, and a caption
that says to press Start; nothing runs until the presenter does. The caption is one ``server.gui`` markdown, so
every page sees it change as the presenter advances, with the row of buttons under it (an input: a viewer's is
disabled by the guard, and nothing here sets ``disabled`` afterwards, which would enable it again on every page).

Layouts: ``default``, the caption at the top of the panel; ``presenter`` (a projector, 1280×720), the caption and its
buttons in a narrow panel docked left of the 3-D view, shown while a lesson is loaded, so the panel on the right
keeps room for a plot (``Ui`` collapses its Session and Record folders then).

``on_step`` (set by the demo) is called whenever the shown step changes: the demo takes down its lasting
notifications then (``app/notices.py``), so a divergence's "press Reset" does not stay up through later steps.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

import viser

from wvc_sim.lessons import LessonRun, lesson_names, load_lesson
from wvc_sim.params import ParamError

NONE = "(no lessons shipped)"
CHOOSE = "Choose a lesson and press Start: its captions appear at the top."
LAYOUTS = ("default", "presenter")
CAPTION_WIDTH = 300
"""Width of the presenter layout's caption panel [px]: at 1280 px the 3-D view keeps about half the screen."""
START, BACK, NEXT, AGAIN = "▶ Start", "◀ Back", "Next ▶", "▶ Start again"
WAITING = (
    "**Waiting for Start:** the sim holds step 1's set-up at t = 0. The presenter presses **▶ Start** below to "
    "begin the lesson."
)


class LessonPanel:
    """The caption and its buttons (made first, at the top, or in their own panel); ``add_controls`` fills the
    Lesson tab."""

    def __init__(self, gui: viser.GuiApi, runner, layout: str = "default"):
        if layout not in LAYOUTS:
            raise ValueError(f"layout={layout!r} refused: allowed {', '.join(LAYOUTS)}")
        self.runner, self.layout = runner, layout
        self.run: LessonRun | None = None
        self.on_step: Callable[[], object] | None = None
        self._lock = threading.Lock()  # callbacks (viser's pool) and tick (the publisher) share the run
        self._shown: tuple | None = None
        self._source: str | None = None  # what the loaded lesson was loaded from (a shipped name or a path)
        self._files: dict[str, str] = {}  # dropdown label of a lesson file -> its path
        self.panel = None
        if layout == "presenter":
            self.panel = gui.add_panel(visible=False)
            with self.panel.add_tab("Lesson", viser.Icon.SCHOOL):
                self._add_caption(gui)
            self.panel.dock_left()
            self.panel.set_width(CAPTION_WIDTH)
        else:
            self._add_caption(gui)

    def _add_caption(self, gui: viser.GuiApi) -> None:
        self.caption = gui.add_markdown("", visible=False)
        self.steer = gui.add_button_group("Lesson", (START,), visible=False)
        self.steer.on_click(lambda e: self._act(e.client, lambda: self._on_steer(self.steer.value)))

    def add_controls(self, gui: viser.GuiApi) -> None:
        names = lesson_names()
        self.choice = gui.add_dropdown("Lesson", names or (NONE,), disabled=not names)
        self.start_button = gui.add_button("Start lesson (resets)", icon=viser.Icon.SCHOOL, disabled=not names)
        self.progress = gui.add_markdown(CHOOSE)
        self.start_button.on_click(lambda e: self._act(e.client, lambda: self.start(self._chosen())))

    # --- actions (any thread; also ``wvc-demo --lesson``) ------------------------------------------------

    def prepare(self, lesson: str) -> LessonRun:
        """Load ``lesson`` (a shipped name or a TOML path; ``ParamError`` if malformed) and hold step 1's set-up,
        paused at t = 0, with a caption that says to press Start: nothing runs until the presenter does."""
        run = LessonRun(load_lesson(lesson))
        with self._lock:
            self.run = run
            self._send(run.prepare(len(self.runner.log)))
        self._loaded(lesson)
        self.show()
        return run

    def start(self, lesson: str, next_after: float | None = None) -> LessonRun:
        """Load ``lesson`` (a shipped name or a TOML path; ``ParamError`` if malformed) and show its first step."""
        run = LessonRun(load_lesson(lesson), next_after)
        with self._lock:
            self.run = run
            self._send(run.start(self.runner.snapshot, len(self.runner.log)))
        self._loaded(lesson)
        self.show()
        return run

    def goto(self, lesson: str, i: int) -> LessonRun:
        """Load ``lesson`` and show step i (from 0) from t = 0 with its set-up (a lab teacher's push)."""
        run = LessonRun(load_lesson(lesson))
        with self._lock:
            self._send(run.goto(i, self.runner.snapshot, len(self.runner.log)))
            self.run = run
        self._loaded(lesson)
        self.show()
        return run

    def adopt(self, other: LessonPanel) -> None:
        """Take over ``other``'s lesson where it is (a lab's page reloaded: the same session, a new panel)."""
        with other._lock:
            run, source = other.run, other._source
        with self._lock:
            self.run = run
        if run is not None and source is not None:
            self._loaded(source)
        self.show()

    def next(self) -> None:
        """The next step (on a prepared lesson: Start)."""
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
        self.caption.visible = self.steer.visible = False
        if self.panel is not None:
            self.panel.visible = False
        if hasattr(self, "progress"):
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

    @property
    def waiting(self) -> bool:
        """A prepared lesson not started yet."""
        return self.run is not None and self.run.waiting

    def _on_steer(self, label: str) -> None:
        run = self.run
        if run is None:
            return
        if label == BACK:
            self.back()
        elif label == AGAIN and self._source is not None:
            self.start(self._source)
        elif label in (START, NEXT):
            self.next()

    def _chosen(self) -> str:
        v = self.choice.value
        return self._files.get(v, v)

    def _loaded(self, lesson: str) -> None:
        """The dropdown shows the loaded lesson (a file by its name, never its path: viewers see the panel)."""
        self._source = lesson
        if not hasattr(self, "choice") or not lesson_names():
            return
        label = lesson
        if lesson not in lesson_names():
            label = f"{Path(lesson).stem} (file)"
            self._files[label] = lesson
            if label not in self.choice.options:
                self.choice.options = (*self.choice.options, label)
        self.choice.value = label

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
        """Caption, buttons and progress, when the step changed (then ``on_step``)."""
        run = self.run
        if run is None or (run.step is None and not run.waiting):
            return
        key = (run.lesson.name, run.index, run.done, run.waiting)
        if key == self._shown:
            return
        self._shown = key
        L, n = run.lesson, len(run.lesson.steps)
        i, step = max(run.index, 0), run.step or run.lesson.steps[0]
        if run.waiting:
            how, options = "waiting for Start", (START,)
        elif run.done:
            how, options = "the lesson is over: Back or Start again", (BACK, AGAIN)
        elif step.advance is None:
            how, options = "press **Next**" + (" to end" if i == n - 1 else ""), (BACK, NEXT)
        else:
            how = f"{'ends' if i == n - 1 else 'next step'} after {step.advance:g} s of sim time"
            options = (BACK, NEXT)
        head = f"*{L.title}* · **step {i + 1}/{n}**"
        self.caption.content = (WAITING + "\n\n" if run.waiting else "") + f"{head}\n\n{step.text}"
        self.steer.options = options
        self.caption.visible = self.steer.visible = True
        if self.panel is not None:
            self.panel.visible = True
        if hasattr(self, "progress"):
            lines = [f"{'▶' if j == i else '·'} {j + 1}. {s.title}" for j, s in enumerate(L.steps)]
            self.progress.content = f"**{L.title}** ({how})  \n" + "  \n".join(lines)
        if self.on_step is not None:
            self.on_step()
