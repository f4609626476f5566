"""Stability and transparency maps: sweep two parameters at a time, one simulated lane per grid cell.

``compute_map(base, x=(key, lo, hi, n), y=(key, lo, hi, n), duration_s)`` returns 2-D arrays (shape
``(ny, nx)``, row = y index, column = x index) of peak contact force, shifted RMSEs, energy generated and the
diverged mask. ``draw_map_panel`` draws one metric's heatmap, for the CLI's PNG (``plot_map``) and the web
Analysis tab's image (``map_rgba``); ``map_summary`` says where a metric is lowest and highest.

Keys: any numeric (float) field of ``wvc_sim.params.FIELDS``, and ``E0``, an alias that sets both reservoirs
``E_m0`` and ``E_s0``. Every cell's Params is built (and so validated) before anything runs.

Every cell is one lane of the compiled batch (``batch.lane_metrics``, ``wvc_sim.kernel``): each lane has its
own delay rings, so a map over ``delay_s`` is one batch like any other. ``tests/test_maps.py`` checks that every
lane equals its own single run.
"""

from __future__ import annotations

import math
import multiprocessing
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .batch import lane_metrics
from .params import FIELDS, ParamError, Params, check_value
from .stability import void_tracking

ALIASES: dict[str, tuple[str, ...]] = {"E0": ("E_m0", "E_s0")}
MAP_METRICS = ("peak_contact_force", "rmse_velocity", "rmse_force", "energy_generated")
"""The map's figures per cell (plus ``diverged``); any key of ``BatchResult.metrics`` may be asked for."""
UNITS = {
    "peak_contact_force": "N",
    "rmse_velocity": "m/s",
    "rmse_force": "N",
    "energy_generated": "J",
    "rmse_position": "m",
    "rmse_position_now": "m",
    "rmse_force_now": "N",
    "channel_energy_min": "J",
    "E_m_final": "J",
    "E_s_final": "J",
}
METRIC_CHOICES = (
    "peak_contact_force",
    "rmse_velocity",
    "rmse_position",
    "rmse_force",
    "rmse_position_now",
    "rmse_force_now",
    "energy_generated",
    "channel_energy_min",
    "channel_energy_final",
    "E_m_final",
    "E_s_final",
    "achieved_k_p_mean",
    "achieved_k_f_mean",
)
MAX_CELLS = 1_000_000


def map_keys() -> list[str]:
    """The keys a map axis may sweep: numeric Params fields and the aliases."""
    return [k for k, f in FIELDS.items() if f.kind is float] + list(ALIASES)


def fields_of(key: str) -> tuple[str, ...]:
    """The Params fields an axis (or tuner) key sets: the field itself, or an alias's fields."""
    return ALIASES.get(key, (key,))


def split_range(spec: Any, flag: str, form: str) -> tuple:
    """A range given as text in ``form`` ("KEY:LO:HI" or "KEY:LO:HI:N"), or as a tuple already, as that tuple's
    items (stripped text from a string); refused (ParamError naming ``flag`` and the form) when the parts are not
    as many as ``form`` has. The one parser of both ``--x``/``--y`` (``make_axis``) and ``--param``
    (``tune.make_bound``)."""
    n = form.count(":") + 1
    if isinstance(spec, str):
        parts = spec.split(":")
        if len(parts) != n:
            raise ParamError(f"{flag} {spec!r} refused: expected {form}")
        return tuple(p.strip() for p in parts)
    try:
        out = tuple(spec)
    except TypeError:
        out = ()
    if len(out) != n:
        raise ParamError(f"{flag} {spec!r} refused: expected {form} or a tuple ({form.lower().replace(':', ', ')})")
    return out


def check_bounds(label: str, key: Any, lo: Any, hi: Any) -> tuple[float, float, Any]:
    """(lo, hi, the key's first field) for a sweep or search of ``key`` between lo and hi; ParamError, prefixed
    with ``label``, when the key is not numeric or a bound is not a number in the range of every field it sets."""
    if key not in map_keys():
        raise ParamError(f"{label}: unknown or non-numeric key {key!r}: allowed keys are {', '.join(map_keys())}")
    field = FIELDS[fields_of(key)[0]]
    try:
        lo_f, hi_f = float(lo), float(hi)
    except (TypeError, ValueError):
        raise ParamError(
            f"{label} {key}: bounds {lo!r}:{hi!r} refused: not numbers; allowed {field.allowed()}"
        ) from None
    for v in (lo_f, hi_f):
        for f in fields_of(key):
            try:
                check_value(f, v)
            except ParamError as e:
                raise ParamError(f"{label} {key}: {e}") from None
    return lo_f, hi_f, field


