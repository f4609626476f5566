"""When a run counts as unstable: the one rule every run steps through (docs/passivity.md, "When a run counts as
unstable"). Plain Python on floats that ``wvc_sim.kernel`` compiles into its loops (the offline run, the batch,
maps, compare, the paper's study, the live lane and its ghosts), checked after every step:

1. **Force or blow-up** (as before): |f_s| > ``force_limit``, or f_md not finite (|f_md| >= ``BLOWUP``).
2. **Energy beyond the allowance** (structures with reservoirs, ``RESERVOIRS``: WVC). Since the channel last
   started (t0: the start, a Reset, or a restart by a new structure or delay), the channel has generated
   G(t) = E_ch(t0) - E_ch(t) (Eq. 11's E_ch, physical J), and the compensation was allowed
   A(t) = 1/2 (E'_m(t0) + E'_s(t0) + C(t)): what the reservoirs held at t0 plus what they collected since,
   C(t) = sum over steps of [dE'_m]+ + [dE'_s]+ (Eqs. 23-24; the halves because the paper's reservoirs count
   2x physical J, docs/model.md §3.1). Unstable when G(t) > A(t) + ``E_TOL``: the regulator (Eqs. 25-26) let
   out more than the reservoirs ever had. The same accounting as the tuner's (``tune.allowance``). Structures
   without reservoirs have no allowance to hold them to (A = inf): the rule does not judge their energy.
3. **Growth**: over successive windows of ``window_steps`` (two round trips, at least ``WINDOW_MIN_S``), the
   peak |f_s| of a window exceeds ``GROWTH`` x the previous window's, ``GROWTH_WINDOWS`` windows in a row, each
   from a previous peak of at least ``GROWTH_FLOOR`` x ``force_limit``: an oscillation whose envelope grows
   geometrically. A ramp of the operator's input grows by (k+1)/k a window and never passes.

The state a lane carries for 2 and 3 is a ``Watch``, started by ``start`` and advanced by ``step``; ``reason``
says in words why a step counts as unstable.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .catalog import RESERVOIRS

BLOWUP = 1e12
"""|f_md| past this counts as non-finite: the run has blown up."""
E_TOL = 1e-3
"""J: the energy rule's tolerance (rounding, and energies too small to matter: shown in plain text)."""
"""The structures whose compensation draws on energy reservoirs (Eqs. 23-26): the ones the energy rule judges."""
GROWTH = 1.4
"""A window's peak |f_s| over the previous one's that counts as growth."""
GROWTH_WINDOWS = 4
"""Successive growing windows that make a run unstable (1.4^4 = 3.8x in all)."""
GROWTH_FLOOR = 1e-3
"""Of the force limit: the smallest previous peak from which growth counts (0.1 N at the default 100 N)."""
WINDOW_MIN_S = 0.5
"""s: the shortest growth window (the operator's input changes slower than this)."""
WINDOW_ROUND_TRIPS = 2
"""Growth windows are this many round trips long (delay oscillations have periods up to about two)."""

OK, LIMIT, ENERGY, GROWN = 0, 1, 2, 3
"""``step``'s codes: no finding; force limit or blow-up; energy beyond the allowance; growth."""
SAYS_ENERGY = "the channel generated more energy than the compensation was allowed"
SAYS_GROWTH = "the oscillation grows"
"""How ``reason`` begins for rules 2 and 3."""


class Watch(NamedTuple):
    """What a lane carries for the rule between steps (all floats, so the compiled loops store it as a row)."""

    e_ref: float  # E_ch when the channel started (t0)
    allow: float  # 1/2 (E'_m(t0) + E'_s(t0)); inf for a structure without reservoirs
    half_c: float  # 1/2 C: half what the reservoirs collected since t0
    e_m: float  # E'_m after the previous step
    e_s: float  # E'_s after the previous step
    peak: float  # the current window's peak |f_s|
    prev: float  # the previous window's peak |f_s|
    grown: float  # windows in a row that grew by GROWTH
    pos: float  # steps into the current window
    length: float  # the window's length in steps


WATCH = Watch._fields


def allowance(structure: str, e_m: float, e_s: float) -> float:
    """1/2 (E'_m + E'_s), what the reservoirs hold (physical J), for a structure with reservoirs; inf without."""
    return 0.5 * (e_m + e_s) if structure in RESERVOIRS else math.inf


def window_steps(n_fwd: int, n_back: int, dt: float) -> int:
    """The growth window in steps: ``WINDOW_ROUND_TRIPS`` round trips, at least ``WINDOW_MIN_S``."""
    return max(round(WINDOW_MIN_S / dt), WINDOW_ROUND_TRIPS * (n_fwd + n_back))


def start(e_ch: float, e_m: float, e_s: float, allow: float, length: float) -> Watch:
    """The watch of a channel that starts now: E_ch, the reservoirs and their ``allowance``, the window length."""
    return Watch(e_ch, allow, 0.0, e_m, e_s, 0.0, 0.0, 0.0, 0.0, length)


