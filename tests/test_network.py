"""The network channel (wvc_sim.channel): time-varying delay, loss, reordering, the wave energy limiter."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wvc_sim import ParamError, Params, run, run_batch
from wvc_sim.channel import BACKWARD, FORWARD, Link, load_delay_trace, max_delay_steps
from wvc_sim.simulate import Lane

# A setting where WVT over a lossy, drifting channel generates energy without the remedy (found by a search).
GENERATES = dict(
    structure="wvt",
    duration_s=3.0,
    delay_s=0.01,
    omega=10.0,
    amplitude=5.0,
    b=600.0,
    jitter_model="walk",
    jitter_s=0.005,
    jitter_rate_hz=1000.0,
    loss=0.3,
    loss_burst=50.0,
    seed=2,
)


@pytest.mark.parametrize("structure", ["wvc", "wvt", "direct", "tdpa", "bate2011", "ye2009_force", "ye2010_trajectory"])
@pytest.mark.parametrize(
    "net",
    [
        dict(jitter_model="uniform"),
        dict(jitter_model="walk", jitter_rate_hz=500.0),
        dict(jitter_model="gaussian", wave_energy_limit=False),
    ],
)
def test_zero_jitter_zero_loss_is_the_constant_channel_bitwise(structure, net):
    p = Params(structure=structure, duration_s=8.0, delay_back_s=0.15)
    q = p.replace(**net)
    assert q.network and not p.network
    a, b = run(p), run(q)
    assert a.diverged == b.diverged
    assert np.array_equal(a.data, b.data, equal_nan=True)


def test_zero_jitter_batch_is_the_constant_batch():
    ps = [Params(structure="wvc", duration_s=5.0, reg_beta=v) for v in (0.2, 1.0)]
    a = run_batch(ps, keep=("f_s", "E_ch"), decimate=1)
    b = run_batch([p.replace(jitter_model="uniform") for p in ps], keep=("f_s", "E_ch"), decimate=1)
    for key in ("f_s", "E_ch"):
        np.testing.assert_allclose(b.kept[key], a.kept[key], rtol=0, atol=1e-12)


def _packet_fate(p: Params, direction: int, n: int) -> np.ndarray:
    link = Link(p, direction, max_delay_steps(p) - 1)
    return np.array([link.draw(k) for k in range(n)])


@pytest.mark.parametrize(
    "net",
    [
        dict(jitter_model="uniform", jitter_s=0.02),
        dict(jitter_model="gaussian", jitter_s=0.01),
        dict(jitter_model="walk", jitter_s=0.01, jitter_rate_hz=300.0),
        dict(loss=0.2),
        dict(loss=0.25, loss_burst=8.0),
        dict(delay_trace="zigbee_rtt135.csv", delay_s=0.0675),
    ],
)
def test_delay_and_loss_models(net):
    p = Params(**net, seed=11)
    n = 40_000
    for d in (FORWARD, BACKWARD):
        arr = _packet_fate(p, d, n)
        lost = arr < 0
        delay = (arr - np.arange(n))[~lost]
        assert delay.min() >= 1
        base = p.n_fwd if d == FORWARD else p.n_back
        if p.jitter_model == "uniform":
            assert abs(delay.mean() - base) < 0.5 and delay.min() >= base - 20 and delay.max() <= base + 20
            assert delay.std() == pytest.approx(20 / np.sqrt(3), rel=0.05)
        if p.jitter_model == "gaussian":
            assert delay.std() == pytest.approx(10, rel=0.05) and abs(delay.mean() - base) < 0.5
        if p.jitter_model == "walk":
            assert delay.min() >= base - 10 and delay.max() <= base + 10 and np.abs(np.diff(delay)).max() <= 1
        if p.loss:
            assert lost.mean() == pytest.approx(p.loss, abs=0.03)
            runs = np.diff(np.flatnonzero(np.diff(np.r_[0, lost.astype(int), 0])))[::2]  # lengths of loss bursts
            assert runs.mean() == pytest.approx(p.loss_burst or 1 / (1 - p.loss), rel=0.15)
        # Counter-based: the same seed draws the same numbers again, another seed others.
        np.testing.assert_array_equal(_packet_fate(p, d, 3000), arr[:3000])
        if p.loss or p.jitter_model != "none":
            assert not np.array_equal(_packet_fate(p.replace(seed=12), d, 3000), arr[:3000])


def test_shipped_zigbee_trace_has_rtt_135ms_below_1ms_variation():
    t, f, b = load_delay_trace("zigbee_rtt135.csv")
    rtt = f + b
    assert len(t) >= 1000
    assert rtt.mean() == pytest.approx(0.135, abs=5e-4)
    assert rtt.max() - rtt.min() < 1e-3
    p = Params(structure="wvc", delay_trace="zigbee_rtt135.csv", delay_s=0.0675, duration_s=12.0)
    tr = run(p)  # longer than the 10 s trace: it repeats
    assert tr.diverged is None and tr.steps == p.steps
    arr = _packet_fate(p, FORWARD, 20_000) - np.arange(20_000)
    assert set(np.unique(arr)) <= {67, 68}


def test_metrics_shift_by_the_delay_traces_mean_delay_not_delay_s():
    """With a recorded trace the nominal delay_s is not the delay: the shifted RMSE uses the trace's mean."""
    from wvc_sim.metrics import shift_steps

    p = Params(structure="wvc", delay_trace="zigbee_rtt135.csv", duration_s=8.0)  # delay_s stays 0.2 s
    nf, nb = shift_steps(p)
    assert nf in (67, 68) and nb in (67, 68) and p.n_fwd == 200
    tr = run(p)
    v, vsd = tr["xm_dot"], tr["xsd_dot"]
    want = np.sqrt(np.mean((vsd[nf:] - p.k_p * v[:-nf]) ** 2))
    assert tr.metrics["rmse_velocity"] == pytest.approx(want, rel=1e-12)
    wrong = np.sqrt(np.mean((vsd[200:] - p.k_p * v[:-200]) ** 2))
    assert want < 0.5 * wrong  # the nominal shift would misread the tracking
    q = p.replace(delay_trace="")  # the constant 200 ms channel beside it: each lane its own shift
    batch = run_batch([p, q, p.replace(reg_beta=0.5)])
    assert batch.metrics["rmse_velocity"][0] == pytest.approx(want, rel=1e-9)
    assert batch.metrics["rmse_velocity"][1] == pytest.approx(run(q).metrics["rmse_velocity"], rel=1e-9)
    assert batch.metrics["achieved_k_p_mean"][1] == pytest.approx(run(q).metrics["achieved_k_p_mean"], rel=1e-9)


