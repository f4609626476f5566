"""The compiled loops (wvc_sim.kernel) against the plain-Python tick they are compiled from: every structure in
the oracle set-ups, batch lanes against single runs, and the disk cache across processes."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from wvc_sim import Params, channel, compiler, pipeline, run, run_batch, stability, vecmath, warmup
from wvc_sim.catalog import WAVE
from wvc_sim.params import STRUCTURES
from wvc_sim.realtime import GHOST_SIGNALS
from wvc_sim.signals import INDEX
from wvc_sim.simulate import Lane

SETUPS = {
    "paper": dict(k_p=0.5, k_f=2.0),
    "hand+unilateral+asymmetric": dict(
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


def watch(p: Params, c) -> stability.Watch:
    """The plain-Python stability rule's state at the start (``stability``)."""
    allow = stability.allowance(p.structure, c.E_m0, c.E_s0)
    return stability.start(0.0, c.E_m0, c.E_s0, allow, float(stability.window_steps(p.n_fwd, p.n_back, p.dt)))


def verdict(p: Params, w: stability.Watch, row) -> tuple[stability.Watch, str | None]:
    """The plain-Python stability rule after a step: (its new state, why the step counts as unstable or None)."""
    w, code = stability.step(w, row, p.force_limit)
    return w, stability.reason(code, w, row.f_s, row.f_md, row.E_ch, p.force_limit, p.dt) if code else None


def reference(p: Params, steps: int, f_ext: list | None = None, elementary=vecmath):
    """The plain-Python tick stepped over eight FIFO lists (``kernel.RING``): its rows (array) and the divergence
    reason (the plain stability rule); its exp and sin from ``elementary`` (the compiled loops': ``vecmath``)."""
    c = pipeline.coefficients(p)
    tick = pipeline.bound_tick(p.structure, elementary)
    nf, nb = p.n_fwd, p.n_back
    rings = [[0.0] * n for n in (nf, nf, nb, nb, nf + nb, nf + nb, nb, nb)]
    x, rows, w = pipeline.initial_state(c), [], watch(p, c)
    for k in range(steps):
        idx = (k % nf, k % nf, k % nb, k % nb, k % (nf + nb), k % (nf + nb), k % nb, k % nb)
        fe = 0.0 if f_ext is None else f_ext[min(k, len(f_ext) - 1)]
        x, tx, row = tick(c, x, pipeline.Packets(*(r[i] for r, i in zip(rings, idx))), k * p.dt, fe)
        for r, i, v in zip(rings, idx, tx):
            r[i] = v
        rows.append(row)
        w, why = verdict(p, w, row)
        if why:
            return np.array(rows), why
    return np.array(rows), None


def reference_net(p: Params, steps: int):
    """The plain-Python tick over the network channel (``channel`` module doc), stepped packet by packet: newest
    arrival kept, held otherwise, the wave energy limiter on slot 1; its rows and the divergence reason."""
    c, tick = pipeline.coefficients(p), pipeline.bound_tick(p.structure, vecmath)
    net = channel.Net(p, 0)
    cap, nr = net.cap, p.n_fwd + p.n_back
    remedy = channel.REMEDIES[channel.remedy(p, p.structure in WAVE)]
    hm, hs, pv, pu = [0.0] * nr, [0.0] * nr, [0.0] * p.n_back, [0.0] * p.n_back
    x, rows, w = pipeline.initial_state(c), [], watch(p, c)
    for k in range(steps):
        got = []
        for side in (net.fwd, net.bwd):
            held, s = side.held[0], int(side.arr[k % cap])
            if s > held["last"]:
                held["last"], held["v1"], held["v2"], held["vS"] = s, *side.h[:, s % cap]
            side.arr[k % cap] = channel.EMPTY
            v1 = float(held["v1"])
            if remedy != "none":
                release = channel.limit_wave if remedy == "limit" else channel.rate_wave
                v1, held["rel"] = release(v1, float(held["rel"]), float(held["vS"]), p.dt)
            got += [v1, float(held["v2"])]
        j = k % p.n_back
        x, tx, row = tick(c, x, pipeline.Packets(*got, hm[k % nr], hs[k % nr], pv[j], pu[j]), k * p.dt, 0.0)
        hm[k % nr], hs[k % nr], pv[j], pu[j] = tx.h_m, tx.h_s, tx.p_v, tx.p_u
        for side, v1, v2 in ((net.fwd, tx.f1, tx.f2), (net.bwd, tx.b1, tx.b2)):
            held = side.held[0]
            held["sent"] = float(held["sent"]) + 0.5 * p.dt * v1 * v1
            side.h[:, k % cap] = v1, v2, held["sent"]
            a = side.link.draw(k)
            if a >= 0:
                side.arr[a % cap] = k
        rows.append(row)
        w, why = verdict(p, w, row)
        if why:
            return np.array(rows), why
    return np.array(rows), None


