"""Side by side, live: the ghost checkboxes (one per structure) and the live comparison table.

A ticked box sends one ``SetGhosts`` command with every ticked structure (``wvc_sim.realtime.ghosts``: ghost lanes run
in the sim process in lockstep with the main lane, on the same parameters and commands); the publisher writes
the applied set back into the boxes, so tabs stay in step. The table scores the main lane and each ghost since
the last reset (or since the ghost was added) from the rings with ``wvc_sim.metrics.Stream``: shifted RMSE of
velocity and force, peak contact force and the energy the channel generated, max(0, -min E_ch).
"""

from __future__ import annotations

import threading
import time

import numpy as np
import viser

from wvc_sim import metrics
from wvc_sim.catalog import CATALOG, LABELS
from wvc_sim.params import STRUCTURES, ParamError
from wvc_sim.realtime import GHOST_K, GHOST_SIGNALS, GHOST_SLOT, PAPER_B
from wvc_sim.signals import INDEX, NAMES

SHORT = {name: s.short for name, s in CATALOG.items()}
COLORS = {name: s.color for name, s in CATALOG.items()}
_MAIN_COLS = np.array([INDEX[n] for n in GHOST_SIGNALS])  # where GHOST_SIGNALS sit in a full signal row


class LaneScore:
    """One lane's scores since its reset, by ``wvc_sim.metrics.Stream`` (the library's definitions: shifted RMSE of
    velocity and force, peak |f_s|, the channel's min E_ch, the scaling block's energy of Eq. 30), fed chunk by
    chunk with rows (n, GHOST_K) of GHOST_SIGNALS and the parameters in force (a live change retunes the stream).

    A lane's run is its finite rows since the reset: leading NaN rows (no ghost there yet) are skipped, and a NaN
    row after them (a frozen ghost, a gone one) ends the run until the next reset."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next finite row starts a new run."""
        self._stream: metrics.Stream | None = None
        self._ended = False
        self._figures: dict | None = None

    def update(self, rows: np.ndarray, p) -> None:
        if self._ended or rows.shape[0] == 0:
            return
        ok = np.isfinite(rows).all(axis=1)
        start = 0
        if self._stream is None:
            if not ok.any():
                return
            start = int(np.argmax(ok))
            self._stream = metrics.Stream(p)
        else:
            self._stream.retune(p)
        bad = np.nonzero(~ok[start:])[0]
        stop = start + int(bad[0]) if bad.size else rows.shape[0]
        self._ended = bool(bad.size)
        if stop > start:
            wide = np.full((stop - start, len(NAMES)), np.nan)
            wide[:, _MAIN_COLS] = rows[start:stop]
            self._stream.update(wide)
            self._figures = None

    def _get(self, key: str):
        """One figure of ``metrics.finish`` over the run (None before its first row)."""
        if self._stream is None or self._stream.k == 0:
            return None
        if self._figures is None:
            self._figures = self._stream.finish(None)
        return self._figures[key]

    @property
    def rows(self) -> int:
        return 0 if self._stream is None else self._stream.k

    peak = property(lambda self: self._get("peak_contact_force") or 0.0)
    velocity = property(lambda self: self._get("rmse_velocity"))
    force = property(lambda self: self._get("rmse_force"))
    scaling_energy = property(lambda self: self._get("scaling_energy_final") or 0.0)
    """E_sc = int (xdot_m f'_md - x'_m_dot f_md) dt since the reset (Eq. 30)."""
    generated = property(lambda self: self._get("energy_generated"))
    """The energy the channel generated, max(0, -min E_ch)."""


class Scores:
    """The main lane and every structure's ghost slot, fed from the rings by the publisher."""

    def __init__(self) -> None:
        self.main = LaneScore()
        self.ghosts = {s: LaneScore() for s in STRUCTURES}

    def reset(self) -> None:
        self.main.reset()
        for g in self.ghosts.values():
            g.reset()

    def update(self, rows: np.ndarray, ghost_rows: np.ndarray | None, p, active) -> None:
        self.main.update(rows[:, _MAIN_COLS], p)
        if ghost_rows is not None:
            for s in active:
                self.ghosts[s].update(ghost_rows[:, GHOST_SLOT[s] : GHOST_SLOT[s] + GHOST_K], p)


def _f(v: float | None, fmt: str = ".3g") -> str:
    return "–" if v is None else format(v, fmt)


def table(scores: Scores, snap) -> str:
    """Markdown: one row for the main lane, one per ghost."""
    p = snap.params
    lines = [
        "| lane | b | RMSE v [m/s] | RMSE f [N] | peak f_s [N] | generated [J] | state |",
        "|---|---|---|---|---|---|---|",
    ]

    def row(name: str, b: float, sc: LaneScore, state: str, diverged: bool) -> None:
        """A diverged lane's tracking errors are "—", as in ``wvc-sim compare`` (``stability``): an RMSE up to the
        divergence would rank it; its peak force and the energy it generated say how it failed."""
        v, f = ("—", "—") if diverged else (_f(sc.velocity), _f(sc.force))
        lines.append(f"| {name} | {b:g} | {v} | {f} | {_f(sc.peak)} | {_f(sc.generated)} | {state} |")

    main_state = "⛔ diverged" if snap.diverged else ("paused" if snap.paused else "running")
    row(f"**main: {SHORT[p.structure]}**", p.b, scores.main, main_state, bool(snap.diverged))
    for s, why in snap.ghosts:
        b = PAPER_B.get(s, p.b)
        state = "⛔ **diverged** (frozen)" if why else main_state
        row(f"{SHORT[s]} (ghost)", b, scores.ghosts[s], state, bool(why))
    if not snap.ghosts:
        lines.append("| *no ghosts: tick structures above* | | | | | | |")
    return "\n".join(lines)


class ComparePanel:
    """Checkboxes (one per structure) and the table; ``sync`` and ``refresh`` run in the publisher thread."""

    def __init__(self, gui: viser.GuiApi, runner):
        self.runner = runner
        self._lock = threading.Lock()
        gui.add_markdown(
            "**Side by side.** Each ticked structure runs as a *ghost* lane in lockstep with the main one: the "
            "same parameters and operator input, its own structure (bate2011 at the paper's b = 600). Ghosts are "
            "the translucent tools over the tissue and the dashed curves in the tracking plots. A ghost that "
            "diverges freezes; the main session goes on. Scores since the last reset (or since added)."
        )
        self.boxes: dict[str, viser.GuiCheckboxHandle] = {}
        for s in STRUCTURES:
            label = LABELS[s] + (f" (b = {PAPER_B[s]:g})" if s in PAPER_B else "")
            box = gui.add_checkbox(label, False)
            box.on_update(self._on_toggle)
            self.boxes[s] = box
        self.table = gui.add_markdown("")
        self._shown: tuple[str, ...] = ()
        self._touched = 0.0

    def _on_toggle(self, event) -> None:
        if event.client is None:  # our own write-back
            return
        self._touched = time.monotonic()
        with self._lock:  # the last callback to run reads every box: the final set is the latest one
            chosen = [s for s, b in self.boxes.items() if b.value]
            try:
                self.runner.set_ghosts(chosen)
            except ParamError as e:  # pragma: no cover - names come from STRUCTURES
                event.client.add_notification("Refused", str(e), color="red", auto_close_seconds=5.0)

    def sync(self, snap) -> None:
        active = tuple(s for s, _ in snap.ghosts)
        if active == self._shown or time.monotonic() - self._touched < 0.5:  # let a click in flight land first
            return
        for s, box in self.boxes.items():
            want = s in active
            if box.value != want:
                box.value = want
        self._shown = active

    def refresh(self, scores: Scores, snap) -> None:
        text = table(scores, snap)
        if self.table.content != text:
            self.table.content = text