def test_reordering_keeps_newest_and_holds():
    """Direct structure forwards x'_m_dot: with loss and heavy jitter the slave's x_sd_dot is always a value the
    master sent, never older than one already used, held between arrivals."""
    p = Params(
        structure="direct",
        duration_s=2.0,
        delay_s=0.05,
        jitter_model="uniform",
        jitter_s=0.04,
        loss=0.3,
        seed=5,
        slave_kp=400.0,
        slave_kd=40.0,
    )
    tr = run(p)
    sent, got = tr["xm_dot"] * p.k_p, tr["xsd_dot"]  # x'_m_dot sent (== k_p xm_dot to rounding), received
    arr = _packet_fate(p, FORWARD, p.steps)
    newest = -1
    for j in range(p.steps):
        arrived = np.flatnonzero(arr[: j + 1] == j)
        if arrived.size:
            newest = max(newest, arrived.max())
        assert got[j] == pytest.approx(sent[newest] if newest >= 0 else 0.0, rel=1e-12, abs=1e-300)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    model=st.sampled_from(["uniform", "gaussian", "walk"]),
    jitter=st.floats(0.001, 0.05),
    rate=st.floats(10.0, 1000.0),
    loss=st.floats(0.0, 0.6),
    burst=st.sampled_from([0.0, 3.0, 30.0]),
    omega=st.floats(1.0, 60.0),
    b=st.sampled_from([1.0, 40.0, 600.0]),
    seed=st.integers(0, 2**32 - 1),
)
def test_wave_channel_energy_stays_nonnegative_with_the_limiter(model, jitter, rate, loss, burst, omega, b, seed):
    p = Params(
        structure="wvt",
        duration_s=1.5,
        delay_s=0.02,
        jitter_model=model,
        jitter_s=jitter,
        jitter_rate_hz=rate,
        loss=loss,
        loss_burst=burst if burst >= max(1.0, loss / (1 - loss)) else 0.0,
        omega=omega,
        amplitude=5.0,
        b=b,
        seed=seed,
    )
    tr = run(p)
    assert np.nanmin(tr["E_ch"]) >= -1e-9