NETWORKS = {
    "uniform jitter + loss": dict(jitter_model="uniform", jitter_s=0.01, loss=0.2, seed=3),
    "walk + bursts": dict(jitter_model="walk", jitter_s=0.008, jitter_rate_hz=300.0, loss=0.3, loss_burst=8.0),
    "gaussian, no limiter": dict(jitter_model="gaussian", jitter_s=0.005, wave_energy_limit=False, seed=5),
    "walk, rate scaling": dict(jitter_model="walk", jitter_s=0.008, jitter_rate_hz=300.0, wave_rate_scaling=True),
    "delay trace": dict(delay_trace="zigbee_rtt135.csv", delay_s=0.0675),
}


@pytest.mark.parametrize("net", NETWORKS)
@pytest.mark.parametrize("structure", STRUCTURES)
def test_compiled_network_lane_equals_the_plain_tick(structure, net):
    p = Params(structure=structure, duration_s=1.5, **NETWORKS[net])
    ref, why = reference_net(p, p.steps)
    lane, rows = Lane(p), []
    while lane.k < p.steps and lane.advance(min(211, p.steps - lane.k), rows):
        pass
    assert lane.diverged == why
    assert close(np.array(rows), ref)


def close(a: np.ndarray, b: np.ndarray, rtol: float = 1e-12) -> bool:
    """Equal to rtol relative (of each signal's scale over the run), NaN where NaN."""
    scale = np.nanmax(np.abs(b), axis=0, initial=0.0) + 1e-300
    return a.shape == b.shape and bool(np.all((np.abs(a - b) <= rtol * scale) | (np.isnan(a) & np.isnan(b))))


@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("structure", STRUCTURES)
def test_compiled_lane_equals_the_plain_tick(structure, setup):
    p = Params(structure=structure, duration_s=3.0, **SETUPS[setup])
    ref, why = reference(p, p.steps)
    lane, rows = Lane(p), []
    while lane.k < p.steps and lane.advance(min(317, p.steps - lane.k), rows):  # chunks carry state and rings
        pass
    assert lane.diverged == why
    assert close(np.array(rows), ref)
    libm, libm_why = reference(p, p.steps, elementary=math)  # vecmath's exp and sin are libm's to 1 ulp
    assert libm_why == why and close(np.array(rows), libm, rtol=1e-10)
    ghost, grows = Lane(p, signals=GHOST_SIGNALS), []
    ghost.advance(p.steps, grows)
    cols = [INDEX[s] for s in GHOST_SIGNALS]
    assert np.array_equal(np.array(grows), np.array(rows)[:, cols], equal_nan=True)
    assert ghost.x == lane.x and ghost.last_row == tuple(lane.last_row[c] for c in cols)


@pytest.mark.parametrize("structure", ["wvc", "ye2010_trajectory"])
def test_compiled_lane_with_a_tabulated_force(structure):
    """A lane with an operator trace reads it (held at its last value past the end); one without reads 0."""
    p = Params(structure=structure, duration_s=2.0, amplitude=0.0)
    f_ext = list(np.sin(np.arange(1500) * 0.01) * 2.0)
    ref, _ = reference(p, p.steps, f_ext)
    lane, rows = Lane(p, f_ext=f_ext), []
    lane.advance(p.steps, rows)
    assert close(np.array(rows), ref)
    assert np.any(np.array(rows)[:, INDEX["f_h"]] != 0.0)


def test_compiled_lane_stops_at_the_diverging_step():
    p = Params(structure="direct", duration_s=40.0)
    ref, why = reference(p, p.steps)
    lane, rows = Lane(p), []
    assert lane.advance(p.steps, rows) == len(ref) < p.steps
    assert lane.diverged == why and why is not None
    assert lane.advance(10, rows) == 0


