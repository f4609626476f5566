"""What the side laws return (``structures`` module doc): named records, compiled by ``wvc_sim.kernel`` as
plain tuples."""

from __future__ import annotations

from typing import NamedTuple


class MasterOut(NamedTuple):
    """A master law's step: the force returned to the master, the scaled velocity the channel sees, the
    forward packet sent, the side's history and energy states after the step, and its regulator gain."""

    f_md: float  # force the channel returns to the master side (before k_f, Eq. 28)
    xmp_dot: float  # x'_m_dot = k_p xdot_m (Eq. 27), solved with the implicit master port
    t1: float  # forward packet, slot 1
    t2: float  # forward packet, slot 2
    h: float  # side-local history value (one round trip old when read back)
    E: float  # the side's energy state (WVC: reservoir E'_m, Eq. 24; TDPA: observed energy)
    E_in: float
    E_out: float
    gain: float  # shown as k_m (WVC: Eq. 26; TDPA: damping alpha)


class SlaveOut(NamedTuple):
    """A slave law's step: the tissue force, the slave's desired velocity, the backward packet sent, the
    side's history and energy states after the step, and its regulator gain."""

    f_s: float  # tissue contact force at the step's end, solved with the implicit slave port
    xsd_dot: float  # slave desired velocity
    t1: float  # backward packet, slot 1
    t2: float  # backward packet, slot 2
    h: float
    E: float  # WVC: reservoir E'_s (Eq. 23); TDPA: observed energy
    E_in: float
    E_out: float
    gain: float  # shown as k_s (WVC: Eq. 25; TDPA: admittance beta)
