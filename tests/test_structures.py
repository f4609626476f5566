"""Structure identities: WVC reductions (docs/model.md §3.3), the bias law, stability and passivity, the paper's
claims."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wvc_sim import Params, run

from .conftest import shifted


def test_wvc_with_unit_gains_is_direct_force_feedback():
    """k_m = k_s = 1 exactly (beta E' > 40) reduces Eqs. 21-22 to Eq. 16: the direct scheme, trajectory-exact."""
    common = dict(duration_s=12.0, k_p=0.5, k_f=2.0)
    d = run(Params(structure="direct", **common))
    w = run(Params(structure="wvc", reg_beta=1.0, E_m0=1e9, E_s0=1e9, **common))
    assert np.all(w["k_m"] == 1.0) and np.all(w["k_s"] == 1.0)
    for name in ("xm_dot", "xsd_dot", "x_s", "f_s", "f_md", "E_ch"):
        scale = np.max(np.abs(d[name])) + 1e-30
        assert np.max(np.abs(w[name] - d[name])) <= 1e-9 * scale, name


def test_wvc_with_zero_gains_is_wvt():
    """beta = 0 makes k = 0 at every step: Eqs. 21-22 reduce to Eqs. 5-6."""
    v = run(Params(structure="wvt", duration_s=10.0))
    w = run(Params(structure="wvc", reg_beta=0.0, duration_s=10.0))
    assert np.all(w["k_m"] == 0.0)
    for name in ("xm_dot", "xsd_dot", "f_s", "f_md", "E_ch"):
        np.testing.assert_allclose(w[name], v[name], rtol=0, atol=1e-12 * np.max(np.abs(v[name])))


@settings(max_examples=6, deadline=None)
@given(beta=st.floats(0.05, 2.0), E0=st.floats(0.5, 30.0), kp=st.sampled_from([1.0, 0.5, 0.05]))
def test_rho_bias_law_on_logged_signals(beta, E0, kp):
    """Methods §3.3: x_sd_dot = x'_m_dot(t-T) + rho_s (f_md(t-T) - f_s)/b,
    f_md = f_s(t-T) + rho_m b (x'_m_dot - x_sd_dot(t-T))."""
    p = Params(structure="wvc", reg_beta=beta, E_m0=E0, E_s0=E0, k_p=kp, k_f=1 / kp, duration_s=8.0)
    tr = run(p)
    N, b = p.n_fwd, p.b
    xmp = kp * tr["xm_dot"]
    rho_s = (1 - tr["k_s"]) / (1 + tr["k_s"])
    rho_m = (1 - tr["k_m"]) / (1 + tr["k_m"])
    r1 = tr["xsd_dot"] - (shifted(xmp, N) + rho_s * (shifted(tr["f_md"], N) - tr["f_s"]) / b)
    r2 = tr["f_md"] - (shifted(tr["f_s"], N) + rho_m * b * (xmp - shifted(tr["xsd_dot"], N)))
    assert np.max(np.abs(r1)) <= 1e-12 * (1 + np.max(np.abs(tr["xsd_dot"])))
    assert np.max(np.abs(r2)) <= 1e-10 * (1 + np.max(np.abs(tr["f_md"])))


@settings(max_examples=12, deadline=None)
@given(
    amplitude=st.floats(0.0, 5.0),
    omega=st.floats(0.1, 30.0),
    f_bias=st.floats(-2.0, 2.0),
    delay_ms=st.integers(1, 400),
    back_ms=st.integers(1, 400),
    b=st.floats(1.0, 600.0),
    hand_k=st.sampled_from([0.0, 300.0]),
    hand_x=st.floats(-0.05, 0.05),
    contact=st.sampled_from(["bonded", "unilateral"]),
)
def test_wvt_channel_energy_never_negative(amplitude, omega, f_bias, delay_ms, back_ms, b, hand_k, hand_x, contact):
    """Eq. 11: E_ch = 1/2 of the wave energy in flight >= 0, for any operator input and any constant delays.

    The channel stays passive whatever its terminations do; that both ports are passive in discrete time too
    (the tissue read at the step's end, not its start) is tests/test_passivity.py's job."""
    p = Params(
        structure="wvt",
        amplitude=amplitude,
        omega=omega,
        f_bias=f_bias,
        delay_s=delay_ms / 1e3,
        delay_back_s=back_ms / 1e3,
        b=b,
        hand_k=hand_k,
        hand_b=hand_k / 20,
        hand_x=hand_x,
        contact=contact,
        surface=0.002,
        duration_s=3.0,
    )
    tr = run(p)
    assert tr["E_ch"].min() >= -1e-12 * (1 + tr["E_ch"].max())


@settings(max_examples=8, deadline=None)
@given(amplitude=st.floats(0.5, 5.0), omega=st.floats(0.1, 30.0), delay_ms=st.integers(1, 400))
def test_tdpa_keeps_channel_energy_non_negative(amplitude, omega, delay_ms):
    p = Params(structure="tdpa", amplitude=amplitude, omega=omega, delay_s=delay_ms / 1e3, duration_s=3.0)
    tr = run(p)
    assert tr["E_ch"].min() >= -1e-9


def test_direct_feedback_unstable_at_200ms_with_stiff_slave_while_wvt_stable(paper_runs):
    d, w = paper_runs["direct"], paper_runs["wvt"]
    assert d.diverged is not None and d.steps < 40000
    assert d["E_ch"].min() < -10.0  # the delayed channel generated energy (Fig. 12)
    assert w.diverged is None and w.steps == 40000
    assert w.metrics["peak_contact_force"] < 2.0


def test_soft_slave_makes_direct_feedback_stable():
    """docs/model.md §3.5: reproducing Fig. 12 depends on the (unspecified) slave controller."""
    tr = run(Params(structure="direct", slave_kp=400.0, slave_kd=40.0))
    assert tr.diverged is None


def test_wvc_cuts_wvt_shifted_rmse_by_80_percent(paper_runs):
    v, c = paper_runs["wvt"].metrics, paper_runs["wvc"].metrics
    assert c["diverged"] is None
    for key in ("rmse_velocity", "rmse_force"):
        assert c[key] <= 0.2 * v[key], key
    # docs/model.md §3.5 independent model: WVT 0.153 N, 3.2e-3 m/s; WVC 0.0098 N, 5.2e-4 m/s
    assert v["rmse_force"] == pytest.approx(0.153, rel=0.02)
    assert c["rmse_force"] == pytest.approx(0.0098, rel=0.02)
    assert c["rmse_velocity"] == pytest.approx(5.2e-4, rel=0.02)
    # Fig. 14: E'_m falls (about 0.02-0.06 J), E'_s rises a little; the reservoirs never empty.
    assert c["E_m_final"] < 10.0 < c["E_s_final"] and c["E_m_final"] > 9.9


@pytest.mark.parametrize("kp,kf", [(0.5, 2.0), (0.05, 20.0)])
def test_scaled_wvc_achieves_its_scales(kp, kf):
    """Eqs. 27-29. In free motion the scales are met within 1 %. In contact WVC's residual bias (rho-attenuated
    Eq. 12, in phase with the velocity for a stiff contact) lowers the velocity ratio by the same 6.8 % with
    or without scaling: the scaling block itself contributes its exact k_p, k_f (within 1 % of the unscaled ratio)."""
    free = run(Params(k_p=kp, k_f=kf, contact="unilateral", surface=0.5)).metrics
    assert free["achieved_k_p_mean"] == pytest.approx(kp, rel=0.01)
    scaled = run(Params(k_p=kp, k_f=kf)).metrics
    unscaled = run(Params()).metrics
    assert scaled["diverged"] is None
    assert scaled["achieved_k_p_mean"] / unscaled["achieved_k_p_mean"] == pytest.approx(kp, rel=0.01)
    assert scaled["achieved_k_f_mean"] / unscaled["achieved_k_f_mean"] == pytest.approx(kf, rel=0.01)
    assert scaled["achieved_k_f_mean"] == pytest.approx(kf, rel=0.015)
    assert scaled["achieved_k_p_mean"] == pytest.approx(kp, rel=0.08)


def test_transparent_scaling_leaves_the_master_unchanged_for_wvt():
    """Linear structure, k_p k_f = 1 (Eq. 42): the master's motion is unchanged and the slave's is k_p times it."""
    a = run(Params(structure="wvt", duration_s=10.0))
    s = run(Params(structure="wvt", k_p=0.25, k_f=4.0, duration_s=10.0))
    np.testing.assert_allclose(s["xm_dot"], a["xm_dot"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(s["xsd_dot"], 0.25 * a["xsd_dot"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(s["fp_md"], a["fp_md"], rtol=0, atol=1e-11)


def test_reconstructed_structures_track_as_the_paper_describes():
    """docs/model.md §5: [37] force exact (one trip), [38] velocity exact, [36] at b=600 velocity good and force
    degraded."""
    f = run(Params(structure="ye2009_force")).metrics
    v = run(Params(structure="ye2010_trajectory")).metrics
    bt = run(Params(structure="bate2011", b=600.0)).metrics
    assert f["rmse_force"] < 1e-12 and f["rmse_velocity"] == pytest.approx(6.6e-3, rel=0.05)
    assert v["rmse_velocity"] < 1e-12 and v["rmse_force"] == pytest.approx(0.14, rel=0.05)
    assert bt["rmse_velocity"] < 2e-4 and bt["rmse_force"] > 0.3


def test_the_errors_now_are_the_unshifted_ones(paper_runs):
    """rmse_position_now = rms(x_sd - k_p x_m), rmse_force_now = rms(F'_md - k_f f_s), over every step, by numpy from
    the trace (an oracle apart from the accumulators); and without the shift they are what the lag costs: for WVC at
    the paper's set-up, most of it (the shifted errors are several times smaller)."""
    for tr in paper_runs.values():
        p, m = tr.params, tr.metrics
        if tr.diverged:
            continue
        ex = tr["x_sd"] - p.k_p * tr["x_m"]
        ef = tr["fp_md"] - p.k_f * tr["f_s"]
        assert m["rmse_position_now"] == pytest.approx(np.sqrt(np.mean(ex * ex)), rel=1e-12)
        assert m["rmse_force_now"] == pytest.approx(np.sqrt(np.mean(ef * ef)), rel=1e-12)
    w = paper_runs["wvc"].metrics
    assert w["rmse_position_now"] > 2.0 * w["rmse_position"] and w["rmse_force_now"] > 5.0 * w["rmse_force"]
