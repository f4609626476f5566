"""The live comparison table's scores (wvc_demo.compare): chunk by chunk over the rings, they equal wvc_sim.metrics."""

from __future__ import annotations

import numpy as np
import pytest

from wvc_demo.compare import Scores
from wvc_sim import Params, run
from wvc_sim.realtime import GHOST_SIGNALS, GHOST_SLOT, GHOST_WIDTH, ghost_params
from wvc_sim.signals import INDEX


def ghost_block(runs: dict, n: int) -> np.ndarray:
    """Ghost-ring rows for these structures' runs (NaN elsewhere, and after a run stopped)."""
    g = np.full((n, GHOST_WIDTH), np.nan)
    for s, tr in runs.items():
        m = min(n, tr.steps)
        g[:m, GHOST_SLOT[s] : GHOST_SLOT[s] + len(GHOST_SIGNALS)] = tr.data[:m, [INDEX[c] for c in GHOST_SIGNALS]]
    return g


def test_scores_chunk_by_chunk_equal_the_run_metrics():
    p = Params(structure="wvc", k_p=0.5, k_f=2.0, duration_s=30.0)
    main = run(p)
    ghosts = {s: run(ghost_params(p, s)) for s in ("wvt", "tdpa", "direct")}
    n = p.steps
    g = ghost_block(ghosts, n)
    sc = Scores()
    for a in range(0, n, 977):  # uneven chunks, some shorter than the delay
        sc.update(main.data[a : a + 977], g[a : a + 977], p, tuple(ghosts))
    for lane, tr in [(sc.main, main), *((sc.ghosts[s], tr) for s, tr in ghosts.items())]:
        m = tr.metrics
        assert lane.velocity == pytest.approx(m["rmse_velocity"], rel=1e-9)
        assert lane.force == pytest.approx(m["rmse_force"], rel=1e-9)
        assert lane.peak == pytest.approx(np.abs(tr["f_s"]).max(), rel=1e-12)
        assert lane.generated == pytest.approx(max(0.0, -tr["E_ch"].min()), abs=1e-12)
        assert lane.scaling_energy == pytest.approx(m["scaling_energy_final"], rel=1e-9, abs=1e-15)  # Eq. 30
        assert lane.rows == tr.steps
    assert ghosts["direct"].diverged and sc.ghosts["direct"].rows < n  # frozen: its NaN rows do not count
    assert sc.ghosts["wvc"].velocity is None and sc.ghosts["wvc"].generated is None  # never a ghost here


def test_resetting_one_ghost_keeps_the_others():
    p = Params(structure="wvc", duration_s=4.0)
    ghosts = {s: run(ghost_params(p, s)) for s in ("wvt", "bate2011")}
    main, g = run(p), ghost_block(ghosts, p.steps)
    sc = Scores()
    half = p.steps // 2
    sc.update(main.data[:half], g[:half], p, tuple(ghosts))
    wvt = sc.ghosts["wvt"].velocity
    sc.ghosts["bate2011"].reset()
    assert sc.ghosts["bate2011"].rows == 0 and sc.ghosts["bate2011"].velocity is None
    assert sc.ghosts["wvt"].velocity == wvt
    sc.update(main.data[half:], g[half:], p, tuple(ghosts))
    assert sc.ghosts["bate2011"].rows == p.steps - half
    assert sc.ghosts["wvt"].velocity == pytest.approx(ghosts["wvt"].metrics["rmse_velocity"], rel=1e-9)


def test_a_retuned_stream_scores_each_part_with_the_parameters_in_force():
    """A live change of delay and scale (``metrics.Stream.retune``, what the table does on a SetParams): the rows
    before it are paired N_p steps back with k_p, the rows after N_q back with the new k_p, from the first row whose
    partner is still held (the tail kept at the change is N_p rows long)."""
    from wvc_sim import metrics

    p = Params(structure="wvc", delay_s=0.05, duration_s=6.0)
    q = p.replace(delay_s=0.12, k_p=0.8)
    d = run(p).data
    n, half = d.shape[0], 2500
    s = metrics.Stream(p)
    for a in range(0, half, 333):
        s.update(d[a : min(a + 333, half)])
    s.retune(q)
    for a in range(half, n, 37):  # chunks shorter than the new delay
        s.update(d[a : a + 37])
    got = s.finish(None)
    npp, nq = p.n_fwd, q.n_fwd
    v, xsdd, fs, fmd = (d[:, INDEX[k]] for k in ("xm_dot", "xsd_dot", "f_s", "f_md"))
    i1, i2 = np.arange(npp, half), np.arange(half + nq - npp, n)
    ev = np.concatenate([xsdd[i1] - p.k_p * v[i1 - npp], xsdd[i2] - q.k_p * v[i2 - nq]])
    ef = np.concatenate([fmd[i1] - fs[i1 - npp], fmd[i2] - fs[i2 - nq]])
    assert got["rmse_velocity"] == pytest.approx(np.sqrt(np.mean(ev**2)), rel=1e-12)
    assert got["rmse_force"] == pytest.approx(np.sqrt(np.mean(ef**2)), rel=1e-12)
    assert got["steps"] == n
    s.retune(q.replace())  # equal parameters: nothing changes
    assert s.finish(None) == got


def test_the_table_gives_a_diverged_lane_no_tracking_error():
    """As ``wvc-sim compare`` does: a diverged ghost's RMSEs are "—" (an RMSE up to the divergence would rank
    it); its peak force and generated energy stay, and a stable ghost keeps its figures."""
    from types import SimpleNamespace

    from wvc_demo.compare import table

    p = Params(structure="wvc", k_p=0.5, k_f=2.0, duration_s=30.0)
    ghosts = {s: run(ghost_params(p, s)) for s in ("wvt", "direct")}
    sc = Scores()
    sc.update(run(p).data, ghost_block(ghosts, p.steps), p, tuple(ghosts))
    assert ghosts["direct"].diverged and sc.ghosts["direct"].force is not None  # the stream has a figure
    snap = SimpleNamespace(params=p, diverged=None, paused=False, ghosts=(("wvt", None), ("direct", "|f_s| > 100 N")))
    rows = {line.split(" | ")[0].strip("| *"): line.split(" | ") for line in table(sc, snap).splitlines()[2:]}
    direct, wvt = rows["direct (ghost)"], rows["WVT (ghost)"]
    assert direct[2:4] == ["—", "—"] and float(direct[4]) >= 100.0 and "diverged" in direct[6]
    assert float(wvt[2]) == pytest.approx(sc.ghosts["wvt"].velocity, rel=1e-2) and float(wvt[3]) > 0
