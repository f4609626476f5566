"""Direct force feedback (paper §5.2.1, docs/model.md §4): velocity forward, force back, no passivity protection.

x_sd_dot(k) = x'_m_dot(k-N),  f_md(k) = f_s(k-N).  Non-passive under delay: E_ch goes negative (Fig. 12).
"""

from __future__ import annotations

from .outputs import MasterOut, SlaveOut

FORWARD = ("xmp_dot",)
BACKWARD = ("f_s",)


def master(c, X, r1, r2, h, E, Ein, Eout):
    """f_md = f_s(t-T); sends x'_m_dot."""
    xmp = X - c.G * r1
    return MasterOut(r1, xmp, xmp, 0.0, h, E, Ein, Eout, 0.0)


def slave(c, F, H, r1, r2, h, E, Ein, Eout):
    """x_sd_dot = x'_m_dot(t-T); sends f_s = F + H x_sd_dot."""
    fs = max(F + H * r1, c.f_floor)
    return SlaveOut(fs, r1, fs, 0.0, h, E, Ein, Eout, 0.0)
