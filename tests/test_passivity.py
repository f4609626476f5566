"""Both ports passive in discrete time (docs/passivity.md): the slave port solved implicitly with the tissue, as
the master's, so WVT with an ideal slave is stable for every b and T at dt = 1 ms; first-order convergence in dt."""

from __future__ import annotations

import array
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wvc_sim import Params, pipeline, run
from wvc_sim.impedance import slave_port_resistance
from wvc_sim.signals import INDEX, NAMES
from wvc_sim.simulate import Lane


def _rows(p: Params, f_ext: list[float]) -> tuple[np.ndarray, str | None]:
    lane, rows = Lane(p, f_ext=f_ext), array.array("d")
    lane.advance(p.steps, rows)
    return np.frombuffer(rows).reshape(-1, len(NAMES)), lane.diverged


@settings(max_examples=25, deadline=None)
@given(b=st.floats(0.01, 1e4), delay_ms=st.integers(1, 2000), seed=st.integers(0, 2**16))
def test_wvt_ideal_slave_is_passive_for_any_b_and_delay(b, delay_ms, seed):
    """White-noise operator force (every frequency up to Nyquist): the slave port only ever absorbs energy,
    sum dt f_s xsd_dot >= 0 from rest (a passive port's dissipation inequality), the channel too (Eq. 11), and
    nothing diverges. With the tissue force read at the step's start the port gives energy back near Nyquist."""
    p = Params(structure="wvt", ideal_slave=True, b=b, delay_s=delay_ms / 1e3, duration_s=3.0, amplitude=0.0)
    f_ext = np.random.default_rng(seed).normal(0.0, 2.0, p.steps).tolist()
    d, why = _rows(p, f_ext)
    assert why is None
    e_slave = np.cumsum(p.dt * d[:, INDEX["f_s"]] * d[:, INDEX["xsd_dot"]])
    scale = 1e-12 * (1.0 + np.abs(e_slave).max())
    assert e_slave.min() >= -scale
    assert d[:, INDEX["E_ch"]].min() >= -1e-12 * (1.0 + d[:, INDEX["E_ch"]].max())


@pytest.mark.parametrize("b", [0.01, 0.1, 0.5, 10.0, 1e4])
def test_sampled_tissue_reflects_less_than_it_receives_at_nyquist(b):
    """Drive the WVT slave law and the tissue with u_s = (-1)^k: the sent wave v_s must be smaller (|R_s| < 1).
    The explicit port had |R_s| = (b + k_i dt/2)/(b - k_i dt/2) > 1 here (k_i dt/2 = 0.256 N s/m)."""
    p = Params(structure="wvt", ideal_slave=True, b=b)
    c = pipeline.coefficients(p)
    tick = pipeline.bound_tick("wvt")
    x, vs, us = pipeline.initial_state(c), [], []
    for k in range(2000):
        u = (-1.0) ** k
        x, tx, _ = tick(c, x, pipeline.Packets(u, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), k * p.dt, 0.0)
        vs.append(tx.b1)
        us.append(u)
    ratio = math.sqrt(np.mean(np.square(vs[1000:])) / np.mean(np.square(us[1000:])))
    assert ratio < 1.0
    assert math.isclose(
        ratio, abs((c.k_i * p.dt / 2 * _nyquist_gain(p) - b) / (c.k_i * p.dt / 2 * _nyquist_gain(p) + b)), rel_tol=1e-3
    )


def _nyquist_gain(p: Params) -> float:
    """K(-1)/k_i of the sampled tissue: f = (k_i + g/(z - e)) x at z = -1, relative to k_i (docs/passivity.md)."""
    k_i = p.kb_alpha1 / p.kb_gamma1
    e = math.exp(-p.dt / p.kb_gamma1)
    return 1.0 + (1.0 - e) * (p.kb_beta1 - k_i) / (-1.0 - e) / k_i


@pytest.mark.parametrize("b,duration", [(0.5, 10.0), pytest.param(10.0, 300.0, marks=pytest.mark.slow)])
def test_issue_reproductions_stay_stable_at_1ms(b, duration):
    """The runs that diverged with the explicit slave port (at 8.2 s and 232 s)."""
    tr = run(Params(structure="wvt", ideal_slave=True, b=b, duration_s=duration))
    assert tr.diverged is None and tr.steps == round(duration / 1e-3)
    assert tr.metrics["peak_contact_force"] < 2.0


def _order(structure: str, **kw) -> float:
    """Observed order of convergence in dt: positions and forces at the same instants, dt halved twice."""
    runs = []
    for m in (1, 2, 4):
        p = Params(structure=structure, dt=1e-3 / m, duration_s=3.0, **kw)
        tr = run(p)
        assert tr.diverged is None
        idx = np.arange(1, 3001) * m - 1  # rows end at t = (k + 1) dt: the same instants on every grid
        runs.append(np.stack([tr[s][idx] for s in ("x_m", "x_s", "f_s", "f_md")]))
    scale = np.abs(runs[-1]).max(axis=1, keepdims=True)
    d1 = (np.abs(runs[0] - runs[1]) / scale).max()
    d2 = (np.abs(runs[1] - runs[2]) / scale).max()
    return math.log2(d1 / d2)


@pytest.mark.parametrize(
    "structure,kw",
    [("wvt", {}), ("wvc", {}), ("direct", {}), ("wvt", {"ideal_slave": True}), ("wvc", {"k_p": 0.5, "k_f": 2.0})],
)
def test_dt_halving_converges_to_first_order(structure, kw):
    """Backward Euler on both ports and a ZOH tissue: first order, the difference halves as dt halves."""
    assert 0.85 < _order(structure, **kw) < 1.15


def test_pd_slave_port_is_not_passive_in_continuous_time():
    """The default PD slave (4000 N/m, 400 N s/m) on the tissue: Re Z of its port is about -0.9 N s/m near 30 Hz,
    physics, not numerics; a stiffer damping makes it passive."""
    r, f = slave_port_resistance(Params())
    assert r == pytest.approx(-0.91, abs=0.02) and f == pytest.approx(30.5, abs=1.0)
    assert slave_port_resistance(Params(ideal_slave=True))[0] > 0.0


def test_the_demo_says_what_governs_stability_next_to_eq33():
    from wvc_demo.ui import indicators

    text = indicators(Params(k_p=0.5, k_f=2.0), None, -0.0236)
    assert "Eq. 33" in text and "Eq. 42" in text
    assert "loop gain k_p·k_f = 1" in text and "E_sc = -0.0236 J" in text and "Eq. 31" in text
    assert "E_sc = –" in indicators(Params(), None)
