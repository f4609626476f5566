"""The regulator tuner: the search finds a known constrained optimum, tune matches a brute-force grid of real lanes,
flatness, refusals (CLI exit 2, one line naming the field and its range); the default energy rule is the paper's
accounting (reservoirs never negative, no more generated than allowed), checked against full traces; at T = 200 ms
the default tune is real compensation, not WVT, and a degenerate optimum is said."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wvc_sim import Params, run
from wvc_sim.cli import main
from wvc_sim.maps import batch_metrics
from wvc_sim.metrics import Stream
from wvc_sim.params import ParamError
from wvc_sim.signals import INDEX
from wvc_sim.tune import (
    DEGENERATE_GAIN,
    PENALTY,
    feasible,
    flat_range,
    lane_figures,
    lane_report,
    make_bound,
    score,
    search,
    tune,
)


def test_search_finds_known_optimum_of_synthetic_case():
    """A bowl with its minimum at (0.3, 7) inside a feasible region x0 <= 0.5, and one at (0.8, 2) outside it:
    the search must find the feasible one, each generation one vectorized call."""
    calls = []

    def evaluate(x):
        calls.append(x.shape)
        bowl = (x[0] - 0.3) ** 2 + 0.01 * (x[1] - 7.0) ** 2
        other = (x[0] - 0.8) ** 2 + 0.01 * (x[1] - 2.0) ** 2 - 1.0  # deeper, but infeasible
        return np.where(x[0] <= 0.5, bowl, np.minimum(bowl, other) * 0 + PENALTY)

    x, f, gens, n = search(evaluate, np.array([0.0, 0.0]), np.array([1.0, 20.0]), seed=1, maxiter=100)
    np.testing.assert_allclose(x, [0.3, 7.0], atol=2e-2)
    assert f < 1e-4
    assert all(len(s) == 2 and s[0] == 2 for s in calls)  # (parameters, candidates): batches, not single points
    assert n == sum(s[1] for s in calls) and gens == len(calls) and n > len(calls)


def test_tune_is_no_worse_than_a_fine_grid_and_reports_flatness():
    """Oracle: a 21 x 21 grid of the same lanes, brute force; tune's optimum is feasible and at least as good as
    the grid's best feasible cell (within 1 %)."""
    base = Params(delay_s=0.1, duration_s=3.0)
    bounds = [("reg_beta", 0.0, 1.0), ("E0", 0.5, 20.0)]
    betas, e0s = np.linspace(0.0, 1.0, 21), np.linspace(0.5, 20.0, 21)
    ps = [base.replace(reg_beta=b, E_m0=e, E_s0=e) for b in betas for e in e0s]
    grid = score(batch_metrics(ps), "rmse_force", 0.002)
    assert (grid < PENALTY).any() and (grid >= PENALTY).any()  # the energy allowance binds somewhere
    r = tune(base, bounds, metric="rmse_force", max_energy=0.002, seed=0, maxiter=20)
    assert r.feasible
    assert r.value <= grid.min() * 1.01
    check = batch_metrics([r.params])
    assert check["energy_generated"][0] <= 0.002 + 1e-9 and check["diverged_step"][0] == -1
    np.testing.assert_allclose(check["rmse_force"][0], r.value, rtol=1e-12)
    for key, (lo, hi) in r.flat.items():
        b = next(b for b in r.bounds if b.key == key)
        assert b.lo <= lo <= r.best[key] <= hi <= b.hi
    assert r.paper == {"reg_beta": 0.2, "E0": 10.0}


def test_flat_range_is_contiguous_around_optimum():
    v = np.arange(7.0)
    s = np.array([1.0, 1.02, 1.04, 1.0, 1.2, 1.01, 1.0])
    assert flat_range(v, s, 1.0, 3) == (0.0, 3.0)
    assert flat_range(v, s, 1.0, 6) == (5.0, 6.0)


