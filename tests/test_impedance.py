"""Felt impedance (Eq. 41): measured by a frequency sweep at the master port against theory."""

from __future__ import annotations

import numpy as np
import pytest

from wvc_sim import Params, run_batch
from wvc_sim.impedance import (
    agreement,
    felt_impedance,
    ideal_delay_margin,
    theory_eq41,
    theory_linear,
    tissue_impedance,
)
from wvc_sim.params import ParamError

OMEGAS = np.geomspace(1.0, 60.0, 10)
IDEAL = Params(structure="direct", ideal_slave=True, delay_s=0.05)  # T = 50 ms: well inside T* = 0.132 s
MAG_TOL = 0.01  # |Z_m|/|Z_t| - 1
# phase: the implicit slave (the tissue force at the step's end) leads about half a step, +w dt/2 rad, and the
# ZOH tissue adds up to ~0.17 deg at the lowest frequencies; both first order in dt (they halve with dt)
PHASE_TOL_DEG = np.degrees(0.6 * OMEGAS * IDEAL.dt) + 0.2


def _phase_err_deg(zm, zt):
    return np.abs(np.degrees(np.angle(zm / zt)))


@pytest.fixture(scope="module")
def ideal():
    return felt_impedance(IDEAL, OMEGAS)


def test_ideal_case_matches_eq41(ideal):
    assert not ideal["diverged"].any()
    assert np.all(ideal["periods"] >= 3)
    zm, zt = ideal["Z_measured"], ideal["Z_theory"]
    assert np.all(np.abs(np.abs(zm) / np.abs(zt) - 1.0) < MAG_TOL), np.abs(zm) / np.abs(zt)
    assert np.all(_phase_err_deg(zm, zt) < PHASE_TOL_DEG), _phase_err_deg(zm, zt)
    # the round-trip phase -2 w T is in there: at 60 rad/s it is -344 deg of the total
    assert np.allclose(np.unwrap(np.angle(zm)), np.unwrap(np.angle(zt)), atol=np.radians(2.0))


@pytest.mark.slow
def test_unit_gain_wvc_is_the_ideal_case(ideal):
    """WVC with k = 1 exactly (beta = 1, E(0) = 1e9) is direct feedback (docs/model.md §3.3): same felt impedance."""
    r = felt_impedance(IDEAL.replace(structure="wvc", reg_beta=1.0, E_m0=1e9, E_s0=1e9), OMEGAS)
    np.testing.assert_allclose(r["Z_measured"], ideal["Z_measured"], rtol=1e-9)


@pytest.mark.slow
def test_scaled_ideal_case_follows_kp_kf():
    """k_p k_f = 1 (0.5, 2) feels Z_e; k_p k_f = 0.5 feels half of it (Eqs. 41-42)."""
    w = OMEGAS[::3]
    a = felt_impedance(IDEAL.replace(k_p=0.5, k_f=2.0), w)
    b = felt_impedance(IDEAL.replace(k_p=0.5, k_f=1.0), w)
    for r in (a, b):
        ag = agreement(r["Z_measured"], r["Z_theory"])
        assert ag["max_abs_mag_err"] < MAG_TOL and ag["max_abs_phase_deg"] < PHASE_TOL_DEG.max()
    np.testing.assert_allclose(b["Z_measured"] / a["Z_measured"], 0.5, rtol=1e-4)  # transients differ slightly


def test_wvt_departs_from_eq41_and_follows_the_line_theory():
    r = felt_impedance(IDEAL.replace(structure="wvt", b=40.0), OMEGAS)
    off = agreement(r["Z_measured"], r["Z_theory"])
    assert off["max_abs_mag_err"] > 0.5 and off["max_abs_phase_deg"] > 30.0  # measurably not Eq. 41
    # The transmission line has sharp peaks (|Z| ~ 390 N s/m near 38 rad/s for b = 40, T = 50 ms) whose height a
    # half-step of discrete lag moves by a few %: median within 1 %, worst within 10 %, phase within 2 deg.
    err = np.abs(np.abs(r["Z_measured"] / r["Z_linear"]) - 1.0)
    assert np.median(err) < 0.01 and err.max() < 0.10, err
    assert agreement(r["Z_measured"], r["Z_linear"])["max_abs_phase_deg"] < 2.0


