"""Reproduce the simulation study of Guo, Liu & Poignet 2019 (section 5.2): Figs. 5, 12-15, 17-21 and Table 2.

``reproduce(out_dir)`` writes one PNG per simulation figure, an extra TDPA baseline figure (not in the paper)
and ``table2.md`` (shifted RMSEs, peak contact force, generated energy, divergence, WVC's reduction against WVT).

What is and is not reproduced:

* Fig. 16 ([35] Kawashima et al. 2009) is **not** reproduced: the source is unavailable and no stand-in is made
  up; the table lists it as "not implemented: source unavailable".
* [36]-[38] are reconstructions from the paper's prose (spec section 5); their figure titles say so.
* The set-ups are built here from ``RUNS`` (one place: figure -> Params overrides) rather than from the TOML
  presets in ``assets/presets/`` so this module does not depend on them; ``RunSpec.preset`` names the
  preset each entry is meant to match.
* Shifted RMSEs use the one-trip delay N = T/dt (paper Eqs. 45-47 print ``(i-1)``, a typo); they come from
  ``Trace.metrics`` (``wvc_sim.metrics``).
"""

from __future__ import annotations

import math
import multiprocessing
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .params import NOT_IMPLEMENTED, RECONSTRUCTED, Params
from .simulate import Trace, run
from .stability import VOID
from .structures import LABELS

DPI = 110
DECIMATE = 5  # plot every 5th sample (8000 points per 40 s line)


@dataclass(frozen=True)
class RunSpec:
    key: str  # file stem of the figure
    figure: int | None  # paper figure number (None: not in the paper)
    preset: str | None  # the matching TOML preset name (documentation only; not read)
    overrides: dict[str, Any] = field(default_factory=dict)
    row: str = ""  # row name in table2.md


# The one place that maps each reproduced figure to its set-up (overrides of the paper defaults in Params).
RUNS: tuple[RunSpec, ...] = (
    RunSpec("fig12_direct", 12, "paper_fig12_direct", {"structure": "direct"}, "direct force feedback"),
    RunSpec("fig13_wvt", 13, "paper_fig13_wvt", {"structure": "wvt", "b": 40.0}, "WVT"),
    RunSpec(
        "fig14_wvc",
        14,
        "paper_fig14_wvc",
        {"structure": "wvc", "b": 40.0, "reg_alpha": 1.0, "reg_beta": 0.2, "E_m0": 10.0, "E_s0": 10.0},
        "WVC (this paper)",
    ),
    RunSpec("fig17_bate2011", 17, "paper_fig17_bate2011", {"structure": "bate2011", "b": 600.0}, "[36] Bate 2011"),
    RunSpec("fig18_ye2009", 18, "paper_fig18_ye2009", {"structure": "ye2009_force", "b": 40.0}, "[37] Ye & Liu 2009"),
    RunSpec(
        "fig19_ye2010", 19, "paper_fig19_ye2010", {"structure": "ye2010_trajectory", "b": 40.0}, "[38] Ye & Liu 2010"
    ),
    RunSpec("extra_tdpa_not_in_paper", None, None, {"structure": "tdpa"}, "TDPA (not in the paper)"),
    RunSpec(
        "fig20_scaled_0p5_2",
        20,
        "paper_fig20_scaled_0p5_2",
        {"structure": "wvc", "b": 40.0, "k_p": 0.5, "k_f": 2.0},
        "scaled WVC k_p=0.5, k_f=2",
    ),
    RunSpec(
        "fig21_scaled_0p05_20",
        21,
        "paper_fig21_scaled_0p05_20",
        {"structure": "wvc", "b": 40.0, "k_p": 0.05, "k_f": 20.0},
        "scaled WVC k_p=0.05, k_f=20",
    ),
)
FIG5 = "fig05_regulation_gain"
FELT = "felt_impedance"  # Eq. 41 measured by a frequency sweep (wvc_sim.impedance); not a paper figure
FIG15 = "fig15_wvc_shifted"
KAWASHIMA_ROW = "[35] Kawashima 2009"


def expected_files() -> list[str]:
    """Every file name ``reproduce`` writes (for tests and callers)."""
    names = [FIG5 + ".png"] + [r.key + ".png" for r in RUNS] + [FIG15 + ".png", FELT + ".png", "table2.md"]
    return sorted(names)


def params_for(spec: RunSpec) -> Params:
    return Params(**spec.overrides)


# ----------------------------------------------------------------------------------------------- plotting


def _figure(rows: int, cols: int = 1, height: float = 2.25):
    from matplotlib.figure import Figure  # Agg canvas via savefig; no pyplot global state

    fig = Figure(figsize=(8.0 if cols == 1 else 11.0, 0.9 + height * rows), dpi=DPI)
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    return fig, axes


