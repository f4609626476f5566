"""The control panel: operator input, method and plant parameters, session controls and indicators.

Callbacks only validate and build commands for the runner; the sim thread applies them between steps.
Widgets live in ``server.gui`` (shared by every tab); ``sync`` writes the applied parameters back into them,
so tabs stay in step and a refused entry snaps back to the value the simulation kept.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import viser

from wvc_sim.catalog import PREDICTS, RESERVOIRS
from wvc_sim.explain import passivity_note
from wvc_sim.params import (
    FIELDS,
    RECONSTRUCTED,
    ParamError,
    Params,
    condition_notes,
    parse_value,
    restarts_channel,
    scaling,
)
from wvc_sim.presets import make_params, preset_names
from wvc_sim.realtime import Pause, Reset, Resume, Runner
from wvc_sim.signals import INDEX
from wvc_sim.stability import energy_line
from wvc_sim.structures import LABELS

from .analysis import AnalysisPanel
from .compare import ComparePanel
from .guard import Guard, quote
from .lesson import LessonPanel
from .network import NetworkPanel
from .plots import Plots
from .record import RecordPanel
from .scene import Scene

SLIDER_MODE = {"amplitude": 0.0, "hand_k": 200.0, "hand_b": 5.0}
"""Operator as a hand impedance pulling the master to the slider (or the dragged marker) target hand_x."""
DEMO_PRESET = "paper_fig20_scaled_0p5_2"
MODES = ("scripted sinusoid", "hand position (slider / drag)")
RATES = ("0.1×", "0.25×", "0.5×", "1×", "2×", "5×", "10×")
_BY_LABEL = {v: k for k, v in LABELS.items()}
log = logging.getLogger(__name__)


def _log_error(done: Future) -> None:
    if done.exception() is not None:
        log.error("an input's callback failed", exc_info=done.exception())


MID_RUN = (
    "**What a change does mid-run.** Gains, scales, b, the plant and the operator take effect at the next "
    "1 ms step, keeping the state. A new **structure** or **delay** (either way) restarts the channel: the delay lines "
    "empty and both reservoirs refill to E'(0). E'_m(0), E'_s(0) are used at the next reset or restart."
)


def panel_label(structure: str) -> str:
    """The panel's title: the structure running (short: the panel's header is one line)."""
    return f"wvc-sim: {LABELS[structure]}"


def restart_note(before: Params, after: Params, changes: dict[str, Any]) -> str | None:
    """What the "Channel restarted" notification says, if going from before to after restarts the channel by the
    library's rule (``params.restarts_channel``: a new structure, or a new delay in steps either way); else None."""
    if not restarts_channel(before, after):
        return None
    new = [k for k, v in changes.items() if v != getattr(before, k)]
    return (
        f"New {' and '.join(new)}: the delay lines were emptied and the reservoirs refilled to "
        f"E'_m(0) = {after.E_m0:g} J, E'_s(0) = {after.E_s0:g} J; the plant keeps its state."
    )


