"""Tracking and energy figures of a run (paper Eqs. 45-47 with the delay shift corrected, Table 4, docs/model.md §1).

RMSE_v = rms(xsd_dot(i) - k_p xm_dot(i-N)),  RMSE_x = rms(x_sd(i) - k_p x_m(i-N)),  RMSE_f = rms(f_md(i) - f_s(i-N))
over i >= N (the paper prints (i-1), a typo for the one-trip shift; N forward for motion, backward for force).
The errors "now", at the same instant and over every step, what the shift hides (the lag that a predictor attacks):
RMSE_x,now = rms(x_sd(i) - k_p x_m(i)),  RMSE_f,now = rms(F'_md(i) - k_f f_s(i)) (the force the operator feels against
the scaled contact force).
With a recorded delay trace, N is the trace's mean delay each way (``shift_steps``), not the nominal delay_s.
Achieved scales (Table 4): per-sample ratios xsd_dot(i)/xm_dot(i-N) and f'_md(i)/f_s(i-N), averaged with
weights den^2 so that zero crossings of the denominator do not dominate (the paper does not say how it
treats them): mean = sum(num den)/sum(den^2), std^2 = sum((num - mean den)^2)/sum(den^2), computed about the
nominal scale k as sum((num - k den)^2)/sum(den^2) - (mean - k)^2 (the first sum is the RMSE's, no cancellation).

Scaling block energy (paper Eq. 30): E_sc = int (xdot_m f'_md - x'_m_dot f_md) dt = (1 - k_p/k_f) int xdot_m f'_md
dt, the energy the scaling block absorbed; Eq. 33 (k_f >= k_p) makes it >= 0 only under Eq. 31 (int xdot_m f'_md
>= 0), which an operator driving the master need not satisfy (docs/passivity.md). Reported final and minimum.

Reservoirs (WVC, Eqs. 23-24, the paper's J): their minima over the run, E_m_min and E_s_min (the tuner's "never
negative", ``tune.allowance``). For the other structures they are of what their E_m, E_s signals hold (E'(0)
unchanged, or TDPA's observed energies).

One accumulator gives the SUMS in Python: ``Stream`` (chunks of one lane's rows, constant memory), which
``trace_sums`` feeds a whole trace at once; the compiled batch keeps the same sums step by step
(``kernel._add_sample``), and ``finish`` turns sums into figures once.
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
    "s_exn",
    "s_efn",
    "peak_fs",
    "min_ech",
    "E_m",
    "E_s",
    "E_ch",
    "E_sc",
    "min_esc",
    "min_em",
    "min_es",
    "steps",
)

Sums = NamedTuple("Sums", [(k, float) for k in SUMS])
Sums.__doc__ = "One lane's running SUMS (what ``finish`` turns into figures)."

_V, _X, _XSDD, _XSD, _FS, _FMD, _FPMD = (INDEX[k] for k in ("xm_dot", "x_m", "xsd_dot", "x_sd", "f_s", "f_md", "fp_md"))


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """sum(a b) by numpy's pairwise summation (BLAS's dot spins up its threads, which for these sizes costs
    more CPU than the product itself: docs/performance.md)."""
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
            "rmse_position_now": _sqrt_ratio(s["s_exn"], s["steps"]),
            "rmse_force_now": _sqrt_ratio(s["s_efn"], s["steps"]),
            "peak_contact_force": s["peak_fs"],
            "E_m_final": s["E_m"],
            "E_s_final": s["E_s"],
            "channel_energy_final": s["E_ch"],
            "channel_energy_min": s["min_ech"],
            "energy_generated": np.maximum(0.0, -np.asarray(s["min_ech"])) + 0.0,  # + 0.0: never -0.0
            "scaling_energy_final": s["E_sc"],
            "scaling_energy_min": s["min_esc"],
            "E_m_min": np.asarray(s["min_em"]) + 0.0,
            "E_s_min": np.asarray(s["min_es"]) + 0.0,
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
    """The SUMS of one lane's full trace: ``Stream`` fed the whole trace at once (the one accumulator of the
    figures in Python; ``kernel._add_sample`` is the same sums, step by step, in the compiled batch)."""
    acc = Stream(p)
    acc.update(data)
    return acc.sums()


def scaling_power(p_dt: float, k_p, v, fmd, fpmd):
    """dt (xdot_m f'_md - x'_m_dot f_md): one step of the scaling block's absorbed energy (Eq. 30)."""
    return p_dt * v * (fpmd - k_p * fmd)