def _title(p: Params, figure: int | None, extra: str = "") -> str:
    label = LABELS[p.structure]
    if p.structure == "wvc" and (p.k_p != 1.0 or p.k_f != 1.0):
        label = "scaled " + label
    head = f"Fig. {figure}: " if figure is not None else "Extra baseline, NOT IN THE PAPER: "
    parts = [label, f"T = {p.delay_s * 1e3:.0f} ms"]
    if p.structure not in ("direct", "tdpa"):
        parts.append(f"b = {p.b:g} N s/m")
    if p.structure == "wvc":
        parts.append(f"\u03b1 = {p.reg_alpha:g}, \u03b2 = {p.reg_beta:g} 1/J, E'(0) = {p.E_m0:g} J")
    if p.k_p != 1.0 or p.k_f != 1.0:
        parts.append(f"k_p = {p.k_p:g}, k_f = {p.k_f:g}")
    title = head + ", ".join(parts)
    if p.structure in RECONSTRUCTED and "reconstructed" not in title:
        title += " (reconstructed)"
    return title + (f"\n{extra}" if extra else "")


def _finish(fig, axes, tr: Trace, path: Path, figure, extra: str) -> Path:
    """Title (figure number, structure, ``extra``), grids, legends and the divergence mark; then save."""
    fig.suptitle(_title(tr.params, figure, extra), fontsize=10)
    t_end = tr.params.duration_s
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
        ax.set_xlim(0.0, t_end)
        if ax.get_legend_handles_labels()[0]:
            lo, hi = ax.get_ylim()
            ax.set_ylim(lo, hi + 0.3 * (hi - lo))  # headroom so the legend does not cover the curves
            # inside the axes, so no margin is kept for it (``_layout`` reads titles and labels only)
            ax.legend(loc="upper right", fontsize=8, framealpha=0.9, ncol=2).set_in_layout(False)
    for ax in axes[-1]:
        ax.set_xlabel("time t [s]")
    if tr.diverged:
        t_div = float(tr["t"][-1])
        for ax in axes.flat:
            ax.axvline(t_div, color="red", ls="--", lw=1.2)
            ax.axvspan(t_div, t_end, color="0.85", alpha=0.6, lw=0)
        ax0 = axes.flat[0]
        ax0.text(
            t_div + 0.3,
            0.5,
            f"diverged at t = {t_div:.2f} s\n(run stopped: {tr.diverged})",
            transform=ax0.get_xaxis_transform(),
            color="red",
            fontsize=8,
            va="center",
            wrap=True,
        )
    return _save(fig, path)


TEXT_LINE_IN = 10 * 1.4 / 72
"""Height of one line of 10 pt text with its spacing, in inches (``_layout``)."""
TICK_LABELS_IN = 0.7
"""Width of a y axis' tick labels (up to 7 characters, e.g. -0.0010) with the ticks and pads, in inches."""


def _lines(text: str) -> int:
    return text.count("\n") + 1 if text else 0


def _layout(fig) -> None:
    """Margins and gaps, in inches, from the text the figure carries: the lines of its title, of the axes' titles
    and of their y labels. ``tight_layout`` would measure them by drawing the whole figure once more
    (docs/performance.md); these figures' tick labels are all at most ``TICK_LABELS_IN`` wide, and their rows
    share x."""
    width, height = fig.get_size_inches()
    axes = [ax for ax in fig.axes if ax.get_visible()]
    rows, cols = axes[0].get_subplotspec().get_gridspec().get_geometry()
    titles = max(_lines(ax.get_title()) for ax in axes)
    left = 0.08 + TICK_LABELS_IN + TEXT_LINE_IN * max(_lines(ax.get_ylabel()) for ax in axes)
    top = 0.12 + TEXT_LINE_IN * (_lines(fig.get_suptitle()) + titles)
    gap = 0.18 + TEXT_LINE_IN * titles  # between rows (which share their x axis: no tick labels in between)
    bottom, right = 0.55, 0.2
    axes_w = (width - left - right - left * (cols - 1)) / cols
    axes_h = (height - top - bottom - gap * (rows - 1)) / rows
    fig.subplots_adjust(
        left=left / width,
        right=1.0 - right / width,
        bottom=bottom / height,
        top=1.0 - top / height,
        wspace=left / axes_w,
        hspace=gap / axes_h,
    )


def _save(fig, path: Path) -> Path:
    _layout(fig)
    fig.savefig(path, dpi=DPI)
    return path


def _d(a: np.ndarray) -> np.ndarray:
    return a[::DECIMATE]


def _velocity_force(a_v, a_f, t: np.ndarray, tr: Trace) -> None:
    """The two panels every structure's figure starts with: xdot_m vs xdot_sd, and f_md vs f_s."""
    a_v.plot(t, _d(tr["xm_dot"]), color="C0", lw=1.0, label=r"$\dot{x}_m$ (master)")
    a_v.plot(t, _d(tr["xsd_dot"]), color="C3", lw=1.0, ls="--", label=r"$\dot{x}_{sd}$ (slave desired)")
    a_v.set_ylabel("velocity [m/s]")
    a_f.plot(t, _d(tr["f_md"]), color="C0", lw=1.0, label=r"$f_{md}$ (fed back to master)")
    a_f.plot(t, _d(tr["f_s"]), color="C3", lw=1.0, ls="--", label=r"$f_s$ (contact, slave)")
    a_f.set_ylabel("force [N]")


