"""Felt impedance Z_felt(w) = F'_md(w) / Xdot_m(w) at the master port (paper §4.2.2, Eqs. 39-42), measured
from simulation by a frequency sweep and compared with theory. No plotting here (``wvc_sim.paper`` and the demo's
Analysis tab draw it); the sweep's inputs (``check_sweep``) and the statement of where measurement and theory part
(``impedance_summary``) are here.

Measurement. One batch lane per frequency w, operator f_h = A sin(w t). After ``settle_s`` the tail of each
lane is cut to a whole number of its periods and f'_md and xdot_m are projected on e^{-i w t} (a single-bin DFT,
which rejects DC and the other harmonics exactly on whole periods); Z_measured is the ratio of the two
phasors. Both signals are the rows of the same step k: xdot_m(k) is the master's new velocity, the one the
channel sees at step k, and f'_md(k) the force it felt in that step.

Theory (Eq. 41, the paper's): Z_theory = k_p k_f e^{-i w (T_f + T_b)} Z_e(i w), Z_e = F/Xdot of the tissue,
Z_e(s) = Z(s)/s with the Kelvin-Boltzmann Z(s) = F/X = (a_1 s + b_1)/(g_1 s + 1) (docs/model.md §6), and
T_f, T_b the delays as simulated (whole steps).

Where measurement and theory part, and why:

* Eq. 41 is exact for the *ideal* case, k = 1 (structure ``direct``, or WVC with gains that are exactly 1,
  e.g. reg_beta = 1, E_m0 = E_s0 = 1e9) with ``ideal_slave=True``: then f_md(t) = f_s(t - T), xdot_s(t) =
  k_p xdot_m(t - T) and f_s = Z_e xdot_s are algebraic identities (docs/model.md §3.3), so the master's own dynamics
  (M_m, B_m, in the loop) do not enter a ratio measured at its port. What is left is discretisation: the
  slave port is implicit (the tissue force at the step's end, ``pipeline``) and the tissue a zero-order hold,
  a lead of about half a step (phase about +w dt/2, +1.7 deg at 60 rad/s; at most ~0.3 deg below 10 rad/s)
  and a magnitude error below 1 % up to 60 rad/s, both first order in dt.
  Measurement requires the closed loop to be stable: ``ideal_delay_margin`` gives the delay past which the
  ideal loop M_m s + B_m + k_p k_f e^{-2sT} Z_e(s) = 0 has a root in the right half-plane (0.132 s for the
  paper's plant and tissue at k_p k_f = 1, crossover 8.0 rad/s), so the paper's T = 200 ms cannot be measured
  in the ideal case;
  the sweep uses a shorter delay (50 ms by default in ``paper.py``).
* WVT (k = 0) and WVC with k < 1: the bias terms (docs/model.md §3.3, attenuated by rho = (1-k)/(1+k)) make the felt
  impedance differ from Eq. 41. ``Z_linear`` is the exact linear theory for constant gains,
      q = e^{-2sT} (Z_e' - rho_m b)/(1 + rho_s Z_e'/b),   Z_felt = k_p k_f (q + rho_m b)/(1 - rho_s q/b),
  which is b (1 - G e^{-2sT})/(1 + G e^{-2sT}), G = (b - Z_e')/(b + Z_e'), for WVT (the transmission line) and
  Eq. 41 for rho = 0. WVC's gains come from its reservoirs at t = 0 (they drift a little as the reservoirs
  change, which the measurement sees and ``Z_linear`` does not).
* A real (PD) slave adds its dynamics: the channel's slave port then sees
  Z_e' = Z_e (K_d + K_p/s)/(M_s s + B_s + K_d + K_p/s + Z_e) instead of Z_e; ``Z_linear`` includes it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .batch import run_batch
from .catalog import WAVE
from .params import ParamError, Params
from .structures import LABELS

LINEAR_STRUCTURES = ("direct", "wvt", "wvc")
"""Structures with a closed-form linear Z_felt (constant gains); the others get NaN in ``Z_linear``."""


def tissue_impedance(p: Params, omega) -> np.ndarray:
    """Z_e(i w) = F/Xdot of the Kelvin-Boltzmann tissue: Z(s)/s with Z(s) = (a_1 s + b_1)/(g_1 s + 1), s = i w
    (evaluated as written: scipy.signal.freqs gives the same numbers, but importing scipy.signal costs the paper's
    study far more than this does: docs/performance.md)."""
    s = 1j * np.asarray(omega, dtype=float)
    return (p.kb_alpha1 * s + p.kb_beta1) / (p.kb_gamma1 * s + 1.0) / s


def round_trip_s(p: Params) -> float:
    """T_f + T_b as simulated (whole steps)."""
    return (p.n_fwd + p.n_back) * p.dt


def theory_eq41(p: Params, omega) -> np.ndarray:
    """Eq. 41: Z_felt = k_p k_f e^{-i w (T_f + T_b)} Z_e(i w)."""
    w = np.asarray(omega, dtype=float)
    return p.k_p * p.k_f * np.exp(-1j * w * round_trip_s(p)) * tissue_impedance(p, w)


def _gain(p: Params, E: float) -> float:
    return p.reg_alpha * max(0.0, 1.0 - math.exp(-p.reg_beta * max(E, 0.0)))


def rho(p: Params) -> tuple[float, float]:
    """(rho_m, rho_s) = (1-k)/(1+k) of each side's gain at t = 0: direct 0, WVT 1, WVC from E_m0, E_s0."""
    if p.structure == "direct":
        return 0.0, 0.0
    if p.structure == "wvt":
        return 1.0, 1.0
    if p.structure == "wvc":
        km, ks = _gain(p, p.E_m0), _gain(p, p.E_s0)
        return (1 - km) / (1 + km), (1 - ks) / (1 + ks)
    raise ParamError(
        f"structure={p.structure!r}: no linear felt-impedance theory; allowed {'|'.join(LINEAR_STRUCTURES)}"
    )