def step(w: Watch, row, limit: float) -> tuple[Watch, int]:
    """The watch after a step's ``row`` (``signals.Row``) and the step's code (``OK``, ``LIMIT``, ``ENERGY``,
    ``GROWN``: the module doc's rules 1-3, in that order)."""
    fs = row.f_s
    code = OK if -limit <= fs <= limit and -BLOWUP < row.f_md < BLOWUP else LIMIT
    half_c = w.half_c + 0.5 * (max(row.E_m - w.e_m, 0.0) + max(row.E_s - w.e_s, 0.0))
    if code == OK and w.e_ref - row.E_ch > w.allow + half_c + E_TOL:
        code = ENERGY
    peak = max(w.peak, abs(fs))
    prev, grown, pos = w.prev, w.grown, w.pos + 1.0
    if pos >= w.length:  # the window ends: did its peak grow?
        grown = grown + 1.0 if peak > GROWTH * prev and prev >= GROWTH_FLOOR * limit else 0.0
        if code == OK and grown >= GROWTH_WINDOWS:
            code = GROWN
        prev, peak, pos = peak, 0.0, 0.0
    return Watch(w.e_ref, w.allow, half_c, row.E_m, row.E_s, peak, prev, grown, pos, w.length), code


def generated(w: Watch, e_ch: float) -> float:
    """G: the energy the channel has generated since it started (J; negative while it holds energy)."""
    return w.e_ref - e_ch


def allowed(w: Watch) -> float:
    """A: the energy the compensation was allowed so far (J; inf for a structure without reservoirs)."""
    return w.allow + w.half_c


def limit_reason(fs: float, fmd: float, limit: float) -> str | None:
    """Why a step passed rule 1: a non-finite signal or the contact force past the safety limit."""
    if not (math.isfinite(fs) and math.isfinite(fmd) and abs(fmd) < BLOWUP):
        return "a signal became non-finite (the loop is unstable)"
    if abs(fs) > limit:
        return f"contact force |f_s| = {abs(fs):.4g} N passed the safety limit {limit:g} N"
    return None


def reason(code: int, w: Watch, fs: float, fmd: float, e_ch: float, limit: float, dt: float) -> str:
    """Why a step with ``code`` counts as unstable, in words with what was measured (w: the watch after it)."""
    if code == ENERGY:
        return (
            f"{SAYS_ENERGY}: {generated(w, e_ch):.3g} J, "
            f"the {w.allow:.3g} J its reservoirs held at the start plus the {w.half_c:.3g} J they collected since "
            "(docs/passivity.md)"
        )
    if code == GROWN:
        return (
            f"{SAYS_GROWTH}: the peak contact force rose by more than {GROWTH:g}x in each of "
            f"{GROWTH_WINDOWS} successive {w.length * dt:g} s windows, to {w.prev:.3g} N (docs/passivity.md)"
        )
    return limit_reason(fs, fmd, limit) or "diverged"


# --- in words: what a run measured, for the CLI, the paper's table and the demo -------------------------------

TRACKING = (
    "rmse_velocity",
    "rmse_position",
    "rmse_force",
    "rmse_position_now",
    "rmse_force_now",
    "achieved_k_p_mean",
    "achieved_k_p_std",
    "achieved_k_f_mean",
    "achieved_k_f_std",
)
"""A run's tracking figures (Eqs. 45-47, Table 4): void once it diverged (shown as "—"), since an unstable loop has
no tracking to speak of (direct feedback's is 0 by construction up to its stop). Its peak force and energies
stay: they are what it did until it stopped."""
VOID = "\u2014"


def void_tracking(metrics: dict, diverged) -> dict:
    """``metrics`` with the ``TRACKING`` figures None (one run) or NaN (arrays over lanes, ``diverged`` a mask)
    where the run diverged."""
    out = dict(metrics)
    for key in TRACKING:
        if key not in out:
            continue
        if isinstance(diverged, (bool, str)) or diverged is None:
            if diverged:
                out[key] = None
        else:
            out[key] = np.where(np.asarray(diverged, bool), np.nan, np.asarray(out[key], float))
    return out


def energy_line(structure: str, e_ch: float, energy: tuple[float, float] | None) -> tuple[str, bool]:
    """The channel's energy in words and whether it is worth a warning: (text, notable). Notable when the channel
    has generated more than ``E_TOL`` and, for a structure with reservoirs, more than half its allowance."""
    g, a = energy if energy is not None else (-e_ch, allowance(structure, math.inf, math.inf))
    if g <= 0.0:
        since = " \u2265 0: passive so far" if e_ch >= 0.0 else ": nothing generated since the channel restarted"
        return f"channel energy E_ch = {e_ch:.3g} J{since}", False
    budget = f" of the {a:.3g} J its reservoirs allow" if math.isfinite(a) else ""
    notable = g > E_TOL and (not math.isfinite(a) or g > 0.5 * a)
    return f"channel energy E_ch = {e_ch:.3g} J: the channel has generated {g:.3g} J{budget}", notable