def _channel_energy(a_e, t: np.ndarray, tr: Trace, suffix: str) -> None:
    """The channel energy panel: E_ch (its label ended by ``suffix``) against 0."""
    a_e.plot(
        t, _d(tr["E_ch"]), color="C2", lw=1.2, label=r"$E_{ch}=\int(f_{md}\dot{x}'_m - f_s\dot{x}_{sd})\,dt$" + suffix
    )
    a_e.axhline(0.0, color="k", lw=0.6)
    a_e.set_ylabel("channel energy [J]")


def _shifted(m: dict) -> str:
    """The figure's line of shifted RMSEs (velocity, force)."""
    return f"shifted RMSE: velocity {_fmt(m['rmse_velocity'])} m/s, force {_fmt(m['rmse_force'])} N"


def _plot_tracking(spec: RunSpec, tr: Trace, out_dir: Path) -> Path:
    """Velocities, forces and channel energy (Figs. 12, 13, 17-19 and the TDPA extra)."""
    p = tr.params
    t = _d(tr["t"])
    fig, axes = _figure(3)
    a_v, a_f, a_e = axes[:, 0]
    _velocity_force(a_v, a_f, t, tr)
    _channel_energy(a_e, t, tr, "")
    m = tr.metrics
    extra = f"{_shifted(m)}; min channel energy {_fmt(m['channel_energy_min'])} J"
    if tr.diverged:
        extra = (
            f"unstable: the run stopped when |f_s| passed the {p.force_limit:g} N limit; min channel energy "
            f"{_fmt(m['channel_energy_min'])} J\nshifted RMSE is 0 by construction (the signals are only delayed)"
        )
    if p.structure == "tdpa":
        extra = "a baseline added by this project, not a result of the paper\n" + extra
    ripple = hf_ripple(tr)
    if ripple is not None:
        extra += (
            f"\nwarning: a ~{ripple['freq_hz']:.0f} Hz ripple grows \u00d7{ripple['growth']:.0f} from t = 10-20 s to "
            f"the last 10 s (discrete-time artefact? see table2.md)"
        )
    return _finish(fig, axes, tr, out_dir / f"{spec.key}.png", spec.figure, extra)


def _plot_wvc(spec: RunSpec, tr: Trace, out_dir: Path) -> Path:
    """Fig. 14: velocities, forces, reservoirs E'_m, E'_s and channel energy."""
    p = tr.params
    t = _d(tr["t"])
    fig, axes = _figure(4)
    a_v, a_f, a_r, a_e = axes[:, 0]
    _velocity_force(a_v, a_f, t, tr)
    k_m, k_s = tr["k_m"], tr["k_s"]
    a_r.plot(
        t, _d(tr["E_m"]), color="C0", lw=1.2, label=f"$E'_m$ (master), gain $k_m$ = {k_m.min():.4f}..{k_m.max():.4f}"
    )
    a_r.plot(
        t, _d(tr["E_s"]), color="C3", lw=1.2, label=f"$E'_s$ (slave), gain $k_s$ = {k_s.min():.4f}..{k_s.max():.4f}"
    )
    a_r.set_ylabel("reservoir [J]\n(paper's scale)")
    _channel_energy(a_e, t, tr, " (power)")
    ec_paper = np.cumsum(tr["u_m"] * tr["v_m"] - tr["u_s"] * tr["v_s"]) * p.dt
    a_e.plot(t, _d(ec_paper), color="C4", lw=1.0, ls=":", label=r"paper's printed $E_c=\int(u_m v_m - u_s v_s)\,dt$")
    m = tr.metrics
    extra = (
        f"{_shifted(m)}; E'_m {p.E_m0:g} \u2192 {m['E_m_final']:.4g} J, E'_s {p.E_s0:g} \u2192 {m['E_s_final']:.4g} J"
    )
    return _finish(fig, axes, tr, out_dir / f"{spec.key}.png", spec.figure, extra)


def _shift(a: np.ndarray, n: int) -> np.ndarray:
    """a(t - n dt), NaN before the first n samples."""
    out = np.full_like(a, np.nan)
    out[n:] = a[: a.size - n]
    return out