@pytest.mark.parametrize(
    "spec, words",
    [
        ("reg_beta:0:2000", ["reg_beta", "[0, 1000]"]),
        ("reg_beta:1:0.5", ["reg_beta", "lo < hi"]),
        ("E0:-1:5", ["E_m0", "[0, 1e+09]"]),
        ("b:0:10", ["b", "(0, 100000]"]),
        ("structure:0:1", ["structure", "allowed keys"]),
        ("reg_beta:0", ["KEY:LO:HI"]),
    ],
)
def test_impossible_bounds_refused(spec, words, capsys):
    with pytest.raises(ParamError) as e:
        make_bound(spec)
    assert all(w in str(e.value) for w in words), str(e.value)
    assert main(["tune", "--param", spec, "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("wvc-sim: error:") and all(w in err for w in words)


def test_cli_tune_json(capsys):
    argv = ["tune", "--set", "delay_s=0.1", "--duration", "1", "--maxiter", "3", "--max-energy", "0.05", "--json"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["best"]) == {"reg_beta", "E0"} and out["metric"] == "rmse_force" and out["feasible"]
    assert set(out["flat_within_5pct"]) == {"reg_beta", "E0"}
    assert out["constraint"] == {"max_energy": 0.05} and out["figures"]["energy_generated"] <= 0.05 + 1e-9


def _accounting_from_trace(p: Params) -> dict[str, float]:
    """The oracle of the paper's accounting for WVC, from every step of a full trace: what the reservoirs collected
    is the sum of their step increases, the allowance ½(E'_m(0) + E'_s(0) + C(t)), the energy generated −E_ch(t)."""
    tr = run(p)
    d = tr.data
    em, es, ech = d[:, INDEX["E_m"]], d[:, INDEX["E_s"]], d[:, INDEX["E_ch"]]
    c = np.cumsum(np.maximum(np.diff(em, prepend=p.E_m0), 0) + np.maximum(np.diff(es, prepend=p.E_s0), 0))
    allowed = 0.5 * (p.E_m0 + p.E_s0 + c)
    over = np.flatnonzero(-ech > allowed + 1e-3)  # the stability rule's tolerance (stability.E_TOL)
    return {
        "energy_allowed": allowed[-1],
        "reservoirs_min": min(em.min(), es.min()),
        "gain_mean": np.mean(0.5 * (d[:, INDEX["k_m"]] + d[:, INDEX["k_s"]])),
        "energy_generated": max(0.0, -ech.min()),
        "first_over": int(over[0]) if over.size else -1,
        "steps": tr.steps,
        "unstable": tr.diverged,
    }


def test_default_rule_is_the_papers_accounting_of_each_lane():
    """T = 200 ms, 20 s: the paper's choice keeps it; beta = 1, E'(0) = 10 J oscillates (k ~ 1 is direct feedback)
    and generates more than its reservoirs allowed while they stay positive: the run stops (stability's energy
    rule) at the first step where it has, by the trace's own accounting; reservoirs of 0.01 J go into debt even with
    the compensation off (beta = 0), though nothing is generated; direct feedback has no allowance, WVT needs none.
    The reservoirs' minima of the batch and streaming paths and the reported figures equal the trace's."""
    base = Params(delay_s=0.2, duration_s=20.0)
    ps = [
        base,
        base.replace(reg_beta=1.0),
        base.replace(reg_beta=0.0, E_m0=0.01, E_s0=0.01),
        base.replace(structure="direct"),
        base.replace(structure="wvt"),
    ]
    met = lane_figures(ps)
    want = [_accounting_from_trace(p) for p in ps[:3]]
    for i, (p, w) in enumerate(zip(ps, want)):
        rep = lane_report(p, "rmse_force")
        for key in ("energy_allowed", "reservoirs_min", "gain_mean", "energy_generated"):
            assert rep[key] == pytest.approx(w[key], rel=1e-9, abs=1e-12), (i, key)
        assert rep["unstable"] == w["unstable"], i  # why it stopped (text), or None
        assert met["reservoirs_min"][i] == pytest.approx(w["reservoirs_min"], rel=1e-9, abs=1e-12)
        st = Stream(p)
        d = run(p).data
        for a in range(0, d.shape[0], 777):
            st.update(d[a : a + 777])
        got = st.finish(None)
        assert min(got["E_m_min"], got["E_s_min"]) == pytest.approx(w["reservoirs_min"], rel=1e-9, abs=1e-12)
    paper, beta1, debt = want
    assert paper["first_over"] == -1 and paper["unstable"] is None and paper["energy_generated"] > 0.01
    assert beta1["first_over"] == beta1["steps"] - 1 == met["diverged_step"][1]  # stopped where G first passed A
    assert "allowed" in beta1["unstable"] and beta1["reservoirs_min"] > 0
    assert debt["reservoirs_min"] < 0 and debt["energy_generated"] == 0.0 and debt["unstable"] is None
    assert met["energy_over"][3] > 1.0 and met["energy_over"][4] == 0.0 == met["energy_generated"][4]
    assert list(feasible(met)) == [True, False, False, False, True]
    assert list(feasible(met, max_energy=0.0)) == [False, False, True, False, True]  # the old rule: 0 J generated


def test_default_tune_at_200ms_compensates_and_is_no_worse_than_the_papers_choice(capsys):
    """``wvc-sim tune --set delay_s=0.2`` at its defaults (40 s runs): the setting it returns keeps the regulator
    gain well above 0.5 over the whole run (a full trace of it, not the tuner's own figures) and its force error is
    no worse than the paper's beta = 0.2, E'(0) = 10 J. (With the old default, 0 J generated, it returned
    beta ~ 0.003, k ~ 0.003: WVT, with 16x the paper's error.)"""
    assert main(["tune", "--set", "delay_s=0.2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["constraint"] == "reservoirs" and out["feasible"] and out["paper_feasible"]
    best = Params(delay_s=0.2).replace_numbers(
        {"reg_beta": out["best"]["reg_beta"], "E_m0": out["best"]["E0"], "E_s0": out["best"]["E0"]}
    )
    d = run(best).data
    assert min(d[:, INDEX["k_m"]].min(), d[:, INDEX["k_s"]].min()) > 0.75
    mine, papers = run(best).metrics, run(Params(delay_s=0.2)).metrics
    assert mine["rmse_force"] == pytest.approx(out["value"], rel=1e-12)
    assert mine["rmse_force"] <= papers["rmse_force"] == pytest.approx(out["paper_value"], rel=1e-12)
    assert not out["degenerate"] and out["figures"]["gain_mean"] > 0.75


def test_a_degenerate_optimum_is_said_with_its_cost_against_the_papers_choice():
    """With 0 J allowed (--max-energy 0) only beta ~ 0 is feasible at T = 200 ms: the result is marked degenerate
    (mean gain below DEGENERATE_GAIN) and its lines say WVT and give the paper's choice's error and energy beside
    the optimum's, as ratios; the default rule's optimum at the same set-up is not degenerate."""
    base = Params(delay_s=0.2, duration_s=5.0)
    r = tune(base, max_energy=0.0, maxiter=5)
    assert r.feasible and r.degenerate and r.figures["gain_mean"] < DEGENERATE_GAIN
    assert not r.paper_feasible and r.paper_figures["energy_generated"] > 0.0
    text = "\n".join(r.lines())
    assert "DEGENERATE" in text and "plain WVT" in text
    ratio = r.value / r.paper_figures["rmse_force"]
    assert ratio > 5 and f"{ratio:.3g}x the paper's choice's" in text
    assert f"rmse_force = {r.paper_figures['rmse_force']:.4g}" in text
    d = tune(base, maxiter=5)
    assert d.feasible and not d.degenerate and "DEGENERATE" not in "\n".join(d.lines())
    assert d.value < r.value / 5
