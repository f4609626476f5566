"""Side by side, live: the ghost checkboxes (one per structure) and the live comparison table.

A ticked box sends one ``SetGhosts`` command with every ticked structure (``wvc_sim.realtime``: ghost lanes run
in the sim process in lockstep with the main lane, on the same parameters and commands); the publisher writes
the applied set back into the boxes, so tabs stay in step. The table scores the main lane and each ghost since
the last reset (or since the ghost was added) from the rings: shifted RMSE of velocity and force, peak contact
force and the energy the channel generated, max(0, -min E_ch).
"""

from __future__ import annotations

import threading
import time

import numpy as np
import viser

from wvc_sim.metrics import shift_steps
from wvc_sim.params import STRUCTURES, ParamError
from wvc_sim.realtime import GHOST_INDEX, GHOST_K, GHOST_SIGNALS, GHOST_SLOT, PAPER_B
from wvc_sim.signals import INDEX
from wvc_sim.structures import LABELS

SHORT = {
    "direct": "direct",
    "wvt": "WVT",
    "wvc": "WVC",
    "bate2011": "Bate'11",
    "ye2009_force": "Ye'09 f",
    "ye2010_trajectory": "Ye'10 x",
    "tdpa": "TDPA",
}
COLORS = {
    "direct": "#8c564b",
    "wvt": "#9467bd",
    "wvc": "#17becf",
    "bate2011": "#bcbd22",
    "ye2009_force": "#e377c2",
    "ye2010_trajectory": "#ff7f0e",
    "tdpa": "#2ca02c",
}
_MAIN_COLS = np.array([INDEX[n] for n in GHOST_SIGNALS])
_XMD, _XSD, _FS, _FMD, _FPMD, _ECH = (GHOST_INDEX[n] for n in ("xm_dot", "xsd_dot", "f_s", "f_md", "fp_md", "E_ch"))


class LaneScores:
    """Shifted RMSE (the definitions of ``wvc_sim.metrics``: RMSE_v = rms(xsd_dot(i) - k_p xm_dot(i-N)),
    RMSE_f = rms(f_md(i) - f_s(i-N))), peak |f_s| and min E_ch of L lanes at once, over rows (n, L, GHOST_K) of
    GHOST_SIGNALS, chunk by chunk (one set of numpy operations for every lane).

    Rows holding NaN (no ghost there, or a frozen one) break a lane's run: a shifted pair counts only if both
    rows are finite and no NaN lies between them."""

    def __init__(self, lanes: int) -> None:
        self.lanes = lanes
        self._tail = np.zeros((0, lanes, GHOST_K))
        self.reset()

    def reset(self, lane: int | None = None) -> None:
        """Forget everything, or one lane's history."""
        if lane is None:
            L = self.lanes
            self._tail = np.zeros((0, L, GHOST_K))
            self.sv, self.sf, self.peak = np.zeros(L), np.zeros(L), np.zeros(L)
            self.nv, self.nf, self.rows = (np.zeros(L, dtype=np.int64) for _ in range(3))
            self.e_min = np.full(L, np.inf)
            self.e_sc = np.zeros(L)  # the scaling block's energy, Eq. 30 (wvc_sim.metrics)
            return
        self._tail[:, lane] = np.nan
        self.sv[lane] = self.sf[lane] = self.peak[lane] = 0.0
        self.nv[lane] = self.nf[lane] = self.rows[lane] = 0
        self.e_min[lane] = np.inf
        self.e_sc[lane] = 0.0

    def update(self, rows: np.ndarray, p) -> None:
        new = rows.shape[0]
        if new == 0:
            return
        nf, nb = shift_steps(p)
        hist = np.concatenate([self._tail, rows])
        m = hist.shape[0]
        ok = np.isfinite(hist).all(axis=2)
        run = np.cumsum(~ok, axis=0)  # equal run ids: no NaN row between
        with np.errstate(invalid="ignore"):
            for n, col_now, col_back, gain, is_v in ((nf, _XSD, _XMD, p.k_p, True), (nb, _FMD, _FS, 1.0, False)):
                first = max(m - new, n)
                if first >= m:
                    continue
                a, b = slice(first, m), slice(first - n, m - n)
                pair = ok[a] & ok[b] & (run[a] == run[b])
                e = np.where(pair, hist[a, :, col_now] - gain * hist[b, :, col_back], 0.0)
                if is_v:
                    self.sv += (e * e).sum(axis=0)
                    self.nv += pair.sum(axis=0)
                else:
                    self.sf += (e * e).sum(axis=0)
                    self.nf += pair.sum(axis=0)
            good = ok[m - new :]
            self.peak = np.maximum(self.peak, np.where(good, np.abs(rows[:, :, _FS]), 0.0).max(axis=0))
            self.e_min = np.minimum(self.e_min, np.where(good, rows[:, :, _ECH], np.inf).min(axis=0))
            p_sc = rows[:, :, _XMD] * (rows[:, :, _FPMD] - p.k_p * rows[:, :, _FMD])
            self.e_sc += p.dt * np.where(good, p_sc, 0.0).sum(axis=0)
        self.rows += good.sum(axis=0)
        self._tail = hist[-max(nf, nb, 1) :]


