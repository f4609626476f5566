"""What a recording holds, entity by entity, and the viewer's default layout (``blueprint``).

Only the 14 independent signals are stored at 1 kHz; the six that are exact functions of them and of the
parameters in force (t, fp_md = k_f f_md, and the port waves u_m, v_m, u_s, v_s = (+-f + b v)/sqrt(2b) with
v = k_p xm_dot at the master, xsd_dot at the slave) are rebuilt by the reader (``reader.derive_signals``).
One timeline: ``sim_time`` (a duration in integer ns, the monotonic step index times dt, so it never goes back
across a Reset; the reader's step is sim_time // dt).

Layout (entity: series; FORMAT 2, ~9 MB per minute at 1x)::

    /signals/lane     E_m E_s E_ch k_m k_s x_m x_sd x_s xm_dot xsd_dot xs_dot f_h f_md f_s   1 kHz, one entity
                      (each entity-row costs ~25 B of row id and timeline; the plots pick series by override)
    /signals/derived  fp_md u_m v_m u_s v_s   for the viewer only, at the scene rate (~30 Hz)
    /events          TextLog per command and per gap
    /events/notes    TextLog per note, bookmark and lesson caption (a ``Note`` command), at its step
    /session/initial_params, /session/info      static JSON (AnyValues ``json``)
    /session/command                            JSON per command (AnyValues ``json``) at its step
    /scene/...                                  3-D state at ~30 Hz
    /ghosts/<structure>  GHOST_SIGNALS          each ghost lane (``realtime.ghosts``), at the steps it ran
"""

from __future__ import annotations

import numpy as np

from ..signals import INDEX, NAMES

APP_ID = "wvc_sim"
FORMAT = 2  # bump when the layout changes in a way read_recording must know about
NOTES = "/events/notes"  # TextLog of each Note (level NOTE, BOOKMARK or CAPTION), under the Commands view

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
DISPLAY = "/signals/derived"  # fp_md and the waves at the scene rate, for the viewer only (the reader ignores it)
DISPLAY_NAMES = ("fp_md", "u_m", "v_m", "u_s", "v_s")
assert sorted([n for g in GROUPS.values() for n in g] + list(DERIVED)) == sorted(NAMES), "every signal once"
COLS = {ent: np.array([INDEX[n] for n in names]) for ent, names in GROUPS.items()}
DISPLAY_COLS = np.array([INDEX[n] for n in DISPLAY_NAMES])
STORED = np.array(sorted(INDEX[n] for g in GROUPS.values() for n in g))  # columns of signals read as written
# The plots of the default blueprint (the live UI's): title -> series, drawn from whichever entity holds them.
VIEWS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("Energy reservoirs E'_m, E'_s and channel energy", ("E_m", "E_s", "E_ch")),
    ("Scaled tracking: positions and velocities", ("x_m", "x_sd", "x_s", "xm_dot", "xsd_dot", "xs_dot")),
    ("Regulator gains k_m, k_s", ("k_m", "k_s")),
    ("Forces (f'_md at the scene rate)", ("f_h", "f_md", "fp_md", "f_s")),
    ("Wave variables (at the scene rate)", ("u_m", "v_m", "u_s", "v_s")),
)
COLORS = {
    "E_m": (40, 110, 200),
    "E_s": (220, 90, 40),
    "E_ch": (90, 90, 90),
    "k_m": (40, 110, 200),
    "k_s": (220, 90, 40),
    "x_m": (40, 110, 200),
    "x_sd": (120, 120, 120),
    "x_s": (220, 90, 40),
    "xm_dot": (110, 170, 240),
    "xsd_dot": (170, 170, 170),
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


def blueprint():
    """The default viewer layout, like the live UI: energy, tracking, gains | 3-D scene, forces/waves, events."""
    import rerun.blueprint as rrb

    window = rrb.VisibleTimeRange(
        "sim_time",
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-10.0),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )

    def ts(origin: str, name: str):
        return rrb.TimeSeriesView(origin=origin, name=name, time_ranges=window)

    import rerun as rr

    def plot(name: str, series: tuple[str, ...]):
        """A subset of the series of one or two multi-series entities: per-view ``visible_series`` overrides."""
        ents = {ent: names for ent, names in [*GROUPS.items(), (DISPLAY, DISPLAY_NAMES)] if set(names) & set(series)}
        over = {
            ent: rr.SeriesLines.from_fields(visible_series=[n in series for n in names]) for ent, names in ents.items()
        }
        return rrb.TimeSeriesView(origin="/signals", contents=list(ents), name=name, time_ranges=window, overrides=over)

    v = [plot(name, series) for name, series in VIEWS]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(v[0], v[1], v[2]),
            rrb.Vertical(
                rrb.Spatial3DView(origin="/scene", name="Scene (motion x10)"),
                rrb.Tabs(v[3], v[4], ts("/ghosts", "Ghost lanes (side by side)")),
                rrb.TextLogView(origin="/events", name="Commands"),
                row_shares=[3, 2, 1],
            ),
        ),
        collapse_panels=True,
    )
