"""The Analysis tab: the felt-impedance sweep (paper §4.2.2, Eq. 41) and stability/transparency maps, computed
on demand for the live session's current parameters.

``wvc_sim.impedance`` (scipy.signal, ~0.7 s to import) is imported on first use, not at start: the sim's
spawned child process re-imports this module's importers.

Each computation runs in its own worker thread, never in the publisher or the sim. The sim runs in its own
process by default (``--in-process``: it shares the GIL with the worker, which then slows its pacing a little).
Only one analysis runs at a time, because the 2 cores are shared with the 1 kHz sim. A click while one runs is
refused with a notification. The clicking tab gets a "computing…" notification (loading), which is replaced
by the result line when the work is done. Results go into shared widgets, so every tab sees them.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser
import viser.uplot as uplot

from wvc_sim.maps import MAP_METRICS, UNITS, cell_params, compute_map, make_axis
from wvc_sim.params import FIELDS, ParamError, Params, check_value
from wvc_sim.structures import LABELS

# ------------------------------------------------------------------------------------------ felt impedance

SWEEP_DEFAULT = {"omega_lo": 1.0, "omega_hi": 60.0, "n": 12, "settle_s": 2.0}
SWEEP_MIN_PERIODS = 2
OMEGA_MAX = 500.0  # rad/s; Nyquist at dt = 1 ms is 3142 rad/s
PART_TOL = (0.10, 10.0)  # |Z| ratio error, phase degrees: "measurement and theory part" past this


def check_sweep(omega_lo: Any, omega_hi: Any, n: Any, settle_s: Any) -> tuple[np.ndarray, float]:
    """The sweep's frequencies (log-spaced) and settle time, or ParamError naming the field and its range."""
    vals = {}
    for name, v in (("ω from", omega_lo), ("ω to", omega_hi), ("frequencies", n), ("settle", settle_s)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ParamError(f"{name}={v!r} refused: not a finite number")
        vals[name] = float(v)
    lo, hi, k, settle = vals["ω from"], vals["ω to"], vals["frequencies"], vals["settle"]
    if not 0.0 < lo < hi <= OMEGA_MAX:
        raise ParamError(f"ω range {lo:g}..{hi:g} rad/s refused: allowed 0 < ω from < ω to <= {OMEGA_MAX:g} rad/s")
    if k != int(k) or not 2 <= k <= 40:
        raise ParamError(f"frequencies={k:g} refused: allowed a whole number in [2, 40]")
    if not 0.5 <= settle <= 30.0:
        raise ParamError(f"settle={settle:g} s refused: allowed [0.5, 30] s")
    return np.geomspace(lo, hi, int(k)), settle


def sweep_params(p: Params) -> tuple[Params, str]:
    """The live parameters as the sweep's base (an operator in hand mode has no sinusoid: 1 N is used)."""
    if p.amplitude > 0:
        return p, ""
    return p.replace(amplitude=1.0), "the operator is in hand mode, so the sweep drives a 1 N sinusoid."


def phase_deg(res: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Phases (deg) of measured, Eq. 41 and linear theory. Eq. 41's is exact, arg Z_e - ω (T_f + T_b) (a sparse
    sweep cannot be unwrapped numerically); the others are drawn on the branch nearest it."""
    from wvc_sim.impedance import round_trip_s

    zt, zm, zl = res["Z_theory"], res["Z_measured"], res["Z_linear"]
    lag = res["omega"] * round_trip_s(res["params"])
    base = np.degrees(np.angle(zt * np.exp(1j * lag)) - lag)
    with np.errstate(invalid="ignore", divide="ignore"):
        return base + np.degrees(np.angle(zm / zt)), base, base + np.degrees(np.angle(zl / zt))


def _parting(zm: np.ndarray, zt: np.ndarray, w: np.ndarray) -> str:
    with np.errstate(invalid="ignore", divide="ignore"):
        r = zm / zt
        off = (np.abs(np.abs(r) - 1.0) > PART_TOL[0]) | (np.abs(np.degrees(np.angle(r))) > PART_TOL[1])
    off &= np.isfinite(r)
    if not off.any():
        return f"agree within {PART_TOL[0]:.0%} and {PART_TOL[1]:g}° over the whole sweep"
    i = int(np.argmax(off))
    if i == 0:
        return f"part from the lowest frequency ({w[0]:.3g} rad/s) on"
    return f"agree up to {w[i - 1]:.3g} rad/s and part from {w[i]:.3g} rad/s on"


def impedance_summary(res: dict) -> str:
    """Markdown lines: where measurement and Eq. 41 (and the exact linear theory) part, and why."""
    from wvc_sim.impedance import agreement, rho, round_trip_s

    p: Params = res["params"]
    w, zm, zt, zl = res["omega"], res["Z_measured"], res["Z_theory"], res["Z_linear"]
    T = round_trip_s(p) / 2
    t_star = res["T_star"]
    ok = ~res["diverged"] & np.isfinite(zm)
    name = LABELS[p.structure]
    ideal_loop = p.structure == "direct" and p.ideal_slave
    if p.structure == "direct":
        why = (
            "Eq. 41 is exact for this ideal case (direct, ideal slave) while T < T* = "
            f"{t_star * 1e3:.0f} ms; what is left is half a step of discretisation lead"
            if p.ideal_slave
            else "the PD slave's dynamics enter the felt impedance (Eq. 41 assumes an ideal slave); the exact "
            "linear theory includes them"
        )
    elif p.structure == "wvt":
        why = (
            "WVT's bias terms (ρ = 1) turn the channel into a transmission line b(1 − G e^(−2sT))/(1 + G e^(−2sT)), "
            "not Eq. 41, and the exact linear theory follows it"
        )
    elif p.structure == "wvc":
        rm, rs = rho(p)
        why = (
            f"WVC's bias terms are attenuated by ρ = (1 − k)/(1 + k) = {rm:.2g} (master), {rs:.2g} (slave) at "
            "t = 0, so Eq. 41 holds only as k → 1; the reservoirs drift during the sweep, which the constant-gain "
            "linear theory does not see"
        )
    else:
        why = f"{name} has no closed-form linear theory here; only Eq. 41 is drawn"
    head = f"**{name}**, T = {T * 1e3:.0f} ms, k_p k_f = {p.k_p * p.k_f:.3g}, " + (
        "ideal slave" if p.ideal_slave else "PD slave"
    )
    if not ok.any():
        cause = (
            f"the ideal loop is unstable for T > T* = {t_star * 1e3:.0f} ms, so Eq. 41 cannot be measured at "
            "this delay (lower T below T*)"
            if ideal_loop and t_star <= T
            else "the closed loop is unstable with these settings"
        )
        return f"{head}: every frequency **diverged**; {cause}."
    lines = [head]
    eq = agreement(zm[ok], zt[ok])
    lines.append(
        f"Measurement and Eq. 41 {_parting(zm, zt, w)} (worst {eq['max_abs_mag_err']:.0%} in |Z|, "
        f"{eq['max_abs_phase_deg']:.0f}° in phase): {why}."
    )
    if np.isfinite(zl).all():
        li = agreement(zm[ok], zl[ok])
        lines.append(
            f"Exact linear theory vs measurement: worst {li['max_abs_mag_err']:.1%} in |Z|, "
            f"{li['max_abs_phase_deg']:.1f}° in phase."
        )
    if ideal_loop and t_star <= T:
        lines.append(
            f"⚠️ But T = {T * 1e3:.0f} ms ≥ T* = {t_star * 1e3:.0f} ms: this ideal loop is unstable, so the "
            "'measured' values are a growing oscillation, not an impedance; lower T below T*."
        )
    if (~ok).any():
        lines.append(
            f"Diverged at ω = {', '.join(f'{x:.3g}' for x in w[~ok])} rad/s (not drawn): the closed loop "
            "is unstable with these settings."
        )
    return "  \n".join(lines)


# -------------------------------------------------------------------------------------------------- maps

MAP_KEYS = (
    "delay_s",
    "E0",
    "b",
    "reg_beta",
    "reg_alpha",
    "k_p",
    "k_f",
    "slave_kp",
    "slave_kd",
    "omega",
    "amplitude",
    "jitter_s",
    "loss",
    "Bm",
    "kb_beta1",
)
DEFAULT_RANGE = {
    "delay_s": (0.0, 0.3),
    "E0": (0.0, 20.0),
    "b": (5.0, 200.0),
    "reg_beta": (0.0, 1.0),
    "reg_alpha": (0.1, 1.0),
    "k_p": (0.2, 2.0),
    "k_f": (0.2, 4.0),
    "slave_kp": (0.0, 8000.0),
    "slave_kd": (0.0, 800.0),
    "omega": (0.5, 10.0),
    "amplitude": (0.2, 5.0),
    "jitter_s": (0.0, 0.02),
    "loss": (0.0, 0.5),
    "Bm": (0.0, 60.0),
    "kb_beta1": (10.0, 500.0),
}
MAP_DEFAULT = {"x": "delay_s", "y": "b", "n": 12, "duration_s": 5.0, "metric": "rmse_force"}
METRICS = (*MAP_METRICS, "rmse_position", "channel_energy_min")
MAX_N, MAX_DURATION, MAX_CELL_SECONDS = 40, 60.0, 12_000.0


def _unit(key: str) -> str:
    return FIELDS["E_m0" if key == "E0" else key].unit


def check_map(base: Params, x: tuple, y: tuple, duration_s: Any):
    """Axes and the validated grid (ParamError naming the field and its range, as ``maps.make_axis``), within
    the tab's limits: at most MAX_N cells per axis, runs of at most MAX_DURATION s, MAX_CELL_SECONDS in all."""
    ax, ay = make_axis(x, name="x"), make_axis(y, name="y")
    for a, name in ((ax, "x"), (ay, "y")):
        if a.n > MAX_N:
            raise ParamError(
                f"{name} axis {a.key}: N={a.n} refused here: allowed [1, {MAX_N}] in the live demo "
                "(use `wvc-sim map` for bigger maps)"
            )
    if isinstance(duration_s, bool) or not isinstance(duration_s, (int, float)):
        raise ParamError(f"duration_s={duration_s!r} refused: allowed (0, {MAX_DURATION:g}] s")
    check_value("duration_s", duration_s)
    if duration_s > MAX_DURATION:
        raise ParamError(f"duration_s={duration_s:g} refused here: allowed (0, {MAX_DURATION:g}] s in the live demo")
    if ax.n * ay.n * duration_s > MAX_CELL_SECONDS:
        raise ParamError(
            f"{ax.n} × {ay.n} cells × {duration_s:g} s = {ax.n * ay.n * duration_s:g} cell-seconds "
            f"refused: allowed at most {MAX_CELL_SECONDS:g} (a few seconds of compute)"
        )
    cell_params(base, ax, ay, duration_s)  # every cell validated now (cross-field checks too)
    return ax, ay


def _edges(v: np.ndarray) -> np.ndarray:
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5]) if v[0] == 0 else np.array([v[0] * 0.9, v[0] * 1.1])
    mid = (v[1:] + v[:-1]) / 2
    return np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])


