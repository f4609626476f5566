"""What a recording holds, entity by entity, and the viewer's default layout (``blueprint``).

Only the 14 independent signals are stored at 1 kHz; the six that are exact functions of them and of the
parameters in force (t, fp_md = k_f f_md, and the port waves u_m, v_m, u_s, v_s = (+-f + b v)/sqrt(2b) with
v = k_p xm_dot at the master, xsd_dot at the slave) are rebuilt by the reader (``reader.derive_signals``).
Two timelines, durations in integer ns:

- ``sim_time``: the runner's monotonic step index times dt, on every row and event. It never goes back across a
  Reset, so each plot is one line; the reader's step is sim_time // dt.
- ``session_time``: the session clock the page shows (``realtime.clock``: t since the last Reset), on every
  command, note, bookmark and caption. The viewer's text logs show it beside sim_time, so a note added at
  "t ≈ 25.54 s" on the page reads 25.54 s in the recording; its run is in the command log ("run 2").

Layout (entity: series; FORMAT 2, ~10 MB per minute at 1x)::

    /signals/lane     E_m E_s E_ch k_m k_s x_m x_sd x_s xm_dot xsd_dot xs_dot f_h f_md f_s   1 kHz, one entity
                      (each entity-row costs ~25 B of row id and timeline)
    /plots/<plot>     the demo's plot, its own series (``plots``), for the viewer only     min/max per 1/30 s
    /plots/<plot>/ghosts/<structure>   a ghost lane's series in the velocity and force plots, the same way
    /events          TextLog per command and per gap
    /events/notes    TextLog per note, bookmark and lesson caption (a ``Note`` command), at its step
    /session/initial_params, /session/info      static JSON (AnyValues ``json``)
    /session/command                            JSON per command (AnyValues ``json``) at its step
    /scene/...                                  3-D state at ~30 Hz
    /ghosts/<structure>  GHOST_SIGNALS          each ghost lane (``realtime.ghosts``), at the steps it ran

The reader reads /signals/lane, /ghosts and /session; it ignores what is only for the viewer: /plots (since the
plots have their own entities), /signals/derived (what older files carry instead: f'_md and the waves at 30 Hz).
A plot's entity holds exactly the series its legend lists (the viewer gives every series of an entity to each
view that shows it): the demo's groups, titles and scalings (``app/plots.py``), with the parameters in force at
each step (k_p, k_f). Each 1/30 s of sim time is drawn as its minimum and maximum (in the order they came, at the
first and the last step of the span), as the demo draws its buckets: every extreme is on the line.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..catalog import RESERVOIRS
from ..signals import INDEX, NAMES

APP_ID = "wvc_sim"
FORMAT = 2  # bump when the layout changes in a way read_recording must know about
NOTES = "/events/notes"  # TextLog of each Note (level NOTE, BOOKMARK or CAPTION): the Notes view, on the timeline
EVENTS = "/events"  # TextLog of each other command, and of each gap
SIM_TIME = "sim_time"  # the monotonic timeline of every row and event
SESSION_TIME = "session_time"  # the session clock (since the last Reset) of every event

GROUPS: dict[str, tuple[str, ...]] = {  # stored at the full rate: every independent signal
    "/signals/lane": (
        "E_m",
        "E_s",
        "E_ch",
        "k_m",
        "k_s",
        "x_m",
        "x_sd",
        "x_s",
        "xm_dot",
        "xsd_dot",
        "xs_dot",
        "f_h",
        "f_md",
        "f_s",
    ),
}
DERIVED = ("t", "fp_md", "u_m", "v_m", "u_s", "v_s")  # rebuilt by read_recording (``derive_signals``)
assert sorted([n for g in GROUPS.values() for n in g] + list(DERIVED)) == sorted(NAMES), "every signal once"
COLS = {ent: np.array([INDEX[n] for n in names]) for ent, names in GROUPS.items()}
STORED = np.array(sorted(INDEX[n] for g in GROUPS.values() for n in g))  # columns of signals read as written

COLORS = {  # the library's colours: blue the master side, orange the slave side, grey the channel
    "E_m": (40, 110, 200),
    "E_s": (220, 90, 40),
    "E_ch": (90, 90, 90),
    "k_m": (40, 110, 200),
    "k_s": (220, 90, 40),
    "x_m": (40, 110, 200),
    "x_sd": (120, 120, 120),
    "x_s": (220, 90, 40),
    "xm_dot": (40, 110, 200),
    "xsd_dot": (220, 90, 40),
    "xs_dot": (245, 160, 110),
    "t": (0, 0, 0),
    "f_h": (60, 160, 60),
    "f_md": (120, 120, 120),
    "fp_md": (40, 110, 200),
    "f_s": (220, 90, 40),
    "u_m": (40, 110, 200),
    "v_m": (110, 170, 240),
    "u_s": (220, 90, 40),
    "v_s": (245, 160, 110),
}
GHOST_COLOR = (150, 150, 150)

Values = Callable[[dict[str, np.ndarray], np.ndarray, np.ndarray], tuple[np.ndarray, ...]]
"""(signal columns by name, k_p, k_f in force at each row) -> the plot's series."""