def test_without_the_limiter_the_wave_channel_generates_energy():
    off = run(Params(**GENERATES, wave_energy_limit=False))
    on = run(Params(**GENERATES))
    assert off["E_ch"].min() < -0.01
    assert on["E_ch"].min() >= -1e-9
    # Direct force feedback has no remedy: its E_ch goes negative under the same network.
    assert run(Params(**{**GENERATES, "structure": "direct", "b": 40.0})).metrics["channel_energy_min"] < 0


@pytest.mark.parametrize("structure", ["wvt", "wvc", "tdpa", "direct", "ye2009_force"])
@pytest.mark.slow
def test_lossy_jittery_batch_lanes_equal_single_runs(structure):
    base = dict(structure=structure, duration_s=3.0, delay_s=0.03, omega=5.0, amplitude=3.0)
    variants = [
        dict(),
        dict(jitter_model="uniform", jitter_s=0.01, loss=0.1, seed=1),
        dict(jitter_model="walk", jitter_s=0.01, jitter_rate_hz=400.0, loss=0.3, loss_burst=20.0, seed=2),
        dict(jitter_model="gaussian", jitter_s=0.005, seed=3, wave_energy_limit=False),
        dict(delay_trace="zigbee_rtt135.csv", loss=0.05, seed=4),
        dict(delay_trace="zigbee_rtt135.csv", wave_energy_limit=False, wave_rate_scaling=True, loss=0.05, seed=5),
    ]
    ps = [Params(**base, **v) for v in variants]
    res = run_batch(ps, keep=("f_s", "E_ch", "xsd_dot"), decimate=1)
    for i, p in enumerate(ps):
        tr = run(p)
        n = tr.steps
        for key in ("f_s", "E_ch", "xsd_dot"):
            np.testing.assert_allclose(res.kept[key][i][:n], tr[key], rtol=1e-9, atol=1e-12, err_msg=f"{i} {key}")
        assert res.lane_metrics(i)["channel_energy_min"] == pytest.approx(tr.metrics["channel_energy_min"], abs=1e-12)


def test_live_changes_need_no_restart_and_replay_exactly():
    """Switching jitter/loss on and off mid-run keeps the plant and the packets in flight; same commands, same run."""
    p = Params(structure="wvt", duration_s=3.0, delay_s=0.05, omega=5.0)
    plan = [
        (500, dict(jitter_model="uniform", jitter_s=0.02, seed=7)),
        (1000, dict(loss=0.2, loss_burst=5.0)),
        (1500, dict(jitter_s=0.2)),
        (2000, dict(jitter_model="none", loss=0.0)),
        (2500, dict(jitter_model="walk", jitter_s=0.01)),
    ]

    def session():
        lane, rows, q = Lane(p), [], p
        for at, ch in plan + [(p.steps, None)]:
            lane.advance(at - lane.k, rows)
            if ch:
                q = q.replace(**ch)
                x = lane.x
                lane.set_params(q)
                assert lane.x == x  # nothing restarted: reservoirs and E_ch carried
        return np.array(rows)

    a, b = session(), session()
    assert a.shape[0] == p.steps and np.array_equal(a, b)
    ref = run(p).data
    assert np.array_equal(a[:500], ref[:500])
    assert np.nanmin(a[:, -1]) >= -1e-9  # E_ch of WVT with the limiter, through every change-over
    # A constant -> network switch at zero jitter changes nothing: packets in flight keep their arrival ticks.
    lane, rows = Lane(p), []
    lane.advance(700, rows)
    lane.set_params(p.replace(jitter_model="uniform"))
    lane.advance(p.steps - 700, rows)
    assert np.array_equal(np.array(rows), ref)


