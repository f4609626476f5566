"""Live plots (viser uPlot) over a rolling window, and the readouts: shifted RMSE so far, pacing figures.

A plot shows its 10 s window as ``BUCKETS`` min/max buckets (about two of its 292 drawn pixels each in the
default panel): two points per bucket and series, float32 on the wire (``docs/live-page.md``). The publisher
refreshes each plot at 10 Hz, the five plots spread over three frames.
Ghost lanes (``app.compare``) add one dashed series each to the velocity (ẋsd/k_p) and force (f_s) plots.
The plots follow the structure (``Plots.set_structure``): the reservoirs E'_m, E'_s and the regulator gains are
WVC's (TDPA's observed energies take the reservoirs' place), so for the others the energy plot shows E_ch alone
and the gains plot is hidden.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import viser
import viser.uplot as uplot

from wvc_sim.catalog import RESERVOIRS
from wvc_sim.realtime import GHOST_INDEX, GHOST_SLOT, read_with_ghosts
from wvc_sim.signals import INDEX
from wvc_sim.structures import STRUCTURES

from .stream import set_plot_data

BUCKETS = 150
"""Buckets per plot window (min and max of each): the plot draws 292 px wide in the default panel."""
MAIN = ("E_m", "E_s", "E_ch", "x_m", "x_s", "xm_dot", "xsd_dot", "f_s", "fp_md", "k_m", "k_s")
MAIN_COLS = tuple(INDEX[k] for k in MAIN)
_BLUE, _RED, _GREY, _GREEN = "#1f77b4", "#d62728", "#7f7f7f", "#2ca02c"


def _series(label: str, stroke: str, dash: tuple[float, ...] | None = None) -> uplot.Series:
    if dash is None:
        return uplot.Series(label=label, stroke=stroke, width=1.5)
    return uplot.Series(label=label, stroke=stroke, width=1.5, dash=dash)


class Plot(NamedTuple):
    """One plot of the Plots tab: its title, its series and the y arrays from (main signals by name, params)."""

    title: str
    series: tuple[uplot.Series, ...]
    ys: Callable


PLOTS = {
    "energy": Plot(
        "Energy: reservoirs E'_m, E'_s and channel E_ch [J]",
        (_series("E'_m", _BLUE), _series("E'_s", _RED), _series("E_ch", _GREY, (5.0, 3.0))),
        lambda c, p: (c["E_m"], c["E_s"], c["E_ch"]),
    ),
    "position": Plot(
        "Scaled position tracking [mm]",
        (_series("k_p·x_m", _BLUE), _series("x_s", _RED)),
        lambda c, p: (1e3 * p.k_p * c["x_m"], 1e3 * c["x_s"]),
    ),
    "velocity": Plot(
        "Scaled velocity tracking [m/s]",
        (_series("ẋm", _BLUE), _series("ẋsd / k_p", _RED)),
        lambda c, p: (c["xm_dot"], c["xsd_dot"] / p.k_p),
    ),
    "force": Plot(
        "Scaled force tracking [N]",
        (_series("f_s", _RED), _series("f'_md / k_f", _BLUE)),
        lambda c, p: (c["f_s"], c["fp_md"] / p.k_f),
    ),
    "gains": Plot(
        "Regulator gains k_m, k_s (0 = compensation off)",
        (_series("k_m", _BLUE), _series("k_s", _GREEN)),
        lambda c, p: (c["k_m"], c["k_s"]),
    ),
}
"""The Plots tab, top to bottom, by name."""
TDPA_ENERGY = Plot(
    "Energy: TDPA's observed W_M, W_S and channel E_ch [J]",
    (_series("W_M", _BLUE), _series("W_S", _RED), _series("E_ch", _GREY, (5.0, 3.0))),
    PLOTS["energy"].ys,
)
CHANNEL_ENERGY = Plot(
    "Energy: channel E_ch [J] (no energy reservoirs in this structure)",
    (_series("E_ch", _GREY, (5.0, 3.0)),),
    lambda c, p: (c["E_ch"],),
)


def layout(name: str, structure: str) -> Plot | None:
    """Plot ``name`` under ``structure`` (the energy and gains plots follow it), or None where it is hidden."""
    if name == "energy" and structure not in RESERVOIRS:
        return TDPA_ENERGY if structure == "tdpa" else CHANNEL_ENERGY
    if name == "gains" and structure not in RESERVOIRS:
        return None
    return PLOTS[name]


GHOST_SERIES = {"velocity": ("xsd_dot", "ẋsd/k_p"), "force": ("f_s", "f_s")}
"""Plot -> (ghost signal, label): one extra series per ghost lane (the velocity plot divides by k_p)."""
GHOST_PLOTTED = tuple(sig for sig, _ in GHOST_SERIES.values())
GHOST_COLS = tuple(GHOST_SLOT[g] + GHOST_INDEX[sig] for g in STRUCTURES for sig in GHOST_PLOTTED)
"""Ghost ring columns the plots can show: every structure's GHOST_PLOTTED signals, in that order."""


