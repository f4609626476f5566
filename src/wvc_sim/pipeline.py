"""One simulation step in signal-flow order (paper Figs. 6-7, 10; docs/model.md §1): plain Python on floats, the one
source ``wvc_sim.kernel`` compiles (so it calls only ``math`` functions, builtins and the structure laws).

Order within tick k: operator -> master law (uses the packet sent at k-N) solved with the master's implicit
port -> tissue internal state -> slave law solved with the slave's implicit port and the tissue -> send ->
channel energy -> master, slave (Eq. 44 with a PD local controller, or ideal) and x_sd integrated.

Both ports step by backward Euler, so both are passive in discrete time (``docs/passivity.md``).
Master (Eq. 43, typo fixed: M_m xddot_m + B_m xdot_m = f_h - f'_md):
    (M_m + dt (B_m + B_h)) xdot_m+ = M_m xdot_m + dt (f_h0 - k_f f_md),   x'_m_dot = k_p xdot_m+  (Eqs. 27-28)
and the channel sees that new velocity: x'_m_dot = X - G f_md with X = k_p (M_m xdot_m + dt f_h0)/(...) and
G = k_p k_f dt/(...). Evaluating the port damping b at the old velocity (forward) makes the master reflect
waves with gain > 1 near the Nyquist rate, and WVT then grows a ~80 Hz oscillation.
Slave (Eq. 44, typo fixed: M_s xddot_s + B_s xdot_s = f'_s - f_s, PD f'_s = K_d (xdot_sd - xdot_s) +
K_p (x_sd - x_s)), all of it implicit, the tissue force taken at the step's end position x_s+ = x_s + dt xdot_s+:
    (M_s + dt (B_s + K_d) + dt^2 K_p) xdot_s+ = M_s xdot_s + dt (K_d xdot_sd + K_p (x_sd+ - x_s) - f_s),
    f_s = k_i (x_s+ - surface) + w+  (docs/model.md §6; unilateral: floored at 0),   x_sd+ = x_sd + dt xdot_sd.
With the contact linear, f_s = F + H xdot_sd: F the force the tissue would push with at xdot_sd = 0 and
H = k_i dt (ideal slave: x_s+ = x_sd+) or k_i dt^2 (K_d + dt K_p)/(M_s + dt (B_s + K_d) + dt^2 (K_p + k_i)) (PD).
Each slave law solves f_s = max(F + H xdot_sd, floor) with its own xdot_sd(f_s) in closed form. Reading f_s
at the step's start instead (explicit) makes the sampled tissue a negative resistance -k_i dt/2 at the Nyquist
rate, reflection |R_s| = (b + k_i dt/2)/(b - k_i dt/2) > 1, and WVT with an ideal slave diverges for small b.
Tissue internal state, exact zero-order hold over the step from its start: w+ = e^{-dt/g} w + (1 - e^{-dt/g})
(beta_1 - k_i) delta (docs/model.md §6), so a held indentation d0 gives
f_s(k) = d0 (beta_1 + (k_i - beta_1) e^{-k dt/g}).
Prediction (wvc_predict only, ``PREDICT``; docs/model.md §11, after Munir & Book 2002): a local model of the slave
side (``predict``) driven by the forward packet the slave receives now gives v^_s(t), u^_s(t); the master law takes
    v~_s = v_s(t-T) + k_m (v^_s(t) - v^_s(t-T)),  u~_s = u_s(t-T) + k_m (u^_s(t) - u^_s(t-T))   (Smith)
and sends u'_m = u_m + sqrt(b/2) k_m k_p (xdot^_m(t+T) - xdot_m), v'_m likewise, xdot^_m(t+T) the master's own model
over the forward delay; paid from the reservoir: E'_m += dt (v_s(t-T)^2 - u'_m^2) (Eq. 24, the waves really
received and sent), k_m = alpha (1 - exp(-beta max(E'_m, 0))) (Eq. 26).
"""