@dataclass(frozen=True)
class Plot:
    """One of the demo's plots in a recording: its entity, title, legend (name and colour) and values."""

    entity: str
    title: str
    series: tuple[str, ...]
    colors: tuple[tuple[int, int, int], ...]
    values: Values


PLOT_ROOT = "/plots"
_ENERGY = Plot(
    f"{PLOT_ROOT}/energy",
    "Energy: reservoirs E'_m, E'_s and channel E_ch [J]",
    ("E'_m", "E'_s", "E_ch"),
    (COLORS["E_m"], COLORS["E_s"], COLORS["E_ch"]),
    lambda c, kp, kf: (c["E_m"], c["E_s"], c["E_ch"]),
)
_PLOTS = (
    _ENERGY,
    Plot(
        f"{PLOT_ROOT}/position",
        "Scaled position tracking [mm]",
        ("k_p·x_m", "x_s"),
        (COLORS["x_m"], COLORS["x_s"]),
        lambda c, kp, kf: (1e3 * kp * c["x_m"], 1e3 * c["x_s"]),
    ),
    Plot(
        f"{PLOT_ROOT}/velocity",
        "Scaled velocity tracking [m/s]",
        ("ẋm", "ẋsd / k_p"),
        (COLORS["xm_dot"], COLORS["xsd_dot"]),
        lambda c, kp, kf: (c["xm_dot"], c["xsd_dot"] / kp),
    ),
    Plot(
        f"{PLOT_ROOT}/force",
        "Scaled force tracking [N]",
        ("f_s", "f'_md / k_f"),
        (COLORS["f_s"], COLORS["fp_md"]),
        lambda c, kp, kf: (c["f_s"], c["fp_md"] / kf),
    ),
    Plot(
        f"{PLOT_ROOT}/gains",
        "Regulator gains k_m, k_s (0 = compensation off)",
        ("k_m", "k_s"),
        (COLORS["k_m"], COLORS["k_s"]),
        lambda c, kp, kf: (c["k_m"], c["k_s"]),
    ),
)
_TDPA_ENERGY = Plot(
    _ENERGY.entity,
    "Energy: TDPA's observed W_M, W_S and channel E_ch [J]",
    ("W_M", "W_S", "E_ch"),
    _ENERGY.colors,
    _ENERGY.values,
)
_CHANNEL_ENERGY = Plot(
    _ENERGY.entity,
    "Energy: channel E_ch [J] (no energy reservoirs in this structure)",
    ("E_ch",),
    (COLORS["E_ch"],),
    lambda c, kp, kf: (c["E_ch"],),
)
GHOST_SERIES = {f"{PLOT_ROOT}/velocity": ("xsd_dot", "ẋsd/k_p"), f"{PLOT_ROOT}/force": ("f_s", "f_s")}
"""Plot entity -> (ghost signal, label): a ghost lane's series in that plot (the velocity plot divides by k_p),
on its own entity ``ghost_entity`` under the plot's."""


