"""Lanes on a Dask cluster: a LocalCluster started here (2 worker processes, 1 thread each) gives the same map and
the same batch (metrics, kept signals) as one machine, bit for bit; a scheduler that does not answer is refused
with one line."""

from __future__ import annotations

import socket

import numpy as np
import pytest

from wvc_sim import Params, run_batch
from wvc_sim.cli import main
from wvc_sim.maps import compute_map

distributed = pytest.importorskip("distributed")
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def scheduler():
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40
    )
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close(timeout=30)


def test_map_on_local_cluster_equals_one_machine(scheduler):
    base = Params(duration_s=2.0)
    x, y = ("delay_s", 0.01, 0.3, 9), ("E0", 0.5, 30.0, 7)  # mixed delays: lanes of different ring lengths
    one = compute_map(base, x, y, workers=2)
    from wvc_sim import cluster

    old = cluster.CHUNK_LANES
    cluster.CHUNK_LANES = 10  # 63 cells in 7 tasks over the 2 workers
    try:
        dist = compute_map(base, x, y, scheduler=scheduler)
    finally:
        cluster.CHUNK_LANES = old
    assert dist["runs"] == one["runs"] == 63
    for key in (*one["metrics"], "diverged", "diverged_t"):
        np.testing.assert_array_equal(dist[key], one[key], err_msg=key)


def test_batch_with_kept_signals_and_structures_mixed_on_cluster(scheduler):
    ps = [Params(structure=s, delay_s=d, duration_s=1.0) for s in ("wvc", "wvt", "direct") for d in (0.05, 0.2)]
    ps.append(Params(delay_s=0.1, loss=0.1, duration_s=1.0))  # a network-channel lane
    one = run_batch(ps, keep=("f_s", "xm_dot"), decimate=7)
    dist = run_batch(ps, keep=("f_s", "xm_dot"), decimate=7, scheduler=scheduler)
    np.testing.assert_array_equal(dist.diverged_step, one.diverged_step)
    for key, v in one.metrics.items():
        np.testing.assert_array_equal(dist.metrics[key], v, err_msg=key)
    for key, v in one.kept.items():
        np.testing.assert_array_equal(dist.kept[key], v, err_msg=key)


def test_cli_map_scheduler(scheduler, tmp_path, capsys):
    argv = ["map", "--x", "delay_s:0.05:0.2:3", "--y", "b:10:40:2", "--duration", "0.5", "--json"]
    assert main([*argv, "--out", str(tmp_path / "one")]) == 0
    assert main([*argv, "--out", str(tmp_path / "dist"), "--scheduler", scheduler]) == 0
    name = "map_wvc_delay_s_b.csv"
    assert (tmp_path / "one" / name).read_text() == (tmp_path / "dist" / name).read_text()
    capsys.readouterr()


def test_scheduler_that_does_not_answer_is_refused(tmp_path, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again below: nothing listens there
    out = tmp_path / "m"
    argv = ["map", "--x", "delay_s:0.05:0.2:2", "--y", "b:10:40:2", "--duration", "0.1", "--out", str(out)]
    assert main([*argv, "--scheduler", f"tcp://127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("wvc-sim: error:") and "scheduler" in err and err.count("\n") == 0
    assert not out.exists()  # refused before anything was written


def test_tune_on_cluster_equals_one_machine(scheduler):
    from wvc_sim.tune import tune

    base = Params(delay_s=0.2, duration_s=1.0)
    one = tune(base, maxiter=3, max_energy=0.01)
    dist = tune(base, maxiter=3, max_energy=0.01, scheduler=scheduler)
    assert dist.best == one.best and dist.value == one.value and dist.flat == one.flat
