"""``wvc-demo --lab``: every page a session of its own, and the teacher's Class tab of them all (docs/teaching.md).

A page's session is named in its address (``/s/<id>/``, made by the page: ``app/page.js``), so a reload of the tab
returns to it; a closed tab's session is kept ``grace_s`` for that, then freed. Each session is a lane of the one
1 kHz loop of the lab's sim process (``wvc_sim.realtime.lab_process``) with its own parameters, commands, rings and
pace, and a ``View`` on its page's own scene and panel (viser's ``client.scene``, ``client.gui``): the same page
and controls as the shared demo's. A page's inputs exist on that page alone, so what it sends reaches its session
alone (the guard checks each message against that page's inputs: ``app/guard.py``).

The presenter (``Guard.is_presenter``: loopback, or the token URL) also gets a Class tab (``ClassTab``): every
session live, a link to watch any one read-only (``/watch/<id>/``: a ``View`` of it whose inputs are disabled and
whose runner takes no command, ``Gate``), a preset or a lesson step pushed to every session, a session stopped.

One publisher thread draws the pages in turn, at most ``DRAW_SHARE`` of each frame's time: with many pages each
is drawn less often, and the UI process stays within its share of the machine. A page that stops reading is held
by the stream's gate (``app/stream.py``: its own messages replace each other while it lags) and harms no one else.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import secrets
import threading
import time
from collections.abc import Callable
from pathlib import Path

import viser

from wvc_sim.lessons import lesson_names, load_lesson
from wvc_sim.params import ParamError, Params
from wvc_sim.presets import make_params, preset_names
from wvc_sim.realtime import Reset
from wvc_sim.realtime.lab_process import LabProcess, SessionRunner
from wvc_sim.signals import INDEX

from . import viser_compat
from .analysis import Worker
from .compare import SHORT
from .flags import check_port
from .guard import Guard
from .page import NEW_SESSION_BYTES
from .stream import Stream
from .view import FRAME_HZ, View, guarded, paced

log = logging.getLogger("wvc_demo.lab")

MAX_SESSIONS = 40
"""Sessions at once (``--max-sessions``): a class with room to spare; one more page is told the lab is full."""
GRACE_S = 60.0
"""A closed page's session is kept this long for a reload of it (``--session-grace``), then freed."""
NAME_MAX = 40
"""Longest name a student gives (characters)."""
DRAW_SHARE = 0.5
"""Share of each frame's time the publisher spends drawing pages; the others wait for the next frame."""
CLASS_EVERY_S = 0.5
"""How often the Class tab's list is refreshed."""
STATS_EVERY_S = 1.0
"""How often ``--stats-json`` is rewritten while a lab runs (its pacing, live: ``tests.benchmarks.measure lab``)."""
FULL = (
    "The lab is full: it runs {n} sessions (wvc-demo --max-sessions {n}). Ask the teacher to stop one, then "
    "reload this page."
)


class Gate:
    """A view's runner: every read passes through; commands only while ``open`` (never a watcher's; no more once the
    session was opened in another page, or stopped): a value or a note refused raises ``ParamError`` (the page says
    why), any other command is dropped."""

    def __init__(self, runner, open: bool = True, why: str = "this page only watches the session"):
        self._runner, self.open, self.why = runner, open, why

    def __getattr__(self, name: str):
        return getattr(self._runner, name)

    def shut(self, why: str) -> None:
        self.open, self.why = False, why

    def submit(self, cmd) -> None:
        if self.open:
            self._runner.submit(cmd)

    def _checked(self) -> None:
        if not self.open:
            raise ParamError(f"refused: {self.why}")

    def set_params(self, restart_channel: bool = False, **changes) -> Params:
        self._checked()
        return self._runner.set_params(restart_channel, **changes)

    def set_rate(self, factor: float) -> None:
        if self.open:
            self._runner.set_rate(factor)

    def set_ghosts(self, structures) -> None:
        if self.open:
            self._runner.set_ghosts(structures)

    def note(self, kind: str, text: str) -> None:
        self._checked()
        self._runner.note(kind, text)