def _plot_shifted(spec: RunSpec, tr: Trace, out_dir: Path) -> Path:
    """Fig. 15: x_m(t-T) vs x_sd(t) and f_s(t-T) vs f_md(t), plus the shifted errors."""
    p = tr.params
    nf, nb = p.n_fwd, p.n_back
    t = _d(tr["t"])
    xm_sh = p.k_p * _shift(tr["xm_dot"], nf)
    fs_sh = _shift(tr["f_s"], nb)
    fig, axes = _figure(2, 2, height=2.6)
    (a_v, a_f), (a_ev, a_ef) = axes
    a_v.plot(t, _d(xm_sh), color="C0", lw=1.0, label=r"$\dot{x}_m(t-T)$")
    a_v.plot(t, _d(tr["xsd_dot"]), color="C3", lw=1.0, ls="--", label=r"$\dot{x}_{sd}(t)$")
    a_v.set_ylabel("velocity [m/s]")
    a_v.set_title("shifted velocity tracking", fontsize=9)
    a_f.plot(t, _d(fs_sh), color="C0", lw=1.0, label=r"$f_s(t-T)$")
    a_f.plot(t, _d(tr["f_md"]), color="C3", lw=1.0, ls="--", label=r"$f_{md}(t)$")
    a_f.set_ylabel("force [N]")
    a_f.set_title("shifted force tracking", fontsize=9)
    ev = tr["xsd_dot"] - xm_sh
    ef = tr["f_md"] - fs_sh
    a_ev.plot(t, _d(ev), color="C2", lw=1.0, label=r"$\dot{x}_{sd}(t)-\dot{x}_m(t-T)$")
    a_ev.set_ylabel("velocity error [m/s]")
    a_ef.plot(t, _d(ef), color="C2", lw=1.0, label=r"$f_{md}(t)-f_s(t-T)$")
    a_ef.set_ylabel("force error [N]")
    m = tr.metrics
    extra = (
        f"signals shifted by one trip T = {nf * p.dt * 1e3:.0f} ms; shifted RMSE: velocity "
        f"{_fmt(m['rmse_velocity'])} m/s, force {_fmt(m['rmse_force'])} N"
    )
    return _finish(fig, axes, tr, out_dir / f"{FIG15}.png", 15, extra)


def _plot_scaled(spec: RunSpec, tr: Trace, out_dir: Path) -> Path:
    """Figs. 20-21: raw and scaled-back velocity and force tracking."""
    p = tr.params
    t = _d(tr["t"])
    fig, axes = _figure(2, 2, height=2.6)
    (a_v, a_f), (a_vs, a_fs) = axes
    a_v.plot(t, _d(tr["xm_dot"]), color="C0", lw=1.0, label=r"$\dot{x}_m$ (master)")
    a_v.plot(t, _d(tr["xsd_dot"]), color="C3", lw=1.0, ls="--", label=r"$\dot{x}_{sd}$ (slave desired)")
    a_v.set_ylabel("velocity [m/s]")
    a_v.set_title("raw velocities", fontsize=9)
    a_f.plot(t, _d(tr["fp_md"]), color="C0", lw=1.0, label=r"$f'_{md}=k_f f_{md}$ (felt at master)")
    a_f.plot(t, _d(tr["f_s"]), color="C3", lw=1.0, ls="--", label=r"$f_s$ (contact, slave)")
    a_f.set_ylabel("force [N]")
    a_f.set_title("raw forces", fontsize=9)
    a_vs.plot(t, _d(tr["xm_dot"]), color="C0", lw=1.0, label=r"$\dot{x}_m$")
    a_vs.plot(t, _d(tr["xsd_dot"]) / p.k_p, color="C3", lw=1.0, ls="--", label=r"$\dot{x}_{sd}/k_p$")
    a_vs.set_ylabel("velocity [m/s]")
    a_vs.set_title(r"scaled back: $\dot{x}_{sd}/k_p$ vs $\dot{x}_m$", fontsize=9)
    a_fs.plot(t, _d(tr["f_s"]), color="C0", lw=1.0, label=r"$f_s$")
    a_fs.plot(t, _d(tr["fp_md"]) / p.k_f, color="C3", lw=1.0, ls="--", label=r"$f'_{md}/k_f$")
    a_fs.set_ylabel("force [N]")
    a_fs.set_title(r"scaled back: $f'_{md}/k_f$ vs $f_s$", fontsize=9)
    m = tr.metrics
    extra = (
        f"achieved scales (shifted ratio, mean \u00b1 sd): k_p {m['achieved_k_p_mean']:.3g} \u00b1 "
        f"{m['achieved_k_p_std']:.2g}, k_f {m['achieved_k_f_mean']:.3g} \u00b1 {m['achieved_k_f_std']:.2g}"
    )
    return _finish(fig, axes, tr, out_dir / f"{spec.key}.png", spec.figure, extra)


