"""Batch lanes (compiled, in parallel over the cores) equal single-lane runs to 1e-9."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wvc_sim import ParamError, Params, run, run_batch
from wvc_sim.metrics import SUMS

KEYS = (
    "rmse_velocity",
    "rmse_position",
    "rmse_force",
    "peak_contact_force",
    "E_m_final",
    "E_s_final",
    "channel_energy_final",
    "channel_energy_min",
    "energy_generated",
    "achieved_k_p_mean",
    "achieved_k_p_std",
    "achieved_k_f_mean",
    "achieved_k_f_std",
    "E_m_min",
    "E_s_min",
    "rmse_position_now",
    "rmse_force_now",
)
assert "s_ev" in SUMS


def _same(single: dict, lane: dict):
    assert lane["steps"] == single["steps"]
    assert bool(lane["diverged"]) == (single["diverged"] is not None)
    for key in KEYS:
        a, b = single[key], lane[key]
        if a is None or (isinstance(a, float) and not math.isfinite(a)):
            assert b is None or not math.isfinite(b), key
            continue
        # A std far below its mean is a difference of near-equal sums: agree to 1e-9 absolute (in scale units).
        assert b == pytest.approx(a, rel=1e-9, abs=1e-9 if key.endswith("_std") else 1e-15), key


@pytest.mark.parametrize(
    "structure,variants",
    [
        ("wvc", [dict(reg_beta=0.2), dict(reg_beta=1.0, E_m0=2.0), dict(k_p=0.5, k_f=2.0), dict(b=80.0, omega=3.0)]),
        ("direct", [dict(), dict(slave_kp=400.0, slave_kd=40.0), dict(k_p=0.5, k_f=2.0, force_limit=20.0)]),
        ("tdpa", [dict(), dict(amplitude=3.0, contact="unilateral", surface=0.003)]),
        ("ye2010_trajectory", [dict(), dict(hand_k=300.0, hand_b=10.0, hand_x=0.02, amplitude=0.0)]),
        ("bate2011", [dict(b=600.0), dict(b=40.0, f_bias=0.5)]),
        (
            "wvc_predict",
            [dict(), dict(model_stiffness=1.5, contact="unilateral", surface=0.003), dict(k_p=0.5, k_f=2.0)],
        ),
    ],
)
@pytest.mark.parametrize("workers", [1, pytest.param(2, marks=pytest.mark.slow)])
def test_batch_lanes_equal_single_runs(structure, variants, workers):
    ps = [Params(structure=structure, duration_s=25.0, **v) for v in variants]
    res = run_batch(ps, keep=("f_s", "E_m"), decimate=7, workers=workers)
    for i, p in enumerate(ps):
        tr = run(p)
        _same(tr.metrics, res.lane_metrics(i))
        n = tr.steps
        kept = res.kept["f_s"][i][: (n + 6) // 7]
        np.testing.assert_allclose(kept, tr["f_s"][::7], rtol=1e-9, atol=1e-12)
        if tr.diverged:
            assert res.diverged_step[i] == n - 1
    if structure == "direct":
        assert res.diverged_step[0] >= 0 and res.diverged_step[1] == -1  # one lane diverges, the other doesn't


def test_batch_memory_is_metrics_only_by_default():
    res = run_batch([Params(duration_s=1.0, reg_beta=b) for b in np.linspace(0.1, 1, 50)])
    assert res.kept == {}
    assert all(v.shape == (50,) for v in res.metrics.values() if isinstance(v, np.ndarray))


def test_batch_refuses_lanes_without_one_time_axis():
    with pytest.raises(ParamError, match="duration"):
        run_batch([Params(duration_s=1.0), Params(duration_s=2.0)])
    with pytest.raises(ParamError, match="dt"):
        run_batch([Params(dt=0.001), Params(dt=0.002)])


def test_lanes_of_one_block_diverge_on_their_own_and_equal_their_single_runs_bit_for_bit():
    """37 lanes of one delay (blocks of 16, 16 and 5 lanes, stepped in lockstep) and 3 of another: lanes that pass
    their force limit stop counting at their own step while their block steps on; every lane's kept signals are
    the same doubles as its single run's (the same compiled tick, one lane or four per vector instruction)."""
    ps = [
        Params(structure="direct", duration_s=3.0, force_limit=0.6 + 0.05 * i, slave_kp=400.0 + 50.0 * (i % 4))
        for i in range(37)
    ] + [Params(structure="direct", duration_s=3.0, delay_s=0.05, force_limit=f) for f in (0.5, 50.0, 1e6)]
    res = run_batch(ps, keep=("f_s", "x_m"), decimate=5)
    diverged = []
    for i, p in enumerate(ps):
        tr = run(p)
        _same(tr.metrics, res.lane_metrics(i))
        n = tr.steps
        np.testing.assert_array_equal(res.kept["f_s"][i][: (n + 4) // 5], tr["f_s"][::5])
        assert np.isnan(res.kept["x_m"][i][(n + 4) // 5 :]).all()
        assert res.diverged_step[i] == (n - 1 if tr.diverged else -1)
        diverged.append(tr.diverged is not None)
    assert 0 < sum(diverged[:16]) < 16  # the first block holds lanes that diverge and lanes that do not
    assert len(set(res.diverged_step[:16]) - {-1}) > 1  # at different steps