@dataclasses.dataclass
class Session:
    """One student's session: its runner, recordings folder, name, and the views of it on pages."""

    sid: str
    runner: SessionRunner
    folder: Path
    name: str = ""
    view: View | None = None  # its page's (kept after the page closed: a reload's new view takes its recording over);
    # its runner is that page's ``Gate``
    client_id: int | None = None  # that page's client, None while no page has it
    watchers: dict[int, View] = dataclasses.field(default_factory=dict)
    left_at: float | None = None  # when its page closed (freed ``grace_s`` later)
    joined_at: float = dataclasses.field(default_factory=time.monotonic)

    @property
    def label(self) -> str:
        return f"{self.name or '(joining)'} · {self.sid[:6]}"


def new_id() -> str:
    """A session id as the page makes one (``page.js``): random, base64url."""
    return secrets.token_urlsafe(NEW_SESSION_BYTES)


def disable_inputs(server: viser.ViserServer, client: viser.ClientHandle) -> None:
    """Every input of a client's own panel disabled (the guard then refuses its messages: ``Guard._check_gui``)."""
    for uuid in viser_compat.gui_input_ids(client):
        handle = viser_compat.gui_input(server, uuid, client)
        if handle is None:
            continue
        try:
            handle.disabled = True
        except AssertionError:  # viser's button groups cannot be: shown disabled, and their runner (a ``Gate``) shut
            viser_compat.send_gui_update(client, uuid, {"disabled": True})


