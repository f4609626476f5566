"""Pure helpers of the Network and Analysis tabs (no browser, no server): map rendering, refusals, the
felt-impedance statement, the network status line."""

from __future__ import annotations

import numpy as np
import pytest

from tests.browser import wait_for
from wvc_demo.analysis import METRICS, Latest, Request, check_map
from wvc_demo.network import TRACE, network_status, trace_mean_delay
from wvc_sim import Params
from wvc_sim.impedance import (
    check_sweep,
    felt_impedance,
    impedance_summary,
    phase_deg,
    sweep_params,
    theory_eq41,
    tissue_impedance,
)
from wvc_sim.maps import compute_map, map_rgba, map_summary
from wvc_sim.params import ParamError


@pytest.fixture(scope="module")
def direct_map():
    """Direct feedback over delay x k_f: stable at T = 0, diverging at long delays and large k_f (~0.2 s)."""
    base = Params(structure="direct", k_p=0.5, k_f=2.0)
    ax, ay = check_map(base, ("delay_s", 0.0, 0.3, 6), ("k_f", 0.5, 4.0, 5), 5.0)
    return compute_map(base, ax, ay, duration_s=5.0, metric_keys=METRICS)


def test_map_image_has_the_grid_the_colour_bar_and_grey_diverged_cells(direct_map):
    assert direct_map["diverged"].any() and not direct_map["diverged"].all()
    img = map_rgba(direct_map, "peak_contact_force")
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 4 and img.shape[:2] == (430, 560)
    rgb = img[..., :3].astype(int)
    grey = (np.abs(rgb - 153).max(axis=2) <= 2).sum()  # facecolor 0.6 behind the masked (diverged) cells
    assert grey > 2000  # a cell is ~60 x 60 px
    assert (rgb.std(axis=2) > 40).sum() > 5000  # viridis cells and colour bar


def test_map_image_without_divergence_has_no_grey_cells():
    base = Params(structure="wvc", k_p=0.5, k_f=2.0)
    ax, ay = check_map(base, ("delay_s", 0.0, 0.2, 4), ("b", 10.0, 100.0, 3), 2.0)
    m = compute_map(base, ax, ay, duration_s=2.0, metric_keys=METRICS)
    assert not m["diverged"].any()
    rgb = map_rgba(m, "rmse_force")[..., :3].astype(int)
    assert (np.abs(rgb - 153).max(axis=2) <= 2).sum() < 500  # anti-aliased text only
    assert "0/12 diverged" in map_summary(m, "rmse_force", 0.1)


def test_map_summary_names_the_extremes(direct_map):
    text = map_summary(direct_map, "peak_contact_force", 0.12)
    assert "6 × 5 map" in text and "computed in 0.12 s" in text and "lowest" in text and "delay_s = 0," in text


@pytest.mark.parametrize(
    "x, y, duration, needle",
    [
        (("delay_s", -1.0, 0.3, 12), ("b", 5, 200, 12), 5.0, "delay_s"),
        (("delay_s", 0.0, 0.3, 12), ("b", 0.0, 200, 12), 5.0, "b"),  # b > 0
        (("delay_s", 0.3, 0.0, 12), ("b", 5, 200, 12), 5.0, "lo=0.3 > hi=0"),
        (("delay_s", 0.0, 0.3, 41), ("b", 5, 200, 12), 5.0, "[1, 40]"),
        (("delay_s", 0.0, 0.3, 12), ("b", 5, 200, 12), 61.0, "(0, 60] s"),
        (("delay_s", 0.0, 0.3, 40), ("b", 5, 200, 40), 10.0, "cell-seconds"),
        (("delay_s", 0.0, 0.3, 12), ("delay_s", 0.0, 0.3, 12), 5.0, "different fields"),
        (("nope", 0.0, 0.3, 12), ("b", 5, 200, 12), 5.0, "unknown"),
    ],
)
def test_bad_map_ranges_are_refused_naming_the_field(x, y, duration, needle):
    with pytest.raises(ParamError, match=None) as e:
        check_map(Params(), x, y, duration)
    assert needle in str(e.value)


def test_map_cells_are_checked_across_fields():
    """loss_burst = 2 is fine at loss <= 2/3 but not beyond: refused before anything runs."""
    base = Params(loss_burst=2.0)
    with pytest.raises(ParamError, match="loss_burst"):
        check_map(base, ("loss", 0.0, 0.9, 4), ("b", 5, 200, 3), 1.0)


def test_sweep_inputs():
    w, settle = check_sweep(1.0, 60.0, 12, 2.0)
    assert w.size == 12 and w[0] == 1.0 and abs(w[-1] - 60.0) < 1e-9 and settle == 2.0
    for args, needle in (
        ((0.0, 60, 12, 2), "ω range"),
        ((10, 5, 12, 2), "ω range"),
        ((1, 600, 12, 2), "500"),
        ((1, 60, 1, 2), "[2, 40]"),
        ((1, 60, 2.5, 2), "[2, 40]"),
        ((1, 60, 12, 0.1), "settle"),
        ((1, float("nan"), 12, 2), "finite"),
    ):
        with pytest.raises(ParamError) as e:
            check_sweep(*args)
        assert needle in str(e.value)
    p, note = sweep_params(Params(amplitude=0.0, hand_k=200.0))
    assert p.amplitude == 1.0 and "hand mode" in note