@pytest.mark.parametrize(
    "bad,field,allowed",
    [
        (dict(jitter_s=-0.01), "jitter_s", "[0, 1] s"),
        (dict(jitter_s=2.0), "jitter_s", "[0, 1] s"),
        (dict(jitter_model="pareto"), "jitter_model", "none|uniform|gaussian|walk"),
        (dict(loss=0.95), "loss", "[0, 0.9]"),
        (dict(loss=0.2, loss_burst=0.5), "loss_burst", "[1, 10000]"),
        (dict(loss=0.8, loss_burst=2.0), "loss_burst", "[4, 10000]"),
        (dict(seed=-1), "seed", "[0, 4294967295]"),
        (dict(seed=1.5), "seed", "whole number"),
        (dict(jitter_rate_hz=2000.0), "jitter_rate_hz", "[0, 1000]"),
        (dict(delay_trace="no_such_trace.csv"), "delay_trace", "no such file"),
        (dict(wave_energy_limit="yes"), "wave_energy_limit", "true|false"),
    ],
)
def test_bad_network_values_are_refused_naming_field_and_range(bad, field, allowed):
    from wvc_sim.inputs import check_files

    with pytest.raises(ParamError) as err:
        check_files(Params(**bad))  # values by the constructor, the trace file by check_files (Params reads none)
    assert field in str(err.value) and allowed in str(err.value)


def test_parse_seed_and_flags_from_text():
    from wvc_sim.params import parse_overrides

    got = parse_overrides(["seed=42", "wave_energy_limit=false", "jitter_model=walk", "loss=0.1"])
    assert got == {"seed": 42, "wave_energy_limit": False, "jitter_model": "walk", "loss": 0.1}
    assert isinstance(got["seed"], int)
    with pytest.raises(ParamError, match="seed"):
        parse_overrides(["seed=1e30"])


def _varying_delay_trace(path, seed: int, rate_max: float = 0.5, duration_s: float = 6.0) -> float:
    """A delay trace (t, fwd, back) that moves between 50 and 400 ms with slopes |dT/dt| <= ``rate_max``: piecewise
    linear, a new slope at random knots 0.05-0.5 s apart, each direction its own. Returns its mean delay."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 0.01)
    cols = []
    for _ in range(2):
        d, slope, next_knot, out = rng.uniform(0.05, 0.4), 0.0, 0.0, []
        for ti in t:
            if ti >= next_knot:
                slope, next_knot = rng.uniform(-rate_max, rate_max), ti + rng.uniform(0.05, 0.5)
            out.append(d)
            d += slope * 0.01
            if not 0.05 <= d <= 0.4:
                d, slope = min(max(d, 0.05), 0.4), -slope
        cols.append(out)
    np.savetxt(path, np.column_stack([t, *cols]), delimiter=",", header="t_s,fwd_s,back_s", comments="")
    return float(np.mean(cols))


def test_rate_scaling_keeps_the_wave_channel_passive_under_a_time_varying_delay(tmp_path):
    """Lozano-Chopra-Spong's sqrt(1 - dT/dt), as the channel's option (``wave_rate_scaling``): over random delay traces
    with |dT/dt| up to 0.5 (50-400 ms), WVT's channel energy stays >= 0 with it; without any remedy it goes negative
    on at least one of them; WVC with it, under the paper's operator, spends no more than at a constant delay and does
    not diverge (under a harder push, 3 sin 6t, WVC exceeds its energy rule at a constant delay too)."""
    worst_without = 0.0
    for seed in range(6):
        path = tmp_path / f"trace{seed}.csv"
        mean = _varying_delay_trace(path, seed)
        base = dict(delay_trace=str(path), delay_s=mean, duration_s=6.0, omega=6.0, amplitude=3.0)
        on = run(Params(structure="wvt", b=5.0, wave_energy_limit=False, wave_rate_scaling=True, **base))
        assert on.diverged is None and np.nanmin(on["E_ch"]) >= -1e-9, seed
        off = run(Params(structure="wvt", b=5.0, wave_energy_limit=False, **base))
        worst_without = min(worst_without, float(np.nanmin(off["E_ch"])))
        paper = {**base, "omega": 1.0, "amplitude": 1.0}  # the paper's operator: WVC at 3 sin 6t spends its reservoirs
        wvc = run(Params(structure="wvc", wave_energy_limit=False, wave_rate_scaling=True, **paper))
        assert wvc.diverged is None, (seed, wvc.diverged)
        assert np.nanmin(wvc["E_ch"]) > -0.1  # what its compensation spends at a constant delay: -0.01 .. -0.04 J
    assert worst_without < -1e-3
