"""The Analysis tab: the felt-impedance sweep (paper §4.2.2, Eq. 41), stability/transparency maps and the
regulator tuner, for the live session's current parameters. The physics and its text are the library's
(``wvc_sim.impedance``, ``wvc_sim.maps``, ``wvc_sim.tune``); this module is the UI.

Live: with "recompute as you edit" on, editing an input of the map or the sweep, or changing the live sim's
parameters in another tab, recomputes the current analysis (the one last asked for) after a quiet
``DEBOUNCE_S``; the previous result stays drawn until the new one is ready, and a newer request supersedes a
pending older one (``Latest``). The buttons ask at once.

Where it runs: viser's callbacks only validate and queue. One dispatcher thread hands each job to one worker
process (``analysis_jobs``: the compiled batch and matplotlib hold the GIL, so in this process they would stall
the page's server; the 1 kHz sim has its own process), one job at a time on one core, and puts the results into
the shared widgets, so every tab sees them.
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser
import viser.uplot as uplot

from wvc_sim.impedance import SWEEP_DEFAULT, check_sweep, sweep_params
from wvc_sim.maps import MAP_METRICS, cell_params, make_axis
from wvc_sim.params import ParamError, Params, check_value
from wvc_sim.structures import LABELS
from wvc_sim.tune import DEFAULT_BOUNDS

from . import analysis_jobs as jobs

log = logging.getLogger("wvc_demo")
DEBOUNCE_S = 0.3
"""Quiet time after the last edit before a live recompute starts."""
JOB_TIMEOUT_S = 120.0
PRESTART_S = 10.0
"""The worker process starts this long after the first page connected (``Latest.arm``), or at the first job: past
the page's first build and the sim's load of its compiled loops (``realtime.compiling.LOAD_AFTER_S``), which it
would slow on two cores."""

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


# ------------------------------------------------------------------------------------------- dispatcher


@dataclass
class Request:
    kind: str  # "map", "render", "sweep", "tune"
    what: str  # for the notifications: "map (12 × 12 cells of 5 s, WVC)"
    job: Callable
    args: tuple
    show: Callable[[dict], str]  # puts the job's result into the widgets; returns the result line
    client: Any = None  # the clicking client (notifications), None for a live recompute
    due: float = 0.0


class Latest:
    """Latest wins: at most one pending request per kind (a newer one replaces it), run one at a time in a worker
    process (started ``PRESTART_S`` after ``arm`` or at the first job, warmed by ``analysis_jobs.warm``) from
    one dispatcher thread. A pending entry is a builder of its request, called when it is due (``defer``).
    ``idle`` is called about every ``DEBOUNCE_S`` while nothing is pending (the panel watches the live
    parameters there)."""

    def __init__(self, idle: Callable[[], None], worker: Worker | None = None):
        self._cv = threading.Condition()
        self.worker, self._own_worker = (worker, False) if worker is not None else (Worker(), True)
        self._pending: dict[str, tuple[float, Callable[[], Request | None]]] = {}  # kind -> (due, build)
        self._building = False
        self._idle = idle
        self._closed = False
        self.running: Request | None = None
        self.done = 0  # jobs finished (shown or failed)
        self.timing = {"waited_s": math.nan, "job_s": math.nan, "show_s": math.nan}  # of the last job
        self._prestart = math.inf  # armed by ``arm`` (a page connected)
        self._thread = threading.Thread(target=self._loop, name="wvc-analysis", daemon=True)
        self._thread.start()

    def arm(self) -> None:
        """Start the worker process ``PRESTART_S`` from now (if not started by then), so that the first analysis
        finds it warm. Called when a page connects: a headless demo never starts it."""
        self._prestart = min(self._prestart, time.monotonic() + PRESTART_S)

    def request(self, r: Request, delay_s: float = 0.0) -> None:
        self.defer(r.kind, lambda: r, delay_s)

    def defer(self, kind: str, build: Callable[[], Request | None], delay_s: float = 0.0) -> None:
        """Queue ``build`` as the pending ``kind`` (replacing the one there), called in the dispatcher when due
        (None: nothing to run). A request built from the widgets then reads them as they are when it runs, not
        as they were when an edit's callback ran: viser runs callbacks in a thread pool, so two quick edits'
        callbacks can finish out of order, and the older values would then win."""
        with self._cv:
            self._pending[kind] = (time.monotonic() + delay_s, build)
            self._cv.notify()

    @property
    def busy(self) -> bool:
        return self.running is not None or self._building or bool(self._pending)

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify()
        if self._own_worker:
            self.worker.close()

    def _next(self) -> Request | None:
        with self._cv:
            while not self._closed:
                now = time.monotonic()
                due = [(d, kind) for kind, (d, _) in self._pending.items() if d <= now]
                if due:
                    d, kind = min(due)
                    _, build = self._pending.pop(kind)
                    r = self._build(build)
                    if r is not None:
                        r.due, self.running = d, r
                    self._building = False  # cleared after ``running`` is set: ``busy`` never reads False between
                    if r is None:
                        continue
                    return r
                wait = min((d - now for d, _ in self._pending.values()), default=DEBOUNCE_S)
                self._cv.wait(wait)
                if not self._pending:
                    self._cv.release()
                    try:
                        self._idle()
                        if not self.worker.started and time.monotonic() > self._prestart:
                            self.worker.start()  # the first analysis then finds its worker warm
                    finally:
                        self._cv.acquire()
        return None

    def _build(self, build: Callable[[], Request | None]) -> Request | None:
        """``build()`` outside the lock (busy meanwhile); one that raises is logged and skipped."""
        self._building = True
        self._cv.release()
        try:
            return build()
        except Exception:
            log.exception("an analysis request could not be built (the dispatcher goes on)")
            return None
        finally:
            self._cv.acquire()

    def _loop(self) -> None:
        while (r := self._next()) is not None:
            note = None
            if r.client is not None:
                note = r.client.add_notification(
                    f"Computing {r.what}…",
                    "in a worker process; the live sim keeps running",
                    loading=True,
                    with_close_button=False,
                )
            t0 = time.monotonic()
            try:
                out = self._submit(r).result(timeout=JOB_TIMEOUT_S)
                t1 = time.monotonic()
                text = r.show(out)
                self.timing = {"waited_s": t0 - r.due, "job_s": t1 - t0, "show_s": time.monotonic() - t1}
                title, color = f"Done: {r.what}", "green"
            except Exception as e:  # shown, never raised into the dispatcher
                text, title, color = f"{type(e).__name__}: {e}", f"Failed: {r.what}", "red"
            finally:
                self.running = None
                self.done += 1
            if note is not None:
                note.remove()
                r.client.add_notification(title, text, color=color, auto_close_seconds=6.0)

    def _submit(self, r: Request):
        return self.worker.submit(r.job, *r.args)


class Worker:
    """The one worker process of the analysis jobs (``analysis_jobs``, warmed at its start), started at ``start``
    or at the first job, and started again once if it died. A lab's panels share one (any thread)."""

    def __init__(self) -> None:
        self._pool: ProcessPoolExecutor | None = None
        self._lock = threading.Lock()

    @property
    def started(self) -> bool:
        return self._pool is not None

    def start(self) -> None:
        with self._lock:
            if self._pool is None:
                ctx = multiprocessing.get_context("spawn")
                self._pool = ProcessPoolExecutor(1, mp_context=ctx, initializer=jobs.warm)
                self._pool.submit(int)  # starts the process (and its warm-up) now, not at the first job

    def submit(self, job: Callable, *args):
        for attempt in (0, 1):
            self.start()
            try:
                return self._pool.submit(job, *args)
            except BrokenProcessPool:  # the worker died (killed, out of memory): a new one, once
                with self._lock:
                    self._pool = None
                if attempt:
                    raise
        raise AssertionError("unreachable")

    def close(self) -> None:
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)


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
LIVE_HELP = (
    "With *recompute as you edit* on, the map or sweep you last asked for follows your edits here and the live "
    "parameters of the other tabs (after a short pause); the last result stays drawn until the new one is ready."
)
TUNE_HELP = (
    "The regulator settings (β, E'(0), and b if ticked) with the lowest force RMSE for the **current** delay, "
    "tissue and operator input, among those that do not diverge and keep the *energy rule*: by default the paper's "
    "own accounting (the reservoirs never negative, Eqs. 23–24, and the channel generating no more than they "
    "were allowed, Eq. 11), or at most the allowance in J. Differential evolution over batches of candidate runs "
    "(`wvc-sim tune`); *flat* gives each parameter's range within 5 % of the optimum; a *degenerate* optimum (the "
    "compensation effectively off) is named, with its cost against the paper's choice."
)
TUNE_RULES = ("the paper's accounting", "at most the allowance")  # wvc-sim tune without / with --max-energy
TUNE_DEFAULT = {"duration_s": 10.0, "rule": TUNE_RULES[0], "max_energy": 1.0}


