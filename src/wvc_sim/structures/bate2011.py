"""[36] Bate, Cook, Li (IEEE TIE 2011), "reflection-free" wave teleoperator -- RECONSTRUCTED (docs/model.md §5).

The primary text was not available. Reconstruction (docs/model.md §5, same form as Chen et al. 2018's modified wave
channel):  x_sd_dot(t) = x'_m_dot(t-T) + (f_s(t-2T) - f_s(t))/b,   f_md(t) = f_s(t-T) + b x'_m_dot(t).
Realised with one float each way: the master sends f_md, and since f_md(t-T) = f_s(t-2T) + b x'_m_dot(t-T),
the slave law is x_sd_dot = (f_md(t-T) - f_s)/b, algebraically the reconstructed law. The paper uses b = 600.
"""

from __future__ import annotations

from .outputs import MasterOut, SlaveOut

FORWARD = ("f_md",)
BACKWARD = ("f_s",)


def master(c, X, r1, r2, h, E, Ein, Eout):
    """f_md = f_s(t-T) + b x'_m_dot; sends f_md."""
    b, G = c.b, c.G
    xmp = (X - G * r1) / (1.0 + G * b)
    fmd = r1 + b * xmp
    return MasterOut(fmd, xmp, fmd, 0.0, h, E, Ein, Eout, 0.0)


def slave(c, F, H, r1, r2, h, E, Ein, Eout):
    """x_sd_dot = (f_md(t-T) - f_s)/b with f_s = F + H x_sd_dot; sends f_s."""
    b = c.b
    fs = max((b * F + H * r1) / (b + H), c.f_floor)
    return SlaveOut(fs, (r1 - fs) * c.inv_b, fs, 0.0, h, E, Ein, Eout, 0.0)