@dataclass(frozen=True)
class Axis:
    key: str
    lo: float
    hi: float
    n: int
    log: bool = False

    def values(self) -> np.ndarray:
        if self.n == 1:
            return np.array([self.lo])
        if self.log:
            return np.geomspace(self.lo, self.hi, self.n)
        return np.linspace(self.lo, self.hi, self.n)


def make_axis(spec: Any, log: bool = False, name: str = "x") -> Axis:
    """An axis from ``(key, lo, hi, n)`` or ``"KEY:LO:HI:N"``, refused (ParamError, naming the field and its
    range) when the key is unknown, a bound is not a finite number in the field's range, lo > hi, n is not a
    whole number in [1, 1000], or a log axis has lo <= 0."""
    key, lo, hi, n = split_range(spec, f"--{name}", "KEY:LO:HI:N")
    lo_f, hi_f, field = check_bounds(f"{name} axis", key, lo, hi)
    if lo_f > hi_f:
        raise ParamError(
            f"{name} axis {key}: lo={lo_f:g} > hi={hi_f:g} refused: need lo <= hi within {field.allowed()}"
        )
    try:
        n_f = float(n)
    except (TypeError, ValueError):
        n_f = math.nan
    if not (math.isfinite(n_f) and n_f == int(n_f) and 1 <= n_f <= 1000):
        raise ParamError(f"{name} axis {key}: N={n} refused: allowed a whole number in [1, 1000]")
    if log and lo_f <= 0.0:
        raise ParamError(f"{name} axis {key}: log axis needs lo > 0 (got {lo_f:g}); allowed {field.allowed()}")
    if int(n_f) > 1 and lo_f == hi_f:
        raise ParamError(f"{name} axis {key}: lo == hi={lo_f:g} with N={int(n_f)} refused: need lo < hi for N > 1")
    return Axis(key, lo_f, hi_f, int(n_f), bool(log))


def cell_params(base: Params, x: Axis, y: Axis, duration_s: float | None = None) -> list[list[Params]]:
    """Every cell's Params, ``[iy][ix]``: each axis value checked once (``check_value``), each cell by the rules
    between fields (``Params.replace_numbers``)."""
    if duration_s is not None:
        base = base.replace(duration_s=float(duration_s))
    xs, ys = x.values(), y.values()
    if x.key == y.key or set(fields_of(x.key)) & set(fields_of(y.key)):
        raise ParamError(f"map axes must sweep different fields: x={x.key}, y={y.key}")
    for axis, values in ((x, xs), (y, ys)):
        for f in fields_of(axis.key):
            for v in values:
                check_value(f, float(v))
    grid = []
    for yv in ys:
        row = []
        for xv in xs:
            over = {f: float(xv) for f in fields_of(x.key)} | {f: float(yv) for f in fields_of(y.key)}
            row.append(base.replace_numbers(over))
        grid.append(row)
    return grid


def batch_metrics(ps: Sequence[Params], workers: int = 1, scheduler=None) -> dict[str, np.ndarray]:
    """Metrics of any list of lanes (``batch.lane_metrics``: one compiled batch per structure, delays, dt and
    durations mixed), plus ``diverged_step``; in the order of ``ps``. ``scheduler``: a Dask address or Client
    (``wvc_sim.cluster``)."""
    met, dstep = lane_metrics(ps, workers, scheduler=scheduler)
    met["diverged_step"] = dstep
    return met


# ------------------------------------------------------------------------------------------------- maps


