"""Tracking and energy figures of a run (paper Eqs. 45-47 with the delay shift corrected, Table 4, spec §1).

RMSE_v = rms(xsd_dot(i) - k_p xm_dot(i-N)),  RMSE_x = rms(x_sd(i) - k_p x_m(i-N)),  RMSE_f = rms(f_md(i) - f_s(i-N))
over i >= N (the paper prints (i-1), a typo for the one-trip shift; N forward for motion, backward for force).
With a recorded delay trace, N is the trace's mean delay each way (``shift_steps``), not the nominal delay_s.
Achieved scales (Table 4): per-sample ratios xsd_dot(i)/xm_dot(i-N) and f'_md(i)/f_s(i-N), averaged with
weights den^2 so that zero crossings of the denominator do not dominate (the paper does not say how it
treats them): mean = sum(num den)/sum(den^2), std^2 = sum((num - mean den)^2)/sum(den^2), computed about the
nominal scale k as sum((num - k den)^2)/sum(den^2) - (mean - k)^2 (the first sum is the RMSE's, no cancellation).

Both the trace path (arrays over time, ``trace_sums``) and the compiled batch (running sums per lane,
``kernel``) produce the same SUMS, and ``finish`` turns sums into figures once.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .channel import trace_steps
from .params import Params
from .signals import INDEX

SUMS = (
    "n_v",
    "n_f",
    "s_ev",
    "s_ex",
    "s_ef",
    "s_vnd",
    "s_vdd",
    "s_fnd",
    "s_fdd",
    "peak_fs",
    "min_ech",
    "E_m",
    "E_s",
    "E_ch",
    "steps",
)

Sums = NamedTuple("Sums", [(k, float) for k in SUMS])
Sums.__doc__ = "One lane's running SUMS (what ``finish`` turns into figures)."

_V, _X, _XSDD, _XSD, _FS, _FMD, _FPMD = (INDEX[k] for k in ("xm_dot", "x_m", "xsd_dot", "x_sd", "f_s", "f_md", "fp_md"))


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """sum(a b) by numpy's pairwise summation (BLAS's dot spins up its threads: ~10x the CPU for these sizes)."""
    return float(np.multiply(a, b).sum())


def _sqrt_ratio(a, n):
    return np.sqrt(np.divide(a, n, out=np.full(np.shape(a), np.nan), where=np.asarray(n) > 0))


def finish(s: dict, k_p, k_f, diverged, scalar: bool) -> dict:
    """Figures from sums (scalars for one lane, or arrays over lanes)."""
    with np.errstate(all="ignore"):
        mv = np.asarray(s["s_vnd"]) / s["s_vdd"]
        mf = np.asarray(s["s_fnd"]) / s["s_fdd"]
        var_v = np.asarray(s["s_ev"]) / s["s_vdd"] - (mv - k_p) ** 2
        var_f = k_f * k_f * np.asarray(s["s_ef"]) / s["s_fdd"] - (mf - k_f) ** 2
        out = {
            "diverged": diverged,
            "steps": s["steps"],
            "rmse_velocity": _sqrt_ratio(s["s_ev"], s["n_v"]),
            "rmse_position": _sqrt_ratio(s["s_ex"], s["n_v"]),
            "rmse_force": _sqrt_ratio(s["s_ef"], s["n_f"]),
            "peak_contact_force": s["peak_fs"],
            "E_m_final": s["E_m"],
            "E_s_final": s["E_s"],
            "channel_energy_final": s["E_ch"],
            "channel_energy_min": s["min_ech"],
            "energy_generated": np.maximum(0.0, -np.asarray(s["min_ech"])),
            "achieved_k_p_mean": mv,
            "achieved_k_p_std": np.sqrt(np.maximum(var_v, 0.0)),
            "achieved_k_f_mean": mf,
            "achieved_k_f_std": np.sqrt(np.maximum(var_f, 0.0)),
        }
    if scalar:
        return {k: (v if isinstance(v, (str, type(None), bool)) else _py(v)) for k, v in out.items()}
    return out


def _py(v):
    v = np.asarray(v).item()
    return v if isinstance(v, int) or math.isfinite(v) else None


def shift_steps(p: Params) -> tuple[int, int]:
    """The one-trip shifts N (forward, backward) of the shifted RMSE and the achieved scales: the nominal
    delays, or with a delay trace its mean delays rounded to steps (jitter and loss keep the nominal)."""
    if not p.delay_trace:
        return p.n_fwd, p.n_back
    tf, tb = trace_steps(p.delay_trace, p.dt)
    return max(1, round(sum(tf) / len(tf))), max(1, round(sum(tb) / len(tb)))


def from_trace(p: Params, data: np.ndarray, diverged: str | None) -> dict:
    """Figures of one lane from its full trace (rows up to and including a divergence)."""
    return finish(trace_sums(p, data), p.k_p, p.k_f, diverged, scalar=True)


def trace_sums(p: Params, data: np.ndarray) -> dict:
    """The SUMS of one lane's full trace."""
    (nf, nb), n = shift_steps(p), data.shape[0]
    v, x, xsdd, xsd, fs, fmd, fpmd, ech = (data[:, i] for i in (_V, _X, _XSDD, _XSD, _FS, _FMD, _FPMD, INDEX["E_ch"]))
    dv = v[: max(n - nf, 0)]
    df = fs[: max(n - nb, 0)]
    nv_, nf_ = xsdd[nf:], fpmd[nb:]
    ev = nv_ - p.k_p * dv
    ex = xsd[nf:] - p.k_p * x[: max(n - nf, 0)]
    ef = fmd[nb:] - df
    s = {
        "n_v": ev.size,
        "n_f": ef.size,
        "s_ev": _dot(ev, ev),
        "s_ex": _dot(ex, ex),
        "s_ef": _dot(ef, ef),
        "s_vnd": _dot(nv_, dv),
        "s_vdd": _dot(dv, dv),
        "s_fnd": _dot(nf_, df),
        "s_fdd": _dot(df, df),
        "peak_fs": float(np.max(np.abs(fs))) if n else 0.0,
        "min_ech": float(np.min(ech)) if n else 0.0,
        "E_m": data[-1, INDEX["E_m"]] if n else p.E_m0,
        "E_s": data[-1, INDEX["E_s"]] if n else p.E_s0,
        "E_ch": data[-1, INDEX["E_ch"]] if n else 0.0,
        "steps": n,
    }
    return s
