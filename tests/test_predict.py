"""wvc_predict, WVC with a master-side wave predictor (docs/model.md §11): the claims of docs/analysis.md, measured in
the Fig. 14 set-up, and the oracles of its construction."""

from __future__ import annotations

import numpy as np
import pytest

from wvc_sim import ParamError, Params, run
from wvc_sim.presets import make_params
from wvc_sim.simulate import Lane


@pytest.fixture(scope="module")
def fig14():
    p = make_params("paper_fig14_wvc")
    return run(p).metrics, run(p.replace(structure="wvc_predict")).metrics


def test_prediction_buys_the_errors_now_at_no_energy(fig14):
    """The issue's check: in the Fig. 14 set-up, wvc_predict's position and force errors now are at most 0.7x WVC's
    (measured 0.17x and 0.12x), with no more energy generated than WVC + 0.05 J, and no divergence."""
    wvc, pred = fig14
    assert not wvc["diverged"] and not pred["diverged"]
    assert pred["rmse_position_now"] <= 0.7 * wvc["rmse_position_now"]
    assert pred["rmse_force_now"] <= 0.7 * wvc["rmse_force_now"]
    assert pred["energy_generated"] <= wvc["energy_generated"] + 0.05


def test_the_shifted_error_cannot_show_it(fig14):
    """The paper's shifted RMSE compares the slave with the master one delay back: a predictor that brings the slave
    to the master now looks worse by it (why the errors now are in every run's metrics)."""
    wvc, pred = fig14
    assert pred["rmse_position"] > wvc["rmse_position"] and pred["rmse_force"] > wvc["rmse_force"]


def test_the_model_is_the_plant_by_default():
    """With the plant's own tissue (ratios 1) the local model, driven by what the slave receives, is the slave: its
    state equals the real slave's, bit for bit, at every step; a model error makes them differ."""
    for ratio, same in ((1.0, True), (1.5, False)):
        lane = Lane(make_params("paper_fig14_wvc").replace(structure="wvc_predict", model_stiffness=ratio))
        lane.advance(500)  # past the first packet's round trip
        for _ in range(30):
            lane.advance(100)
            x = lane.x
            assert ((x.m_xs, x.m_xs_dot, x.m_xsd, x.m_w) == (x.xs, x.xs_dot, x.xsd, x.w)) is same
        assert (x.m_E == x.E_s) is same


def test_no_reservoir_gain_no_prediction():
    """The prediction is paid from the master's reservoir through WVC's gain k_m (Eq. 26): at beta = 0 (k_m = 0
    whatever the reservoir holds) wvc_predict is WVC, every signal bit for bit."""
    p = make_params("paper_fig14_wvc").replace(reg_beta=0.0, duration_s=5.0)
    a, b = run(p), run(p.replace(structure="wvc_predict"))
    assert np.array_equal(a.data, b.data)


def test_where_prediction_stops_paying():
    """docs/analysis.md's table, two of its rows: at 200 ms a stiffness model 50 % too high makes the position error
    now worse than WVC's (the forward prediction overshoots), while the force error now still gains; at 300 ms WVC
    exceeds its energy allowance and stops, wvc_predict with the true model stays stable."""
    p = make_params("paper_fig14_wvc")
    wvc = run(p).metrics
    stiff = run(p.replace(structure="wvc_predict", model_stiffness=1.5)).metrics
    assert stiff["rmse_position_now"] > wvc["rmse_position_now"] and stiff["rmse_force_now"] < wvc["rmse_force_now"]
    slow = p.replace(delay_s=0.3)
    assert run(slow).diverged is not None and run(slow.replace(structure="wvc_predict")).diverged is None


def test_an_unrealisable_model_is_refused():
    with pytest.raises(ParamError, match="model_damping"):
        Params(structure="wvc_predict", model_stiffness=10.0, model_damping=0.2)
    Params(structure="wvc", model_stiffness=10.0, model_damping=0.2)  # unused by the others