def compute_map(
    base: Params,
    x: Any,
    y: Any,
    duration_s: float | None = None,
    log_x: bool = False,
    log_y: bool = False,
    workers: int = 1,
    metric_keys: Sequence[str] = MAP_METRICS,
    scheduler=None,
    cells: list[list[Params]] | None = None,
) -> dict[str, Any]:
    """Sweep two parameters; no plotting.

    ``x``, ``y``: ``(key, lo, hi, n)`` or ``"KEY:LO:HI:N"`` (see ``make_axis``). Returns a dict with
    ``x_key``, ``y_key``, ``x``, ``y`` (1-D axis values), ``diverged`` (bool, ``(ny, nx)``), ``diverged_t``
    (seconds at which a cell diverged, NaN if never, by the stability rule of every run: ``stability``), one
    ``(ny, nx)`` float array per key of ``metric_keys`` (a diverged cell: NaN tracking figures,
    ``stability.TRACKING``; its peak force and energies up to the step it diverged), ``runs``, ``lane_steps``,
    ``wall_s``.
    ``scheduler``: a Dask scheduler address or Client, the cells then run on that cluster (same results).
    ``cells``: ``cell_params(base, x, y, duration_s)`` when the caller built (validated) them already."""
    import time

    ax = x if isinstance(x, Axis) else make_axis(x, log_x, "x")
    ay = y if isinstance(y, Axis) else make_axis(y, log_y, "y")
    for key in metric_keys:
        if key not in METRIC_CHOICES:
            raise ParamError(f"unknown metric {key!r}: allowed {', '.join(METRIC_CHOICES)}")
    grid = cell_params(base, ax, ay, duration_s) if cells is None else cells
    flat = [p for row in grid for p in row]
    if len(flat) > MAX_CELLS:
        raise ParamError(f"map of {len(flat)} cells refused: at most {MAX_CELLS}")
    t0 = time.perf_counter()
    met = batch_metrics(flat, workers=workers, scheduler=scheduler)
    wall = time.perf_counter() - t0
    shape = (ay.n, ax.n)
    dt = np.array([p.dt for p in flat])
    ds = met["diverged_step"]
    out: dict[str, Any] = {
        "x_key": ax.key,
        "y_key": ay.key,
        "x": ax.values(),
        "y": ay.values(),
        "log_x": ax.log,
        "log_y": ay.log,
        "diverged": (ds >= 0).reshape(shape),
        "diverged_t": np.where(ds >= 0, ds * dt, np.nan).reshape(shape),
        "runs": len(flat),
        "lane_steps": int(sum(p.steps for p in flat)),
        "wall_s": wall,
        "structure": base.structure,
        "duration_s": flat[0].duration_s,
    }
    shown = void_tracking({key: met[key] for key in metric_keys}, ds >= 0)
    for key in metric_keys:
        out[key] = np.asarray(shown[key], dtype=float).reshape(shape)
    out["metrics"] = tuple(metric_keys)
    return out


def map_csv_rows(m: dict[str, Any]) -> tuple[list[str], list[list[Any]]]:
    """Long-format table of a map: one row per cell (y outer, x inner)."""
    header = ["ix", "iy", m["x_key"], m["y_key"], "diverged", "diverged_t"] + list(m["metrics"])
    rows = []
    for iy, yv in enumerate(m["y"]):
        for ix, xv in enumerate(m["x"]):
            rows.append(
                [ix, iy, float(xv), float(yv), int(m["diverged"][iy, ix]), float(m["diverged_t"][iy, ix])]
                + [float(m[k][iy, ix]) for k in m["metrics"]]
            )
    return header, rows


def write_csv(m: dict[str, Any], path) -> None:
    import csv

    header, rows = map_csv_rows(m)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r in rows:
            w.writerow([f"{v:.10g}" if isinstance(v, float) else v for v in r])


def _label(key: str) -> str:
    unit = FIELDS[fields_of(key)[0]].unit
    return f"{key} [{unit}]" if unit else key


def draw_map_panel(fig, ax, m: dict[str, Any], metric: str) -> None:
    """One metric's heatmap on ``ax``: diverged (or non-finite) cells grey, the diverged ones with a white ×; a
    colour bar with the unit (log scale when positive values span more than 100x); axes labelled with units."""
    from matplotlib.colors import LogNorm

    if metric not in m:
        raise ParamError(f"metric {metric!r} not in this map: allowed {', '.join(m['metrics'])}")
    xs, ys = np.asarray(m["x"], float), np.asarray(m["y"], float)
    div = np.asarray(m["diverged"], bool)
    z = np.ma.masked_where(div | ~np.isfinite(m[metric]), m[metric])
    pos = z.compressed()
    norm = LogNorm(pos.min(), pos.max()) if pos.size and np.all(pos > 0) and pos.max() / pos.min() > 100 else None
    ax.set_facecolor("0.6")
    im = ax.pcolormesh(_edges(xs, m["log_x"]), _edges(ys, m["log_y"]), z, shading="flat", cmap="viridis", norm=norm)
    unit = UNITS.get(metric, "")
    bar = fig.colorbar(im, ax=ax, label=f"{metric} [{unit}]" if unit else metric)
    if norm is not None:
        bar.ax.minorticks_off()  # its labelled decades are enough; minor ticks (8 a decade) are costly to draw
    if div.any():
        gx, gy = np.meshgrid(xs, ys)
        ax.scatter(gx[div], gy[div], marker="x", c="white", s=max(8.0, 900.0 / max(xs.size, ys.size)), linewidths=1.2)
    ax.set_xlabel(_label(m["x_key"]))
    ax.set_ylabel(_label(m["y_key"]))
    if m["log_x"]:
        ax.set_xscale("log")
    if m["log_y"]:
        ax.set_yscale("log")