from __future__ import annotations

import functools
import math
import types
from typing import NamedTuple

import numpy as np

from .catalog import PREDICTS
from .params import Params
from .signals import Row

PREDICT = False
"""Bound per structure into ``tick`` (``bind``): its master predicts (``catalog.PREDICTS``). A compile-time constant
of each structure's loops: the others compile without the prediction's code."""


class State(NamedTuple):
    """Plant, operator and energy states carried from tick to tick (channel and histories live in rings)."""

    xm: float
    xm_dot: float
    xs: float
    xs_dot: float
    xsd: float
    w: float
    xh: float
    E_m: float
    Ein_m: float
    Eout_m: float
    E_s: float
    Ein_s: float
    Eout_s: float
    E_ch: float
    m_xs: float  # wvc_predict's local model of the slave and the tissue (``predict``); 0 for the others
    m_xs_dot: float
    m_xsd: float
    m_w: float
    m_E: float
    fx_prev: float  # the operator's exogenous force and F'_md of the step before (the forward prediction)
    fp_prev: float


STATE = State._fields


class Packets(NamedTuple):
    """What one tick receives or sends: forward slots 1-2, backward slots 1-2, the two side-local histories."""

    f1: float
    f2: float
    b1: float
    b2: float
    h_m: float
    h_s: float
    p_v: float  # wvc_predict's modelled backward waves v_s, u_s (a local FIFO of one backward delay; else 0)
    p_u: float