def test_felt_impedance_statement_and_phase_branch():
    ideal = Params(structure="direct", ideal_slave=True, delay_s=0.05)
    w = np.geomspace(1.0, 30.0, 5)
    res = felt_impedance(ideal, w, settle_s=1.0, min_periods=2)
    text = impedance_summary(res)
    assert "agree within 10% and 10° over the whole sweep" in text and "T < T* = 132 ms" in text
    pm, pt, _pl = phase_deg(res)
    assert np.all(np.abs(pm - pt) < 10.0) and np.all(np.abs(np.diff(pt)) < 180.0)  # unwrapped, measured on its branch
    w2 = np.geomspace(1.0, 60.0, 6)  # sparse: 2T w jumps by more than 180 deg between points
    far = {
        "omega": w2,
        "params": Params(),
        "Z_theory": theory_eq41(Params(), w2),
        "Z_measured": theory_eq41(Params(), w2) * np.exp(-0.1j),
        "Z_linear": theory_eq41(Params(), w2),
    }
    pm, pt, _ = phase_deg(far)
    assert abs(pt[-1] - (np.degrees(np.angle(tissue_impedance(Params(), [60.0])[0])) - np.degrees(60.0 * 0.4))) < 1e-9
    assert np.allclose(pm - pt, -np.degrees(0.1))
    wvt = felt_impedance(Params(structure="wvt"), w, settle_s=1.0, min_periods=2)
    text = impedance_summary(wvt)
    assert "part from" in text and "transmission line" in text and "Exact linear theory" in text


def test_unstable_ideal_loop_is_called_so():
    res = felt_impedance(
        Params(structure="direct", ideal_slave=True), np.geomspace(1.0, 10.0, 4), settle_s=1.0, min_periods=2
    )
    text = impedance_summary(res)
    assert "T* = 132 ms" in text and ("unstable" in text)


def test_network_status_line():
    row = [0.0] * 19 + [-0.5]
    assert "constant-delay channel" in network_status(Params(), None)
    s = network_status(Params(structure="wvt", loss=0.1, loss_burst=5.0, jitter_model="uniform", jitter_s=0.005), row)
    assert "network channel active" in s and "uniform jitter ± 5 ms" in s and "bursts of 5" in s
    assert "limit **on**" in s and "0.5 J generated" in s
    assert "does not apply" in network_status(Params(structure="direct", loss=0.1), None)
    assert "**off**" in network_status(Params(structure="wvt", wave_energy_limit=False), None)
    assert abs(trace_mean_delay() - 0.0675) < 1e-3 and TRACE == "zigbee_rtt135.csv"


def test_latest_runs_only_the_newest_pending_request_of_each_kind():
    """Two map requests inside the debounce: only the newer runs; a sweep request runs too; a failing job is
    reported and the dispatcher goes on. Jobs run in the worker process (builtins here: picklable)."""
    shown, idle = [], []
    lat = Latest(idle=lambda: idle.append(1))
    try:
        lat.request(Request("map", "a", pow, (2, 3), lambda out: shown.append(("a", out)) or "a"), 0.5)
        lat.request(Request("map", "b", pow, (2, 5), lambda out: shown.append(("b", out)) or "b"), 0.5)
        lat.request(Request("sweep", "c", pow, (3, 2), lambda out: shown.append(("c", out)) or "c"), 0.6)
        assert wait_for(lambda: lat.done == 2 and not lat.busy, timeout=60.0)
        assert shown == [("b", 32), ("c", 9)]
        lat.request(Request("map", "bad", pow, (2, "x"), lambda out: shown.append(("bad", out)) or ""))
        lat.request(Request("sweep", "d", pow, (2, 2), lambda out: shown.append(("d", out)) or "d"), 0.2)
        assert wait_for(lambda: lat.done == 4 and not lat.busy, timeout=60.0)
        assert shown[-1] == ("d", 4) and ("bad", 4) not in shown
        assert wait_for(lambda: len(idle) > 0, timeout=5.0)  # idle ticks while nothing is pending
    finally:
        lat.close()


def test_a_deferred_request_is_built_from_the_values_when_it_is_due():
    """The pending entry is a builder, called when due: an edit that lands after it was queued is in the job (two
    quick slider edits' callbacks finish in either order in viser's thread pool; the older values had won, and a
    browser test under load saw the map keep the first of two key presses). A builder that refuses (None) runs
    nothing, and one that raises is logged while the dispatcher goes on."""
    widgets, shown = {"n": 3}, []
    lat = Latest(idle=lambda: None)

    def build():
        n = widgets["n"]
        return Request("map", f"n={n}", pow, (2, n), lambda out: shown.append(out) or "")

    def broken():
        raise RuntimeError("a widget went away")

    try:
        lat.defer("map", build, 0.3)
        widgets["n"] = 5  # the newer edit's value, after its callback queued the request
        assert wait_for(lambda: lat.done == 1 and not lat.busy, timeout=60.0)
        assert shown == [32]
        lat.defer("map", lambda: None)
        lat.defer("sweep", broken)
        assert wait_for(lambda: not lat.busy, timeout=60.0) and lat.done == 1
        lat.defer("map", build)
        assert wait_for(lambda: lat.done == 2 and not lat.busy, timeout=60.0) and shown == [32, 32]
    finally:
        lat.close()