def _plot_fig5(out_dir: Path) -> Path:
    """Fig. 5: the regulation gain alpha(1 - exp(-beta E')) against E' and against beta (pure formula)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11.0, 4.2), dpi=DPI)
    a_e, a_b = fig.subplots(1, 2)
    alpha = 1.0
    E = np.linspace(0.0, 30.0, 601)
    for i, beta in enumerate((0.05, 0.1, 0.2, 0.5, 1.0)):
        a_e.plot(E, alpha * (1 - np.exp(-beta * E)), color=f"C{i}", lw=1.4, label=f"\u03b2 = {beta:g} 1/J")
    a_e.set_xlabel("energy reservoir E'(t) [J]")
    a_e.set_ylabel(r"regulation gain $\alpha(1-e^{-\beta E'})$ [-]")
    a_e.set_title("gain against the reservoir level (\u03b1 = 1)", fontsize=9)
    beta = np.linspace(0.0, 2.0, 401)
    for i, e0 in enumerate((1.0, 2.0, 5.0, 10.0, 20.0)):
        a_b.plot(beta, alpha * (1 - np.exp(-beta * e0)), color=f"C{i}", lw=1.4, label=f"E'(0) = {e0:g} J")
    a_b.set_xlabel("\u03b2 [1/J]")
    a_b.set_ylabel("regulation gain at t = 0 [-]")
    a_b.set_title("gain against \u03b2 for several initial reservoirs E'(0)", fontsize=9)
    k0 = 1 - math.exp(-0.2 * 10.0)
    for ax, x in ((a_e, 10.0), (a_b, 0.2)):
        ax.plot([x], [k0], "ko", ms=5, zorder=5)
        ax.annotate(
            f"simulation set-up (\u03b2 = 0.2, E'(0) = 10 J):\nk = {k0:.3f}, bias factor (1\u2212k)/(1+k) = "
            f"{(1 - k0) / (1 + k0):.3f}",
            (x, k0),
            xytext=(0.25, 0.04),
            textcoords="axes fraction",
            fontsize=8,
            arrowprops={"arrowstyle": "->", "lw": 0.8},
        )
        ax.axhline(1.0, color="k", lw=0.6, ls=":")
        ax.set_ylim(-0.02, 1.05)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="lower right", bbox_to_anchor=(1.0, 0.17), fontsize=8)
    fig.suptitle(
        "Fig. 5: effect of \u03b2 and the reservoir E' on the WVC regulation gain \u03b1(1\u2212exp(\u2212\u03b2E')) "
        "(formula, Eqs. 25\u201326)\ngain 0 = compensation off (plain WVT); gain 1 = full compensation "
        "(equals direct force feedback)",
        fontsize=10,
    )
    return _save(fig, out_dir / f"{FIG5}.png")


FELT_DELAY = 0.05  # s: the ideal loop is unstable past T* = 0.132 s (impedance.ideal_delay_margin), so not 0.2 s
FELT_OMEGAS = np.geomspace(2.0, 80.0, 14)
FELT_PANELS = (
    ("direct (the ideal case, k = 1)", {"structure": "direct"}),
    ("WVT, b = 40 N s/m (k = 0)", {"structure": "wvt", "b": 40.0}),
    ("WVC, b = 40, \u03b2 = 0.2, E'(0) = 10 J (k = 0.865)", {"structure": "wvc", "b": 40.0}),
)


def felt_sweeps(log: Callable[[str], Any] = print) -> list[tuple[dict, dict]]:
    """The frequency sweeps of the felt-impedance figure: per panel of ``FELT_PANELS``, (ideal slave, PD slave)
    results of ``impedance.felt_impedance``; logs each panel's agreement of the ideal slave with Eq. 41."""
    from .impedance import agreement, felt_impedance

    base = Params(delay_s=FELT_DELAY, duration_s=30.0)
    out = []
    for _title, over in FELT_PANELS:
        # settle 2 s, 2 whole periods of the slowest w: within 0.2 % of a 5 s / 3-period sweep, ~4x cheaper
        ideal = felt_impedance(base.replace(ideal_slave=True, **over), FELT_OMEGAS, settle_s=2.0, min_periods=2)
        pd = felt_impedance(base.replace(ideal_slave=False, **over), FELT_OMEGAS, settle_s=2.0, min_periods=2)
        ag = agreement(ideal["Z_measured"], ideal["Z_theory"])
        log(
            f"felt impedance, {over['structure']}: ideal slave vs Eq. 41 |Z| {100 * ag['max_abs_mag_err']:.3g} %, "
            f"phase {ag['max_abs_phase_deg']:.3g} deg"
        )
        out.append((ideal, pd))
    return out


