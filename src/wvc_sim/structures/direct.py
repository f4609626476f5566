"""Direct force feedback (paper §5.2.1, docs/model.md §4): velocity forward, force back, no passivity protection.

x_sd_dot(k) = x'_m_dot(k-N),  f_md(k) = f_s(k-N).  Non-passive under delay: E_ch goes negative (Fig. 12).
"""

from __future__ import annotations

FORWARD = ("xmp_dot",)
BACKWARD = ("f_s",)
RECONSTRUCTED = False
WAVE_CHANNEL = False  # power variables: the wave energy limiter (channel.py) does not apply


def laws(c, o):
    G, f_floor, maximum = c.G, c.f_floor, o.maximum

    def master(X, r1, r2, h, E, Ein, Eout):
        """f_md = f_s(t-T); sends x'_m_dot."""
        xmp = X - G * r1
        return r1, xmp, xmp, 0.0, h, E, Ein, Eout, 0.0

    def slave(F, H, r1, r2, h, E, Ein, Eout):
        """x_sd_dot = x'_m_dot(t-T); sends f_s = F + H x_sd_dot."""
        fs = maximum(F + H * r1, f_floor)
        return fs, r1, fs, 0.0, h, E, Ein, Eout, 0.0

    return master, slave
