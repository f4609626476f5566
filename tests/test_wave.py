"""Wave transform identities (Eqs. 1-10) and the per-tick closed-form solution of WVC (docs/model.md §3.2)."""

from __future__ import annotations

import functools
import math

from hypothesis import given, settings
from hypothesis import strategies as st

from wvc_sim import pipeline
from wvc_sim.params import Params
from wvc_sim.structures import wvc, wvt

real = st.floats(-50, 50, allow_nan=False)
imp = st.floats(0.1, 1000)


@given(F=real, v=real, b=imp)
def test_power_is_half_difference_of_wave_squares(F, v, b):
    u = (F + b * v) / math.sqrt(2 * b)  # Eq. 1
    w = (-F + b * v) / math.sqrt(2 * b)  # Eq. 2/4
    assert math.isclose(F * v, 0.5 * u * u - 0.5 * w * w, rel_tol=1e-9, abs_tol=1e-9)
    assert math.isclose(F, b / math.sqrt(2 * b) * (u - w), rel_tol=1e-9, abs_tol=1e-9)  # Eq. 7/9
    assert math.isclose(v, (u + w) / math.sqrt(2 * b), rel_tol=1e-9, abs_tol=1e-9)  # Eq. 8/10


def _laws(module, **kw):
    c = pipeline.coefficients(Params(**kw))
    return c, (functools.partial(module.master, c), functools.partial(module.slave, c))


@given(X=real, vs_d=real, b=imp)
def test_wvt_master_returns_wave_pair_of_its_port(X, vs_d, b):
    c, (master, _) = _laws(wvt, structure="wvt", b=b)
    fmd, xmp, um, *_ = master(X, vs_d, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert math.isclose(xmp, X - c.G * fmd, rel_tol=1e-9, abs_tol=1e-9)  # the implicit master port
    assert math.isclose(um, (fmd + b * xmp) / math.sqrt(2 * b), rel_tol=1e-9, abs_tol=1e-9)  # Eq. 1
    assert math.isclose(vs_d, (-fmd + b * xmp) / math.sqrt(2 * b), rel_tol=1e-9, abs_tol=1e-9)  # Eq. 4 with Eq. 6


@settings(max_examples=200)
@given(
    X=real,
    d=real,
    e=real,
    F=real,
    H=st.floats(0.0, 2.0),
    a=real,
    cm=real,
    E_m=st.floats(-5, 50),
    E_s=st.floats(-5, 50),
    b=imp,
    beta=st.floats(0, 2),
)
def test_wvc_closed_form_solves_the_compensated_waves(X, d, e, F, H, a, cm, E_m, E_s, b, beta):
    """v_m = v_s(t-T) + k_m (u_m - u_s(t-T)) and u_s = u_m(t-T) + k_s (v_m(t-T) - v_s) hold (Eqs. 21-22, 25-26),
    each with its implicit port: x'_m_dot = X - G f_md at the master, f_s = F + H x_sd_dot at the slave."""
    c, (master, slave) = _laws(wvc, structure="wvc", b=b, reg_beta=beta)
    fmd, xmp, um, vm, _, E_m1, _, _, km = master(X, d, e, 0.0, E_m, 0.0, 0.0)
    assert abs(xmp - (X - c.G * fmd)) <= 1e-12 * (1 + abs(X) + c.G * abs(fmd))  # the implicit master port
    assert km == c.reg_alpha * (1 - math.exp(-beta * max(E_m, 0.0)))
    scale = 1 + abs(d) + abs(e) + abs(um) + abs(xmp) * math.sqrt(b)
    assert abs(vm - (d + km * (um - e))) <= 1e-12 * scale
    assert abs(um - (fmd + b * xmp) / math.sqrt(2 * b)) <= 1e-12 * scale * (1 + math.sqrt(b))
    assert math.isclose(E_m1, E_m + c.dt * (d * d - um * um), rel_tol=1e-12, abs_tol=1e-12)  # Eq. 24
    fs, xsd, vs, us, _, E_s1, _, _, ks = slave(F, H, a, cm, 0.0, E_s, 0.0, 0.0)
    assert abs(fs - (F + H * xsd)) <= 1e-12 * (1 + abs(F) + H * abs(xsd))  # the implicit slave port
    scale = 1 + abs(a) + abs(cm) + abs(vs) + abs(fs) / math.sqrt(b)
    assert abs(us - (a + ks * (cm - vs))) <= 1e-12 * scale
    assert abs(vs - (-fs + b * xsd) / math.sqrt(2 * b)) <= 1e-12 * scale * (1 + math.sqrt(b))  # Eq. 2
    assert math.isclose(E_s1, E_s + c.dt * (a * a - vs * vs), rel_tol=1e-12, abs_tol=1e-12)  # Eq. 23


def test_empty_reservoir_chokes_the_gain_off():
    """docs/model.md §3.6: k = 0 for E' <= 0, never negative (the literal formula would anti-compensate)."""
    _, (master, slave) = _laws(wvc, structure="wvc")
    for E in (0.0, -3.0):
        assert master(0.1, 0.2, 0.3, 0.0, E, 0.0, 0.0)[-1] == 0.0
        assert slave(0.1, 0.5, 0.2, 0.3, 0.0, E, 0.0, 0.0)[-1] == 0.0
