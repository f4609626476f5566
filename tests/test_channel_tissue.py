"""Delays exact to the step; the Kelvin-Boltzmann tissue against its closed form; unilateral contact."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from wvc_sim import Params, pipeline, run

from .conftest import shifted


@pytest.mark.parametrize("fwd,back", [(0.2, -1.0), (0.15, 0.25), (0.001, 0.003)])
def test_direct_channel_delays_exact_to_the_step(fwd, back):
    p = Params(structure="direct", delay_s=fwd, delay_back_s=back, duration_s=3.0, k_p=0.5, k_f=2.0)
    tr = run(p)
    assert tr.diverged is None
    nf, nb = p.n_fwd, p.n_back
    assert nf == round(fwd / 1e-3) and nb == round((fwd if back < 0 else back) / 1e-3)
    # x_sd_dot(k) = k_p x_m_dot(k - N_f), f_md(k) = f_s(k - N_b), bit for bit.
    # x'_m_dot is solved with the master's implicit port; k_p xm_dot equals it to the last bit or two.
    np.testing.assert_allclose(tr["xsd_dot"], shifted(0.5 * tr["xm_dot"], nf), rtol=1e-15, atol=1e-18)
    np.testing.assert_array_equal(tr["f_md"], shifted(tr["f_s"], nb))
    assert np.all(tr["xsd_dot"][:nf] == 0.0) and np.any(tr["xsd_dot"][nf:] != 0.0)


def test_wvt_waves_arrive_one_delay_later():
    p = Params(structure="wvt", delay_s=0.123, duration_s=2.0)
    tr = run(p)
    np.testing.assert_allclose(tr["u_s"], shifted(tr["u_m"], 123), atol=1e-12)  # Eq. 5
    np.testing.assert_allclose(tr["v_m"], shifted(tr["v_s"], 123), atol=1e-12)  # Eq. 6


def _tissue_lane(**kw):
    """Ideal slave behind a direct channel, driven tick by tick with a chosen received velocity."""
    p = Params(structure="direct", ideal_slave=True, **kw)
    return p, functools.partial(pipeline.bound_tick("direct"), pipeline.coefficients(p))


def test_tissue_step_response_matches_closed_form():
    """f + g1 f' = b1 d + a1 d': a step d0 gives f(t) = d0 (b1 + (a1/g1 - b1) e^{-t/g1}) (docs/model.md §6), exact ZOH.

    The slave port is implicit: the step taken in tick 0 is felt in tick 0 (the force at the step's end)."""
    p, tick = _tissue_lane()
    d0 = 0.01
    x = pipeline.initial_state(pipeline.coefficients(p))
    fs = []
    for k in range(400):
        v = d0 / p.dt if k == 0 else 0.0
        x, _, row = tick(x, (v, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), k * p.dt, 0.0)
        fs.append(row[10])
    t = np.arange(400) * p.dt
    k_i = p.kb_alpha1 / p.kb_gamma1
    expected = d0 * (p.kb_beta1 + (k_i - p.kb_beta1) * np.exp(-t / p.kb_gamma1))
    np.testing.assert_allclose(fs, expected, rtol=1e-12)
    assert math.isclose(fs[0], d0 * 512.6666666666667, rel_tol=1e-12)  # instantaneous stiffness a1/g1


def test_unilateral_contact_pushes_never_pulls_and_relaxes():
    p, tick = _tissue_lane(contact="unilateral", surface=0.005)
    x = pipeline.initial_state(pipeline.coefficients(p))
    fs, xs = [], []
    v = 0.05  # in at 5 cm/s for 0.2 s, then out again
    for k in range(800):
        vel = v if k < 200 else (-v if k < 400 else 0.0)
        x, _, row = tick(x, (vel, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), k * p.dt, 0.0)
        fs.append(row[10])
        xs.append(row[8])
    fs, xs = np.array(fs), np.array(xs)
    assert fs.min() >= 0.0  # no adhesion
    assert np.all(fs[xs <= 0.005] == 0.0)  # out of contact: no force
    assert fs.max() > 1.0
    assert x[5] == 0.0  # internal state relaxed once out of contact
