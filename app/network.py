"""The Network tab: jitter, packet loss, the recorded Zigbee delay trace, the seed, and the passivity remedy
(the wave energy limiter), all changed live through ``runner.set_params``.

Callbacks only validate and build commands, following ``Ui._bind`` / ``Ui._refuse``: each widget is
registered in the panel's ``Ui._bound`` list, so ``Ui.sync`` writes the applied value back (other tabs follow,
a refused entry snaps back). A change is also checked against the *whole* current parameter set before it is
sent (``Params.replace``), so cross-field refusals (a loss burst too short for the loss fraction, an unreadable
trace) are refused here with the allowed range instead of reaching the sim.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from wvc_sim.catalog import LABELS, RESERVOIRS, WAVE
from wvc_sim.channel import load_delay_trace
from wvc_sim.params import FIELDS, JITTER_MODELS, ParamError, Params
from wvc_sim.signals import INDEX

TRACE = "zigbee_rtt135.csv"
"""The shipped (synthetic) Zigbee trace, RTT ~135 ms with < 1 ms variation (paper §5.1)."""

REMEDY = (
    "**What each setting and remedy costs.** "
    "*Jitter* gives every packet its own delay; a packet overtaken by a newer one is dropped (keep newest). "
    "*Loss* drops packets (bursts > 0: Gilbert bursts of that mean length); the receiver **holds** the last value "
    "it got. A held or reordered wave can deliver more energy than was sent: the channel is then no longer "
    "passive. The **wave energy limit** is the remedy: the receiver releases at most the wave energy the sender "
    "has put in and clips a wave that would exceed it. With it on, WVT's channel energy (dashed E_ch in *Plots*) "
    "stays ≥ 0; the cost is transparency, since after a loss burst or a drop in delay the clipped waves feel "
    "softer and tracking lags until the budget refills. Off, E_ch can go negative: the channel generates energy "
    "(see it with the preset `network_lossy_wvt`, then toggle the limit). WVC's primary waves are limited the "
    "same way, but its compensation spends reservoir energy (E'_m, E'_s), so its E_ch may dip below 0 even on a "
    "constant channel, paid from the reservoirs. Direct force feedback and Bate 2011 send power variables: "
    "the limiter cannot act, and under jitter and loss they show E_ch < 0 either way. With a constant delay and "
    "no loss the limiter never fires (bit-identical to the plain channel). E_ch is integrated since the last "
    "Reset: energy generated before a change stays in it. "
    "*Delay trace* replays the recorded one-way delays and sets T to the trace mean (67 ms), which restarts the "
    "channel; off restores the previous T. *Seed* picks the random delays and losses: the same seed replays "
    "the same network."
)


def _num(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ParamError(f"{v!r} is not a number")
    return float(v)


def _int(v: Any) -> int:
    f = _num(v)
    if f != int(f):
        raise ParamError(f"{v!r} is not a whole number")
    return int(f)


def trace_mean_delay() -> float:
    """Mean forward delay of the shipped trace, rounded to the 1 ms step (s)."""
    _, fwd, _ = load_delay_trace(TRACE)
    return round(float(np.mean(fwd)), 3)


def network_status(p: Params, row) -> str:
    """Markdown: is the network channel active, does the limiter act on this structure, sign of E_ch."""
    parts = []
    if p.jitter_model != "none" and p.jitter_s > 0:
        size = {"uniform": "± ", "gaussian": "σ ", "walk": "band ± "}[p.jitter_model]
        rate = f" at {p.jitter_rate_hz:g} moves/s" if p.jitter_model == "walk" else ""
        parts.append(f"{p.jitter_model} jitter {size}{p.jitter_s * 1e3:g} ms{rate}")
    if p.loss > 0:
        parts.append(
            f"loss {p.loss * 100:g} %" + (f" in bursts of {p.loss_burst:g}" if p.loss_burst else " (independent)")
        )
    if p.delay_trace:
        parts.append(f"delay trace `{p.delay_trace}`")
    lines = [
        ("**network channel active**: " + ", ".join(parts) + f" · seed {p.seed}")
        if p.network
        else "constant-delay channel (no jitter, loss or trace)"
    ]
    wave = p.structure in WAVE
    name = LABELS[p.structure]
    if not wave:
        lines.append(f"wave energy limit: does not apply to {name} (power variables)")
    elif p.wave_rate_scaling:
        lines.append(
            "rate scaling **on** (√(1 − dT/dt), Lozano-Chopra-Spong; replaces the limiter): the primary waves carry "
            "exactly the energy sent"
        )
    elif not p.wave_energy_limit:
        lines.append(f"wave energy limit **off**: {name}'s channel may generate energy under jitter or loss")
    elif p.structure in RESERVOIRS:
        lines.append("wave energy limit **on** (primary waves); WVC's compensation is paid from its reservoirs")
    else:
        lines.append(f"wave energy limit **on**: {name}'s channel generates no energy")
    if row is not None:
        e_ch = row[INDEX["E_ch"]]
        lines.append(
            f"E_ch since the last Reset = {e_ch:.3g} J"
            + (" ≥ 0" if e_ch >= 0 else f" **< 0: {-e_ch:.3g} J generated**")
        )
    return "  \n".join(lines)


class NetworkPanel:
    """Widgets of the Network tab; built inside the tab by ``Ui``. ``refresh`` runs in the publisher."""

    def __init__(self, gui: viser.GuiApi, ui):
        self.ui = ui
        p0: Params = ui.runner.initial_params
        self._delay_before_trace = p0.delay_s if not p0.delay_trace else 0.2
        self.status = gui.add_markdown("")
        with gui.add_folder("Delay jitter"):
            self.jitter_model = gui.add_dropdown("jitter model", JITTER_MODELS, initial_value=p0.jitter_model)
            self.jitter_ms = gui.add_number(
                "jitter size [ms]",
                p0.jitter_s * 1e3,
                step=0.1,
                hint="uniform: half-width; gaussian: std dev; walk: half-band",
            )
            self.jitter_rate = gui.add_number("walk rate [moves/s]", p0.jitter_rate_hz, step=0.1)
        with gui.add_folder("Packet loss"):
            self.loss = gui.add_number("loss fraction", p0.loss, step=0.01, hint="0 .. 0.9, each direction")
            self.loss_burst = gui.add_number(
                "mean burst [packets]", p0.loss_burst, step=0.1, hint="0: independent; else >= max(1, loss/(1-loss))"
            )
        with gui.add_folder("Trace, seed, remedy"):
            self.trace = gui.add_checkbox("Zigbee delay trace (RTT ≈ 135 ms)", bool(p0.delay_trace))
            self.limit = gui.add_checkbox("wave energy limit (passivity remedy)", p0.wave_energy_limit)
            self.rate_scaling = gui.add_checkbox("rate scaling √(1 − dT/dt) instead", p0.wave_rate_scaling)
            self.seed = gui.add_number("seed", p0.seed, step=1)
        gui.add_markdown(REMEDY)

        ms = (lambda v: _num(v) / 1e3, lambda v: v * 1e3)
        self._bind(self.jitter_model, "jitter_model", str, str)
        self._bind(self.jitter_ms, "jitter_s", *ms)
        self._bind(self.jitter_rate, "jitter_rate_hz", _num, lambda v: v)
        self._bind(self.loss, "loss", _num, lambda v: v)
        self._bind(self.loss_burst, "loss_burst", _num, lambda v: v)
        self._bind(self.limit, "wave_energy_limit", bool, bool)
        self._bind(self.rate_scaling, "wave_rate_scaling", bool, bool)
        self._bind(self.seed, "seed", _int, lambda v: v)
        self._bind(self.trace, "delay_trace", bool, bool, changes=self._trace_changes)

    # --- callbacks (viser's worker threads) ---------------------------------------------------------------

    def _bind(
        self,
        handle,
        field: str,
        to_sim: Callable,
        from_sim: Callable,
        changes: Callable[[Any], dict[str, Any]] | None = None,
    ) -> None:
        """Like ``Ui._bind``, plus a check of the change against the whole current parameter set."""
        ui = self.ui
        ui._bound.append((handle, field, from_sim))

        def on_update(event) -> None:
            if event.client is None:  # our own write-back
                return
            try:
                value = to_sim(handle.value)
                change = changes(value) if changes else {field: value}
                ui.runner.snapshot.params.replace(**change)  # cross-field checks (Params.__post_init__)
            except (ParamError, TypeError, ValueError) as e:
                msg = str(e)
                if not msg.startswith(field):
                    msg = f"{field}: {msg}; allowed {FIELDS[field].allowed()}"
                ui._refuse(event.client, msg, handle, field)
                return
            ui._submit(event.client, handle, change)

        handle.on_update(on_update)

    def _trace_changes(self, on: bool) -> dict[str, Any]:
        p = self.ui.runner.snapshot.params
        if on:
            if not p.delay_trace:
                self._delay_before_trace = p.delay_s
            return {"delay_trace": TRACE, "delay_s": trace_mean_delay()}
        return {"delay_trace": "", "delay_s": self._delay_before_trace}

    # --- publisher thread ---------------------------------------------------------------------------------

    def refresh(self, snap, row) -> None:
        text = network_status(snap.params, row)
        if self.status.content != text:
            self.status.content = text