class AnalysisPanel:
    """Widgets of the Analysis tab; built inside the tab by ``Ui``."""

    def __init__(self, gui: viser.GuiApi, ui):
        self.ui, self.runner = ui, ui.runner
        self.last_map: dict | None = None
        self.last_sweep: dict | None = None
        self.last_tune: dict | None = None
        self.map_wall_s = self.sweep_wall_s = math.nan
        self.current: str | None = None  # "map" or "sweep": what a live recompute recomputes
        self._base: Params | None = None  # the live parameters the current analysis was computed for
        self.jobs = Latest(self._watch, ui.worker)
        if ui.api is ui.server:  # the shared panel: armed when a page connects (a headless demo never starts it)
            ui.server.on_client_connect(lambda client: self.jobs.arm())
        else:  # one page's panel: it is connected
            self.jobs.arm()
        self.live = gui.add_checkbox("recompute as you edit", True, hint=LIVE_HELP)
        self.status = gui.add_markdown("")
        with gui.add_folder("Felt impedance"):
            self._add_sweep(gui)
        with gui.add_folder("Stability / transparency map"):
            self._add_map(gui)
        with gui.add_folder("Regulator tuner"):
            self._add_tuner(gui)
        self.sweep_button.on_click(lambda e: self._sweep(e.client, 0.0))
        self.map_button.on_click(lambda e: self._map(e.client, 0.0))
        self.tune_button.on_click(self._on_tune)
        self.apply_button.on_click(self._on_apply)
        self.x_key.on_update(lambda e: self._on_key(e, self.x_key, self.x_lo, self.x_hi))
        self.y_key.on_update(lambda e: self._on_key(e, self.y_key, self.y_lo, self.y_hi))
        for h in (self.x_lo, self.x_hi, self.x_n, self.y_lo, self.y_hi, self.y_n, self.duration):
            h.on_update(lambda e: self._on_edit(e, "map"))
        for h in (self.omega_lo, self.omega_hi, self.n_omega, self.settle):
            h.on_update(lambda e: self._on_edit(e, "sweep"))
        self.metric.on_update(self._on_metric)

    def _add_sweep(self, gui: viser.GuiApi) -> None:
        """The felt-impedance sweep's controls and its two plots (magnitude, phase)."""
        gui.add_markdown(FELT_HELP)
        d = SWEEP_DEFAULT
        self.omega_lo = gui.add_number("ω from [rad/s]", d["omega_lo"], step=0.01)
        self.omega_hi = gui.add_number("ω to [rad/s]", d["omega_hi"], step=1.0)
        self.n_omega = gui.add_slider("frequencies", min=2, max=40, step=1, initial_value=d["n"])
        self.settle = gui.add_number("settle [s]", d["settle_s"], step=0.1)
        self.sweep_button = gui.add_button("Sweep felt impedance", icon=viser.Icon.WAVE_SINE)
        self.sweep_text = gui.add_markdown("")
        log_scale = uplot.Scale(time=False, distr=3, log=10, auto=True)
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
            scales={"x": log_scale, "y": log_scale},
            legend=uplot.Legend(show=True),
            aspect=1.6,
            visible=False,
        )
        self.phase_plot = gui.add_uplot(
            data=two,
            series=series,
            title="phase of Z_felt [deg] vs ω (log ω)",
            scales={"x": log_scale, "y": uplot.Scale(auto=True)},
            legend=uplot.Legend(show=True),
            aspect=1.6,
            visible=False,
        )

    def _add_map(self, gui: viser.GuiApi) -> None:
        """The stability / transparency map's axes, run length, metric and image."""
        gui.add_markdown(MAP_HELP)
        d = MAP_DEFAULT
        self.x_key = gui.add_dropdown("x parameter", MAP_KEYS, initial_value=d["x"])
        self.x_lo = gui.add_number("x from", DEFAULT_RANGE[d["x"]][0], step=0.001)
        self.x_hi = gui.add_number("x to", DEFAULT_RANGE[d["x"]][1], step=0.001)
        self.x_n = gui.add_slider("x cells", min=1, max=MAX_N, step=1, initial_value=d["n"])
        self.y_key = gui.add_dropdown("y parameter", MAP_KEYS, initial_value=d["y"])
        self.y_lo = gui.add_number("y from", DEFAULT_RANGE[d["y"]][0], step=0.001)
        self.y_hi = gui.add_number("y to", DEFAULT_RANGE[d["y"]][1], step=0.001)
        self.y_n = gui.add_slider("y cells", min=1, max=MAX_N, step=1, initial_value=d["n"])
        self.duration = gui.add_slider("run length [s]", min=0.5, max=30.0, step=0.5, initial_value=d["duration_s"])
        self.metric = gui.add_dropdown("metric", METRICS, initial_value=d["metric"])
        self.map_button = gui.add_button("Compute map", icon=viser.Icon.GRID_DOTS)
        self.map_text = gui.add_markdown("")
        self.map_image = gui.add_image(np.full((4, 4, 4), 255, np.uint8), format="png", visible=False)

    def _add_tuner(self, gui: viser.GuiApi) -> None:
        """The regulator tuner's run length, energy rule and buttons."""
        gui.add_markdown(TUNE_HELP)
        self.tune_duration = gui.add_number("tune run length [s]", TUNE_DEFAULT["duration_s"], step=1.0)
        self.tune_rule = gui.add_dropdown("energy rule", TUNE_RULES, initial_value=TUNE_DEFAULT["rule"])
        self.tune_energy = gui.add_number("energy allowance [J]", TUNE_DEFAULT["max_energy"], step=0.01, visible=False)
        self.tune_rule.on_update(lambda _: setattr(self.tune_energy, "visible", self._max_energy_rule))
        self.tune_b = gui.add_checkbox("tune b too", False)
        self.tune_button = gui.add_button("Tune regulator", icon=viser.Icon.ADJUSTMENTS)
        self.tune_text = gui.add_markdown("")
        self.apply_button = gui.add_button("Apply the optimum to the sim", visible=False)

    def close(self) -> None:
        self.jobs.close()

    @property
    def busy(self) -> bool:
        return self.jobs.busy

    # --- callbacks (viser's worker threads: validate and queue only) -------------------------------------

    def _on_key(self, event, key, lo, hi) -> None:
        if event.client is None:
            return
        lo.value, hi.value = DEFAULT_RANGE[key.value]
        self._on_edit(event, "map")

    def _on_edit(self, event, kind: str) -> None:
        if event.client is None or not self.live.value:
            return
        (self._map if kind == "map" else self._sweep)(event.client, DEBOUNCE_S, live=True)

    def _on_metric(self, event) -> None:
        m = self.last_map
        if event.client is None or m is None:
            return
        r = Request(
            "render",
            f"map of {self.metric.value}",
            jobs.render_job,
            (m, self.metric.value, self.map_wall_s),
            self._show_render,
        )
        self.jobs.request(r)

    def _refuse(self, client, title: str, message: str) -> None:
        if client is not None:
            client.add_notification(title, message, color="red", auto_close_seconds=8.0)

    def _sweep(self, client, delay_s: float, live: bool = False) -> None:
        """Queue the sweep of the widgets' values as they are in ``delay_s`` (refused: told to ``client``)."""
        self.jobs.defer("sweep", lambda: self._sweep_request(client, live), delay_s)

    def _sweep_request(self, client, live: bool) -> Request | None:
        try:
            omegas, settle = check_sweep(
                self.omega_lo.value, self.omega_hi.value, self.n_omega.value, self.settle.value
            )
            base, note = sweep_params(self.runner.snapshot.params)
        except ParamError as e:
            self._refuse(client, "Sweep refused", str(e))
            return None
        self.current, self._base = "sweep", self.runner.snapshot.params
        what = f"felt impedance ({omegas.size} frequencies, {LABELS[base.structure]})"
        return Request(
            "sweep",
            what,
            jobs.sweep_job,
            (base, omegas, settle),
            lambda out: self.show_sweep(out, note),
            None if live else client,
        )

    def _map(self, client, delay_s: float, live: bool = False) -> None:
        """Queue the map of the widgets' values as they are in ``delay_s`` (refused: told to ``client``)."""
        self.jobs.defer("map", lambda: self._map_request(client, live), delay_s)

    def _map_request(self, client, live: bool) -> Request | None:
        base = self.runner.snapshot.params
        try:
            x = (self.x_key.value, self.x_lo.value, self.x_hi.value, self.x_n.value)
            y = (self.y_key.value, self.y_lo.value, self.y_hi.value, self.y_n.value)
            ax, ay = check_map(base, x, y, self.duration.value)
        except ParamError as e:
            self._refuse(client, "Map refused", str(e))
            return None
        self.current, self._base = "map", base
        duration = float(self.duration.value)
        what = f"map ({ax.n} × {ay.n} cells of {duration:g} s, {LABELS[base.structure]})"
        args = (base, ax, ay, duration, METRICS, self.metric.value)
        return Request("map", what, jobs.map_job, args, self.show_map, None if live else client)

    def _on_tune(self, event) -> None:
        base = self.runner.snapshot.params
        try:
            duration, energy = self.tune_duration.value, self.tune_energy.value
            for name, v, lo, hi in (("tune run length", duration, 0.5, 60.0), ("energy allowance", energy, 0.0, 1e3)):
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
                    raise ParamError(f"{name}={v!r} refused: allowed [{lo:g}, {hi:g}]")
            bounds = [(k, *v) for k, v in DEFAULT_BOUNDS.items() if k != "b" or self.tune_b.value]
            check_value("duration_s", float(duration))
        except ParamError as e:
            self._refuse(event.client, "Tune refused", str(e))
            return
        what = f"tuning ({', '.join(k for k, *_ in bounds)}, T = {base.delay_s * 1e3:g} ms, {LABELS[base.structure]})"
        args = (base, bounds, float(duration), float(energy) if self._max_energy_rule else None)
        self.jobs.request(Request("tune", what, jobs.tune_job, args, self.show_tune, event.client))

    @property
    def _max_energy_rule(self) -> bool:
        """The tuner's rule is "at most the allowance" (``--max-energy``), not the paper's accounting."""
        return self.tune_rule.value == TUNE_RULES[1]

    def _on_apply(self, event) -> None:
        t = self.last_tune
        if t is None or not t["feasible"]:
            self._refuse(event.client, "Nothing to apply", "no feasible optimum: tune first")
            return
        changes = {k: v for k, v in t["best"].items() if k != "E0"}
        if "E0" in t["best"]:
            changes |= {"E_m0": t["best"]["E0"], "E_s0": t["best"]["E0"]}
        self.ui._submit(event.client, None, changes)

    def _watch(self) -> None:
        """Dispatcher thread, while idle: the live parameters changed since the current analysis: recompute it."""
        if not self.live.value or self.current is None or self.jobs.running is not None:
            return
        p = self.runner.snapshot.params
        if p != self._base:
            self._base = p  # once per change, even when the new parameters make the analysis refused
            (self._map if self.current == "map" else self._sweep)(None, DEBOUNCE_S, live=True)

    # --- results (dispatcher thread) -------------------------------------------------------------------------

    def show_sweep(self, out: dict, note: str = "") -> str:
        res, wall_s = out["res"], out["wall_s"]
        w = res["omega"].astype(np.float64)
        self.mag_plot.data = (w, *out["mags"])
        self.phase_plot.data = (w, *out["phases"])
        self.mag_plot.visible = self.phase_plot.visible = True
        self.last_sweep, self.sweep_wall_s = res, wall_s
        text = (
            f"Swept {w.size} frequencies ({w[0]:.3g}–{w[-1]:.3g} rad/s, {res['duration_s']:.1f} s runs) in "
            f"{wall_s:.2f} s{'; ' + note if note else '.'}\n\n" + out["summary"]
        )
        self.sweep_text.content = text
        return text.split("\n\n", 1)[0]

    def show_map(self, out: dict) -> str:
        self.last_map, self.map_wall_s = out["map"], out["wall_s"]
        if out["metric"] != self.metric.value:  # the metric changed while the map was computing
            args = (out["map"], self.metric.value, out["wall_s"])
            self.jobs.request(
                Request("render", f"map of {self.metric.value}", jobs.render_job, args, self._show_render)
            )
        return self._show_render(out)

    def _show_render(self, out: dict) -> str:
        self.map_image.image = out["image"]
        self.map_image.visible = True
        self.map_text.content = out["text"]
        return out["text"].split("  \n", 1)[0]

    def show_tune(self, out: dict) -> str:
        self.last_tune = out
        self.tune_text.content = "  \n".join(out["lines"])
        self.apply_button.visible = bool(out["feasible"])
        return out["lines"][0]