def _num(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ParamError(f"{v!r} is not a number")
    return float(v)


ASKED_S = 2.0
"""How long ``Ui.sync`` leaves a widget as a page set it, waiting for the sim to apply it (a few ms, normally):
past it (a change a Reset or a preset superseded) the widget shows what the sim runs."""

LOOPS = {  # what the status line says of the loops the sim steps with (``realtime.compiling``)
    "compiled": "",
    "compiling": "  \n**Compiling** the simulation loops for this machine (first start, about a minute): the sim runs "
    "the same equations as plain Python meanwhile. Ghosts, maps and the tuner may be slow until then.",
    "loading": "  \n**Loading** the compiled simulation loops: the sim runs as plain Python meanwhile.",
    "failed": "  \n⚠️ The compiled loops could not be loaded: the sim runs as plain Python (slower, the same doubles).",
    "cached": "  \nThe simulation loops are compiled for the next start; with a master device this session stays on "
    "plain Python (a load would stall the force loop for up to ~50 ms).",
}
"""Every message but the compiled one says "plain Python" (what ``tests.benchmarks.measure start`` waits to go)."""


def status_line(snap) -> str:
    """The Session folder's first line: structure, the session clock (``realtime.clock``: t and the step since the
    last Reset, the run from the second on), the state, and what the loops wait for (``LOOPS``)."""
    state = "paused" if snap.paused else f"running at {snap.rate:g}×"
    if snap.diverged:
        state = f"⛔ **diverged** ({snap.diverged}) — press Reset"
    run = f" · run {snap.run}" if snap.run > 1 else ""
    head = f"**{LABELS[snap.params.structure]}** · t = {snap.sim_time:.1f} s · {state} · step {snap.k}{run}"
    dev, lost = snap.device, ""
    if dev is not None and dev.address is None and dev.fault:
        lost = f"  \n⚠️ **device lost**: {dev.fault}; the session paused, the force went to 0"
    return head + LOOPS[snap.loops] + lost


def device_line(dev) -> str:
    """The Operator tab's first line: who the master is with a device port (``Snapshot.device``), and its counters."""
    if dev is None:
        return ""
    if dev.address is None:
        return (
            f"no master device: waiting on UDP port {dev.port} (docs/device.md); the operator below drives the "
            "master" + (f". Last device: {dev.fault}." if dev.fault else "")
        )
    dropped = dev.malformed + dev.oversized + dev.out_of_order
    return (
        f"**Master device** {dev.address} is the master: the operator below is set aside. {dev.received} samples, "
        f"{dev.answered} answered, {dropped} dropped, {dev.refused} refused; port energy W = {dev.energy:+.4f} J"
    )


class Ui:
    """Builds the panel; ``sync`` and ``refresh`` are called by the publisher thread."""

    def __init__(
        self,
        server: viser.ViserServer,
        runner: Runner,
        scene: Scene,
        recordings_dir: str = "recordings",
        guard: Guard | None = None,
        layout: str = "default",
        api=None,
        worker=None,
    ):
        self.server, self.runner, self.scene = server, runner, scene
        self.api = server if api is None else api  # whose panel: the server's (every page) or one client's
        self.worker = worker  # the analysis worker of a lab's panels (None: the panel's own)
        self.guard = guard or Guard("127.0.0.1")
        self._bound: list[tuple[Any, str, Callable[[Any], Any]]] = []
        self._asked: dict[str, tuple[Any, float]] = {}  # field -> (value a page set, until when ``sync`` waits)
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="wvc-ui")  # bound inputs, in order
        self.shown: Params | None = None
        self._sine_amp = runner.initial_params.amplitude or 1.0
        self.drag_time = 0.0
        gui = self.gui = self.api.gui
        # The panel beside the 3-D view, not over it: the view renders only the pixels a user sees (docs/live-page.md,
        # "What a render drew that no one saw") and the tissue is not under the panel's edge.
        gui.configure_theme(control_width="large", dark_mode=False, show_logo=False, show_share_button=False)
        gui.main_panel.dock_right()
        self.lesson = LessonPanel(gui, runner, layout)  # its caption first: at the top for every viewer
        open_folders = layout != "presenter"  # a projector's 720 px: closed, so the Plots tab shows below them
        with gui.add_folder("Session", expand_by_default=open_folders):
            self.status = gui.add_markdown("")
            self.pause = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
            self.reset = gui.add_button("Reset", color="red", icon=viser.Icon.REFRESH)
            self.rate = gui.add_button_group("Real-time factor", RATES)
            names = preset_names()
            start = DEMO_PRESET if DEMO_PRESET in names else None  # the set-up the demo starts in
            self.preset = gui.add_dropdown("Preset", names or ("(none)",), initial_value=start, disabled=not names)
            self.load = gui.add_button("Load preset (resets)", disabled=not names)
        with gui.add_folder("Record (rerun)", expand_by_default=open_folders):
            self.record = RecordPanel(gui, runner, recordings_dir)
        tabs = self.tabs = gui.add_tab_group()  # a lab's teacher gets one more tab (``lab.ClassTab``)
        with tabs.add_tab("Plots", viser.Icon.CHART_LINE):
            self.plots = Plots(gui)
        with tabs.add_tab("Method", viser.Icon.ADJUSTMENTS):
            self._add_method(gui)
        with tabs.add_tab("Operator", viser.Icon.HAND_FINGER):
            self._add_operator(gui)
        with tabs.add_tab("Plant", viser.Icon.SETTINGS):
            self._add_plant(gui)
        with tabs.add_tab("Any field", viser.Icon.TERMINAL):
            self.expert = gui.add_text("KEY=VALUE", "")
            self.apply_expert = gui.add_button("Apply")
            gui.add_markdown("Any parameter by name, e.g. `Bm=20` or `tdpa_eps=1e-5`; fields: " + ", ".join(FIELDS))
        with tabs.add_tab("Network", viser.Icon.NETWORK):
            self.network = NetworkPanel(gui, self)
        with tabs.add_tab("Analysis", viser.Icon.CHART_DOTS):
            self.analysis = AnalysisPanel(gui, self)
        with tabs.add_tab("Compare", viser.Icon.LAYOUT_COLUMNS):
            self.compare = ComparePanel(gui, runner)
        with tabs.add_tab("Lesson", viser.Icon.SCHOOL):
            self.lesson.add_controls(gui)

        self._bind_fields()
        self._connect(scene)

    def _add_method(self, gui) -> None:
        """The Method tab: the structure, the scales k_p, k_f and their conditions, the regulator, the channel."""
        self.structure = gui.add_dropdown("Structure", tuple(LABELS.values()))
        self.structure_note = gui.add_markdown("")
        self.k_p = gui.add_slider("k_p (motion scale)", min=0.0, max=2.0, step=0.01, initial_value=0.5)
        self.k_f = gui.add_slider("k_f (force scale)", min=0.0, max=25.0, step=0.05, initial_value=2.0)
        self.indicators = gui.add_markdown("")
        with gui.add_folder("WVC regulator") as self.regulator:  # shown for WVC only (``_follow_structure``)
            self.reg_alpha = gui.add_number("α (gain cap)", 1.0, step=0.01)
            self.reg_beta = gui.add_number("β [1/J]", 0.2, step=0.01)
            self.E_m0 = gui.add_number("E'_m(0) [J]", 10.0, step=1.0)
            self.E_s0 = gui.add_number("E'_s(0) [J]", 10.0, step=1.0)
        with gui.add_folder("Predictor's tissue model") as self.predictor:  # wvc_predict only (``_follow_structure``)
            self.model_stiffness = gui.add_number("stiffness β₁ × (to the truth)", 1.0, step=0.05)
            self.model_damping = gui.add_number("damping α₁ × (to the truth)", 1.0, step=0.05)
        with gui.add_folder("Channel"):
            self.b = gui.add_number("b wave impedance [N s/m]", 40.0, step=1.0)
            self.delay = gui.add_number("delay T one way [ms]", 200.0, step=10.0)
        gui.add_markdown(MID_RUN)

    def _add_operator(self, gui) -> None:
        """The Operator tab: who drives the master (slider, sinusoid, hand target, force) and how."""
        self.device = gui.add_markdown(device_line(self.runner.snapshot.device))
        self.mode = gui.add_dropdown("Operator", MODES)
        self.amplitude = gui.add_slider("sinusoid amplitude [N]", min=0.0, max=5.0, step=0.05, initial_value=1.0)
        self.omega = gui.add_slider("sinusoid ω [rad/s]", min=0.0, max=20.0, step=0.1, initial_value=1.0)
        self.hand_x = gui.add_slider("hand target [mm]", min=-50.0, max=50.0, step=0.5, initial_value=0.0)
        self.f_bias = gui.add_slider("hand force [N]", min=-10.0, max=10.0, step=0.1, initial_value=0.0)
        gui.add_markdown(
            "The hand target and the yellow marker beside the master (drag it up/down in 3-D) pull the "
            "master through a hand impedance (200 N/m, 5 N s/m), low-passed in the sim. The force slider adds "
            "a constant push. Positive = into the tissue (down)."
        )

    def _add_plant(self, gui) -> None:
        """The Plant tab: the slave's PD gains, the ideal slave, the contact and the force limit."""
        self.slave_kp = gui.add_number("slave PD K_p [N/m]", 4000.0, step=100.0)
        self.slave_kd = gui.add_number("slave PD K_d [N s/m]", 400.0, step=10.0)
        self.ideal = gui.add_checkbox("ideal slave (follows x_sd)", False)
        self.contact = gui.add_dropdown("contact", FIELDS["contact"].choices)
        self.surface = gui.add_slider("surface (unilateral) [mm]", min=-20.0, max=20.0, step=0.5, initial_value=0.0)
        self.force_limit = gui.add_number("force limit (diverged past) [N]", 100.0, step=10.0)

    def _bind_fields(self) -> None:
        """Each widget to its ``Params`` field, with the conversions both ways (ms shown, s simulated)."""
        ms = (lambda v: _num(v) / 1e3, lambda v: v * 1e3)
        for handle, field, conv in (
            (self.k_p, "k_p", None),
            (self.k_f, "k_f", None),
            (self.reg_alpha, "reg_alpha", None),
            (self.reg_beta, "reg_beta", None),
            (self.E_m0, "E_m0", None),
            (self.E_s0, "E_s0", None),
            (self.model_stiffness, "model_stiffness", None),
            (self.model_damping, "model_damping", None),
            (self.b, "b", None),
            (self.delay, "delay_s", ms),
            (self.amplitude, "amplitude", None),
            (self.omega, "omega", None),
            (self.hand_x, "hand_x", ms),
            (self.f_bias, "f_bias", None),
            (self.slave_kp, "slave_kp", None),
            (self.slave_kd, "slave_kd", None),
            (self.surface, "surface", ms),
            (self.force_limit, "force_limit", None),
        ):
            to_sim, from_sim = conv or (_num, lambda v: v)
            self._bind(handle, field, to_sim, from_sim)
        self._bind(self.structure, "structure", lambda v: _BY_LABEL.get(v, v), lambda v: LABELS[v])
        self._bind(self.contact, "contact", str, str)
        self._bind(self.ideal, "ideal_slave", bool, bool)

    def _connect(self, scene: Scene) -> None:
        """The buttons', the dropdowns' and the 3-D hand marker's callbacks."""
        self.pause.on_click(self._on_pause)
        self.reset.on_click(lambda e: self.runner.submit(Reset()))
        self.rate.on_click(self._on_rate)
        self.load.on_click(self._on_load)
        self.mode.on_update(self._on_mode)
        self.apply_expert.on_click(self._on_expert)
        scene.gizmo.on_update(self._on_drag)

    def close(self) -> None:
        """Finish the inputs that arrived (before the sim stops)."""
        self._worker.shutdown(wait=True)

    # --- callbacks (viser's worker threads) ---------------------------------------------------------------

    def _bind(self, handle, field: str, to_sim: Callable, from_sim: Callable) -> None:
        """Input ``handle`` sets ``field``: its value is read on viser's event loop the moment it arrives (an async
        callback runs there, before any other message) and validated once (``runner.set_params``) on the UI's own
        single worker thread, in the order the values came; ``sync`` leaves the widget alone until the sim has
        applied it (``_asked``, recorded on the event loop as the value arrives: a sync between its arrival and the
        worker's turn, such as the first one after a page connects, which writes every field, would write it back),
        so no write-back of an older value can meet it."""
        self._bound.append((handle, field, from_sim))

        def apply(client, raw) -> None:
            try:
                value = to_sim(raw)
            except (ParamError, TypeError, ValueError) as e:
                self._refuse(client, f"{field}: {e}; allowed {FIELDS[field].allowed()}", handle, field)
                return
            self._submit(client, handle, {field: value})

        async def on_update(event) -> None:
            if event.client is None:  # our own write-back
                return
            raw = handle.value
            with contextlib.suppress(ParamError, TypeError, ValueError):  # refused by ``apply``, on the worker
                self._asked[field] = (to_sim(raw), time.monotonic() + ASKED_S)  # from now on, not written back
            with contextlib.suppress(RuntimeError):  # RuntimeError: closing, nothing more is applied
                self._worker.submit(apply, event.client, raw).add_done_callback(_log_error)

        handle.on_update(on_update)

    def _submit(self, client, handle, changes: dict[str, Any]) -> bool:
        before = self.runner.snapshot.params  # read first: the sim may apply the change before the next line
        try:
            changes = self.guard.ui_files(changes)  # a trace is named, never a path (before anything is read)
            p = self.runner.set_params(**changes)  # validated there, once
        except ParamError as e:
            self._refuse(client, str(e), handle, next(iter(changes)))
            return False
        if "amplitude" in changes and changes["amplitude"] > 0:
            self._sine_amp = changes["amplitude"]
        until = time.monotonic() + ASKED_S
        self._asked.update({k: (v, until) for k, v in changes.items()})
        restart = restart_note(before, p, changes)
        if restart and client is not None:
            client.add_notification("Channel restarted", restart, auto_close_seconds=5.0, color="blue")
        if client is not None:
            for note in condition_notes(p):
                if note.startswith("warning") and ("k_p" in changes or "k_f" in changes):
                    client.add_notification("Passivity condition fails", note, auto_close_seconds=6.0, color="yellow")
        return True

    def _refuse(self, client, message: str, handle, field: str) -> None:
        if client is not None:
            client.add_notification(
                "Value refused",
                message + " — the simulation keeps the previous value.",
                color="red",
                auto_close_seconds=8.0,
            )
        if handle is not None:
            self._write(handle, field, self.runner.snapshot.params)

    def _write(self, handle, field: str, p: Params) -> None:
        for h, f, from_sim in self._bound:
            if h is handle and f == field:
                h.value = from_sim(getattr(p, field))

    def _on_pause(self, event) -> None:
        snap = self.runner.snapshot
        if snap.diverged and event.client is not None:
            event.client.add_notification("Diverged", "Press Reset to recover.", auto_close_seconds=4.0, color="red")
        self.runner.submit(Resume() if snap.paused else Pause())

    def _on_rate(self, event) -> None:
        self.runner.set_rate(float(self.rate.value.rstrip("×")))

    def _on_load(self, event) -> None:
        try:
            self.runner.submit(Reset(make_params(self.preset.value)))
        except ParamError as e:
            self._refuse(event.client, str(e), None, "")

    def _on_mode(self, event) -> None:
        if event.client is None:
            return
        if self.mode.value == MODES[1]:
            row = self.runner.snapshot.row
            x_m = row[INDEX["x_m"]] if row is not None and abs(row[INDEX["x_m"]]) < 0.05 else 0.0
            self._submit(event.client, None, {**SLIDER_MODE, "hand_x": round(x_m, 4)})
        else:
            self._submit(event.client, None, {"amplitude": self._sine_amp, "hand_k": 0.0, "hand_b": 0.0})

    def _on_drag(self, event) -> None:
        if event.client is None:
            return
        self.drag_time = time.monotonic()
        hand_x = max(-0.05, min(0.05, self.scene.hand_x_from_z(float(self.scene.gizmo.position[2]))))
        extra = SLIDER_MODE if self.runner.snapshot.params.hand_k == 0.0 else {}
        self._submit(event.client, None, {**extra, "hand_x": hand_x})

    def _on_expert(self, event) -> None:
        text = self.expert.value.strip()
        key, _, raw = text.partition("=")
        key = key.strip()
        try:
            value = parse_value(key, raw.strip())
        except ParamError as e:  # quote a short prefix of what was typed, never all of it
            self._refuse(
                event.client,
                str(e).replace(repr(key), quote(key)).replace(repr(raw.strip()), quote(raw.strip())),
                None,
                key,
            )
            return
        if self._submit(event.client, None, {key: value}) and event.client is not None:
            event.client.add_notification("Applied", f"{key} = {value!r}", auto_close_seconds=3.0, color="green")

    # --- publisher thread ---------------------------------------------------------------------------------

    def sync(self, p: Params) -> None:
        """Write changed applied parameters into the shared widgets: a change from elsewhere (a preset, a lesson,
        a Reset, another page's refused value) shows. A field a page changed and the sim has not applied yet
        (``_asked``) is left as the page set it: writing the previous applied value back would flick the widget
        back, and an edit made meanwhile would race that echo. Once applied, the widget already shows it."""
        old = self.shown
        if p is old:
            return
        now = time.monotonic()
        for handle, field, from_sim in self._bound:
            asked = self._asked.get(field)
            if asked is not None:
                value, until = asked
                if (getattr(p, field) == value or now > until) and self._asked.get(field) is asked:
                    self._asked.pop(field, None)  # applied (or superseded: the sim decides); not a newer one
                if now <= until:
                    continue
            if old is None or getattr(old, field) != getattr(p, field):
                handle.value = from_sim(getattr(p, field))
        mode = MODES[1] if p.hand_k > 0 else MODES[0]
        if self.mode.value != mode:
            self.mode.value = mode
        if old is None or old.structure != p.structure:
            self._follow_structure(p.structure)
        self.shown = p

    def _follow_structure(self, structure: str) -> None:
        """The panel's title names the structure; WVC's regulator controls and plots show for WVC only."""
        self.gui.set_panel_label(panel_label(structure))
        self.regulator.visible = structure in RESERVOIRS
        self.predictor.visible = structure in PREDICTS
        self.plots.set_structure(structure)

    def refresh(self, snap, row, e_sc: float | None = None) -> None:
        """Status, indicators and labels (a few Hz). ``row``: the newest finite signal row, or None; ``e_sc``: the
        scaling block's energy since the reset."""
        p = snap.params
        self.status.content = status_line(snap)
        self.pause.label = "Resume" if snap.paused else "Pause"
        self.pause.icon = viser.Icon.PLAYER_PLAY if snap.paused else viser.Icon.PLAYER_PAUSE
        self.structure_note.content = (
            "⚠️ *reconstructed* from the paper's description (docs/model.md §5), not the authors' equations."
            if p.structure in RECONSTRUCTED
            else "*Beyond the paper*: WVC with a master-side wave predictor, paid from its reservoirs "
            "(docs/model.md §11); its tissue model's errors are set below."
            if p.structure in PREDICTS
            else ""
        )
        self.indicators.content = indicators(p, row, e_sc, snap.diverged, snap.energy)
        self.device.content = device_line(snap.device)
        self.network.refresh(snap, row)