def _plot_felt_impedance(out_dir: Path, sweeps: list[tuple[dict, dict]]) -> Path:
    """Felt impedance Z_felt = F'_md/Xdot_m (Eq. 41) measured by the frequency sweeps of ``felt_sweeps``,
    against theory.

    Columns: direct (the ideal case), WVT, WVC. Rows: magnitude and phase. Solid line: Eq. 41,
    k_p k_f e^{-2iwT} Z_e; dots: measured with the ideal slave; dashed: the structure's exact linear theory
    (bias terms, ``impedance.theory_linear``); open squares and dotted line: the stiff PD slave, measured and
    linear theory. Eq. 41 is exact only for k = 1 with the ideal slave (left, dots on the line to ~1 %)."""
    from .impedance import agreement, theory_eq41, theory_linear

    fig, axes = _figure(2, 3, height=3.0)
    for j, ((title, over), (ideal, pd)) in enumerate(zip(FELT_PANELS, sweeps)):
        w = ideal["omega"]
        wf = np.geomspace(w.min(), w.max(), 600)
        p_i, p_pd = ideal["params"], pd["params"]
        curves = [(theory_eq41(p_i, wf), "k", "-", "Eq. 41: $k_pk_fe^{-2i\\omega T}Z_e$")]
        if over["structure"] != "direct":
            curves.append((theory_linear(p_i, wf), "C0", "--", "linear theory with bias terms, ideal slave"))
        curves.append((theory_linear(p_pd, wf), "C3", ":", "linear theory, PD slave"))
        a_m, a_p = axes[0, j], axes[1, j]
        for z, color, ls, label in curves:
            a_m.loglog(wf, np.abs(z), color=color, ls=ls, lw=1.3, label=label)
            a_p.semilogx(wf, np.degrees(np.unwrap(np.angle(z))), color=color, ls=ls, lw=1.3)
        for r, style, label in (
            (ideal, {"marker": "o", "color": "C0", "ms": 5}, "measured, ideal slave"),
            (pd, {"marker": "s", "mfc": "none", "color": "C3", "ms": 6}, "measured, PD slave"),
        ):
            zm = r["Z_measured"]
            a_m.loglog(w, np.abs(zm), ls="none", label=label, **style)
            ph = np.degrees(np.unwrap(np.angle(zm)))
            a_p.semilogx(w, ph, ls="none", **style)
        ag = agreement(ideal["Z_measured"], ideal["Z_theory"])
        a_m.set_title(
            f"{title}\nideal slave vs Eq. 41: |Z| {100 * ag['max_abs_mag_err']:.2g} %, "
            f"phase {ag['max_abs_phase_deg']:.2g}\u00b0",
            fontsize=8.5,
        )
        a_m.set_ylabel("|Z_felt| [N s/m]")
        a_p.set_ylabel("phase [deg]")
        a_p.set_xlabel("\u03c9 [rad/s]")
        from matplotlib.ticker import LogLocator, NullFormatter, ScalarFormatter

        for ax in (a_m, a_p):
            ax.grid(True, which="both", alpha=0.3)
            ax.set_xticks([2, 5, 10, 20, 50, 80])
            ax.xaxis.set_major_formatter(ScalarFormatter())
            ax.xaxis.set_minor_formatter(NullFormatter())
        a_m.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        a_m.yaxis.set_major_formatter(ScalarFormatter())
        a_m.yaxis.set_minor_formatter(NullFormatter())
        a_m.legend(fontsize=7, loc="lower left")
    fig.suptitle(
        f"Felt impedance Z_felt = F'_md/\u1e8a_m at the master port (Eq. 41), frequency sweep f_h = sin(\u03c9t) N, "
        f"T = {FELT_DELAY * 1e3:.0f} ms, k_p = k_f = 1 (not a paper figure)\nT = 50 ms because the ideal loop (k = 1, "
        "ideal slave) is unstable past T* = 0.132 s; Eq. 41 is exact only there (left: measured on the line up to the "
        "discrete half-step lag).\nWVT and WVC (k < 1) depart by their bias terms and follow the exact linear theory; "
        "a "
        "real PD slave adds its own dynamics.",
        fontsize=9,
    )
    return _save(fig, out_dir / f"{FELT}.png")


def hf_ripple(tr: Trace, min_growth: float = 3.0) -> dict | None:
    """A growing high-frequency oscillation of f_md: its frequency and growth from t in [10, 20) s to the
    last 10 s, or None when the ripple does not grow by ``min_growth`` (or the run is too short/diverged).

    The ripple is measured by the largest second difference of f_md (insensitive to the 1 rad/s motion)."""
    n = tr.steps
    w = round(10.0 / tr.params.dt)
    if tr.diverged or n < 3 * w:
        return None
    f = tr["f_md"]
    d2 = np.abs(f[2:] - 2 * f[1:-1] + f[:-2])
    early, late = d2[w : 2 * w].max(), d2[-w:].max()
    if early <= 0 or late / early < min_growth:
        return None
    a = f[-w:] - np.convolve(f[-w:], np.ones(101) / 101, mode="same")
    spec = np.abs(np.fft.rfft(a[101:-101] * np.hanning(a.size - 202)))
    freq = np.fft.rfftfreq(a.size - 202, tr.params.dt)[int(spec[1:].argmax()) + 1]
    return {"freq_hz": float(freq), "growth": float(late / early)}


# ----------------------------------------------------------------------------------------------- table


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    if abs(v) < 1e-12:
        return "0"  # exact up to rounding (e.g. tracking that holds by construction)
    return f"{v:.{digits}g}"


def reductions(traces: dict[str, Trace]) -> dict[str, float]:
    """WVC's reduction of each shifted RMSE against WVT, in %."""
    wvt, wvc = traces["fig13_wvt"].metrics, traces["fig14_wvc"].metrics
    return {q: 100.0 * (1.0 - wvc[f"rmse_{q}"] / wvt[f"rmse_{q}"]) for q in ("velocity", "position", "force")}


TABLE_ORDER = (
    "fig12_direct",
    "fig13_wvt",
    "fig14_wvc",
    KAWASHIMA_ROW,
    "fig17_bate2011",
    "fig18_ye2009",
    "fig19_ye2010",
    "extra_tdpa_not_in_paper",
    "fig20_scaled_0p5_2",
    "fig21_scaled_0p05_20",
)
"""The rows of Table 2 (reproduced), in the paper's order; ``KAWASHIMA_ROW`` is a row without a run."""