def _filled(y: np.ndarray) -> np.ndarray:
    """NaN (no ghost yet, or a frozen one) replaced by the nearest earlier finite value (else later, else 0):
    uPlot's auto range breaks on NaN."""
    ok = np.isfinite(y)
    if ok.all():
        return y
    if not ok.any():
        return np.zeros_like(y)
    idx = np.where(ok, np.arange(y.size), 0)
    np.maximum.accumulate(idx, out=idx)
    out = y[idx]
    first = int(np.argmax(ok))
    out[:first] = y[first]
    return out


def minmax_buckets(idx: np.ndarray, t: np.ndarray, values: np.ndarray, width: int):
    """Rows grouped by bucket ``idx // width`` (idx ascending): per bucket two points, at its first and last
    sample time, each column's minimum and maximum in the order they occur, so the line drawn through them
    passes through every bucket's extremes. Non-finite values are ignored (a bucket without any: NaN).
    Returns (each bucket's first sample index (m,), t (2m,), values (2m, C))."""
    ids = idx // width
    ids_u, start = np.unique(ids, return_index=True)
    m, c = ids_u.size, values.shape[1]
    if m == 0:
        return idx[:0], np.zeros(0), np.zeros((0, c))
    grid = np.full((m, width, c), np.nan)  # (bucket, place in it, column); unfilled places NaN
    grid[np.searchsorted(ids_u, ids), idx - ids * width] = np.where(np.isfinite(values), values, np.nan)
    lo, hi = np.where(np.isnan(grid), np.inf, grid), np.where(np.isnan(grid), -np.inf, grid)
    i_lo, i_hi = lo.argmin(axis=1), hi.argmax(axis=1)
    v_lo, v_hi = np.take_along_axis(lo, i_lo[:, None], 1)[:, 0], np.take_along_axis(hi, i_hi[:, None], 1)[:, 0]
    empty = np.isinf(v_lo)
    v_lo[empty] = v_hi[empty] = np.nan
    first_lo = i_lo <= i_hi
    out = np.empty((m, 2, c))
    out[:, 0] = np.where(first_lo, v_lo, v_hi)
    out[:, 1] = np.where(first_lo, v_hi, v_lo)
    last = np.append(start[1:], idx.size) - 1
    ts = np.stack([t[start], t[last]], axis=1)
    return idx[start], ts.reshape(-1), out.reshape(2 * m, c)


