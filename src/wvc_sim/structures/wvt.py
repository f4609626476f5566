"""Niemeyer-Slotine wave variable transformation (paper Eqs. 1-13, docs/model.md §2.1).

Master: f_md = b x'_m_dot - sqrt(2b) v_m,  u_m = sqrt(2b) x'_m_dot - v_m   (Eqs. 1, 4, 7, 8)
Slave:  x_sd_dot = (sqrt(2b) u_s - f_s)/b,  v_s = u_s - sqrt(2/b) f_s       (Eqs. 2, 3, 9, 10)
Channel: u_s(t) = u_m(t-T), v_m(t) = v_s(t-T) (Eqs. 5-6); one float each way. Passive for any T (Eq. 11).
"""

from __future__ import annotations

from .outputs import MasterOut, SlaveOut

FORWARD = ("u_m",)
BACKWARD = ("v_s",)


def master(c, X, r1, r2, h, E, Ein, Eout):
    """Receives v_m = v_s(t-T), sends u_m."""
    b, sq2b, G = c.b, c.sq2b, c.G
    xmp = (X + G * sq2b * r1) / (1.0 + G * b)
    return MasterOut(b * xmp - sq2b * r1, xmp, sq2b * xmp - r1, 0.0, h, E, Ein, Eout, 0.0)


def slave(c, F, H, r1, r2, h, E, Ein, Eout):
    """Receives u_s = u_m(t-T), sends v_s; f_s = F + H x_sd_dot with x_sd_dot = (sqrt(2b) u_s - f_s)/b."""
    b, sq2b, sq2ob, inv_b = c.b, c.sq2b, c.sq2ob, c.inv_b
    fs = max((b * F + H * sq2b * r1) / (b + H), c.f_floor)
    return SlaveOut(fs, (sq2b * r1 - fs) * inv_b, r1 - sq2ob * fs, 0.0, h, E, Ein, Eout, 0.0)