@pytest.mark.slow
def test_wvc_paper_gains_and_pd_slave_follow_the_linear_theory():
    """WVC (beta = 0.2, E(0) = 10 J: k = 0.865) sits between; a real PD slave adds its dynamics."""
    for p in (
        IDEAL.replace(structure="wvc"),
        IDEAL.replace(structure="wvc", ideal_slave=False),
        IDEAL.replace(ideal_slave=False),
    ):
        r = felt_impedance(p, OMEGAS[::2])
        lin = agreement(r["Z_measured"], r["Z_linear"])
        assert lin["max_abs_mag_err"] < 0.03 and lin["max_abs_phase_deg"] < 2.0, (p.structure, p.ideal_slave, lin)
    off = agreement(
        *(lambda r: (r["Z_measured"], r["Z_theory"]))(felt_impedance(IDEAL.replace(structure="wvc"), OMEGAS[::2]))
    )
    assert off["max_abs_mag_err"] > 0.1


def test_linear_theory_limits():
    w = np.geomspace(0.5, 100, 7)
    p = IDEAL
    np.testing.assert_allclose(theory_linear(p, w), theory_eq41(p, w), rtol=1e-12)  # rho = 0
    pw = p.replace(structure="wvt", b=40.0)
    ze, d2 = tissue_impedance(p, w), np.exp(-2j * w * 0.05)
    g = (pw.b - ze) / (pw.b + ze)
    np.testing.assert_allclose(theory_linear(pw, w), pw.b * (1 - g * d2) / (1 + g * d2), rtol=1e-12)
    # Kelvin-Boltzmann: low frequency a spring beta_1, high frequency a spring alpha_1/gamma_1
    assert abs(tissue_impedance(p, [1e-4])[0] * 1j * 1e-4 - p.kb_beta1) < 1e-2
    assert abs(tissue_impedance(p, [1e5])[0] * 1j * 1e5 - p.kb_alpha1 / p.kb_gamma1) < 1.0


def test_tissue_impedance_is_scipys_frequency_response():
    from scipy import signal

    w = np.geomspace(0.01, 1e4, 25)
    p = IDEAL.replace(kb_alpha1=12.0, kb_beta1=300.0, kb_gamma1=0.02)
    _, h = signal.freqs([p.kb_alpha1, p.kb_beta1], [p.kb_gamma1, 1.0], worN=w)  # Z(s) = F/X at s = i w
    np.testing.assert_allclose(tissue_impedance(p, w), h / (1j * w), rtol=1e-13)


@pytest.mark.slow
def test_ideal_delay_margin_matches_simulation():
    m = ideal_delay_margin(IDEAL)
    T = m["T_star"]
    assert 0.12 < T < 0.14 and 7.0 < m["omega_c"] < 9.0
    ps = [IDEAL.replace(delay_s=round(f * T, 3), duration_s=40.0, force_limit=20.0) for f in (0.93, 1.1)]
    below, above = (run_batch([p]).metrics for p in ps)
    assert not below["diverged"][0] and below["peak_contact_force"][0] < 1.5
    assert above["diverged"][0] or above["peak_contact_force"][0] > 5.0  # growing (the implicit slave's lead
    # of about half a step moves the sampled loop's margin a little above the continuous T*)


def test_refusals():
    with pytest.raises(ParamError, match="omegas"):
        felt_impedance(IDEAL, [0.0, 1.0])
    with pytest.raises(ParamError, match="amplitude"):
        felt_impedance(IDEAL.replace(amplitude=0.0), [1.0])
    with pytest.raises(ParamError, match="whole period"):
        felt_impedance(IDEAL, [1.0], duration_s=6.0)
