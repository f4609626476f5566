"""Time-domain passivity approach over a delayed channel (docs/model.md §7.1; Ryu-Artigas-Preusche two-channel form).

Power variables travel (forward x'_m_dot, backward f_s), each side also sends the energy that entered the
channel at its port, E_in. Port power into the channel: master P_M = f_md x'_m_dot, slave P_S = -f_s x_sd_dot.
Slave (admittance, series):  W_S = E_in^M(t-T) - E_out^S;  if W_S < 0 and |f_s| > eps:
    x_sd_dot = x'_m_dot(t-T) - beta f_s, beta such that the port lets out exactly the energy left
Master (impedance, parallel): W_M = E_in^S(t-T) - E_out^M;  if W_M < 0 and |x'_m_dot| > eps:
    alpha = -W_M/(dt x'_m_dot^2),  f_md = f_s(t-T) + alpha x'_m_dot
E_out is recomputed with the modified signal, so each observer is brought back to 0. Logged: E = W after the
correction, gain = alpha (master, N s/m) or beta (slave, m/(N s)).
"""

from __future__ import annotations

import math

from .outputs import MasterOut, SlaveOut

FORWARD = ("xmp_dot", "E_in_master")
BACKWARD = ("f_s", "E_in_slave")


def master(c, X, r1, r2, h, E, Ein, Eout):
    """r1 = f_s(t-T), r2 = E_in^S(t-T). Without the controller x'_m_dot = x0 = X - G f_s(t-T). When active, alpha
    is the damping for which the implicit port x'_m_dot = y = x0/(1 + G alpha) lets out exactly the energy left,
    A = E_in^S(t-T) - E_out:  -f_md y dt = A with f_md = f_s(t-T) + (x0 - y)/G, i.e. the root between 0 and x0 of
    y^2 - (G f_s(t-T) + x0) y - G A/dt = 0.
    With a device as the master (G = 0: it imposes x'_m_dot = x0, docs/device.md) the same energy is let out by the
    force alone, the module doc's impedance form: f_md = -A/(dt x0), the limit of the above as G -> 0."""
    dt, eps, G = c.dt, c.tdpa_eps, c.G
    x0 = X - G * r1
    A = max(r2 - Eout, 0.0)
    w = r2 - (Eout + dt * max(-r1 * x0, 0.0))
    act = (w < 0.0) & (abs(x0) > eps)
    if G > 0.0:
        B = G * r1 + x0
        root = 0.5 * (B + (-1.0 if x0 < 0.0 else 1.0) * math.sqrt(B * B + 4.0 * G * A / dt))
        xmp = root if act else x0
        fmd = r1 + (x0 - xmp) / G
        alpha = (x0 - xmp) / (G * xmp) if act & (abs(xmp) > eps) else 0.0
    else:
        xmp = x0
        fmd = -A / (dt * x0) if act else r1
        alpha = (fmd - r1) / x0 if act else 0.0
    p = fmd * xmp
    Ein = Ein + dt * max(p, 0.0)
    Eout = Eout + dt * max(-p, 0.0)
    return MasterOut(fmd, xmp, xmp, Ein, h, r2 - Eout, Ein, Eout, alpha)


def slave(c, F, H, r1, r2, h, E, Ein, Eout):
    """r1 = x'_m_dot(t-T), r2 = E_in^M(t-T). Without the controller x_sd_dot = r1 and f_s = f0 = F + H r1 (the
    implicit slave port). When active, x_sd_dot = y lets out exactly the energy left, A = E_in^M(t-T) - E_out:
    f_s y dt = A with f_s = F + H y, i.e. the root with the sign of r1 (between 0 and r1) of H y^2 + F y - A/dt = 0,
    taken in the form without cancellation; beta = (r1 - y)/f_s."""
    dt, eps, f_floor = c.dt, c.tdpa_eps, c.f_floor
    f0 = max(F + H * r1, f_floor)
    w = r2 - (Eout + dt * max(f0 * r1, 0.0))
    act = (w < 0.0) & (abs(f0) > eps) & (f0 * r1 > 0.0)  # only a port letting energy out is damped
    a = max(r2 - Eout, 0.0) / dt
    s = -1.0 if r1 < 0.0 else 1.0
    disc = math.sqrt(F * F + 4.0 * H * a)
    den = F + s * disc
    if not act:
        xsd = r1
    elif s * F >= 0.0:
        xsd = 2.0 * a / (den if den != 0.0 else 1.0)
    else:
        xsd = (s * disc - F) / (2.0 * (H if H > 0.0 else 1.0))
    fs = max(F + H * xsd, f_floor)
    beta = (r1 - xsd) / (fs if fs != 0.0 else 1.0) if act else 0.0
    p = -fs * xsd
    Ein = Ein + dt * max(p, 0.0)
    Eout = Eout + dt * max(-p, 0.0)
    return SlaveOut(fs, xsd, fs, Ein, h, r2 - Eout, Ein, Eout, beta)