def slave_port_impedance(p: Params, omega) -> np.ndarray:
    """What the channel's slave port sees, f_s / xdot_sd: Z_e for the ideal slave, else the PD slave and tissue."""
    w = np.asarray(omega, dtype=float)
    ze = tissue_impedance(p, w)
    if p.ideal_slave:
        return ze
    s = 1j * w
    c = p.slave_kd + p.slave_kp / s
    return ze * c / (p.Ms * s + p.Bs + c + ze)


def slave_port_resistance(p: Params, f_lo: float = 0.01, f_hi: float = 1e3) -> tuple[float, float]:
    """(min Re Z, its frequency in Hz) of the continuous slave port ``slave_port_impedance`` over [f_lo, f_hi] Hz.

    Negative: the port is not passive in continuous time (the default PD slave on the tissue: about
    -0.9 N s/m at 30 Hz), so a wave channel with b small against it can diverge at any dt (docs/passivity.md)."""
    f = np.geomspace(f_lo, f_hi, 4000)
    re = slave_port_impedance(p, 2 * np.pi * f).real
    i = int(np.argmin(re))
    return float(re[i]), float(f[i])


def divergence_hint(p: Params) -> str | None:
    """Why a wave structure with the PD slave may diverge at any dt: its slave port is not passive (or None)."""
    if p.ideal_slave or p.structure not in WAVE:
        return None
    r, f = slave_port_resistance(p)
    if r >= 0.0:
        return None
    return (
        f"the PD slave's port is not passive in continuous time (Re Z = {r:.2g} N s/m near {f:.0f} Hz, set by the "
        "slave mass and its PD gains on this tissue): physics, not the time step; the wave channel reflects it with "
        "gain > 1 there (an ideal slave's port is passive)"
    )


def theory_linear(p: Params, omega) -> np.ndarray:
    """Exact linear Z_felt for direct / WVT / WVC with constant gains (see the module docstring)."""
    w = np.asarray(omega, dtype=float)
    rm, rs = rho(p)
    ze = slave_port_impedance(p, w)
    d2 = np.exp(-1j * w * round_trip_s(p))
    q = d2 * (ze - rm * p.b) / (1.0 + rs * ze / p.b)
    return p.k_p * p.k_f * (q + rm * p.b) / (1.0 - rs * q / p.b)


