"""[37] Ye & Liu (IEEE TIM 2009), augmented wave for force tracking -- RECONSTRUCTED (docs/model.md §5).

The primary text was not available. Reconstruction: master-only compensation, nothing extra sent:
    v_m = v_s(t-T) + u_m(t) - u_m(t-2T)
solved with u_m = sqrt(2b) x'_m_dot - v_m:  v_m = (v_s(t-T) + sqrt(2b) x'_m_dot - u_m(t-2T))/2.
Gives f_md = f_s(t-T) exactly and x_sd_dot = x'_m_dot(t-T) + (f_s(t-2T) - f_s(t))/b. The slave is plain WVT.
u_m(t-2T) comes from a master-local history of one round trip (forward + backward delay).
"""

from __future__ import annotations

from . import wvt
from .outputs import MasterOut

FORWARD = ("u_m",)
BACKWARD = ("v_s",)


def master(c, X, r1, r2, h, E, Ein, Eout):
    """r1 = v_s(t-T), h = u_m(t-2T); f_md = b x'_m_dot - sqrt(2b) v_m = sqrt(b/2)(h - r1); new history u_m."""
    sq2b, G = c.sq2b, c.G
    fmd = 0.5 * sq2b * (h - r1)
    xmp = X - G * fmd
    vm = 0.5 * (r1 + sq2b * xmp - h)
    um = sq2b * xmp - vm
    return MasterOut(fmd, xmp, um, 0.0, um, E, Ein, Eout, 0.0)


slave = wvt.slave
