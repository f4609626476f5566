"""[38] Ye & Liu (IEEE/ASME TMECH 2010), augmented wave for trajectory tracking -- RECONSTRUCTED (docs/model.md §5).

The primary text was not available. Reconstruction: slave-only compensation, nothing extra sent:
    u_s = u_m(t-T) + v_s(t-2T) - v_s(t)
solved with u_s = v_s + sqrt(2/b) f_s:  v_s = (u_m(t-T) + v_s(t-2T) - sqrt(2/b) f_s)/2.
Gives x_sd_dot = x'_m_dot(t-T) exactly and f_md = f_s(t-T) + b (x'_m_dot(t) - x'_m_dot(t-2T)). Master is WVT.
v_s(t-2T) comes from a slave-local history of one round trip. The paper's b for Fig. 19 is not stated; 40 used.
"""

from __future__ import annotations

from . import wvt
from .outputs import SlaveOut

FORWARD = ("u_m",)
BACKWARD = ("v_s",)


master = wvt.master


def slave(c, F, H, r1, r2, h, E, Ein, Eout):
    """r1 = u_m(t-T), h = v_s(t-2T); returns the new history entry v_s. With u_s = v_s + sqrt(2/b) f_s,
    x_sd_dot = (sqrt(2b) u_s - f_s)/b = sqrt(b/2)(u_m(t-T) + v_s(t-2T))/b does not depend on f_s,
    so f_s = F + H x_sd_dot follows directly."""
    sq2b, sq2ob, inv_b = c.sq2b, c.sq2ob, c.inv_b
    xsd = 0.5 * sq2b * (r1 + h) * inv_b
    fs = max(F + H * xsd, c.f_floor)
    vs = 0.5 * (r1 + h - sq2ob * fs)
    return SlaveOut(fs, xsd, vs, 0.0, vs, E, Ein, Eout, 0.0)