def load_plotting() -> None:
    """Import what ``plot_map`` draws with (matplotlib, a slow import), before the map is there to draw."""
    import matplotlib.backends.backend_agg
    import matplotlib.figure  # noqa: F401


def plotting_process():
    """A process that draws maps (``plot_map`` through its ``apply_async``) and imports matplotlib as soon as it
    starts, on a core this one leaves idle while it loads the compiled batch and builds the cells; or None on one
    core. Forked, so call it before this process starts any thread (the batch's among them)."""
    if (os.cpu_count() or 1) < 2:
        return None
    return multiprocessing.get_context("fork").Pool(1, initializer=load_plotting)


def plot_map(m: dict[str, Any], path, title: str = "") -> None:
    """Heatmaps into an image file, one panel per metric (``draw_map_panel``; matplotlib, Agg)."""
    from matplotlib.figure import Figure

    keys = list(m["metrics"])
    cols = min(2, len(keys))
    rows = (len(keys) + cols - 1) // cols
    fig = Figure(figsize=(5.6 * cols, 0.8 + 4.0 * rows), dpi=110)
    axes = fig.subplots(rows, cols, squeeze=False)
    div = m["diverged"]
    for i, key in enumerate(keys):
        ax = axes.flat[i]
        draw_map_panel(fig, ax, m, key)
        ax.set_title(key + (" (grey ×: diverged)" if div.any() else ""), fontsize=9)
    for ax in list(axes.flat)[len(keys) :]:
        ax.set_visible(False)
    n_div = int(div.sum())
    fig.suptitle(
        title
        or f"{m['structure']}: {m['y_key']} vs {m['x_key']}, {m['duration_s']:g} s runs, {n_div}/{div.size} diverged",
        fontsize=10,
    )
    # fixed margins: tight_layout would draw the figure once more to measure it
    h = 0.8 + 4.0 * rows
    fig.subplots_adjust(left=0.09, right=0.95, bottom=0.45 / h, top=1.0 - 0.55 / h, wspace=0.38, hspace=0.3)
    fig.savefig(path)


def map_rgba(m: dict[str, Any], metric: str, size: tuple[float, float] = (5.6, 4.3), dpi: int = 100) -> np.ndarray:
    """One metric's map as an RGBA image (H, W, 4) uint8 (``draw_map_panel``, titled), for a web page."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .structures import LABELS

    fig = Figure(figsize=size, dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    draw_map_panel(fig, ax, m, metric)
    div = np.asarray(m["diverged"], bool)
    n_div = int(div.sum())
    ax.set_title(
        f"{LABELS.get(m['structure'], m['structure'])}: {metric}, {m['duration_s']:g} s runs\n"
        f"{n_div}/{div.size} diverged" + (" (grey ×)" if n_div else ""),
        fontsize=9,
    )
    fig.tight_layout()
    canvas.draw()
    return np.asarray(canvas.buffer_rgba()).copy()


def map_summary(m: dict[str, Any], metric: str, wall_s: float) -> str:
    """Markdown: the map's size and divergences, and where the metric is lowest and highest (stable cells)."""
    from .structures import LABELS

    z = np.where(m["diverged"], np.nan, m[metric])
    ny, nx = z.shape
    head = (
        f"**{nx} × {ny} map** of {m['y_key']} vs {m['x_key']} ({LABELS.get(m['structure'], m['structure'])}, "
        f"{m['duration_s']:g} s runs) computed in {wall_s:.2f} s; "
        f"{int(m['diverged'].sum())}/{m['diverged'].size} diverged (grey ×)."
    )
    if not np.isfinite(z).any():
        return head
    unit = UNITS.get(metric, "")
    lo, hi = np.unravel_index(np.nanargmin(z), z.shape), np.unravel_index(np.nanargmax(z), z.shape)

    def at(i):
        return f"{m['x_key']} = {m['x'][i[1]]:.3g}, {m['y_key']} = {m['y'][i[0]]:.3g}"

    return (
        head + f"  \n{metric}: lowest {z[lo]:.3g} {unit} at {at(lo)}; highest {z[hi]:.3g} {unit} at {at(hi)}"
        " (stable cells)."
    )


def _edges(v: np.ndarray, log: bool) -> np.ndarray:
    if v.size == 1:
        return np.array([v[0] * 0.9, v[0] * 1.1]) if log else np.array([v[0] - 0.5, v[0] + 0.5])
    w = np.log(v) if log else v
    mid = (w[1:] + w[:-1]) / 2
    e = np.concatenate([[w[0] - (mid[0] - w[0])], mid, [w[-1] + (w[-1] - mid[-1])]])
    return np.exp(e) if log else e