def plots(structure: str) -> tuple[Plot, ...]:
    """The demo's plots for ``structure`` (as ``app/plots.py`` lays them out): the reservoirs and the gains are
    WVC's; TDPA's observed energies take the reservoirs' place; the others get E_ch alone and no gains plot."""
    if structure in RESERVOIRS:
        return _PLOTS
    energy = _TDPA_ENERGY if structure == "tdpa" else _CHANNEL_ENERGY
    return (energy, *_PLOTS[1:4])


def ghost_entity(plot_entity: str, structure: str) -> str:
    return f"{plot_entity}/ghosts/{structure}"


def envelope(first: int, values: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows for steps first.. (n, c) as at most two rows per span of ``width`` steps (the spans are step // width,
    the same whatever the batch): each column's minimum and maximum, in the order they came, at the first and
    the last step of the span that has a finite value (a span of one such step: one row). Non-finite values are
    left out; a column without a finite value in a span is NaN there. Returns (steps (k,), values (k, c))."""
    n, c = values.shape
    if n == 0:
        return np.zeros(0, np.int64), np.zeros((0, c))
    off = first % width
    m = -(-(off + n) // width)
    grid = np.full((m * width, c), np.nan)
    grid[off : off + n] = values
    grid = np.where(np.isfinite(grid), grid, np.nan).reshape(m, width, c)
    ok = ~np.isnan(grid).all(axis=2)  # (m, width): a step with a finite value
    has = ok.any(axis=1)
    lo, hi = np.where(np.isnan(grid), np.inf, grid), np.where(np.isnan(grid), -np.inf, grid)
    i_lo, i_hi = lo.argmin(axis=1), hi.argmax(axis=1)
    v_lo = np.take_along_axis(lo, i_lo[:, None], 1)[:, 0]
    v_hi = np.take_along_axis(hi, i_hi[:, None], 1)[:, 0]
    empty = np.isinf(v_lo)
    v_lo[empty] = v_hi[empty] = np.nan
    lo_first = i_lo <= i_hi
    a, b = np.where(lo_first, v_lo, v_hi), np.where(lo_first, v_hi, v_lo)
    base = first - off + width * np.arange(m)
    s0 = base + ok.argmax(axis=1)
    s1 = base + width - 1 - ok[:, ::-1].argmax(axis=1)
    two = has & (s1 > s0)
    steps = np.concatenate([s0[has], s1[two]])
    vals = np.concatenate([a[has], b[two]])
    order = np.argsort(steps, kind="stable")
    return steps[order].astype(np.int64), vals[order]


def blueprint(structure: str = "wvc"):
    """The default viewer layout: the demo's plots (``plots``) on the left, each over the last 10 s of sim time;
    the 3-D scene, the notes (bookmarks, lesson captions) and the commands on the right, each with its session
    time and its sim_time; the time panel open, so the notes and commands are marks on the timeline."""
    import rerun.blueprint as rrb

    window = rrb.VisibleTimeRange(
        SIM_TIME,
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-10.0),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )
    views = [rrb.TimeSeriesView(origin=p.entity, name=p.title, time_ranges=window) for p in plots(structure)]
    both = rrb.TextLogColumns(timeline_columns=[rrb.components.TimelineColumn(t) for t in (SESSION_TIME, SIM_TIME)])
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(*views),
            rrb.Vertical(
                rrb.Spatial3DView(origin="/scene", name="Scene (motion x10)"),
                rrb.TextLogView(origin=NOTES, name="Notes, bookmarks and lesson captions", columns=both),
                rrb.TextLogView(
                    origin=EVENTS, contents=["+ $origin/**", f"- {NOTES}/**"], name="Commands", columns=both
                ),
                row_shares=[3, 1, 1],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(state="expanded", timeline=SIM_TIME),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )
