"""One session shown on its pages: the scene, the panel and the plots of one runner, and the frame that draws them.

The shared demo (``main.Demo``) is one ``View`` on the server's own scene and panel, which every page sees. A lab
(``lab.Lab``) has a ``View`` per page, on that client's own scene and panel (viser's ``client.scene``,
``client.gui``): a student's page shows their session; a teacher watching one gets a read-only ``View`` of it.
``frame`` is called by the publisher (never the sim): it reads the runner's snapshot and rings and pushes one
atomic batch of messages (what a frame sends: ``docs/live-page.md``).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable

import numpy as np
import viser

from wvc_sim.explain import explain
from wvc_sim.params import STRUCTURES
from wvc_sim.realtime import GHOST_INDEX, GHOST_SLOT, read_with_ghosts
from wvc_sim.signals import INDEX

from .compare import COLORS, SHORT, Scores
from .guard import Guard
from .notices import Notices
from .plots import BUCKETS, GHOST_COLS, MAIN_COLS, PlotWindow
from .scene import Scene
from .stream import Stream
from .ui import Ui

log = logging.getLogger("wvc_demo")

FRAME_HZ = 30.0
"""The publisher's frames a second (each page's, in a lab, as its share of the frame's time allows)."""
PLOT_GROUPS = (("energy", "position"), ("velocity", "gains"), ("force",))
"""The plots each frame refreshes, in turn: every plot at a third of the frame rate, the bytes spread over frames."""
TEXT_EVERY = 6  # frames
WINDOW_S = 10.0


def finite_rows(rows: np.ndarray) -> np.ndarray:
    """Drop rows holding a non-finite value (a diverging step), so no NaN or inf reaches a browser."""
    return rows[np.isfinite(rows).all(axis=1)]


def divergence_message(snap, row) -> str:
    """Why the run stopped (``explain.explain``: the words come from the library) and what to do."""
    e_ch = row[INDEX["E_ch"]] if row is not None else 0.0
    why = explain(snap.params, snap.diverged, e_ch, snap.energy)
    return f"{why} The simulation paused itself; press Reset to recover."


def paced(hz: float, step: Callable[[], bool]) -> None:
    """``step()`` at ``hz`` on absolute deadlines (one that ran late re-anchors the next) until it returns False."""
    period = 1.0 / hz
    t0, k = time.perf_counter(), 0
    while step():
        k += 1
        wait = t0 + k * period - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        else:
            t0, k = time.perf_counter(), 0


def guarded(fn: Callable[[], object], errors: dict[str, int], what: str) -> None:
    """``fn()``; an exception is logged once per message (as ``what``) and counted in ``errors``: the publisher never
    takes the server down."""
    try:
        fn()
    except Exception as e:
        key = f"{type(e).__name__}: {e}"
        if key not in errors:
            log.exception(what)
        errors[key] = errors.get(key, 0) + 1