def ideal_delay_margin(p: Params, omega_max: float = 1e4) -> dict[str, float]:
    """One-way delay T* past which the ideal loop (k = 1, ideal slave, equal delays) is unstable.

    Loop: M_m s + B_m + k_p k_f e^{-2sT} Z_e(s) = 0, i.e. 1 + e^{-2sT} L(s) = 0 with L = k_p k_f Z_e/(M_m s + B_m).
    At each crossover |L(i w_c)| = 1 the delay that puts a root on the axis is T = (pi + arg L)/(2 w_c)
    (mod pi/w_c); T* is the smallest over crossovers. |L| falls monotonically for the paper's plant (one
    crossover). Returns T*, w_c."""
    w = np.geomspace(1e-3, omega_max, 200_001)
    L = p.k_p * p.k_f * tissue_impedance(p, w) / (p.Mm * 1j * w + p.Bm)
    mag = np.abs(L)
    cross = np.nonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0) | (mag[:-1] < 1.0) & (mag[1:] >= 1.0))[0]
    if cross.size == 0:
        return {"T_star": math.inf, "omega_c": math.nan}
    best = (math.inf, math.nan)
    for i in cross:
        # refine by log-linear interpolation of |L| between the grid points
        a, b = math.log(mag[i]), math.log(mag[i + 1])
        f = a / (a - b)
        wc = math.exp(math.log(w[i]) + f * (math.log(w[i + 1]) - math.log(w[i])))
        Lc = p.k_p * p.k_f * complex(tissue_impedance(p, [wc])[0]) / (p.Mm * 1j * wc + p.Bm)
        ph = (math.pi + math.atan2(Lc.imag, Lc.real)) % (2 * math.pi)
        T = ph / (2 * wc)
        if best[0] > T:
            best = (T, wc)
    return {"T_star": best[0], "omega_c": best[1]}