class Lab:
    """The lab: sim process, server, sessions, pages and the publisher (see the module docstring)."""

    def __init__(
        self,
        params: Params,
        host: str = "127.0.0.1",
        port: int = 8080,
        rate: float = 1.0,
        recordings_dir: str = "recordings",
        guard: Guard | None = None,
        layout: str = "default",
        max_sessions: int = MAX_SESSIONS,
        grace_s: float = GRACE_S,
    ):
        check_port(host, port)
        self.guard = guard or Guard(host, lab=True)
        self.params, self.rate, self.layout = params, rate, layout
        self.root = Path(recordings_dir)
        self.max_sessions, self.grace_s = max_sessions, grace_s
        self.sim = LabProcess(params.dt)
        self.server = self.guard.build_server(host, port)
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        self.stream = Stream(self.server, gate_clients=True)
        self.worker = Worker()
        self.sessions: dict[str, Session] = {}
        self.pages: dict[int, tuple[str, str]] = {}  # client id -> ("s" or "watch", session id)
        self.classes: dict[int, ClassTab] = {}
        self.refused: list[str] = []  # why each page was given no session (the newest MAX_REFUSED)
        self.errors: dict[str, int] = {}
        self.restarts = 0
        self._lock = threading.RLock()
        self._turn = 0
        self._class_at = 0.0
        self.stats_path: str | None = None  # ``--stats-json``: rewritten every STATS_EVERY_S while the lab runs
        self._stats_at = 0.0
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

    @property
    def port(self) -> int:
        return self.server.get_port()

    # --- pages (viser's callback threads) -----------------------------------------------------------------

    def _on_connect(self, client: viser.ClientHandle) -> None:
        kind, sid = self.guard.place(client)
        if kind == "watch":
            self._watch(client, sid)
            return
        with self._lock:
            s = self.sessions.get(sid) if sid else None
            if s is None:
                if len(self.sessions) >= self.max_sessions:
                    self._refuse(client, FULL.format(n=self.max_sessions))
                    return
                s = self._new_session(sid or new_id())
            self.pages[client.client_id] = ("s", s.sid)
        gate = Gate(s.runner)
        view = self._view(client, gate, s.folder)
        with self._lock:
            if self.pages.get(client.client_id) != ("s", s.sid) or s.sid not in self.sessions:
                self._let_go(view)  # the page closed, or the session was stopped, while its view was built
                return
            before, before_client = s.view, s.client_id
            if before is not None:
                view.ui.record.adopt(before.ui.record)
                view.ui.lesson.adopt(before.ui.lesson)
            s.view, s.client_id, s.left_at = view, client.client_id, None
            old = self.server.get_clients().get(before_client) if before_client is not None else None
            if old is not None:  # a second page of the same address (a copied link): the last one controls
                self.pages.pop(before_client, None)
        if before is not None:
            before.runner.shut("the session was opened in another page")
        if old is not None:
            old.add_notification(
                "Opened in another page",
                "This session now follows the page that opened it last; this one no longer controls it.",
                color="yellow",
                with_close_button=True,
            )
            disable_inputs(self.server, old)
        if before is not None:
            self._let_go(before)
        view.greet(client)
        if self.guard.is_presenter(client):
            self.classes[client.client_id] = ClassTab(self, view, client)
        if not s.name:
            self._ask_name(client, s)
        log.info("session %s (%s) on a page from %s", s.sid[:6], s.name or "joining", self._address(client))

    def _new_session(self, sid: str) -> Session:
        runner = self.sim.add(self.params, self.rate, sid)
        s = Session(sid, runner, self.root / sid)
        self.sessions[sid] = s
        return s

    def _view(self, client: viser.ClientHandle, runner, folder: Path) -> View:
        def clients() -> dict[int, viser.ClientHandle]:
            return {client.client_id: client} if client.client_id in self.pages else {}

        return View(
            self.server, client, runner, self.stream, clients, str(folder), self.guard, self.layout, self.worker
        )

    def _watch(self, client: viser.ClientHandle, sid: str) -> None:
        with self._lock:
            s = self.sessions.get(sid)
        if not self.guard.is_presenter(client):
            self._refuse(client, "Only the teacher's page may watch a session: open your own at the lab's address.")
            return
        if s is None:
            self._refuse(client, "No such session (it was stopped, or its page closed): see the Class tab.")
            return
        with self._lock:
            self.pages[client.client_id] = ("watch", sid)
        view = self._view(client, Gate(s.runner, open=False), s.folder)
        disable_inputs(self.server, client)
        with self._lock:
            if self.pages.get(client.client_id) != ("watch", sid) or sid not in self.sessions:
                self._let_go(view)
                return
            s.watchers[client.client_id] = view
        client.add_notification(
            f"Watching {s.label}",
            "Read only: everything is live, the controls are the student's.",
            auto_close_seconds=6.0,
            color="blue",
        )

    def _refuse(self, client: viser.ClientHandle, why: str) -> None:
        self.refused.append(why)
        del self.refused[:-100]
        log.warning("page from %s refused: %s", self._address(client), why)
        with client.gui.add_modal("wvc-demo lab"):
            client.gui.add_markdown(why)
        client.add_notification("No session", why, color="red", with_close_button=True)

    def _address(self, client: viser.ClientHandle) -> str:
        conn = viser_compat.connection_of(self.server, client.client_id)
        addr = getattr(conn, "remote_address", None) if conn is not None else None
        return f"{addr[0]}:{addr[1]}" if addr else "?"

    def _ask_name(self, client: viser.ClientHandle, s: Session) -> None:
        """The one question a student is asked: a name, for the teacher's list (a label only)."""
        gui = client.gui
        with gui.add_modal("Join the lab") as modal:
            gui.add_markdown(
                "This page is a session of your own: your parameters, plots and recordings; no one else's changes "
                "reach it. Your name is what the teacher's list shows."
            )
            name = gui.add_text("Your name", "", hint=f"1 to {NAME_MAX} characters")
            join = gui.add_button("Join", icon=viser.Icon.LOGIN)

        def on_join(event) -> None:
            text = " ".join(str(name.value).split())
            if not text or len(text) > NAME_MAX or not text.isprintable():
                event.client.add_notification(
                    "Name refused", f"name: 1 to {NAME_MAX} printable characters", color="red", auto_close_seconds=6.0
                )
                return
            s.name = text
            modal.close()

        join.on_click(on_join)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self.classes.pop(client.client_id, None)
            page = self.pages.pop(client.client_id, None)
            if page is None:
                return
            kind, sid = page
            s = self.sessions.get(sid)
            if s is None:
                return
            if kind == "watch":
                view = s.watchers.pop(client.client_id, None)
                if view is not None:
                    self._let_go(view)
            elif s.client_id == client.client_id:
                s.client_id, s.left_at = None, time.monotonic()
                if s.view is not None:
                    s.view.runner.shut("the page closed")

    # --- the teacher's actions (the Class tab; any thread) ---------------------------------------------------

    def push_preset(self, name: str) -> int:
        """Every session to preset ``name`` (a Reset: from t = 0); returns how many (``ParamError`` for a bad name)."""
        p = make_params(name)
        with self._lock:
            sessions = list(self.sessions.values())
        for s in sessions:
            s.runner.submit(Reset(p))
        return len(sessions)

    def push_step(self, lesson: str, i: int) -> int:
        """Every session with a page to step i (from 0) of ``lesson``, its caption shown there; a session without a
        page gets the step's set-up. Returns how many (``ParamError`` for a bad lesson or step)."""
        run = load_lesson(lesson)
        if not 0 <= i < len(run.steps):
            raise ParamError(f"step={i + 1} refused: {run.name} has steps 1..{len(run.steps)}")
        with self._lock:
            sessions = list(self.sessions.values())
        for s in sessions:
            if s.view is not None and s.client_id is not None:
                s.view.ui.lesson.goto(lesson, i)
            else:
                s.runner.submit(Reset(run.params_at(i)))
        return len(sessions)

    def stop_session(self, sid: str, why: str = "the teacher stopped this session") -> bool:
        """End session ``sid``: its recording closed, its lane out of the loop, its page told (False: no such one)."""
        with self._lock:
            s = self.sessions.pop(sid, None)
        if s is None:
            return False
        clients = self.server.get_clients()
        for cid in ([s.client_id] if s.client_id is not None else []) + list(s.watchers):
            c = clients.get(cid)
            if c is not None:
                c.add_notification(
                    "Session ended", f"{why[:1].upper()}{why[1:]}. Reload the page for a new one.", color="red"
                )
                disable_inputs(self.server, c)
            self.pages.pop(cid, None)
        if s.view is not None:
            s.view.runner.shut(why)
        if s.view is not None:
            s.view.ui.record.stop()
        for view in [*s.watchers.values(), *([s.view] if s.view is not None else [])]:
            self._let_go(view)
        threading.Thread(target=s.runner.close, name="wvc-lab-close", daemon=True).start()  # waits for its last rows
        log.info("session %s (%s) ended: %s", sid[:6], s.name or "unnamed", why)
        return True

    def _let_go(self, view: View) -> None:
        """A view no page shows any more: its panel's threads end (its widgets went with its page)."""
        view.ui.close()
        view.ui.analysis.close()

    # --- the publisher (the main thread) -------------------------------------------------------------------

    def publish(self, until: Callable[[], bool]) -> None:
        """Frames at FRAME_HZ until ``until()``: the housekeeping, then the pages in turn within ``DRAW_SHARE`` of a
        frame's time (``paced``, ``guarded``, as the shared demo's)."""
        budget = DRAW_SHARE / FRAME_HZ

        def step() -> bool:
            if self.sim.died is not None:
                self.recover()
            if until():
                return False
            start = time.perf_counter()
            self._guarded(self._housekeeping)
            views = self._views()
            n, drawn = len(views), 0
            while drawn < n and time.perf_counter() - start < budget:
                self._guarded(views[(self._turn + drawn) % n].frame)
                drawn += 1
            self._turn = (self._turn + drawn) % max(n, 1)
            return True

        paced(FRAME_HZ, step)

    def _guarded(self, fn: Callable[[], object]) -> None:
        guarded(fn, self.errors, "lab publisher step failed (the lab keeps serving)")

    def _views(self) -> list[View]:
        with self._lock:
            out = []
            for s in self.sessions.values():
                if s.view is not None and s.client_id is not None:
                    out.append(s.view)
                out.extend(s.watchers.values())
            return out

    def _housekeeping(self) -> None:
        """Free the sessions whose page left ``grace_s`` ago; end those the sim ended; refresh the Class tabs."""
        now = time.monotonic()
        with self._lock:
            gone = [s.sid for s in self.sessions.values() if s.left_at is not None and now - s.left_at > self.grace_s]
        for sid in gone:
            self.stop_session(sid, f"its page closed more than {self.grace_s:g} s ago")
        while self.sim.ended:
            r = self.sim.ended.popleft()
            if r.sid in self.sessions:
                self.stop_session(r.sid, f"its simulation stopped ({r.error or 'ended'})")
        if self.stats_path is not None and now - self._stats_at >= STATS_EVERY_S:
            self._stats_at = now
            self.write_stats(self.stats_path)
        if now - self._class_at >= CLASS_EVERY_S:
            self._class_at = now
            for tab in list(self.classes.values()):
                tab.refresh()

    def recover(self) -> None:
        """The sim process died: every page told, recordings closed, a new process with every session from its last
        good parameters (``LabProcess.restart``)."""
        why = self.sim.died
        self.restarts += 1
        with self._lock:
            sessions = list(self.sessions.values())
        for s in sessions:
            if s.view is not None:
                s.view.ui.record.stop()
        body = f"The lab's 1 kHz simulation process {why}: restarting every session from its last parameters."
        log.error(body)
        for c in self.server.get_clients().values():
            c.add_notification("Simulation process died", body, color="red", with_close_button=True)
        self.sim.restart()
        for s in sessions:
            for view in [*s.watchers.values(), *([s.view] if s.view is not None else [])]:
                view.restarted()

    # --- lifetime ----------------------------------------------------------------------------------------------

    def start(self) -> None:
        self.sim.start()

    def stats(self) -> dict[str, float | int]:
        return {**self.sim.stats(), "pages": len(self.pages), "refused": len(self.refused)}

    def write_stats(self, path: str) -> None:
        """``stats()`` as JSON at ``path``, replaced whole (a reader never sees half a file)."""
        tmp = f"{path}.tmp"
        with open(tmp, "w") as fh:
            json.dump(self.stats(), fh, indent=2)
        os.replace(tmp, path)

    def close(self) -> None:
        """The sim first (every session's last rows), then recordings, the views' threads, the server."""
        with self._lock:
            sessions = list(self.sessions.values())
        self.sim.stop()
        for s in sessions:
            if s.view is not None:
                self._guarded(s.view.ui.record.stop)
            for view in [*s.watchers.values(), *([s.view] if s.view is not None else [])]:
                self._let_go(view)
        self.worker.close()
        self.server.stop()
        self.sim.close()


