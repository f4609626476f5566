"""Summary figures of a recorded or replayed session, for the CLI: deviation by signal group, pooled scores."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..params import Params
from ..realtime import Command
from ..signals import INDEX
from .codec import params_after

# For reporting replay deviations (the CLI): signals by meaning.
REPORT_GROUPS: dict[str, tuple[str, ...]] = {
    "energy": ("E_m", "E_s", "E_ch"),
    "gains": ("k_m", "k_s"),
    "motion": ("x_m", "x_sd", "x_s", "xm_dot", "xsd_dot", "xs_dot", "t"),
    "forces": ("f_h", "f_md", "fp_md", "f_s"),
    "waves": ("u_m", "v_m", "u_s", "v_s"),
}

GROUP_OF = {n: g for g, names in REPORT_GROUPS.items() for n in names}
_REPORT_COLS = {g: np.array([INDEX[n] for n in names]) for g, names in REPORT_GROUPS.items()}


def deviation_by_group(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """Max abs difference per signal group (NaN where one side is missing counts as inf)."""
    out = {}
    for g, cols in _REPORT_COLS.items():
        d = np.abs(a[:, cols] - b[:, cols])
        d[np.isnan(d)] = np.inf
        out[g] = float(d.max()) if d.size else 0.0
    return out


def session_figures(
    initial: Params, log: Sequence[tuple[int, Command]], steps: np.ndarray, data: np.ndarray
) -> dict[str, Any]:
    """Shifted RMSE (velocity, position, force), peak force, final reservoirs, min channel energy of a session.

    The session is cut into epochs at each Reset (where the lane's t restarts at 0); each epoch is scored by
    ``metrics.from_trace`` with the parameters in effect at its end, and the RMSEs are pooled over epochs
    (weighted by their sample counts). Rows a diverged re-run never reached (NaN) are left out."""
    from ..metrics import from_trace, shift_steps

    good = ~np.isnan(data).any(axis=1)
    n = data.shape[0] if good.all() else int(np.argmin(good))
    data, steps = data[:n], steps[:n]
    t = data[:, INDEX["t"]]
    starts = sorted({0, *np.nonzero(t == 0.0)[0].tolist()}) if n else []
    bounds = list(zip(starts, starts[1:] + [n]))
    sq = {"rmse_velocity": [0.0, 0], "rmse_position": [0.0, 0], "rmse_force": [0.0, 0]}
    peak, e_min, last = 0.0, None, None
    for a, b in bounds:
        p = params_after(initial, log, int(steps[b - 1]))
        m = from_trace(p, data[a:b], None)
        nf_, nb_ = shift_steps(p)
        nv, nf = max(b - a - nf_, 0), max(b - a - nb_, 0)
        for key, w in (("rmse_velocity", nv), ("rmse_position", nv), ("rmse_force", nf)):
            if w and m[key] is not None:
                sq[key][0] += w * m[key] ** 2
                sq[key][1] += w
        peak = max(peak, m["peak_contact_force"] or 0.0)
        if m["channel_energy_min"] is not None:
            e_min = m["channel_energy_min"] if e_min is None else min(e_min, m["channel_energy_min"])
        last = m
    out: dict[str, Any] = {k: (float(np.sqrt(v / w)) if w else None) for k, (v, w) in sq.items()}
    out["peak_contact_force"] = peak
    for k in ("E_m_final", "E_s_final", "channel_energy_final"):
        out[k] = last[k] if last else None
    out["channel_energy_min"] = e_min
    out["structure"] = params_after(initial, log).structure
    out["rows"] = n
    out["epochs"] = len(bounds)
    return out