def map_rgba(m: dict, metric: str, size: tuple[float, float] = (5.6, 4.3), dpi: int = 100) -> np.ndarray:
    """The map of one metric as an RGBA image (H, W, 4) uint8: heatmap with axes labels and a colour bar,
    diverged cells grey with a white ×."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure

    if metric not in m:
        raise ParamError(f"metric {metric!r} not in this map: allowed {', '.join(m['metrics'])}")
    fig = Figure(figsize=size, dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    xs, ys, div = np.asarray(m["x"], float), np.asarray(m["y"], float), np.asarray(m["diverged"], bool)
    z = np.ma.masked_where(div | ~np.isfinite(m[metric]), m[metric])
    pos = z.compressed()
    norm = LogNorm(pos.min(), pos.max()) if pos.size and np.all(pos > 0) and pos.max() / pos.min() > 100 else None
    ax.set_facecolor("0.6")
    im = ax.pcolormesh(_edges(xs), _edges(ys), z, shading="flat", cmap="viridis", norm=norm)
    unit = UNITS.get(metric, "")
    fig.colorbar(im, ax=ax, label=f"{metric} [{unit}]" if unit else metric)
    if div.any():
        gx, gy = np.meshgrid(xs, ys)
        ax.scatter(gx[div], gy[div], marker="x", c="white", s=max(8.0, 900.0 / max(xs.size, ys.size)), linewidths=1.2)
    for key, setter in ((m["x_key"], ax.set_xlabel), (m["y_key"], ax.set_ylabel)):
        setter(f"{key} [{_unit(key)}]" if _unit(key) else key)
    n_div = int(div.sum())
    ax.set_title(
        f"{LABELS.get(m['structure'], m['structure'])}: {metric}, {m['duration_s']:g} s runs\n"
        f"{n_div}/{div.size} diverged" + (" (grey ×)" if n_div else ""),
        fontsize=9,
    )
    fig.tight_layout()
    canvas.draw()
    return np.asarray(canvas.buffer_rgba()).copy()


def map_summary(m: dict, metric: str, wall_s: float) -> str:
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


# ------------------------------------------------------------------------------------------------- panel

FELT_HELP = (
    "Felt impedance Z = F'_md/ẋ_m at the master port, one lane per ω (f_h = A sin ωt), for the **current** "
    "structure and parameters, against Eq. 41 (k_p k_f e^(−iω2T) Z_e) and, for direct/WVT/WVC, the exact "
    "linear theory. Eq. 41 is exact only for the ideal case (direct with an ideal slave) and needs T < T* "
    "(132 ms for the paper's plant). The demo's 200 ms is past T*, so try T = 50 ms with direct and an ideal slave."
)
MAP_HELP = (
    "Sweep two parameters around the **current** set-up, one short offline run per cell (not the live sim). "
    "Grey × cells diverged (contact force past the force limit). Changing the metric redraws the last map."
)


class AnalysisPanel:
    """Widgets of the Analysis tab; built inside the tab by ``Ui``."""

    def __init__(self, gui: viser.GuiApi, ui):
        self.ui, self.runner = ui, ui.runner
        self._busy = threading.Lock()
        self._running = ""
        self.last_map: dict | None = None
        self.last_sweep: dict | None = None
        self.map_wall_s = self.sweep_wall_s = math.nan
        with gui.add_folder("Felt impedance"):
            gui.add_markdown(FELT_HELP)
            d = SWEEP_DEFAULT
            self.omega_lo = gui.add_number("ω from [rad/s]", d["omega_lo"], step=0.01)
            self.omega_hi = gui.add_number("ω to [rad/s]", d["omega_hi"], step=1.0)
            self.n_omega = gui.add_number("frequencies", d["n"], step=1)
            self.settle = gui.add_number("settle [s]", d["settle_s"], step=0.1)
            self.sweep_button = gui.add_button("Sweep felt impedance", icon=viser.Icon.WAVE_SINE)
            self.sweep_text = gui.add_markdown("")
            log = uplot.Scale(time=False, distr=3, log=10, auto=True)
            two = (np.array([1.0, 10.0]),) * 4
            series = (
                uplot.Series(label="ω [rad/s]"),
                uplot.Series(label="measured", stroke="#d62728", width=2.0),
                uplot.Series(label="Eq. 41", stroke="#1f77b4", width=1.5, dash=(6.0, 3.0)),
                uplot.Series(label="exact linear", stroke="#2ca02c", width=1.5, dash=(2.0, 2.0)),
            )
            self.mag_plot = gui.add_uplot(
                data=two,
                series=series,
                title="|Z_felt| [N s/m] vs ω (log-log)",
                scales={"x": log, "y": log},
                legend=uplot.Legend(show=True),
                aspect=1.6,
                visible=False,
            )
            self.phase_plot = gui.add_uplot(
                data=two,
                series=series,
                title="phase of Z_felt [deg] vs ω (log ω)",
                scales={"x": log, "y": uplot.Scale(auto=True)},
                legend=uplot.Legend(show=True),
                aspect=1.6,
                visible=False,
            )
        with gui.add_folder("Stability / transparency map"):
            gui.add_markdown(MAP_HELP)
            d = MAP_DEFAULT
            self.x_key = gui.add_dropdown("x parameter", MAP_KEYS, initial_value=d["x"])
            self.x_lo = gui.add_number("x from", DEFAULT_RANGE[d["x"]][0], step=0.001)
            self.x_hi = gui.add_number("x to", DEFAULT_RANGE[d["x"]][1], step=0.001)
            self.x_n = gui.add_number("x cells", d["n"], step=1)
            self.y_key = gui.add_dropdown("y parameter", MAP_KEYS, initial_value=d["y"])
            self.y_lo = gui.add_number("y from", DEFAULT_RANGE[d["y"]][0], step=0.001)
            self.y_hi = gui.add_number("y to", DEFAULT_RANGE[d["y"]][1], step=0.001)
            self.y_n = gui.add_number("y cells", d["n"], step=1)
            self.duration = gui.add_number("run length [s]", d["duration_s"], step=0.1)
            self.metric = gui.add_dropdown("metric", METRICS, initial_value=d["metric"])
            self.map_button = gui.add_button("Compute map", icon=viser.Icon.GRID_DOTS)
            self.map_text = gui.add_markdown("")
            self.map_image = gui.add_image(np.full((4, 4, 4), 255, np.uint8), format="png", visible=False)
        self.sweep_button.on_click(self._on_sweep)
        self.map_button.on_click(self._on_map)
        self.x_key.on_update(lambda e: self._on_key(e, self.x_key, self.x_lo, self.x_hi))
        self.y_key.on_update(lambda e: self._on_key(e, self.y_key, self.y_lo, self.y_hi))
        self.metric.on_update(self._on_metric)

    # --- callbacks (viser's worker threads) ---------------------------------------------------------------

    def _on_key(self, event, key, lo, hi) -> None:
        if event.client is None:
            return
        a, b = DEFAULT_RANGE[key.value]
        lo.value, hi.value = a, b

    def _on_metric(self, event) -> None:
        m = self.last_map
        if event.client is None or m is None:
            return
        self.map_image.image = map_rgba(m, self.metric.value)
        self.map_text.content = map_summary(m, self.metric.value, self.map_wall_s)

    def _refuse(self, client, title: str, message: str) -> None:
        if client is not None:
            client.add_notification(title, message, color="red", auto_close_seconds=8.0)

    def _on_sweep(self, event) -> None:
        try:
            omegas, settle = check_sweep(
                self.omega_lo.value, self.omega_hi.value, self.n_omega.value, self.settle.value
            )
            base, note = sweep_params(self.runner.snapshot.params)
        except ParamError as e:
            self._refuse(event.client, "Sweep refused", str(e))
            return
        what = f"felt impedance ({omegas.size} frequencies, {LABELS[base.structure]})"

        def compute():
            from wvc_sim.impedance import felt_impedance

            return felt_impedance(base, omegas, settle_s=settle, min_periods=SWEEP_MIN_PERIODS)

        self._run(event.client, what, compute, lambda res, wall: self.show_sweep(res, wall, note))

    def _on_map(self, event) -> None:
        base = self.runner.snapshot.params
        try:
            x = (self.x_key.value, self.x_lo.value, self.x_hi.value, self.x_n.value)
            y = (self.y_key.value, self.y_lo.value, self.y_hi.value, self.y_n.value)
            ax, ay = check_map(base, x, y, self.duration.value)
        except ParamError as e:
            self._refuse(event.client, "Map refused", str(e))
            return
        duration = float(self.duration.value)
        what = f"map ({ax.n} × {ay.n} cells of {duration:g} s, {LABELS[base.structure]})"

        def compute():
            return compute_map(base, ax, ay, duration_s=duration, metric_keys=METRICS)

        self._run(event.client, what, compute, self.show_map)

    def _run(self, client, what: str, compute: Callable[[], Any], show: Callable[[Any, float], str]) -> bool:
        """Start ``compute`` in a worker thread unless one is running; ``show`` puts the result in the widgets."""
        if not self._busy.acquire(blocking=False):
            self._refuse(
                client,
                "Busy",
                f"the {self._running} is still computing; one analysis at a time "
                "(the cores are shared with the 1 kHz simulation)",
            )
            return False
        self._running = what
        note = None
        if client is not None:
            note = client.add_notification(
                f"Computing {what}…",
                "in a worker thread; the live sim keeps running",
                loading=True,
                with_close_button=False,
            )

        def work() -> None:
            t0 = time.perf_counter()
            try:
                result = compute()
                text = show(result, time.perf_counter() - t0)
                title, color = f"Done: {what}", "green"
            except Exception as e:
                text, title, color = f"{type(e).__name__}: {e}", f"Failed: {what}", "red"
            finally:
                self._running = ""
                self._busy.release()
            if note is not None:
                note.remove()
                client.add_notification(title, text, color=color, auto_close_seconds=6.0)

        threading.Thread(target=work, name="wvc-analysis", daemon=True).start()
        return True

    @property
    def busy(self) -> bool:
        return self._busy.locked()

    # --- results (worker thread) -----------------------------------------------------------------------------

    def show_sweep(self, res: dict, wall_s: float, note: str = "") -> str:
        w = res["omega"]
        with np.errstate(invalid="ignore"):
            mags = [np.abs(res[k]).astype(np.float64) for k in ("Z_measured", "Z_theory", "Z_linear")]
        phases = [a.astype(np.float64) for a in phase_deg(res)]
        self.mag_plot.data = (w.astype(np.float64), *mags)
        self.phase_plot.data = (w.astype(np.float64), *phases)
        self.mag_plot.visible = self.phase_plot.visible = True
        self.last_sweep, self.sweep_wall_s = res, wall_s
        text = (
            f"Swept {w.size} frequencies ({w[0]:.3g}–{w[-1]:.3g} rad/s, {res['duration_s']:.1f} s runs) in "
            f"{wall_s:.2f} s{'; ' + note if note else '.'}\n\n" + impedance_summary(res)
        )
        self.sweep_text.content = text
        return text.split("\n\n", 1)[0]

    def show_map(self, m: dict, wall_s: float) -> str:
        self.last_map, self.map_wall_s = m, wall_s
        metric = self.metric.value
        self.map_image.image = map_rgba(m, metric)
        self.map_image.visible = True
        text = map_summary(m, metric, wall_s)
        self.map_text.content = text
        return text.split("  \n", 1)[0]