class LaneScore:
    """One lane of a ``LaneScores``: its shifted RMSE of velocity and force, peak force, energy generated."""

    def __init__(self, scores: LaneScores, lane: int) -> None:
        self._s, self._i = scores, lane

    def reset(self) -> None:
        self._s.reset(self._i)

    @property
    def rows(self) -> int:
        return int(self._s.rows[self._i])

    @property
    def peak(self) -> float:
        return float(self._s.peak[self._i])

    @property
    def velocity(self) -> float | None:
        s, i = self._s, self._i
        return float(s.sv[i] / s.nv[i]) ** 0.5 if s.nv[i] else None

    @property
    def force(self) -> float | None:
        s, i = self._s, self._i
        return float(s.sf[i] / s.nf[i]) ** 0.5 if s.nf[i] else None

    @property
    def scaling_energy(self) -> float:
        """E_sc = int (xdot_m f'_md - x'_m_dot f_md) dt since the reset (Eq. 30), k_p as now."""
        return float(self._s.e_sc[self._i])

    @property
    def generated(self) -> float | None:
        e = self._s.e_min[self._i]
        return None if not np.isfinite(e) else max(0.0, -float(e))


class Scores:
    """The main lane and every structure's ghost slot, fed from the rings by the publisher."""

    def __init__(self) -> None:
        self._main, self._ghosts = LaneScores(1), LaneScores(len(STRUCTURES))
        self.main = LaneScore(self._main, 0)
        self.ghosts = {s: LaneScore(self._ghosts, GHOST_SLOT[s] // GHOST_K) for s in STRUCTURES}

    def reset(self) -> None:
        self._main.reset()
        self._ghosts.reset()

    def update(self, rows: np.ndarray, ghost_rows: np.ndarray | None, p, active) -> None:
        self._main.update(rows[:, None, _MAIN_COLS], p)
        if ghost_rows is not None and active:
            self._ghosts.update(ghost_rows.reshape(ghost_rows.shape[0], len(STRUCTURES), GHOST_K), p)


def _f(v: float | None, fmt: str = ".3g") -> str:
    return "–" if v is None else format(v, fmt)


def table(scores: Scores, snap) -> str:
    """Markdown: one row for the main lane, one per ghost."""
    p = snap.params
    lines = [
        "| lane | b | RMSE v [m/s] | RMSE f [N] | peak f_s [N] | generated [J] | state |",
        "|---|---|---|---|---|---|---|",
    ]

    def row(name: str, b: float, sc: LaneScore, state: str) -> None:
        lines.append(
            f"| {name} | {b:g} | {_f(sc.velocity)} | {_f(sc.force)} | {_f(sc.peak)} | {_f(sc.generated)} | {state} |"
        )

    main_state = "⛔ diverged" if snap.diverged else ("paused" if snap.paused else "running")
    row(f"**main: {SHORT[p.structure]}**", p.b, scores.main, main_state)
    for s, why in snap.ghosts:
        b = PAPER_B.get(s, p.b)
        row(f"{SHORT[s]} (ghost)", b, scores.ghosts[s], "⛔ **diverged** (frozen)" if why else main_state)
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
