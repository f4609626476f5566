"""Why a run stopped, in words for a person (the demo's notice, ``wvc-sim run``'s note): what the channel did, what
Eq. 33 (the scaling block's passivity) did and did not say, a hint about the slave's port where it applies, and the
rule of ``stability`` that fired. The words come from here; the pages only show them.
"""

from __future__ import annotations

from .impedance import divergence_hint
from .params import scaling
from .stability import SAYS_ENERGY, SAYS_GROWTH
from .structures import LABELS


def passivity_note(p, diverged: str | None, energy: tuple[float, float] | None = None) -> str | None:
    """What a scaled run that counted as unstable (``diverged``: its reason) measured against Eq. 33 (k_f >= k_p,
    the scaling block's passivity), which says nothing of the loop's stability (docs/passivity.md); ``energy``:
    (generated, allowed) J when known. None while the run is stable, or unscaled (k_p = k_f = 1)."""
    if diverged is None or (p.k_p == 1.0 and p.k_f == 1.0):
        return None
    if diverged.startswith(SAYS_ENERGY):
        what = (
            f"generated {energy[0]:.3g} J, more than its reservoirs allowed"
            if energy is not None
            else "generated more energy than its reservoirs allowed"
        )
    elif diverged.startswith(SAYS_GROWTH):
        what = "grew an oscillation"
    else:
        what = f"diverged ({diverged})"
    sc = scaling(p)
    held = (
        f"Eq. 33 holds (k_f = {p.k_f:g} \u2265 k_p = {p.k_p:g}), yet this run"
        if sc.passive
        else f"Eq. 33 fails (k_f = {p.k_f:g} < k_p = {p.k_p:g}), and this run"
    )
    return (
        f"{held} {what}: Eq. 33 is about the scaling block alone; the loop gain k_p\u00b7k_f = {sc.loop_gain:.3g}, "
        "the delay and the regulator are what set stability"
    )


def explain(p, diverged: str, e_ch: float, energy: tuple[float, float] | None = None) -> str:
    """Why a run stopped, in words for a person: the structure, what the channel did, what Eq. 33 did not say, a
    hint about the slave's port where it applies (``impedance.divergence_hint``), and the rule that fired."""
    made = f"the channel generated {-e_ch:.3g} J of energy (E_ch < 0)" if e_ch < 0 else f"E_ch = {e_ch:.3g} J"
    if p.structure == "direct":
        why = (
            f"Direct force feedback with a {p.n_fwd * p.dt * 1e3:.0f} ms delay is not passive: {made}, "
            f"so every round trip pumps energy into the loop. It stopped because {diverged}."
        )
    else:
        why = f"{LABELS[p.structure]} became unstable with these settings: it stopped because {diverged}."
        if not diverged.startswith(SAYS_ENERGY):
            why += f" Meanwhile {made}."
        note = passivity_note(p, diverged, energy)
        if note is not None:
            why += f" {note}."
    hint = divergence_hint(p)
    if hint:
        why += f" Note: {hint}."
    return why