class Stream:
    """``from_trace``'s sums over one lane's rows fed in chunks (constant memory: the last max(N_f, N_b) rows of
    the shifted signals are kept, nothing else); ``finish`` gives the same figures."""

    def __init__(self, p: Params):
        self.p = p
        self.nf, self.nb = shift_steps(p)
        self.h = max(self.nf, self.nb)
        self.tail = np.zeros((0, 3))  # (xm_dot, x_m, f_s) of the last rows
        self.k = 0
        self.s = dict.fromkeys(SUMS, 0.0)
        self.s.update(peak_fs=0.0, min_ech=math.inf, min_esc=math.inf, E_m=p.E_m0, E_s=p.E_s0)
        self.s.update(min_em=math.inf, min_es=math.inf)

    def retune(self, p: Params) -> None:
        """Score the next rows with p (a live change of delay, scales or step); the sums so far stay. After a
        longer shift, a row counts once its partner N steps back is one of the rows kept or fed since."""
        if p is self.p or p == self.p:
            return
        self.p = p
        self.nf, self.nb = shift_steps(p)
        self.h = max(self.nf, self.nb)

    def update(self, rows: np.ndarray) -> None:
        """Add the next rows (m, len(SIGNALS))."""
        m = rows.shape[0]
        if m == 0:
            return
        p, s, nf, nb = self.p, self.s, self.nf, self.nb
        back = np.concatenate([self.tail, rows[:, [_V, _X, _FS]]])
        h = self.tail.shape[0]
        with np.errstate(all="ignore"):
            j = max(h, nf)  # first row (in back) with its shifted partner in back
            if j < h + m:
                cur = rows[j - h :]
                dv, dx = back[j - nf : h + m - nf, 0], back[j - nf : h + m - nf, 1]
                ev = cur[:, _XSDD] - p.k_p * dv
                ex = cur[:, _XSD] - p.k_p * dx
                s["n_v"] += ev.size
                s["s_ev"] += _dot(ev, ev)
                s["s_ex"] += _dot(ex, ex)
                s["s_vnd"] += _dot(cur[:, _XSDD], dv)
                s["s_vdd"] += _dot(dv, dv)
            j = max(h, nb)
            if j < h + m:
                cur = rows[j - h :]
                df = back[j - nb : h + m - nb, 2]
                ef = cur[:, _FMD] - df
                s["n_f"] += ef.size
                s["s_ef"] += _dot(ef, ef)
                s["s_fnd"] += _dot(cur[:, _FPMD], df)
                s["s_fdd"] += _dot(df, df)
            exn = rows[:, _XSD] - p.k_p * rows[:, _X]
            efn = rows[:, _FPMD] - p.k_f * rows[:, _FS]
            s["s_exn"] += _dot(exn, exn)
            s["s_efn"] += _dot(efn, efn)
            esc = s["E_sc"] + np.cumsum(scaling_power(p.dt, p.k_p, rows[:, _V], rows[:, _FMD], rows[:, _FPMD]))
            s["peak_fs"] = float(np.maximum(s["peak_fs"], np.max(np.abs(rows[:, _FS]))))  # NaN stays, as from_trace
            s["min_ech"] = float(np.minimum(s["min_ech"], np.min(rows[:, INDEX["E_ch"]])))
            s["min_esc"] = float(np.minimum(s["min_esc"], esc.min()))
            s["min_em"] = float(np.minimum(s["min_em"], np.min(rows[:, INDEX["E_m"]])))
            s["min_es"] = float(np.minimum(s["min_es"], np.min(rows[:, INDEX["E_s"]])))
        s["E_sc"] = float(esc[-1])
        s["E_m"], s["E_s"], s["E_ch"] = (float(rows[-1, INDEX[k]]) for k in ("E_m", "E_s", "E_ch"))
        self.k += m
        s["steps"] = self.k
        self.tail = back[-self.h :] if self.h else back[:0]

    def sums(self) -> dict:
        """The SUMS of the rows fed so far (a run of no rows: its extremes are its start's)."""
        s = dict(self.s)
        if not self.k:
            s.update(min_ech=0.0, min_esc=0.0, min_em=self.p.E_m0, min_es=self.p.E_s0)
        return s

    def finish(self, diverged: str | None) -> dict:
        with np.errstate(all="ignore"):
            return finish(self.sums(), self.p.k_p, self.p.k_f, diverged, scalar=True)