def _table(traces: dict[str, Trace]) -> str:
    head = (
        "| structure | paper fig. | b [N s/m] | k_p, k_f | RMSE velocity [m/s] | RMSE position [m] | "
        "RMSE force [N] | peak contact force [N] | energy generated [J] | diverged? |"
    )
    lines = [
        "# Table 2 (reproduced): comparison of the simulated structures",
        "",
        "Set-up: the paper's section 5.2 simulation (Table 1 plant, bonded Kelvin-Boltzmann tissue, "
        "f_h = sin(t) N, one-way delay T = 200 ms, 1 kHz, 40 s), generated by `wvc_sim.paper.reproduce()`.",
        "",
        head,
        "|" + "---|" * (head.count("|") - 1),
    ]
    lines += _structure_rows(traces)
    specs = {r.key: r for r in RUNS}
    ripples = {specs[k].row: r for k in TABLE_ORDER if k in traces and (r := hf_ripple(traces[k])) is not None}
    lines += _wvc_against_wvt(traces)
    lines += _notes(traces, ripples)
    return "\n".join(lines) + "\n"


def _structure_rows(traces: dict[str, Trace]) -> list[str]:
    """Table 2's rows: one a structure (``TABLE_ORDER``)."""
    lines = []
    specs = {r.key: r for r in RUNS}
    for key in TABLE_ORDER:
        if key == KAWASHIMA_ROW:
            lines.append(
                f"| {KAWASHIMA_ROW} | 16 (no figure) | 40 (paper; with \u03b1 = 40) | 1, 1 | "
                + " | ".join(["not implemented: source unavailable"] + ["\u2014"] * 5)
                + " |"
            )
            continue
        spec, tr = specs[key], traces[key]
        p, m = tr.params, tr.metrics
        name = spec.row + (" (reconstructed)" if p.structure in RECONSTRUCTED else "")
        b = "\u2014" if p.structure in ("direct", "tdpa") else f"{p.b:g}"
        fig = str(spec.figure) if spec.figure is not None else "not in the paper"
        if key == "fig14_wvc":
            fig = "14, 15"
        div = f"yes, at t = {tr['t'][-1]:.2f} s" if m["diverged"] else "no"
        rmse = [VOID if m["diverged"] else _fmt(m[f"rmse_{q}"]) for q in ("velocity", "position", "force")]
        lines.append(
            f"| {name} | {fig} | {b} | {p.k_p:g}, {p.k_f:g} | {' | '.join(rmse)} | "
            f"{_fmt(m['peak_contact_force'])} | {_fmt(m['energy_generated'])} | {div} |"
        )
    return lines


def _wvc_against_wvt(traces: dict[str, Trace]) -> list[str]:
    """WVC's shifted RMSEs against WVT's on the same set-up, and the reductions."""
    red = reductions(traces)
    wvt, wvc = traces["fig13_wvt"].metrics, traces["fig14_wvc"].metrics
    lines = [
        "",
        "## WVC against WVT (same set-up, b = 40 N s/m)",
        "",
        "| shifted RMSE | WVT | WVC | reduction by WVC [%] |",
        "|---|---|---|---|",
    ]
    for q, unit in (("velocity", "m/s"), ("position", "m"), ("force", "N")):
        lines.append(f"| {q} [{unit}] | {_fmt(wvt[f'rmse_{q}'], 4)} | {_fmt(wvc[f'rmse_{q}'], 4)} | {red[q]:.1f} |")
    lines += [
        "",
        f"Against WVT, WVC reduces the shifted RMSE of velocity by {red['velocity']:.1f} %, of position by "
        f"{red['position']:.1f} % and of force by {red['force']:.1f} %.",
        "",
    ]
    return lines


