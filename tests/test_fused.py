"""The fused kernel (wvc_sim.fused) against the plain tick it is generated from: bit for bit, every structure."""

from __future__ import annotations

import ast

import numpy as np
import pytest

from wvc_sim import Params, fused, ops, pipeline
from wvc_sim.params import STRUCTURES
from wvc_sim.realtime import GHOST_SIGNALS
from wvc_sim.signals import INDEX, NAMES
from wvc_sim.simulate import Lane, divergence_reason

SETUPS = {
    "paper": dict(k_p=0.5, k_f=2.0),
    "hand+unilateral": dict(
        hand_k=300.0,
        hand_b=5.0,
        hand_x=0.02,
        hand_tau=0.05,
        contact="unilateral",
        surface=0.004,
        f_bias=0.5,
        delay_back_s=0.15,
    ),
    "ideal slave": dict(ideal_slave=True, delay_s=0.05, amplitude=0.5),
}


def reference(p: Params, steps: int, f_ext: list | None = None):
    """The tick stepped the plain way over the six FIFO rings: rows and the divergence reason."""
    from wvc_sim.structures import REGISTRY

    c = pipeline.coefficients(p)
    tick = pipeline.make_tick(c, ops.SCALAR, *REGISTRY[p.structure].laws(c, ops.SCALAR))
    nf, nb = p.n_fwd, p.n_back
    rings = [[0.0] * n for n in (nf, nf, nb, nb, nf + nb, nf + nb)]
    x, rows = pipeline.initial_state(p), []
    for k in range(steps):
        idx = (k % nf, k % nf, k % nb, k % nb, k % (nf + nb), k % (nf + nb))
        fe = 0.0 if f_ext is None else f_ext[min(k, len(f_ext) - 1)]
        x, tx, row = tick(x, tuple(r[i] for r, i in zip(rings, idx)), k * p.dt, fe)
        for r, i, v in zip(rings, idx, tx):
            r[i] = v
        rows.append(row)
        why = divergence_reason(row[INDEX["f_s"]], row[INDEX["f_md"]], p.force_limit)
        if why:
            return rows, why
    return rows, None


@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("structure", STRUCTURES)
def test_fused_lane_is_the_tick_bit_for_bit(structure, setup):
    p = Params(structure=structure, duration_s=3.0, **SETUPS[setup])
    ref, why = reference(p, p.steps)
    lane, rows = Lane(p), []
    while lane.k < p.steps and lane.advance(min(317, p.steps - lane.k), rows):  # chunks carry state and rings
        pass
    assert lane.diverged == why
    assert np.array_equal(np.array(rows), np.array(ref, dtype=float), equal_nan=True)
    ghost, grows = Lane(p, signals=GHOST_SIGNALS), []
    ghost.advance(p.steps, grows)
    cols = [INDEX[s] for s in GHOST_SIGNALS]
    assert np.array_equal(np.array(grows), np.array(ref, dtype=float)[:, cols], equal_nan=True)
    assert ghost.x == lane.x and ghost.last_row == tuple(lane.last_row[c] for c in cols)


@pytest.mark.parametrize("structure", ["wvc", "ye2010_trajectory"])
def test_fused_lane_with_a_tabulated_force(structure):
    """A lane with an operator trace reads it (held at its last value past the end); one without reads 0."""
    p = Params(structure=structure, duration_s=2.0, amplitude=0.0)
    f_ext = list(np.sin(np.arange(1500) * 0.01) * 2.0)
    ref, _ = reference(p, p.steps, f_ext)
    lane, rows = Lane(p, f_ext=f_ext), []
    lane.advance(p.steps, rows)
    assert np.array_equal(np.array(rows), np.array(ref, dtype=float))
    assert np.any(np.array(rows)[:, INDEX["f_h"]] != 0.0)


def test_fused_lane_stops_at_the_diverging_step():
    p = Params(structure="direct", duration_s=40.0)
    ref, why = reference(p, p.steps)
    lane, rows = Lane(p), []
    assert lane.advance(p.steps, rows) == len(ref) < p.steps
    assert lane.diverged == why and why is not None
    assert lane.advance(10, rows) == 0


def test_max_and_min_follow_the_builtins_on_nan_and_ties():
    """max(a, b) is 'b if b > a else a' (the builtin keeps the first of equals and a NaN first argument)."""

    def make(o):
        maximum, minimum, where = o.maximum, o.minimum, o.where

        def law(a, b):
            return (maximum(a, b), minimum(a, b), where(a > b, a, b))

        return law

    law = make(ops.SCALAR)
    fdef = fused.parse_function(law)
    rw = fused._Rewrite(law, "", [0])
    expr = rw.visit(fdef.body[0].value)
    code = compile(ast_expression(expr), "<t>", "eval")
    nan = float("nan")
    for a, b in [(1.0, 2.0), (2.0, 1.0), (0.0, -0.0), (-0.0, 0.0), (nan, 1.0), (1.0, nan), (nan, nan)]:
        got = eval(code, {}, {"a": a, "b": b})
        want = law(a, b)
        got, want = np.array(got), np.array(want)
        assert np.array_equal(got, want, equal_nan=True)
        assert np.array_equal(np.signbit(got[~np.isnan(got)]), np.signbit(want[~np.isnan(want)]))  # -0.0 kept


def ast_expression(expr):
    return ast.fix_missing_locations(ast.Expression(expr))


def test_rewrite_refuses_what_it_cannot_inline():
    g = 3.0

    def tick(x, rx, t, f_ext):
        return x, rx, (g * t,) * len(NAMES)  # not the tick's shape: no STATE unpacking

    with pytest.raises(TypeError, match="unpacking"):
        fused.build(tick, 0.001, 1.0)
