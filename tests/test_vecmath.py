"""The compiled loops' exp and sin (``wvc_sim.vecmath``) against libm's (``math``) where the laws and the operator
use them: exp within 1 ulp and at its edges (0, inf, NaN, subnormal results, overflow), sin within 2^-53."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from wvc_sim import vecmath


@njit
def _both(xs, e, s):
    for i in range(xs.shape[0]):
        e[i], s[i] = vecmath.exp(xs[i]), vecmath.sin(xs[i])


def _ulps(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    """|got - want| in units of the last place of want (0 where they are the same double, infinities too)."""
    with np.errstate(invalid="ignore"):
        d = np.abs(got - want) / np.spacing(np.maximum(np.abs(want), 5e-324))
    return np.where(got == want, 0.0, d)


def _run(xs):
    xs = np.asarray(xs, dtype=float)
    e, s = np.empty_like(xs), np.empty_like(xs)
    _both(xs, e, s)
    return e, s


def test_exp_is_within_one_ulp_of_libm_over_its_whole_range():
    rng = np.random.default_rng(0)
    xs = np.concatenate(
        [rng.uniform(-745.0, 709.7, 200_000), rng.uniform(-40.0, 1.0, 200_000), -rng.exponential(1, 50_000)]
    )
    e, _ = _run(xs)
    want = np.array([math.exp(x) for x in xs])
    assert _ulps(e, want).max() <= 1.0
    assert np.mean(e == want) > 0.8  # mostly the same double, not merely close


def test_exp_at_its_edges():
    xs = [0.0, -0.0, -745.0, -740.0, -708.5, 709.7, 709.78, 710.0, 1e4, -1e4, math.inf, -math.inf]
    e, _ = _run(xs + [math.nan])
    want = [math.exp(x) if x < 709.79 else math.inf for x in xs]
    assert _ulps(e[:-1], np.array(want)).max() <= 1.0
    assert math.isnan(e[-1])


def test_sin_is_within_half_an_ulp_of_one_of_libm_where_the_sinusoid_runs():
    """omega t up to 2 pi 10 Hz x 1000 s, and at the zeros n pi (where the reduction's rounding shows first):
    absolute error <= 2^-53, within 2 ulp where |sin x| >= 1e-8."""
    rng = np.random.default_rng(1)
    zeros = np.arange(1, 2000) * math.pi
    xs = np.concatenate([rng.uniform(-10.0, 10.0, 200_000), rng.uniform(0.0, 2 * math.pi * 10 * 1000, 200_000), zeros])
    _, s = _run(xs)
    want = np.array([math.sin(x) for x in xs])
    assert np.abs(s - want).max() <= 2.0**-53
    assert _ulps(s, want)[np.abs(want) >= 1e-8].max() <= 2.0
    _, edge = _run([0.0, math.inf, math.nan])
    assert edge[0] == 0.0 and math.isnan(edge[1]) and math.isnan(edge[2])