def _notes(traces: dict[str, Trace], ripples: dict[str, dict]) -> list[str]:
    """Table 2's notes: what the figures mean, what is reconstructed, and each growing ripple found."""
    lines = [
        "## Notes",
        "",
        "- **Shifted RMSE** uses the one-trip delay N = T/dt = "
        f"{traces['fig13_wvt'].params.n_fwd} steps: RMSE_v = rms(xsd_dot(i) \u2212 k_p xm_dot(i\u2212N)), "
        "RMSE_x = rms(x_sd(i) \u2212 k_p x_m(i\u2212N)), RMSE_f = rms(f_md(i) \u2212 f_s(i\u2212N)), over i \u2265 N. "
        "The paper's Eqs. 45\u201347 print (i\u22121); that is a typo for the delay shift.",
        f"- **A diverged run** has no tracking figures ({VOID}): direct force feedback only delays the signals, so its "
        "shifted RMSE would be 0 by construction (xsd_dot(t) = xm_dot(t\u2212T), f_md(t) = f_s(t\u2212T)) over the "
        "part that was simulated, which is not a good result: the loop is unstable and the run stopped when |f_s| "
        f"passed {traces['fig12_direct'].params.force_limit:g} N. Its peak force and generated energy are those at "
        "the stop. A run also counts as unstable when its channel generates more energy than its reservoirs "
        "allowed, or its oscillation grows (docs/passivity.md).",
        "- **Energy generated** = max(0, \u2212min_t E_ch(t)) with "
        "E_ch = \u222b(f_md k_p xm_dot \u2212 f_s xsd_dot) dt, "
        "the energy the channel put out beyond what entered it (0 for a passive channel).",
        "- **Scaled WVC rows** are in slave-side units: the velocity error compares xsd_dot with k_p xm_dot, and the "
        "force error compares f_md (before k_f) with f_s, so they shrink with k_p and are not comparable with the "
        "unscaled rows.",
        "- **[35] Kawashima et al. 2009** (paper Fig. 16): not implemented: source unavailable. No stand-in was made.",
        "- **[36]\u2013[38]** are reconstructions from the paper's description (spec section 5), not the authors' "
        "code; [36] uses b = 600 N s/m as in the paper, [37] and [38] use b = 40 N s/m (b for [38] is not stated).",
        "- **TDPA** (time-domain passivity approach) is an extra baseline added by this project; it is not in the "
        "paper.",
        "- The slave controller is not given in the paper; this project uses a stiff PD (4000 N/m, 400 N s/m). "
        "Whether direct feedback diverges depends on it (spec section 3.5).",
    ]
    for row, r in ripples.items():
        lines.append(
            f"- **Growing ripple in {row}:** f_md carries a ~{r['freq_hz']:.0f} Hz oscillation whose amplitude grows "
            f"\u00d7{r['growth']:.0f} between t = 10-20 s and the last 10 s while the channel energy stays \u2265 0, "
            "so the energy must come from the discrete-time implementation of the terminations, not the channel "
            "(not yet "
            "diagnosed). It is small within 40 s and inflates the RMSEs only slightly, but the run is not "
            "asymptotically stable."
        )
    return lines


# ----------------------------------------------------------------------------------------------- entry


def _draw(job: tuple) -> Path:
    """One figure: (plotting function, its arguments)."""
    fn, *args = job
    return fn(*args)


def _drawing_pool():
    """Worker processes for the figures (matplotlib is most of ``reproduce``'s time; one figure does not depend
    on another), one per core, or None on one core. Forked here, before this process runs anything (so before
    any compiled batch starts its threads), with matplotlib already imported."""
    import matplotlib.figure  # noqa: F401 (imported once, shared by the forked workers)

    cores = os.cpu_count() or 1
    return multiprocessing.get_context("fork").Pool(cores) if cores > 1 else None


def reproduce(out_dir: Path, log: Callable[[str], Any] = print) -> list[Path]:
    """Run every simulation of the paper's section 5.2, write the figures and ``table2.md``; return their paths."""
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    pool = _drawing_pool()
    try:
        draw = pool.apply_async if pool is not None else None
        pending: list[tuple[Any, str]] = []

        def figure(note: str, *job) -> None:
            pending.append((draw(_draw, (job,)) if draw else _draw(job), note))

        figure("", _plot_fig5, out_dir)  # needs no run: a worker draws it meanwhile
        # the longest drawing next, not last, so that the workers finish together
        figure("Eq. 41 measured by a frequency sweep", _plot_felt_impedance, out_dir, felt_sweeps(log))
        traces: dict[str, Trace] = {}
        for spec in RUNS:
            tr = run(params_for(spec))
            traces[spec.key] = tr
            state = f"{LABELS[tr.params.structure]}, " + (
                f"DIVERGED at t = {tr['t'][-1]:.2f} s" if tr.diverged else "stable"
            )
            if spec.key == "fig14_wvc":
                figure(state, _plot_wvc, spec, tr, out_dir)
                figure("the same run, shifted by the delays", _plot_shifted, spec, tr, out_dir)
            else:
                scaled = tr.params.k_p != 1.0 or tr.params.k_f != 1.0
                figure(state, _plot_scaled if scaled else _plot_tracking, spec, tr, out_dir)
        written = []
        for result, note in pending:
            path = result.get(timeout=DRAW_TIMEOUT_S) if draw else result
            written.append(path)
            log(f"wrote {path.name}" + (f": {note}" if note else ""))
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()
    log(f"Fig. 16 ([35]): {NOT_IMPLEMENTED['kawashima2009']}")
    table = out_dir / "table2.md"
    table.write_text(_table(traces))
    written.append(table)
    red = reductions(traces)
    log(
        f"wrote table2.md; WVC vs WVT RMSE reduction: velocity {red['velocity']:.1f} %, position "
        f"{red['position']:.1f} %, force {red['force']:.1f} %"
    )
    log(f"reproduce() took {time.perf_counter() - t0:.1f} s")
    return written


DRAW_TIMEOUT_S = 600.0
"""How long ``reproduce`` waits for one figure from a worker."""


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description="Reproduce the paper's simulation figures and Table 2.")
    ap.add_argument("out_dir", type=Path, nargs="?", default=Path("out/paper"))
    args = ap.parse_args(argv)
    reproduce(args.out_dir)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