class ClassTab:
    """The teacher's tab: every session live, and what the teacher may do to them (see the module docstring)."""

    def __init__(self, lab: Lab, view: View, client: viser.ClientHandle):
        self.lab, self.client = lab, client
        gui = client.gui
        self._labels: dict[str, str] = {}  # dropdown label -> session id
        with view.ui.tabs.add_tab("Class", viser.Icon.USERS):
            self.table = gui.add_markdown("")
            self.pick = gui.add_dropdown("Session", ("(none)",))
            self.link = gui.add_markdown("")
            self.stop = gui.add_button("Stop this session", color="red", icon=viser.Icon.PLAYER_STOP)
            gui.add_markdown("**To every session** (a preset or a lesson step resets each, from t = 0)")
            presets, lessons = preset_names(), lesson_names()
            self.preset = gui.add_dropdown("Preset to push", presets or ("(none)",), disabled=not presets)
            self.push_preset = gui.add_button("Push preset to all", disabled=not presets)
            self.lesson = gui.add_dropdown("Lesson to push", lessons or ("(none)",), disabled=not lessons)
            self.step = gui.add_number("step", 1, min=1, max=99, step=1)
            self.push_step = gui.add_button("Push lesson step to all", disabled=not lessons)
        self.pick.on_update(lambda e: self._show_link())
        self.stop.on_click(self._on_stop)
        self.push_preset.on_click(lambda e: self._act(e, "preset", lambda: lab.push_preset(self.preset.value)))
        self.push_step.on_click(
            lambda e: self._act(e, "lesson step", lambda: lab.push_step(self.lesson.value, int(self.step.value) - 1))
        )
        self.refresh()

    def _act(self, event, what: str, action: Callable[[], int]) -> None:
        try:
            n = action()
        except ParamError as e:
            event.client.add_notification(f"Push refused: {what}", str(e), color="red", auto_close_seconds=8.0)
            return
        event.client.add_notification(f"Pushed: {what}", f"to {n} sessions", color="green", auto_close_seconds=4.0)

    def _on_stop(self, event) -> None:
        sid = self._labels.get(self.pick.value)
        if sid is None or not self.lab.stop_session(sid):
            event.client.add_notification("Nothing stopped", "pick a session first", auto_close_seconds=4.0)
            return
        event.client.add_notification("Session stopped", self.pick.value, color="green", auto_close_seconds=4.0)
        self.refresh()

    def _show_link(self) -> None:
        sid = self._labels.get(self.pick.value)
        own = self.lab.pages.get(self.client.client_id, ("", ""))[1]
        self.link.content = (
            f"[**Watch {self.pick.value}** (read only)](../../watch/{sid}/)" if sid and sid != own else ""
        )

    def refresh(self) -> None:
        """The list (publisher thread, every ``CLASS_EVERY_S``)."""
        lab = self.lab
        with lab._lock:
            sessions = sorted(lab.sessions.values(), key=lambda s: s.joined_at)
        own = lab.pages.get(self.client.client_id, ("", ""))[1]
        rows = []
        for s in sessions:
            snap = s.runner.snapshot
            p, row = snap.params, snap.row
            E_m, E_s = (f"{row[INDEX[k]]:.2f}" if row is not None else "–" for k in ("E_m", "E_s"))
            state = "⛔ diverged" if snap.diverged else "paused" if snap.paused else "running"
            if s.client_id is None:
                state += ", page closed"
            rec = s.view is not None and s.view.ui.record.recorder is not None and s.view.ui.record.recorder.recording
            name = (s.name or "(joining)") + (" (you)" if s.sid == own else "")
            rows.append(
                f"| {name} | {SHORT[p.structure]} | {p.k_p:g} | {p.k_f:g} | {E_m} | {E_s} | {state} | "
                f"{'●' if rec else '–'} |"
            )
        head = (
            f"**{len(sessions)} / {lab.max_sessions} sessions**\n\n"
            "| name | structure | k_p | k_f | E'_m [J] | E'_s [J] | state | rec |\n|---|---|---|---|---|---|---|---|\n"
        )
        text = head + "\n".join(rows)
        if self.table.content != text:
            self.table.content = text
        labels = {s.label: s.sid for s in sessions}
        if labels != self._labels:
            self._labels = labels
            options = tuple(labels) or ("(none)",)
            keep = self.pick.value if self.pick.value in options else options[0]
            self.pick.options = options
            self.pick.value = keep
            self._show_link()
