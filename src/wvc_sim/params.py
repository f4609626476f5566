"""Parameters of one simulated set-up: the paper's Table 1 defaults, ranges and validation.

Every field is SI. ``FIELDS`` is the single table of names, kinds, allowed ranges and meanings that
the CLI (``--set KEY=VALUE``), the web UI and the presets all validate against.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from .catalog import PREDICTS, RECONSTRUCTED, STRUCTURES  # noqa: F401 (RECONSTRUCTED, STRUCTURES: re-exported)

"""Structures whose equations are reconstructed from the paper's description (docs/model.md §5), not a primary
source."""
NOT_IMPLEMENTED = {
    "kawashima2009": "not implemented: source unavailable ([35] Kawashima et al., ICRA 2009; no primary "
    "description found, and a stand-in would be made up)",
}
CONTACTS = ("bonded", "unilateral")
JITTER_MODELS = ("none", "uniform", "gaussian", "walk")
"""Per-packet delay models of the network channel (``wvc_sim.channel``)."""

SEED_MAX = 2**32 - 1


class ParamError(ValueError):
    """A refused value; the message names the field and its allowed range."""


@dataclass(frozen=True, slots=True)
class Field:
    kind: type  # float, int, bool or str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False  # True: lo itself is refused
    choices: tuple[str, ...] | None = None
    unit: str = ""
    doc: str = ""

    def allowed(self) -> str:
        if self.choices is not None:
            return "one of " + "|".join(self.choices)
        if self.kind is bool:
            return "true|false"
        fmt = (lambda v: f"{int(v)}") if self.kind is int else (lambda v: f"{v:g}")
        lo = "-inf" if self.lo is None else fmt(self.lo)
        hi = "inf" if self.hi is None else fmt(self.hi)
        return f"{'(' if self.lo_open else '['}{lo}, {hi}]" + (f" {self.unit}" if self.unit else "")


FIELDS: dict[str, Field] = {
    "structure": Field(str, choices=STRUCTURES, doc="teleoperation structure"),
    "dt": Field(float, 1e-5, 0.01, True, unit="s", doc="step of the fixed-step simulation"),
    "delay_s": Field(float, 0.0, 5.0, unit="s", doc="forward (master to slave) delay T"),
    "delay_back_s": Field(float, -1.0, 5.0, unit="s", doc="backward delay; < 0 means equal to delay_s"),
    "duration_s": Field(float, 0.0, 3600.0, True, unit="s", doc="length of an offline run"),
    "Mm": Field(float, 0.0, 1e3, True, unit="kg", doc="master mass (Eq. 43)"),
    "Bm": Field(float, 0.0, 1e4, unit="N s/m", doc="master damping (Eq. 43)"),
    "Ms": Field(float, 0.0, 1e3, True, unit="kg", doc="slave mass (Eq. 44)"),
    "Bs": Field(float, 0.0, 1e4, unit="N s/m", doc="slave damping (Eq. 44)"),
    "slave_kp": Field(float, 0.0, 1e6, unit="N/m", doc="slave PD position gain"),
    "slave_kd": Field(float, 0.0, 1e5, unit="N s/m", doc="slave PD velocity gain"),
    "ideal_slave": Field(bool, doc="slave follows x_sd exactly (no PD, no dynamics)"),
    "kb_alpha1": Field(float, 0.0, 1e5, True, unit="N s/m", doc="tissue alpha_1 (Kelvin-Boltzmann)"),
    "kb_beta1": Field(float, 0.0, 1e6, unit="N/m", doc="tissue beta_1, relaxed stiffness"),
    "kb_gamma1": Field(float, 0.0, 10.0, True, unit="s", doc="tissue gamma_1, relaxation time"),
    "contact": Field(str, choices=CONTACTS, doc="bonded (pushes and pulls) or unilateral (pushes only)"),
    "surface": Field(float, -1.0, 1.0, unit="m", doc="tissue surface position (unilateral contact)"),
    "b": Field(float, 0.0, 1e5, True, unit="N s/m", doc="wave impedance b"),
    "reg_alpha": Field(float, 0.0, 1.0, True, doc="regulator gain cap alpha (Eqs. 25-26)"),
    "reg_beta": Field(float, 0.0, 1e3, unit="1/J", doc="regulator rate beta (Eqs. 25-26)"),
    "E_m0": Field(float, 0.0, 1e9, unit="J", doc="master reservoir E'_m(0) (Eq. 24)"),
    "E_s0": Field(float, 0.0, 1e9, unit="J", doc="slave reservoir E'_s(0) (Eq. 23)"),
    "k_p": Field(float, 0.0, 1e3, True, doc="motion scale k_p (Eq. 27)"),
    "k_f": Field(float, 0.0, 1e3, True, doc="force scale k_f (Eq. 28)"),
    "amplitude": Field(float, 0.0, 100.0, unit="N", doc="operator sinusoid amplitude A"),
    "omega": Field(float, 0.0, 1e3, unit="rad/s", doc="operator sinusoid frequency"),
    "f_bias": Field(float, -100.0, 100.0, unit="N", doc="constant operator force (the force slider)"),
    "hand_k": Field(float, 0.0, 1e5, unit="N/m", doc="hand stiffness pulling the master to hand_x"),
    "hand_b": Field(float, 0.0, 1e4, unit="N s/m", doc="hand damping"),
    "hand_x": Field(float, -1.0, 1.0, unit="m", doc="hand target position (the position slider)"),
    "hand_tau": Field(float, 0.0, 10.0, unit="s", doc="low-pass time constant on hand_x (smooths ~20 Hz input)"),
    "trace_file": Field(str, doc="CSV of (t [s], f_h [N]) added to the operator force; empty for none"),
    "tdpa_eps": Field(float, 0.0, 1.0, True, doc="TDPA: smallest |v| or |f| the controllers act on"),
    "force_limit": Field(float, 0.0, 1e6, True, unit="N", doc="contact force past which a run is called diverged"),
    # Network channel (wvc_sim.channel): per-packet delay, loss, reordering, and the passivity remedy.
    "jitter_model": Field(
        str,
        choices=JITTER_MODELS,
        doc="per-packet delay jitter: none (constant), uniform, gaussian (truncated), walk (bounded random walk)",
    ),
    "jitter_s": Field(float, 0.0, 1.0, unit="s", doc="jitter size: uniform half-width, gaussian std, walk half-band"),
    "jitter_rate_hz": Field(float, 0.0, 1e3, unit="1/s", doc="walk: one-step delay moves per second"),
    "delay_trace": Field(
        str,
        doc="CSV of recorded one-way delays (t, fwd, back) or (t, rtt) replacing the "
        "constant delays (repeats); empty for none. Set delay_s to its mean for the metrics",
    ),
    "loss": Field(float, 0.0, 0.9, doc="packet loss fraction (each direction)"),
    "loss_burst": Field(
        float,
        0.0,
        1e4,
        doc="mean loss burst in packets: 0 independent (Bernoulli), >= max(1, loss/(1-loss)) Gilbert-Elliott bursts",
    ),
    "seed": Field(int, 0, SEED_MAX, doc="seed of the channel's random delays and losses"),
    "wave_energy_limit": Field(
        bool,
        doc="wave channels: the receiver releases at most the wave energy sent (keeps E_ch >= 0 under jitter and loss)",
    ),
    "model_stiffness": Field(
        float, 0.1, 10.0, True, doc="wvc_predict: its tissue model's stiffness beta_1 as a ratio to the truth"
    ),
    "model_damping": Field(
        float, 0.1, 10.0, True, doc="wvc_predict: its tissue model's damping alpha_1 as a ratio to the truth"
    ),
    "wave_rate_scaling": Field(
        bool,
        doc="wave channels: scale the received wave by sqrt(1 - dT/dt) (Lozano-Chopra-Spong), in place of the limiter",
    ),
}


@dataclass(frozen=True, slots=True)
class Params:
    """One set-up. Defaults: the paper's Table 1 and section 5.2 simulation (docs/model.md §10).

    Construction checks every value and their combinations, and reads no file: the files a set-up names are
    read where they are first used, or up front by ``inputs.check_files`` (the CLI, the demo, presets)."""

    structure: str = "wvc"
    dt: float = 1e-3
    delay_s: float = 0.2
    delay_back_s: float = -1.0
    duration_s: float = 40.0
    Mm: float = 0.70
    Bm: float = 29.4
    Ms: float = 1.0
    Bs: float = 0.1
    slave_kp: float = 4000.0
    slave_kd: float = 400.0
    ideal_slave: bool = False
    kb_alpha1: float = 30.76
    kb_beta1: float = 100.43
    kb_gamma1: float = 0.06
    contact: str = "bonded"
    surface: float = 0.0
    b: float = 40.0
    reg_alpha: float = 1.0
    reg_beta: float = 0.2
    E_m0: float = 10.0
    E_s0: float = 10.0
    k_p: float = 1.0
    k_f: float = 1.0
    amplitude: float = 1.0
    omega: float = 1.0
    f_bias: float = 0.0
    hand_k: float = 0.0
    hand_b: float = 0.0
    hand_x: float = 0.0
    hand_tau: float = 0.05
    trace_file: str = ""
    tdpa_eps: float = 1e-6
    force_limit: float = 100.0
    jitter_model: str = "none"
    jitter_s: float = 0.0
    jitter_rate_hz: float = 20.0
    delay_trace: str = ""
    loss: float = 0.0
    loss_burst: float = 0.0
    seed: int = 0
    wave_energy_limit: bool = True
    wave_rate_scaling: bool = False
    model_stiffness: float = 1.0
    model_damping: float = 1.0

    def __post_init__(self) -> None:
        for name in FIELDS:
            check_value(name, getattr(self, name))
        if not isinstance(self.seed, int):
            object.__setattr__(self, "seed", int(self.seed))
        self._check_relations()

    def _check_relations(self) -> None:
        """The rules between fields (each field's own range is ``check_value``'s)."""
        if self.loss_burst != 0.0:
            lo = max(1.0, self.loss / (1.0 - self.loss))
            if self.loss_burst < lo:
                raise ParamError(
                    f"loss_burst={self.loss_burst!r} refused: allowed 0 (independent losses) or "
                    f"[{lo:g}, 10000] packets (>= max(1, loss/(1-loss)) at loss={self.loss:g})"
                )
        if self.structure in PREDICTS and self.kb_alpha1 * self.model_damping < (
            self.kb_beta1 * self.model_stiffness * self.kb_gamma1
        ):
            raise ParamError(
                f"model_damping={self.model_damping:g} refused at model_stiffness={self.model_stiffness:g}: the "
                "predictor's tissue model must be realisable, alpha_1 model_damping >= beta_1 model_stiffness gamma_1 "
                f"(here >= {self.kb_beta1 * self.model_stiffness * self.kb_gamma1 / self.kb_alpha1:.3g})"
            )
        if self.kb_alpha1 < self.kb_beta1 * self.kb_gamma1:
            raise ParamError(
                f"kb_alpha1={self.kb_alpha1:g} refused: the tissue f + gamma_1 f' = beta_1 delta + alpha_1 delta' is "
                f"realisable (passive) only for kb_alpha1 >= kb_beta1*kb_gamma1 = {self.kb_beta1 * self.kb_gamma1:g} "
                "N s/m (its Maxwell arm's damper alpha_1 - beta_1 gamma_1 must not be negative)"
            )

    @property
    def network(self) -> bool:
        """True when the channel is not the constant FIFO: jitter model, loss or a delay trace is set."""
        return self.jitter_model != "none" or self.loss > 0.0 or bool(self.delay_trace)

    @property
    def n_fwd(self) -> int:
        """Forward delay in steps, N = round(T/dt), at least 1 (docs/model.md §1)."""
        return max(1, round(self.delay_s / self.dt))

    @property
    def n_back(self) -> int:
        t = self.delay_s if self.delay_back_s < 0 else self.delay_back_s
        return max(1, round(t / self.dt))

    @property
    def steps(self) -> int:
        return max(1, round(self.duration_s / self.dt))

    def replace(self, **changes: Any) -> Params:
        return dataclasses.replace(self, **changes)

    def replace_numbers(self, changes: dict[str, float]) -> Params:
        """``replace`` for many cells: numeric fields only, each value already passed ``check_value``; only the
        rules between fields run (what a map's many cells need: ``replace`` checks every field of every cell
        again)."""
        p = object.__new__(Params)
        for name in FIELDS:
            object.__setattr__(p, name, getattr(self, name))
        for name, value in changes.items():
            if FIELDS[name].kind is not float:
                raise ParamError(f"{name}: replace_numbers takes numeric fields only")
            object.__setattr__(p, name, value)
        p._check_relations()
        return p

    def to_dict(self) -> dict[str, Any]:
        return {f: getattr(self, f) for f in FIELDS}


def restarts_channel(old: Params, new: Params) -> bool:
    """Whether changing old to new restarts the channel (delay lines emptied, both reservoirs refilled to E'(0)):
    a new structure, or a new delay in steps either way (delay_s, delay_back_s, dt). ``simulate.Lane.set_params``
    applies it; the UI says so by it."""
    return (old.n_fwd, old.n_back, old.structure) != (new.n_fwd, new.n_back, new.structure)


def check_value(name: str, value: Any) -> None:
    """Refuse a value outside its field's range, naming the field and the range."""
    spec = FIELDS[name]
    if spec.kind is str:
        if not isinstance(value, str) or (spec.choices is not None and value not in spec.choices):
            raise ParamError(f"{name}={value!r} refused: allowed {spec.allowed()}")
        return
    if spec.kind is bool:
        if not isinstance(value, bool):
            raise ParamError(f"{name}={value!r} refused: allowed {spec.allowed()}")
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ParamError(f"{name}={value!r} refused: must be a finite number in {spec.allowed()}")
    if spec.kind is int and value != int(value):
        raise ParamError(f"{name}={value!r} refused: must be a whole number in {spec.allowed()}")
    if (spec.lo is not None and (value < spec.lo or (spec.lo_open and value == spec.lo))) or (
        spec.hi is not None and value > spec.hi
    ):
        raise ParamError(f"{name}={value!r} refused: allowed {spec.allowed()}")


def parse_value(name: str, text: str) -> Any:
    """Parse the text of a ``KEY=VALUE`` pair into the field's type, refusing what does not fit."""
    if name not in FIELDS:
        raise ParamError(f"unknown key {name!r}: allowed keys are {', '.join(FIELDS)}")
    spec = FIELDS[name]
    if spec.kind is str:
        value: Any = text
    elif spec.kind is bool:
        low = text.strip().lower()
        if low not in ("true", "false", "1", "0", "yes", "no"):
            raise ParamError(f"{name}={text!r} refused: allowed {spec.allowed()}")
        value = low in ("true", "1", "yes")
    else:
        try:
            value = float(text)
            if spec.kind is int and value == int(value):
                value = int(value)
        except (ValueError, OverflowError):
            raise ParamError(f"{name}={text!r} refused: not a number; allowed {spec.allowed()}") from None
    check_value(name, value)
    return value


def field_table(where: str, table: Any) -> dict[str, Any]:
    """A TOML table of field = value (a preset's ``[params]``, a lesson's), each field known and its value in range
    (``check_value``; a TOML integer taken as a float where the field is a float); ``ParamError`` naming ``where``
    and the field. The one reader of such tables (``presets``, ``lessons``)."""
    if not isinstance(table, dict):
        raise ParamError(f"{where}: must be a table of field = value")
    out = {}
    for key, value in table.items():
        if key not in FIELDS:
            raise ParamError(f"{where}: unknown field {key!r}")
        if FIELDS[key].kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        try:
            check_value(key, value)
        except ParamError as e:
            raise ParamError(f"{where}: {e}") from None
        out[key] = value
    return out


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for pair in pairs:
        if "=" not in pair:
            raise ParamError(f"--set {pair!r} refused: expected KEY=VALUE")
        key, text = pair.split("=", 1)
        out[key.strip()] = parse_value(key.strip(), text.strip())
    return out


GOVERNS = (
    "What governs stability in this model is the loop gain k_p*k_f (the master feels k_p*k_f times the "
    "slave side: for a linear structure (k_p, k_f) = (0.5, 2) and (2, 0.5) give the same master motion), "
    "not the ratio k_f/k_p; "
    "and Eq. 33 makes the scaling block passive only under Eq. 31's assumption that the operator and master "
    "absorb energy (int xdot_m f'_md dt >= 0), which an operator driving the master breaks: the scaling "
    "block's energy E_sc = (1 - k_p/k_f) int xdot_m f'_md dt is measured (scaling_energy_min) and can be "
    "negative with k_f >= k_p"
)
"""Said next to the Eq. 33 and Eq. 42 indicators (CLI warning, UI, docs/passivity.md)."""


@dataclass(frozen=True)
class Scaling:
    """The scaled-WVC conditions of p: Eq. 33 (the scaling block is passive if k_f >= k_p), Eq. 42 (transparent if
    k_p*k_f = 1), and the loop gain k_p*k_f, which is what sets stability in this model (docs/passivity.md)."""

    passive: bool
    transparent: bool
    loop_gain: float


def scaling(p: Params) -> Scaling:
    """Eqs. 33 and 42 for p (``Scaling``): the one place they are checked (``condition_notes``, the demo)."""
    kk = p.k_p * p.k_f
    return Scaling(passive=p.k_f >= p.k_p, transparent=abs(kk - 1.0) <= 1e-9, loop_gain=kk)


def condition_notes(p: Params) -> list[str]:
    """Warnings about the scaled-WVC conditions (Eq. 33 passivity, Eq. 42 transparency), what governs
    stability in this model instead (docs/passivity.md), the delay's one-step minimum and rounding."""
    notes = []
    sc = scaling(p)
    if not sc.passive:
        notes.append(
            f"warning: k_f={p.k_f:g} < k_p={p.k_p:g}: the scaling block's passivity condition k_f >= k_p (Eq. 33) "
            f"fails. {GOVERNS}"
        )
    if not sc.transparent:
        notes.append(
            f"note: k_p*k_f={sc.loop_gain:g} != 1: the transparency condition (Eq. 42) does not hold; "
            "the operator feels k_p*k_f times the tissue impedance"
        )
    for label, t, n in (("delay_s", p.delay_s, p.n_fwd), ("delay_back_s", p.delay_back_s, p.n_back)):
        if label == "delay_back_s" and t < 0:
            continue
        if round(t / p.dt) < 1:
            notes.append(
                f"note: {label}={t:g} s is below the one-step minimum (a packet sent at step k arrives at step k+1 "
                f"at the earliest); simulated as 1 step = {p.dt:g} s"
            )
        elif abs(n * p.dt - t) > 1e-12:
            notes.append(
                f"note: {label}={t:g} s is not a whole number of {p.dt:g} s steps; "
                f"rounded to {n} steps = {n * p.dt:g} s"
            )
    return notes
