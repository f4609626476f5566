"""Wave variable compensation with energy-reservoir regulators (paper Eqs. 21-26, docs/model.md §3).

Received waves, compensated (Eqs. 21-22, 25-26):
    u_s = u_m(t-T) + k_s (v_m(t-T) - v_s),   v_m = v_s(t-T) + k_m (u_m - u_s(t-T))
    k = alpha (1 - exp(-beta max(E', 0)))   (docs/model.md §3.6: gain 0 when the reservoir is empty; E' is not clamped)
Reservoirs (Eqs. 23-24, the paper's convention: wave power without the 1/2, so "J" is twice physical energy):
    E'_s += dt (u_m(t-T)^2 - v_s^2),   E'_m += dt (v_s(t-T)^2 - u_m^2)
Each side's same-instant loop (v_s <-> u_s, v_m <-> u_m) is linear and solved in closed form (docs/model.md §3.2).
Sent per tick: forward {u_m, v_m}, backward {v_s, u_s} (Delta u_1 = v_m, Delta v_1 = u_s).

Over a network channel (jitter, loss; ``wvc_sim.channel``) the wave energy limiter bounds the primary received
waves u_m(t-T), v_s(t-T) only; the compensation inputs v_m(t-T), u_s(t-T) are used as received (held). The
reservoirs integrate the limited primary waves, so they account the energy actually delivered. WVC's E_ch is
not >= 0 even at constant delay (the compensation spends the reservoirs); under jitter and loss it stays
bounded by the reservoir allowance: in a 40-run survey (3 s, jitter up to 20 ms, loss up to 60 %) E_ch
reached -2.6 J with the limiter and -3.8 J without, against (E'_m(0) + E'_s(0))/2 = 10 J.
"""

from __future__ import annotations

import math

from .outputs import MasterOut, SlaveOut

FORWARD = ("u_m", "v_m")
BACKWARD = ("v_s", "u_s")


def master(c, X, r1, r2, h, E, Ein, Eout):
    """d = v_s(t-T), e = u_s(t-T):  v_m = (d - k_m e + k_m sqrt(2b) x'_m_dot)/(1 + k_m) (docs/model.md §3.2),
    so f_md = b rho_m x'_m_dot - sqrt(2b)(d - k_m e)/(1 + k_m), rho_m = (1 - k_m)/(1 + k_m)."""
    b, sq2b, dt, alpha, beta, G = c.b, c.sq2b, c.dt, c.reg_alpha, c.reg_beta, c.G
    km = alpha * (1.0 - math.exp(-beta * max(E, 0.0)))  # Eq. 26; E' < 0 reads as empty (docs/model.md §3.6)
    inv = 1.0 / (1.0 + km)
    q = sq2b * (r1 - km * r2) * inv
    xmp = (X + G * q) / (1.0 + G * b * (1.0 - km) * inv)
    vm = (r1 - km * r2 + km * sq2b * xmp) * inv
    um = sq2b * xmp - vm
    return MasterOut(b * xmp - sq2b * vm, xmp, um, vm, h, E + dt * (r1 * r1 - um * um), Ein, Eout, km)  # Eq. 24


def slave(c, F, H, r1, r2, h, E, Ein, Eout):
    """a = u_m(t-T), c = v_m(t-T):  v_s = (a + k_s c - sqrt(2/b) f_s)/(1 + k_s) (docs/model.md §3.2), so
    x_sd_dot = sqrt(2b)(a + k_s c)/((1 + k_s) b) - rho_s f_s/b, solved with f_s = F + H x_sd_dot."""
    b, sq2b, sq2ob, inv_b, dt, alpha, beta = c.b, c.sq2b, c.sq2ob, c.inv_b, c.dt, c.reg_alpha, c.reg_beta
    ks = alpha * (1.0 - math.exp(-beta * max(E, 0.0)))  # Eq. 25
    inv = 1.0 / (1.0 + ks)
    fs = max((b * F + H * sq2b * (r1 + ks * r2) * inv) / (b + H * (1.0 - ks) * inv), c.f_floor)
    vs = (r1 + ks * r2 - sq2ob * fs) * inv
    us = vs + sq2ob * fs
    return SlaveOut(fs, (sq2b * us - fs) * inv_b, vs, us, h, E + dt * (r1 * r1 - vs * vs), Ein, Eout, ks)  # Eq. 23