class PlotWindow:
    """What the plots show: the window of ring rows [first, end) as min/max buckets of ``width`` steps
    (``minmax_buckets``), kept here from each update's new rows (a short contiguous read of both rings): the
    complete buckets are stored, the newest partial one is summarised anew at each update."""

    def __init__(self, main_cols: tuple[int, ...], ghost_cols: tuple[int, ...]) -> None:
        self.main_cols, self.ghost_cols = main_cols, ghost_cols
        self.width, self.fed = 0, 0
        self._reset()

    def _reset(self) -> None:
        c = len(self.main_cols) + len(self.ghost_cols)
        self.firsts = np.zeros(0, dtype=np.int64)  # each stored bucket's first sample index
        self.t, self.values = np.zeros(0), np.zeros((0, c))
        self.p_idx, self.p_t, self.p_values = np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros((0, c))

    def update(self, ring, gring, first: int, end: int, width: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows [first, end) of ``ring`` (main) and ``gring`` (ghosts) as buckets: (t (2m,), main values
        (2m, len(main_cols)), ghost values (2m, len(ghost_cols))), oldest first."""
        if width != self.width:
            self.width, self.fed = width, first
            self._reset()
        new, gnew, a = read_with_ghosts(ring, gring, max(self.fed, first), end)
        if gnew is None:  # lapped between the reads: no ghost values for these
            gnew = np.full((new.shape[0], gring.buf.shape[1]), np.nan)
        if a > self.fed:  # rows skipped (a reset, or the ring lapped): the partial bucket is stale
            self.p_idx, self.p_t, self.p_values = self.p_idx[:0], self.p_t[:0], self.p_values[:0]
        self.fed = max(self.fed, a + new.shape[0])
        idx = np.concatenate([self.p_idx, np.arange(a, a + new.shape[0])])
        t = np.concatenate([self.p_t, new[:, 0]])
        values = np.concatenate([self.p_values, np.hstack([new[:, self.main_cols], gnew[:, self.ghost_cols]])])
        keep = idx >= first
        idx, t, values = idx[keep], t[keep], values[keep]
        done = idx < (self.fed // width) * width  # rows of buckets that are complete
        firsts, bt, bv = minmax_buckets(idx[done], t[done], values[done], width)
        old = self.firsts >= first  # a bucket holding rows before the window (or the epoch) goes
        self.firsts = np.concatenate([self.firsts[old], firsts])
        self.t = np.concatenate([self.t[np.repeat(old, 2)], bt])
        self.values = np.concatenate([self.values[np.repeat(old, 2)], bv])
        self.p_idx, self.p_t, self.p_values = idx[~done], t[~done], values[~done]
        _, pt, pv = minmax_buckets(self.p_idx, self.p_t, self.p_values, width)
        tt, vv = np.concatenate([self.t, pt]), np.concatenate([self.values, pv])
        k = len(self.main_cols)
        return tt, vv[:, :k], vv[:, k:]


class Plots:
    """The plot panel: five uPlots and a readout line."""

    def __init__(self, gui: viser.GuiApi):
        empty = np.zeros(1)
        self.handles = {
            name: gui.add_uplot(
                data=(empty,) * (len(plot.series) + 1),
                series=(uplot.Series(label="t [s]"), *plot.series),
                title=plot.title,
                scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(auto=True)},
                legend=uplot.Legend(show=True),
                aspect=2.2,
            )
            for name, plot in PLOTS.items()
        }
        self.readout = gui.add_markdown("")
        self._ghosts = {name: () for name in GHOST_SERIES}  # plot -> the ghost lanes its series show
        self.layouts = dict(PLOTS)  # each plot as the structure shown has it (``layout``)
        self._due: set[str] = set()  # plots whose series changed: sent their data at the next update
        self.structure: str | None = None

    def set_structure(self, structure: str) -> None:
        """Titles, series and visibility for ``structure`` (``layout``); a plot whose series changed gets its data
        at the next ``update``, whichever plots that one refreshes (in the same frame, the page never holds a
        series list and data of different lengths for long)."""
        if structure == self.structure:
            return
        self.structure = structure
        for name, h in self.handles.items():
            new = layout(name, structure)
            h.visible = new is not None
            if new is None or new is self.layouts[name]:
                self.layouts[name] = new or self.layouts[name]
                continue
            old, self.layouts[name] = self.layouts[name], new
            h.title = new.title
            if new.series != old.series:
                h.series = (uplot.Series(label="t [s]"), *new.series)
                self._ghosts[name] = ()
                self._due.add(name)

    def update(
        self,
        t: np.ndarray,
        main: np.ndarray,
        ghost: np.ndarray,
        p,
        active: tuple[str, ...] = (),
        colors: dict[str, str] | None = None,
        names: dict[str, str] | None = None,
        which: tuple[str, ...] = tuple(PLOTS),
    ) -> None:
        """Plots ``which`` from a PlotWindow's buckets: t (n,), main (n, len(MAIN)), ghost (n, len(GHOST_COLS));
        the ``active`` ghost lanes get their dashed series. Points where a main signal is not finite are left out.
        A hidden plot is sent nothing."""
        ok = np.isfinite(main).all(axis=1)
        if not ok.all():
            t, main, ghost = t[ok], main[ok], ghost[ok]
        if t.shape[0] == 0:
            return
        c = {k: main[:, i] for i, k in enumerate(MAIN)}
        due, self._due = self._due, set()
        for name in [n for n in PLOTS if n in which or n in due]:
            h = self.handles[name]
            if not h.visible:
                continue
            plot = self.layouts[name]
            ys = list(plot.ys(c, p))
            extra = GHOST_SERIES.get(name)
            if extra is not None:
                sig, label = extra
                gain = 1.0 / p.k_p if sig == "xsd_dot" else 1.0
                for g in active:
                    ys.append(_filled(gain * ghost[:, GHOST_COLS.index(GHOST_SLOT[g] + GHOST_INDEX[sig])]))
                if self._ghosts.get(name) != active:
                    h.series = (
                        uplot.Series(label="t [s]"),
                        *plot.series,
                        *(
                            _series(f"{label} {(names or {}).get(g, g)}", (colors or {}).get(g, _GREY), (4.0, 3.0))
                            for g in active
                        ),
                    )
                    self._ghosts[name] = active
            set_plot_data(h, (t, *ys))

    def set_readout(self, rmse, stats: dict) -> None:
        """rmse: the main lane's running score (``compare.LaneScore``: .velocity, .force)."""
        v, f = rmse.velocity, rmse.force
        self.readout.content = (
            f"**Shifted RMSE so far**: velocity {'–' if v is None else f'{v:.3g} m/s'}, "
            f"force {'–' if f is None else f'{f:.3g} N'}  \n"
            f"**Pacing**: lateness p50 {stats['lateness_p50_ms']:.2f} / p99 {stats['lateness_p99_ms']:.2f} / "
            f"max {stats['lateness_max_ms']:.1f} ms, overruns {stats['overruns']}, "
            f"CPU {stats['cpu_percent']:.0f} % of a core"
        )
