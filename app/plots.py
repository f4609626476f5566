"""Live plots (viser uPlot) over a rolling window, and the readouts: shifted RMSE so far, pacing figures.

Plots are decimated to at most ``MAX_POINTS`` per series and refreshed by the publisher (>= 15 Hz).
Ghost lanes (``app.compare``) add one dashed series each to the velocity (ẋsd/k_p) and force (f_s) plots.
"""

from __future__ import annotations

import numpy as np
import viser
import viser.uplot as uplot

from wvc_sim.realtime import read_with_ghosts
from wvc_sim.signals import INDEX

MAX_POINTS = 1000
_C = {k: INDEX[k] for k in ("t", "E_m", "E_s", "E_ch", "xm_dot", "xsd_dot", "f_s", "fp_md", "f_md", "k_m", "k_s")}
_BLUE, _RED, _GREY, _GREEN = "#1f77b4", "#d62728", "#7f7f7f", "#2ca02c"


def _series(label: str, stroke: str, dash: tuple[float, ...] | None = None) -> uplot.Series:
    if dash is None:
        return uplot.Series(label=label, stroke=stroke, width=1.5)
    return uplot.Series(label=label, stroke=stroke, width=1.5, dash=dash)


# (title, series, column extractor (rows, params) -> tuple of y arrays)
PLOTS = (
    (
        "Energy: reservoirs E'_m, E'_s and channel E_ch [J]",
        (_series("E'_m", _BLUE), _series("E'_s", _RED), _series("E_ch", _GREY, (5.0, 3.0))),
        lambda r, p: (r[:, _C["E_m"]], r[:, _C["E_s"]], r[:, _C["E_ch"]]),
    ),
    (
        "Scaled velocity tracking [m/s]",
        (_series("ẋm", _BLUE), _series("ẋsd / k_p", _RED)),
        lambda r, p: (r[:, _C["xm_dot"]], r[:, _C["xsd_dot"]] / p.k_p),
    ),
    (
        "Scaled force tracking [N]",
        (_series("f_s", _RED), _series("f'_md / k_f", _BLUE)),
        lambda r, p: (r[:, _C["f_s"]], r[:, _C["fp_md"]] / p.k_f),
    ),
    (
        "Regulator gains k_m, k_s (0 = compensation off)",
        (_series("k_m", _BLUE), _series("k_s", _GREEN)),
        lambda r, p: (r[:, _C["k_m"]], r[:, _C["k_s"]]),
    ),
)


GHOST_SERIES = {1: ("xsd_dot", "ẋsd/k_p"), 2: ("f_s", "f_s")}
"""Plot index -> (ghost signal, label): one extra series per ghost lane (the velocity plot divides by k_p)."""
GHOST_PLOTTED = tuple(sig for sig, _ in GHOST_SERIES.values())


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


class PlotWindow:
    """What the plots show: the last n ring rows, every ``step``-th by step index plus the newest, kept here
    from each update's new rows (a short contiguous read of both rings) instead of gathering ~MAX_POINTS rows
    spread over megabytes of ring at every plot frame (cache misses, most of it)."""

    def __init__(self) -> None:
        self.step, self.fed = 0, 0
        self.idx = np.zeros(0, dtype=np.int64)
        self.rows = self.grows = None

    def update(self, ring, gring, first: int, end: int, step: int) -> tuple[np.ndarray, np.ndarray]:
        """Rows [first, end) of ``ring`` (main) and ``gring`` (ghosts), decimated: (rows, ghost rows)."""
        if step != self.step or self.rows is None:
            self.step, self.fed = step, first
            self.idx, self.rows, self.grows, self.newest = np.zeros(0, dtype=np.int64), None, None, (-1, None, None)
        new, gnew, a = read_with_ghosts(ring, gring, max(self.fed, first), end)
        if gnew is None:  # lapped between the reads: no ghost values for these
            gnew = np.full((new.shape[0], gring.buf.shape[1]), np.nan)
        idx = np.arange(a, a + new.shape[0])
        take = idx % step == 0
        if self.rows is None:
            self.rows, self.grows = new[:0], gnew[:0]
        keep = self.idx >= first
        self.idx = np.concatenate([self.idx[keep], idx[take]])
        self.rows = np.concatenate([self.rows[keep], new[take]])
        self.grows = np.concatenate([self.grows[keep], gnew[take]])
        self.fed = max(self.fed, a + new.shape[0])
        if new.shape[0]:
            self.newest = (a + new.shape[0] - 1, new[-1:], gnew[-1:])
        rows, grows = self.rows, self.grows
        i, row, grow = self.newest
        if i >= first and i % step:  # the newest row always shows
            rows, grows = np.concatenate([rows, row]), np.concatenate([grows, grow])
        return rows, grows


class Plots:
    """The plot panel: four uPlots and a readout line."""

    def __init__(self, gui: viser.GuiApi):
        empty = np.zeros(1)
        self.handles = [
            gui.add_uplot(
                data=(empty,) * (len(series) + 1),
                series=(uplot.Series(label="t [s]"), *series),
                title=title,
                scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(auto=True)},
                legend=uplot.Legend(show=True),
                aspect=2.2,
            )
            for title, series, _ in PLOTS
        ]
        self.readout = gui.add_markdown("")
        self._ghosts: tuple[str, ...] = ()

    def update(
        self,
        rows: np.ndarray,
        p,
        ghost_series: dict[str, dict[str, np.ndarray]] | None = None,
        colors: dict[str, str] | None = None,
        names: dict[str, str] | None = None,
    ) -> None:
        """rows: the window to show, decimated to <= MAX_POINTS (finite, oldest first); ghost_series: per ghost
        lane, its GHOST_PLOTTED signals at the same steps."""
        if rows.shape[0] == 0:
            return
        r = rows
        t = r[:, _C["t"]]
        ghost_series = {g: v for g, v in (ghost_series or {}).items() if v[GHOST_PLOTTED[0]].shape[0] == r.shape[0]}
        ghosts = tuple(ghost_series)
        relabel = ghosts != self._ghosts
        for i, (h, (_, series, cols)) in enumerate(zip(self.handles, PLOTS)):
            ys = [np.asarray(c, dtype=np.float64) for c in cols(r, p)]
            extra = GHOST_SERIES.get(i)
            if extra is not None:
                sig, label = extra
                gain = 1.0 / p.k_p if sig == "xsd_dot" else 1.0
                for g in ghosts:
                    ys.append(_filled(gain * ghost_series[g][sig]))
                if relabel:
                    h.series = (
                        uplot.Series(label="t [s]"),
                        *series,
                        *(
                            _series(f"{label} {(names or {}).get(g, g)}", (colors or {}).get(g, _GREY), (4.0, 3.0))
                            for g in ghosts
                        ),
                    )
            h.data = (t, *ys)
        self._ghosts = ghosts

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