@functools.lru_cache(maxsize=4096)
def _ahead(M: float, B: float, K: float, T: float) -> tuple[float, float, float]:
    """The velocity row of exp(A T) for the master M xddot + B xdot + K (x - x(t)) = f0 + fd s over the forward
    delay T (``predict``): xdot(t + T) = phi_v xdot + phi_f f0 + phi_fd fd, state (x - x(t), xdot, f, fd). Cached:
    a batch's lanes mostly share it (an expm is 50 us, the rest of a lane's coefficients 10)."""
    import scipy.linalg

    A = np.array([[0.0, 1.0, 0.0, 0.0], [-K / M, -B / M, 1.0 / M, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    row = scipy.linalg.expm(A * T)[1]
    return float(row[1]), float(row[2]), float(row[3])


def _model_values(p: Params, d_slave: float) -> dict[str, float]:
    """wvc_predict's tissue model (``predict``): the plant's, with beta_1 and alpha_1 times model_stiffness and
    model_damping; and its forward prediction over the forward delay, in contact (the model's relaxed stiffness
    reflected, k_p k_f beta_1, and the hand's spring) and out of it (the hand's alone)."""
    k_i = p.kb_alpha1 * p.model_damping / p.kb_gamma1
    decay = math.exp(-p.dt / p.kb_gamma1)
    M, B, T = p.Mm, p.Bm + p.hand_b, p.n_fwd * p.dt
    on = _ahead(M, B, p.k_p * p.k_f * p.kb_beta1 * p.model_stiffness + p.hand_k, T)
    off = _ahead(M, B, p.hand_k, T)
    return {
        "m_k_i": k_i,
        "m_w_gain": (1.0 - decay) * (p.kb_beta1 * p.model_stiffness - k_i),
        "m_F_k": k_i * p.dt / (d_slave + p.dt * p.dt * k_i),
        "m_H": k_i * p.dt
        if p.ideal_slave
        else k_i * p.dt**2 * (p.slave_kd + p.dt * p.slave_kp) / (d_slave + p.dt**2 * k_i),
        "phi_v": on[0],
        "phi_f": on[1],
        "phi_fd": on[2],
        "phi0_v": off[0],
        "phi0_f": off[1],
        "phi0_fd": off[2],
    }


_NO_MODEL = dict.fromkeys(
    ("m_k_i", "m_w_gain", "m_F_k", "m_H", "phi_v", "phi_f", "phi_fd", "phi0_v", "phi0_f", "phi0_fd"), 0.0
)
"""The model's coefficients of a structure that does not predict (``PREDICTS``): unused, and no expm per lane."""


def _coeff_values(p: Params) -> dict[str, float]:
    k_i = p.kb_alpha1 / p.kb_gamma1
    decay = math.exp(-p.dt / p.kb_gamma1)
    d_slave = p.Ms + p.dt * (p.Bs + p.slave_kd) + p.dt * p.dt * p.slave_kp
    return {
        "dt": p.dt,
        "b": p.b,
        "inv_b": 1.0 / p.b,
        "sq2b": math.sqrt(2.0 * p.b),
        "sq2ob": math.sqrt(2.0 / p.b),
        "inv_sq2b": 1.0 / math.sqrt(2.0 * p.b),
        "reg_alpha": p.reg_alpha,
        "reg_beta": p.reg_beta,
        "k_p": p.k_p,
        "k_f": p.k_f,
        "M_i": p.Mm / (p.Mm + p.dt * (p.Bm + p.hand_b)),  # backward-Euler master, see module doc
        "dt_i": p.dt / (p.Mm + p.dt * (p.Bm + p.hand_b)),
        "G": p.k_p * p.k_f * p.dt / (p.Mm + p.dt * (p.Bm + p.hand_b)),
        "S_i": p.Ms / d_slave,  # implicit slave, see module doc
        "dtS_i": p.dt / d_slave,
        "Ms": p.Ms,
        "F_k": k_i * p.dt / (d_slave + p.dt * p.dt * k_i),  # F = f_0 + F_k (M_s xdot_s + dt (K_p (x_sd - x_s) - f_0))
        "H": k_i * p.dt
        if p.ideal_slave
        else k_i * p.dt**2 * (p.slave_kd + p.dt * p.slave_kp) / (d_slave + p.dt**2 * k_i),
        "slave_kp": p.slave_kp,
        "slave_kd": p.slave_kd,
        "ideal": float(p.ideal_slave),
        "k_i": k_i,  # instantaneous stiffness alpha_1/gamma_1
        "w_decay": decay,  # exp(-dt/gamma_1)
        "w_gain": (1.0 - decay) * (p.kb_beta1 - k_i),
        "unilateral": float(p.contact == "unilateral"),
        "surface": p.surface if p.contact == "unilateral" else 0.0,
        "f_floor": 0.0 if p.contact == "unilateral" else -math.inf,  # unilateral: pushes, never pulls
        "amplitude": p.amplitude,
        "omega": p.omega,
        "f_bias": p.f_bias,
        "hand": float(p.hand_k != 0.0 or p.hand_b != 0.0),
        "hand_k": p.hand_k,
        "hand_b": p.hand_b,
        "hand_x": p.hand_x,
        "hand_lp": 1.0 if p.hand_tau == 0.0 else 1.0 - math.exp(-p.dt / p.hand_tau),
        "tdpa_eps": p.tdpa_eps,
        "E_m0": p.E_m0,
        "E_s0": p.E_s0,
        **(_model_values(p, d_slave) if p.structure in PREDICTS else _NO_MODEL),
    }


Coefficients = NamedTuple("Coefficients", [(k, float) for k in _coeff_values(Params())])
Coefficients.__doc__ = "Per-step constants of one lane, all floats (switches 0.0/1.0: ideal, unilateral, hand)."
COEFF_DTYPE = np.dtype([(k, np.float64) for k in Coefficients._fields])
"""The same constants as a numpy record, one row per lane (what ``wvc_sim.kernel`` reads)."""


def coefficients(p: Params) -> Coefficients:
    """Per-step constants of one lane."""
    return Coefficients(**{k: float(v) for k, v in _coeff_values(p).items()})


def coefficient_array(ps) -> np.ndarray:
    """Per-step constants of many lanes: a record array of ``COEFF_DTYPE``, one row per lane."""
    return np.array([tuple(_coeff_values(p).values()) for p in ps], dtype=COEFF_DTYPE)


def initial_state(c) -> State:
    """At rest at x = 0 (the tissue surface in bonded contact), hand filter on its target, reservoirs full."""
    E_m0, E_s0 = float(c.E_m0), float(c.E_s0)
    fx0 = float(c.f_bias + (c.hand_k * c.hand_x if c.hand else 0.0))  # the operator's exogenous force at t = 0
    z = 0.0
    return State(z, z, z, z, z, z, float(c.hand_x), E_m0, z, z, E_s0, z, z, z, z, z, z, z, E_s0, fx0, z)


def with_globals(fn, tag: str, **names):
    """A copy of function ``fn`` (same code) whose global ``names`` are bound to the given values, named
    ``<qualname>_<tag>``: how a structure's laws are bound into ``tick`` (here and in ``wvc_sim.kernel``)."""
    out = types.FunctionType(fn.__code__, {**fn.__globals__, **names}, f"{fn.__name__}_{tag}", fn.__defaults__)
    out.__qualname__ = f"{fn.__qualname__}_{tag}"
    out.__module__ = fn.__module__
    return out


SIDES = ("master", "slave")
"""A structure's two laws (``structures`` module doc)."""


def bind(structure: str, tag: str, elementary=math, wrap=lambda fn: fn) -> dict:
    """The laws of ``structure`` and ``tick`` bound to them (``with_globals``, named with ``tag``), their
    ``math.exp`` and ``math.sin`` taken from the module ``elementary``, each function passed through ``wrap``
    (``wvc_sim.kernel``: numba's ``njit``). Returns {"master", "slave", "slave_side", "predict", "tick"}."""
    from .structures import REGISTRY

    law = REGISTRY[structure]
    g = {s: wrap(with_globals(getattr(law, s), tag, math=elementary)) for s in SIDES}
    g["slave_side"] = wrap(with_globals(slave_side, tag, math=elementary, **g))
    g["predict"] = wrap(with_globals(predict, tag, math=elementary, **g))
    g["tick"] = wrap(with_globals(tick, tag, math=elementary, PREDICT=structure in PREDICTS, **g))
    return g


def bound_tick(structure: str, elementary=math):
    """``tick`` with the laws of ``structure``, plain Python (``bind``): with ``wvc_sim.vecmath`` as
    ``elementary`` (the compiled loops' own exp and sin), the reference the compiled kernel must equal."""
    return bind(structure, structure, elementary)["tick"]


def tick(c, x, rx, t, f_ext):
    """One step of one lane: (new State, Packets sent, Row of SIGNALS).

    c: the lane's coefficients; x: State; rx: the Packets received this tick (sent one delay ago; histories
    one round trip ago); t: sim time; f_ext: the tabulated operator force. ``master`` and ``slave`` are the
    structure's laws, bound as globals of a copy of this function (``bound_tick``, ``kernel``), so that the
    compiled copy calls them directly.
    """
    dt, b, isq, k_p, k_f = c.dt, c.b, c.inv_sq2b, c.k_p, c.k_f
    M_i, dt_i, F_k, H = c.M_i, c.dt_i, c.F_k, c.H
    k_i, w_gain, unilateral = c.k_i, c.w_gain, c.unilateral
    A, omega, f_bias, hand, hand_k, hand_b, hand_x, hand_lp = (
        c.amplitude,
        c.omega,
        c.f_bias,
        c.hand,
        c.hand_k,
        c.hand_b,
        c.hand_x,
        c.hand_lp,
    )
    xm, xm_dot, xs, xs_dot, xsd, w, xh, E_m, Ein_m, Eout_m, E_s, Ein_s, Eout_s, E_ch = (
        x.xm, x.xm_dot, x.xs, x.xs_dot, x.xsd, x.w, x.xh, x.E_m, x.Ein_m, x.Eout_m, x.E_s, x.Ein_s, x.Eout_s, x.E_ch
    )  # fmt: skip
    m_xs, m_xs_dot, m_xsd, m_w, m_E, fx_prev, fp_prev = x.m_xs, x.m_xs_dot, x.m_xsd, x.m_w, x.m_E, x.fx_prev, x.fp_prev
    rf1, rf2, rb1, rb2, h_m, h_s, p_v, p_u = rx
    # Operator: sinusoid (§5.2), constant force, hand impedance to a low-passed target, tabulated trace.
    # Hand damping B_h sits in the master's implicit step; f_h0 is the rest of the operator force.
    xh = xh + hand_lp * (hand_x - xh)
    fh = A * math.sin(omega * t) + f_bias + f_ext
    if hand:
        fh = fh + hand_k * (xh - xm)
    X = k_p * (M_i * xm_dot + dt_i * fh)
    r1, r2, v_hat, u_hat, g, fx = rb1, rb2, 0.0, 0.0, 0.0, fx_prev
    if PREDICT:
        fx = A * math.sin(omega * t) + f_bias + f_ext + (hand_k * xh if hand else 0.0)  # fh's exogenous part
        pr = predict(c, rf1, rf2, m_xs, m_xs_dot, m_xsd, m_w, m_E)
        m_xs, m_xs_dot, m_xsd, m_w, m_E, v_hat, u_hat = pr
        g = c.reg_alpha * (1.0 - math.exp(-c.reg_beta * max(E_m, 0.0)))  # WVC's gain (Eq. 26): the reservoir pays
        r1 = rb1 + g * (v_hat - p_v)  # Smith: the model's wave now, corrected by what returned against its own
        r2 = rb2 + g * (u_hat - p_u)
    E_m_was = E_m
    mst = master(c, X, r1, r2, h_m, E_m, Ein_m, Eout_m)  # noqa: F821 (a structures.outputs.MasterOut)
    fmd, xmp, E_m, Ein_m, Eout_m = mst.f_md, mst.xmp_dot, mst.E, mst.E_in, mst.E_out
    t1, t2 = mst.t1, mst.t2
    if PREDICT:
        if c.G > 0.0:  # the forward prediction: the master's own model (none for a device, whose dynamics it lacks)
            on = m_xs - c.surface > 0.0 if unilateral else True
            fd = (fx - fx_prev) / dt
            f0 = fh - fp_prev
            ahead = (
                c.phi_v * xm_dot + c.phi_f * f0 + c.phi_fd * fd
                if on
                else c.phi0_v * xm_dot + c.phi0_f * f0 + c.phi0_fd * fd
            )
            d = 0.5 * c.sq2b * k_p * (ahead - xm_dot) * g
            t1, t2 = t1 + d, t2 + d
        E_m = E_m_was + dt * (rb1 * rb1 - t1 * t1)  # Eq. 24 with the waves really received and sent
    slv, xs, xs_dot, xsd, w = slave_side(c, k_i, w_gain, F_k, H, rf1, rf2, h_s, xs, xs_dot, xsd, w, E_s, Ein_s, Eout_s)
    fs, xsd_dot, E_s, Ein_s, Eout_s = slv.f_s, slv.xsd_dot, slv.E, slv.E_in, slv.E_out
    E_ch = E_ch + dt * (fmd * xmp - fs * xsd_dot)  # Eq. 11 integrand
    fmd_p = k_f * fmd  # Eq. 28
    if PREDICT:
        fx_prev, fp_prev = fx, fmd_p
    xm_dot = M_i * xm_dot + dt_i * (fh - fmd_p)  # the master's new velocity (k_p xm_dot = x'_m_dot)
    xm = xm + dt * xm_dot
    if hand:
        fh = fh - hand_b * xm_dot
    # Port waves (Eqs. 1-4) for display; for the wave structures these are the transmitted ones.
    bx = b * xmp
    bs = b * xsd_dot
    um, vm, us, vs = (fmd + bx) * isq, (bx - fmd) * isq, (fs + bs) * isq, (bs - fs) * isq
    row = Row(
        t, fh, xm, xm_dot, fmd, fmd_p, xsd_dot, xsd, xs, xs_dot, fs, um, vm, us, vs, E_m, E_s, mst.gain, slv.gain, E_ch
    )
    x = State(
        xm, xm_dot, xs, xs_dot, xsd, w, xh, E_m, Ein_m, Eout_m, E_s, Ein_s, Eout_s, E_ch,
        m_xs, m_xs_dot, m_xsd, m_w, m_E, fx_prev, fp_prev,
    )  # fmt: skip
    return (
        x,
        Packets(t1, t2, slv.t1, slv.t2, mst.h, slv.h, v_hat, u_hat),
        row,
    )


def slave_side(c, k_i, w_gain, F_k, H, rf1, rf2, h, xs, xs_dot, xsd, w, E, Ein, Eout):
    """The slave side of one step, for the plant (``tick``) or wvc_predict's model of it (``predict``), the tissue's
    coefficients k_i, w_gain, F_k, H given: (the slave law's ``SlaveOut``, new x_s, xs_dot, x_sd, w).
    Tissue (docs/model.md §6): w over the step by exact ZOH from the start's indentation, f_0 = k_i (x_s - surface)
    + w+; unilateral: indentation floored at 0, w = 0 out of contact, f_s floored at 0 in the law (c.f_floor). The
    slave law solves f_s = F + H xsd_dot with the implicit slave port (module doc). Then the slave (Eq. 44, typo
    fixed) under PD f'_s = K_d (xsd_dot - xs_dot) + K_p (x_sd - x_s), or ideal."""
    dt, Ms, Kp, Kd = c.dt, c.Ms, c.slave_kp, c.slave_kd
    if c.unilateral:
        d_raw = xs - c.surface
        w = c.w_decay * w + w_gain * d_raw if d_raw > 0.0 else 0.0
        f0 = k_i * d_raw + w
    else:
        w = c.w_decay * w + w_gain * xs
        f0 = k_i * xs + w
    if c.ideal:
        F = f0
    else:
        F = f0 + F_k * (Ms * xs_dot + dt * (Kp * (xsd - xs) - f0))
    s = slave(c, F, H, rf1, rf2, h, E, Ein, Eout)  # noqa: F821 (the structure's law: a structures.outputs.SlaveOut)
    xsd = xsd + dt * s.xsd_dot
    if c.ideal:
        xs_dot, xs = s.xsd_dot, xsd
    else:
        xs_dot = c.S_i * xs_dot + c.dtS_i * (Kd * s.xsd_dot + Kp * (xsd - xs) - s.f_s)
        xs = xs + dt * xs_dot
    return s, xs, xs_dot, xsd, w


def predict(c, rf1, rf2, xs, xs_dot, xsd, w, E):
    """wvc_predict's local model of the slave side, one step (docs/model.md §11): ``slave_side`` with the model's
    tissue (``m_*`` coefficients: beta_1, alpha_1 times the model's ratios), driven by the forward packet the real
    slave receives now, the one the master sent one forward delay ago. Returns the model's new (x_s, xs_dot, x_sd,
    w, E'_s) and the backward waves it would send now (v_s, u_s)."""
    k_i, w_gain, F_k, H = c.m_k_i, c.m_w_gain, c.m_F_k, c.m_H
    s, xs, xs_dot, xsd, w = slave_side(c, k_i, w_gain, F_k, H, rf1, rf2, 0.0, xs, xs_dot, xsd, w, E, 0.0, 0.0)
    return xs, xs_dot, xsd, w, s.E, s.t1, s.t2