def project(t: np.ndarray, sig: np.ndarray, omega: float, t_from: float, dt: float) -> tuple[complex, int]:
    """Phasor of ``sig`` at ``omega`` over the last whole number of periods after ``t_from`` (single-bin DFT)."""
    period_steps = 2 * math.pi / omega / dt
    avail = sig.size - math.ceil(t_from / dt - 1e-9)
    n_per = int(avail // period_steps)
    if n_per < 1:
        raise ParamError(f"omega={omega:g} rad/s: the tail after {t_from:g} s holds no whole period; run longer")
    n = round(n_per * period_steps)
    tt, ss = t[-n:], sig[-n:]
    return complex(2.0 / n * np.dot(ss, np.exp(-1j * omega * tt))), n_per


def felt_impedance(
    params: Params,
    omegas: Sequence[float],
    settle_s: float = 5.0,
    min_periods: int = 3,
    duration_s: float | None = None,
    workers: int = 1,
) -> dict[str, Any]:
    """Measure Z_felt(w) = F'_md/Xdot_m by a sweep (one batch lane per w) and compare with theory.

    Each lane runs ``duration_s`` (default: settle_s + min_periods periods of the slowest w), drive amplitude
    ``params.amplitude``. Returns numpy arrays over omega: ``omega``, ``Z_measured``, ``Z_theory`` (Eq. 41),
    ``Z_linear`` (the structure's exact linear theory, NaN where there is none), ``periods`` (whole periods
    projected), ``diverged`` (bool; Z_measured is NaN there), plus ``params`` (the first lane's), ``settle_s``,
    ``duration_s`` and ``T_star`` (the ideal loop's delay margin, for reference)."""
    w = np.asarray(omegas, dtype=float)
    if w.ndim != 1 or w.size == 0 or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise ParamError("omegas refused: need a non-empty list of finite frequencies > 0 rad/s")
    if params.amplitude <= 0:
        raise ParamError("amplitude=0 refused for a felt-impedance sweep: need amplitude > 0 N")
    if duration_s is None:
        duration_s = settle_s + min_periods * 2 * math.pi / float(w.min()) + 0.5
    base = params.replace(duration_s=float(duration_s), f_bias=0.0, hand_k=0.0, hand_b=0.0, trace_file="")
    ps = [base.replace(omega=float(x)) for x in w]
    res = run_batch(ps, keep=("xm_dot", "fp_md"), decimate=1, workers=workers)
    t = res.t_kept
    zm = np.full(w.size, np.nan + 0j)
    periods = np.zeros(w.size, dtype=int)
    diverged = np.asarray(res.metrics["diverged"], dtype=bool)
    for i, om in enumerate(w):
        if diverged[i]:
            continue
        v, n_per = project(t, res.kept["xm_dot"][i], om, settle_s, base.dt)
        f, _ = project(t, res.kept["fp_md"][i], om, settle_s, base.dt)
        zm[i], periods[i] = f / v, n_per
    try:
        zl = theory_linear(base, w)
    except ParamError:
        zl = np.full(w.size, np.nan + 0j)
    return {
        "omega": w,
        "Z_measured": zm,
        "Z_theory": theory_eq41(base, w),
        "Z_linear": zl,
        "periods": periods,
        "diverged": diverged,
        "params": base,
        "settle_s": settle_s,
        "duration_s": float(duration_s),
        "T_star": ideal_delay_margin(base)["T_star"],
    }


def agreement(measured: np.ndarray, theory: np.ndarray) -> dict[str, float]:
    """Worst magnitude ratio error |Zm|/|Zt| - 1 and worst phase difference (deg) over the sweep."""
    r = np.asarray(measured) / np.asarray(theory)
    return {
        "max_abs_mag_err": float(np.nanmax(np.abs(np.abs(r) - 1.0))),
        "max_abs_phase_deg": float(np.nanmax(np.abs(np.degrees(np.angle(r))))),
    }


# ------------------------------------------------------------------------------ inputs and statement

SWEEP_DEFAULT = {"omega_lo": 1.0, "omega_hi": 60.0, "n": 12, "settle_s": 2.0}
SWEEP_MIN_PERIODS = 2
OMEGA_MAX = 500.0  # rad/s; Nyquist at dt = 1 ms is 3142 rad/s
PART_TOL = (0.10, 10.0)  # |Z| ratio error, phase degrees: "measurement and theory part" past this


def check_sweep(omega_lo: Any, omega_hi: Any, n: Any, settle_s: Any) -> tuple[np.ndarray, float]:
    """The sweep's frequencies (log-spaced) and settle time, or ParamError naming the field and its range."""
    vals = {}
    for name, v in (("ω from", omega_lo), ("ω to", omega_hi), ("frequencies", n), ("settle", settle_s)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ParamError(f"{name}={v!r} refused: not a finite number")
        vals[name] = float(v)
    lo, hi, k, settle = vals["ω from"], vals["ω to"], vals["frequencies"], vals["settle"]
    if not 0.0 < lo < hi <= OMEGA_MAX:
        raise ParamError(f"ω range {lo:g}..{hi:g} rad/s refused: allowed 0 < ω from < ω to <= {OMEGA_MAX:g} rad/s")
    if k != int(k) or not 2 <= k <= 40:
        raise ParamError(f"frequencies={k:g} refused: allowed a whole number in [2, 40]")
    if not 0.5 <= settle <= 30.0:
        raise ParamError(f"settle={settle:g} s refused: allowed [0.5, 30] s")
    return np.geomspace(lo, hi, int(k)), settle


def sweep_params(p: Params) -> tuple[Params, str]:
    """The live parameters as the sweep's base (an operator in hand mode has no sinusoid: 1 N is used)."""
    if p.amplitude > 0:
        return p, ""
    return p.replace(amplitude=1.0), "the operator is in hand mode, so the sweep drives a 1 N sinusoid."


def phase_deg(res: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Phases (deg) of measured, Eq. 41 and linear theory. Eq. 41's is exact, arg Z_e - ω (T_f + T_b) (a sparse
    sweep cannot be unwrapped numerically); the others are drawn on the branch nearest it."""
    zt, zm, zl = res["Z_theory"], res["Z_measured"], res["Z_linear"]
    lag = res["omega"] * round_trip_s(res["params"])
    base = np.degrees(np.angle(zt * np.exp(1j * lag)) - lag)
    with np.errstate(invalid="ignore", divide="ignore"):
        return base + np.degrees(np.angle(zm / zt)), base, base + np.degrees(np.angle(zl / zt))


def _parting(zm: np.ndarray, zt: np.ndarray, w: np.ndarray) -> str:
    with np.errstate(invalid="ignore", divide="ignore"):
        r = zm / zt
        off = (np.abs(np.abs(r) - 1.0) > PART_TOL[0]) | (np.abs(np.degrees(np.angle(r))) > PART_TOL[1])
    off &= np.isfinite(r)
    if not off.any():
        return f"agree within {PART_TOL[0]:.0%} and {PART_TOL[1]:g}° over the whole sweep"
    i = int(np.argmax(off))
    if i == 0:
        return f"part from the lowest frequency ({w[0]:.3g} rad/s) on"
    return f"agree up to {w[i - 1]:.3g} rad/s and part from {w[i]:.3g} rad/s on"


def impedance_summary(res: dict) -> str:
    """Markdown lines: where measurement and Eq. 41 (and the exact linear theory) part, and why."""
    p: Params = res["params"]
    w, zm, zt, zl = res["omega"], res["Z_measured"], res["Z_theory"], res["Z_linear"]
    T = round_trip_s(p) / 2
    t_star = res["T_star"]
    ok = ~res["diverged"] & np.isfinite(zm)
    name = LABELS[p.structure]
    ideal_loop = p.structure == "direct" and p.ideal_slave
    if p.structure == "direct":
        why = (
            "Eq. 41 is exact for this ideal case (direct, ideal slave) while T < T* = "
            f"{t_star * 1e3:.0f} ms; what is left is half a step of discretisation lead"
            if p.ideal_slave
            else "the PD slave's dynamics enter the felt impedance (Eq. 41 assumes an ideal slave); the exact "
            "linear theory includes them"
        )
    elif p.structure == "wvt":
        why = (
            "WVT's bias terms (ρ = 1) turn the channel into a transmission line b(1 − G e^(−2sT))/(1 + G e^(−2sT)), "
            "not Eq. 41, and the exact linear theory follows it"
        )
    elif p.structure == "wvc":
        rm, rs = rho(p)
        why = (
            f"WVC's bias terms are attenuated by ρ = (1 − k)/(1 + k) = {rm:.2g} (master), {rs:.2g} (slave) at "
            "t = 0, so Eq. 41 holds only as k → 1; the reservoirs drift during the sweep, which the constant-gain "
            "linear theory does not see"
        )
    else:
        why = f"{name} has no closed-form linear theory here; only Eq. 41 is drawn"
    head = f"**{name}**, T = {T * 1e3:.0f} ms, k_p k_f = {p.k_p * p.k_f:.3g}, " + (
        "ideal slave" if p.ideal_slave else "PD slave"
    )
    if not ok.any():
        cause = (
            f"the ideal loop is unstable for T > T* = {t_star * 1e3:.0f} ms, so Eq. 41 cannot be measured at "
            "this delay (lower T below T*)"
            if ideal_loop and t_star <= T
            else "the closed loop is unstable with these settings"
        )
        return f"{head}: every frequency **diverged**; {cause}."
    lines = [head]
    eq = agreement(zm[ok], zt[ok])
    lines.append(
        f"Measurement and Eq. 41 {_parting(zm, zt, w)} (worst {eq['max_abs_mag_err']:.0%} in |Z|, "
        f"{eq['max_abs_phase_deg']:.0f}° in phase): {why}."
    )
    if np.isfinite(zl).all():
        li = agreement(zm[ok], zl[ok])
        lines.append(
            f"Exact linear theory vs measurement: worst {li['max_abs_mag_err']:.1%} in |Z|, "
            f"{li['max_abs_phase_deg']:.1f}° in phase."
        )
    if ideal_loop and t_star <= T:
        lines.append(
            f"⚠️ But T = {T * 1e3:.0f} ms ≥ T* = {t_star * 1e3:.0f} ms: this ideal loop is unstable, so the "
            "'measured' values are a growing oscillation, not an impedance; lower T below T*."
        )
    if (~ok).any():
        lines.append(
            f"Diverged at ω = {', '.join(f'{x:.3g}' for x in w[~ok])} rad/s (not drawn): the closed loop "
            "is unstable with these settings."
        )
    return "  \n".join(lines)
