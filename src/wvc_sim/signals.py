"""The named signals of one step, in the order a trace row holds them (paper notation, SI units)."""

from __future__ import annotations

from typing import NamedTuple

SIGNALS: tuple[tuple[str, str, str], ...] = (
    ("t", "s", "sim time of the step"),
    ("f_h", "N", "operator force f_h"),
    ("x_m", "m", "master position x_m"),
    ("xm_dot", "m/s", "master velocity xdot_m"),
    ("f_md", "N", "force the channel returns to the master side f_md (before k_f)"),
    ("fp_md", "N", "force felt at the master f'_md = k_f f_md (Eq. 28)"),
    ("xsd_dot", "m/s", "slave desired velocity xdot_sd"),
    ("x_sd", "m", "slave desired position x_sd = integral of xdot_sd"),
    ("x_s", "m", "slave position x_s"),
    ("xs_dot", "m/s", "slave velocity xdot_s"),
    ("f_s", "N", "tissue contact force f_s (the slave's sensor)"),
    ("u_m", "sqrt(W)", "forward wave at the master u_m = (f_md + b xdot'_m)/sqrt(2b) (Eq. 1)"),
    ("v_m", "sqrt(W)", "backward wave at the master v_m = (-f_md + b xdot'_m)/sqrt(2b) (Eq. 4)"),
    ("u_s", "sqrt(W)", "forward wave at the slave u_s = (f_s + b xdot_sd)/sqrt(2b) (Eq. 3)"),
    ("v_s", "sqrt(W)", "backward wave at the slave v_s = (-f_s + b xdot_sd)/sqrt(2b) (Eq. 2)"),
    ("E_m", "J", "master reservoir E'_m (Eq. 24, paper's factor 2); TDPA: master observed energy W_M"),
    ("E_s", "J", "slave reservoir E'_s (Eq. 23, paper's factor 2); TDPA: slave observed energy W_S"),
    ("k_m", "", "master regulator gain alpha(1-exp(-beta E'_m)) (Eq. 26); TDPA: damping alpha [N s/m]"),
    ("k_s", "", "slave regulator gain alpha(1-exp(-beta E'_s)) (Eq. 25); TDPA: admittance beta [m/(N s)]"),
    ("E_ch", "J", "channel energy E_ch = integral of (f_md xdot'_m - f_s xdot_sd) dt (Eq. 11 sign)"),
)
NAMES: tuple[str, ...] = tuple(s[0] for s in SIGNALS)
INDEX: dict[str, int] = {name: i for i, name in enumerate(NAMES)}
UNITS: dict[str, str] = {s[0]: s[1] for s in SIGNALS}
Row = NamedTuple("Row", [(name, float) for name in NAMES])
Row.__doc__ = "One step's signals, by name (a tuple in SIGNALS order)."