class View:
    """A runner's scene, panel, plots and notices on ``api`` (the server: every page; or one client), and its frame.

    ``clients()`` are the pages that see it (their notifications); ``worker``: the analysis worker shared by the
    views of a lab (None: the view's own)."""

    def __init__(
        self,
        server: viser.ViserServer,
        api,
        runner,
        stream: Stream,
        clients: Callable[[], dict[int, viser.ClientHandle]],
        recordings_dir: str = "recordings",
        guard: Guard | None = None,
        layout: str = "default",
        worker=None,
    ):
        self.server, self.api, self.runner, self.stream, self.clients = server, api, runner, stream, clients
        self.scene = Scene(server, api)
        self.ui = Ui(server, runner, self.scene, recordings_dir, guard, layout, api=api, worker=worker)
        self.notices = Notices()  # the lasting ones, taken down at each lesson step and once a run is reset
        self.ui.lesson.on_step = self.notices.clear
        self.scores = Scores()
        self.window = PlotWindow(MAIN_COLS, GHOST_COLS)
        self.scene.add_ghosts(STRUCTURES, COLORS, SHORT)
        self._ghost_xs: dict[str, float] = {}
        self._ghosts_seen: tuple[str, ...] = ()
        self._score_pos = 0
        self._epoch = 0
        self._frame = 0
        self._notified: str | None = None
        self._device_fault: str | None = None
        self.last_frame_wall = 0.0

    def greet(self, client: viser.ClientHandle) -> None:
        """A page that connects is told at once if the run it joins has diverged."""
        snap = self.runner.snapshot
        if snap.diverged:
            self.notices.show(
                client,
                "Unstable: the simulation paused itself",
                divergence_message(snap, snap.row),
                color="red",
                with_close_button=True,
            )

    def frame(self) -> None:
        snap = self.runner.snapshot
        self.ui.lesson.tick(snap)
        active = tuple(s for s, _ in snap.ghosts)
        clients = self.clients()  # drawn for the pages that see it: with none, the bookkeeping alone
        text_due = self._frame % TEXT_EVERY == 0 or (bool(clients) and snap.params is not self.ui.shown)
        if text_due:  # the indicators follow a change at once
            self._score(snap, active)
        row = self._draw(snap, active, text_due) if clients else None
        if snap.diverged and self._notified != snap.diverged and clients:
            body = divergence_message(snap, row)
            for client in clients.values():
                self.notices.show(client, "Unstable: the simulation paused itself", body, color="red")
        elif self._notified and not snap.diverged:  # reset: its "press Reset" is done with
            self.notices.clear()
        self._notified = snap.diverged
        fault = snap.device.fault if snap.device is not None else None
        if fault and fault != self._device_fault:
            for client in clients.values():
                self.notices.show(
                    client,
                    "Master device lost: the session paused",
                    f"{fault[:1].upper()}{fault[1:]}. Its force was ramped to 0; the model operator drives the master "
                    "until a device sends again. Press Resume to go on.",
                    color="yellow",
                    with_close_button=True,
                )
        self._device_fault = fault
        self._frame += 1
        self.last_frame_wall = time.perf_counter()

    def _draw(self, snap, active: tuple[str, ...], text_due: bool) -> np.ndarray | None:
        """One frame of the scene, the plots, the widgets and the texts, in one message batch (``Stream.frame``).
        Returns the newest finite signal row (None before the first)."""
        p = snap.params
        ring, gring = self.runner.ring, self.runner.ghost_ring
        recent, _ = ring.read(max(snap.epoch_start, snap.ring_count - max(p.n_fwd, p.n_back) - 1), snap.ring_count)
        recent = finite_rows(recent)
        row = recent[-1] if recent.shape[0] else None
        self._ghost_xs = {s: x for s, x in self._ghost_xs.items() if s in active}
        if active and snap.ring_count > snap.epoch_start:  # the ghost tools: their newest finite position
            last = gring.read(snap.ring_count - 1, snap.ring_count)[0]
            values = last[-1].tolist() if last.shape[0] else []
            for s in active:
                x = values[GHOST_SLOT[s] + GHOST_INDEX["x_s"]] if values else math.nan
                if math.isfinite(x):
                    self._ghost_xs[s] = x
        dragging = time.monotonic() - self.ui.drag_time < 0.5
        with self.stream.frame(self.api):
            self.ui.sync(p)
            self.ui.compare.sync(snap)
            if row is not None:
                self.scene.update(snap, recent, None if dragging else p.hand_x)
            self.scene.update_ghosts(self._ghost_xs)
            n = round(WINDOW_S / p.dt)
            a, b = max(snap.epoch_start, snap.ring_count - n), snap.ring_count
            t, main, ghost = self.window.update(ring, gring, a, b, -(-n // BUCKETS))
            which = PLOT_GROUPS[self._frame % len(PLOT_GROUPS)]
            self.ui.plots.update(t, main, ghost, p, active, COLORS, SHORT, which)
            if text_due:
                self.ui.compare.refresh(self.scores, snap)
                self.ui.refresh(snap, row, self.scores.main.scaling_energy)
                self.ui.plots.set_readout(self.scores.main, self.runner.stats())
                self.ui.record.refresh(self.clients().values())
        return row

    def _score(self, snap, active: tuple[str, ...]) -> None:
        """Feed the scores every ring row since the last call (at the text rate: a call's cost is mostly per call,
        not per row, so fewer calls with more rows each cost less)."""
        if snap.epoch_start != self._epoch:
            self._epoch, self._score_pos = snap.epoch_start, snap.epoch_start
            self.scores.reset()
        r = self.runner
        new, gnew, start = read_with_ghosts(
            r.ring, r.ghost_ring, max(self._score_pos, snap.epoch_start), snap.ring_count
        )
        self._score_pos = start + new.shape[0]
        for s in set(active) - set(self._ghosts_seen):  # (re-)added: scored from now on
            self.scores.ghosts[s].reset()
        self._ghosts_seen = active
        self.scores.update(new, gnew, snap.params, active)

    def restarted(self) -> None:
        """The runner started again from zero (a new sim process): scores, plot window and notices from scratch."""
        self._score_pos = self._epoch = 0
        self.scores.reset()
        self.window = PlotWindow(MAIN_COLS, GHOST_COLS)
        self._notified = None
