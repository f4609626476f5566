"""The regulator tuner: the search finds a known constrained optimum, tune matches a brute-force grid of real lanes,
flatness, refusals (CLI exit 2, one line naming the field and its range)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wvc_sim import Params
from wvc_sim.cli import main
from wvc_sim.maps import batch_metrics
from wvc_sim.params import ParamError
from wvc_sim.tune import PENALTY, flat_range, make_bound, score, search, tune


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