def indicators(p: Params, row, e_sc: float | None = None, diverged: str | None = None, energy=None) -> str:
    """Markdown: the scaling conditions (Eqs. 33, 42) and what governs stability in the model (the loop gain,
    the scaling block's energy measured live: docs/passivity.md), each reservoir and its regulator, E_ch's sign.
    ``diverged``, ``energy``: the run's stop reason and (generated, allowed) J (``Snapshot``): Eq. 33's mark then
    says what was measured (``explain.passivity_note``); only a notable energy is in bold (``energy_line``)."""
    ok, bad = "✅", "⚠️"
    measured = passivity_note(p, diverged, energy)
    sc = scaling(p)
    lines = [
        f"{ok if sc.passive and measured is None else bad} passivity k_f ≥ k_p (Eq. 33): k_f = {p.k_f:g}, "
        f"k_p = {p.k_p:g}" + (f" — {measured}" if measured else ""),
        f"{ok if sc.transparent else bad} transparency k_p·k_f = 1 (Eq. 42): k_p·k_f = {sc.loop_gain:.3g}",
        f"ℹ️ stability is set by the loop gain k_p·k_f = {sc.loop_gain:.3g}, not k_f/k_p; Eq. 33 needs Eq. 31 "
        "(the operator absorbing energy)",
        "scaling block energy E_sc = " + ("–" if e_sc is None else f"{e_sc:+.4f} J (< 0: generated)"),
    ]
    if row is not None:
        E_m, E_s, k_m, k_s, E_ch = (row[INDEX[k]] for k in ("E_m", "E_s", "k_m", "k_s", "E_ch"))
        if p.structure in RESERVOIRS:
            for side, E, k in (("master E'_m", E_m, k_m), ("slave E'_s", E_s, k_s)):
                state = "compensating" if k > 1e-3 else "**choked off** (reservoir empty)"
                lines.append(f"{side} = {E:.3f} J, gain {k:.3f}: {state}")
        elif p.structure == "tdpa":
            lines.append(f"observed energy W_M = {E_m:.3g} J, W_S = {E_s:.3g} J; dampers α = {k_m:.3g}, β = {k_s:.3g}")
        else:
            lines.append("no energy reservoir in this structure")
        text, notable = energy_line(p.structure, E_ch, energy)
        lines.append(f"**{text}**" if notable else text)
    return "  \n".join(lines)