@pytest.mark.parametrize("structure", STRUCTURES)
def test_batch_lanes_equal_single_runs_in_every_setup(structure):
    """One batch of every set-up (their delays differ), in parallel: each lane's kept signals equal its own single
    run to 1e-12, its metrics to 1e-9 (running sums against the trace's dot products: another summation order)."""
    ps = [Params(structure=structure, duration_s=3.0, **kw) for kw in SETUPS.values()]
    res = run_batch(ps, keep=("f_s", "x_m"), decimate=3, workers=2)
    for i, p in enumerate(ps):
        tr = run(p)
        for key, v in tr.metrics.items():
            if key != "diverged":
                want = np.nan if v is None else v
                atol = 1e-9 if key.endswith("_std") else 0.0
                np.testing.assert_allclose(res.metrics[key][i], want, rtol=1e-9, atol=atol, err_msg=key)
        np.testing.assert_allclose(res.kept["f_s"][i][: (tr.steps + 2) // 3], tr["f_s"][::3], rtol=1e-12, atol=0)


@pytest.mark.parametrize(
    ("features", "width"), [("+avx2,+fma,+avx512f,+avx512dq", 8), ("+avx2,+fma,-avx512f", 4), ("+neon", 4)]
)
def test_the_batch_loop_is_vectorised_at_the_width_of_the_cpus_registers(features, width):
    """Eight float64 lanes where the CPU numba compiles for has AVX-512, four elsewhere; ``NUMBA_CPU_FEATURES``
    (what numba then compiles for) decides it in place of the host."""
    assert compiler._vector_width(features) == width
    code = "from wvc_sim import compiler; print(compiler.VECTOR_WIDTH)"
    env = {**os.environ, "NUMBA_CPU_FEATURES": features}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True, env=env)
    assert int(out.stdout) == width


def test_compiled_loops_load_from_the_disk_cache_in_a_fresh_process():
    """After one process compiled the loops, a fresh one loads them: cache hits and no cache miss (the batch
    loop twice: its specialisations without and with kept signals)."""
    code = (
        "from wvc_sim import compiler, warmup; warmup.warm(('wvc',)); L = compiler.loops('wvc');"
        "print(sum(L.advance.stats.cache_hits.values()), len(L.advance.stats.cache_misses),"
        "sum(L.run_lanes.stats.cache_hits.values()), len(L.run_lanes.stats.cache_misses))"
    )
    warmup.warm(("wvc",))  # this process compiled or loaded them, so the cache holds them
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    hits, misses, bhits, bmisses = map(int, out.stdout.split())
    assert (hits, misses, bhits, bmisses) == (2, 0, 2, 0)  # advance: its loop for each channel; run_lanes: two


@pytest.mark.slow
def test_a_cold_warm_up_spreads_the_compiling_over_a_second_process_and_leaves_all_cached(tmp_path):
    """With an empty cache, ``warm`` hands every other structure to a helper process, compiles the rest and loads
    the helper's from the cache it wrote; a fresh process then compiles nothing."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    structures = ("wvt", "direct", "wvc")
    misses = (
        f"import json; from wvc_sim import compiler, warmup; warmup.warm({structures!r}, batch=False, say=print);"
        "print(json.dumps({s: [len(getattr(compiler.loops(s), f).stats.cache_misses)"
        f" for f in ('advance',)] for s in {structures!r}}}))"
    )
    cold = subprocess.run([sys.executable, "-c", misses], capture_output=True, text=True, timeout=900, env=env)
    assert cold.returncode == 0, cold.stderr
    said, counts = cold.stdout.splitlines()[:-1], json.loads(cold.stdout.splitlines()[-1])
    assert any("compiling the simulation loops" in line for line in said)
    # this process compiled wvt and wvc; the helper compiled direct, which this process then loaded
    assert counts == {"wvt": [2], "direct": [0], "wvc": [2]}  # advance: a loop for each channel
    warm = subprocess.run([sys.executable, "-c", misses], capture_output=True, text=True, timeout=300, env=env)
    assert warm.returncode == 0, warm.stderr
    assert json.loads(warm.stdout.splitlines()[-1]) == {s: [0] for s in structures}
    assert not any("compiling" in line for line in warm.stdout.splitlines()[:-1])


def test_llvm_remarks_are_held_back_and_everything_else_written_to_stderr_is_passed_on(capfd):
    """What the file descriptor 2 receives while the batch compiles: LLVM's "remark:" lines are dropped, every
    other line (a warning, an error) reaches stderr after the compile."""
    with compiler._without_llvm_remarks():
        os.write(2, b"remark: <unknown>:0:0: loop not vectorized: call instruction cannot be vectorized\n")
        os.write(2, b"a warning the user must see\n")
        print("from Python", file=sys.stderr)
    err = capfd.readouterr().err
    assert "remark:" not in err
    assert "a warning the user must see\n" in err and "from Python\n" in err


@pytest.mark.slow
def test_compiling_the_batch_prints_no_llvm_remark(tmp_path):
    """A cold compile of the batch loop (empty cache), in a fresh process: nothing on stderr."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    code = "from wvc_sim import warmup; warmup.load_batch('wvt')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, check=True, env=env)
    assert "remark" not in out.stderr, out.stderr[:500]
