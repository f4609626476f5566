"""Batches: many lanes from rest, their metrics and a few decimated signals each (``run_batch``), every lane equal
to the single run of its parameters (``simulate.run``). Lanes over the constant channel run as one compiled batch
per structure: packed into blocks of ``kernel.BLOCK`` lanes that share their delays and duration
(``run_blocks``), the blocks over the cores (``kernel.run_lanes``); network lanes run one by one; with a Dask
scheduler, chunks of lanes run on that cluster (``cluster``).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from . import cluster, compiler, metrics, pipeline, stability
from .inputs import trace_samples
from .kernel import BLOCK, BLOCK_DTYPE, LANE_FIELDS, N_COEFF
from .params import ParamError, Params
from .signals import INDEX, NAMES
from .simulate import Lane


@dataclass
class BatchResult:
    """Metrics of every lane, and the kept signals decimated (memory: lanes x steps/decimate x kept)."""

    params: list[Params]
    metrics: dict[str, np.ndarray]  # each (lanes,)
    kept: dict[str, np.ndarray]  # each (lanes, n_kept)
    t_kept: np.ndarray
    diverged_step: np.ndarray  # (lanes,), -1 where the lane never diverged

    def lane_metrics(self, i: int) -> dict:
        return {k: (v[i].item() if hasattr(v[i], "item") else v[i]) for k, v in self.metrics.items()}


_LOCKSTEP = {"dt": "step dt", "steps": "duration (steps)"}


def _check_lockstep(ps: Sequence[Params]) -> None:
    first = ps[0]
    want = (first.dt, first.steps)
    for p in ps[1:]:
        if (p.dt, p.steps) != want:
            for key, label in _LOCKSTEP.items():
                if getattr(p, key) != getattr(first, key):
                    raise ParamError(
                        f"batch lanes must share the {label}: {getattr(p, key)!r} != {getattr(first, key)!r}"
                    )


def run_batch(
    ps: Sequence[Params],
    keep: Sequence[str] = (),
    decimate: int = 10,
    trace: tuple[np.ndarray, np.ndarray] | None = None,
    workers: int = 1,
    scheduler=None,
) -> BatchResult:
    """Simulate many parameter sets, lanes in parallel over ``workers`` cores (``kernel.run_lanes``); every
    lane equals ``run`` of its params.

    Lanes must share dt and duration (the kept signals' time axis); structures, delays and everything else
    may differ. A lane that diverges stops at the step it diverged: its metrics count up to that step, its
    kept signals are NaN after it. ``scheduler``: a Dask scheduler address or Client; the lanes then run in
    chunks on that cluster (``wvc_sim.cluster``), with the same results."""
    ps = list(ps)
    _check_lockstep(ps)
    p0 = ps[0]
    f_ext = trace_samples(p0, p0.steps, trace)
    keep_idx = np.array([INDEX[k] for k in keep], dtype=np.int64)
    n_keep = (p0.steps + decimate - 1) // decimate
    kept = np.zeros((len(keep_idx), len(ps), n_keep))
    met, dstep = lane_metrics(ps, workers, f_ext, keep_idx, decimate, kept, scheduler)
    kept_d = {k: kept[j] for j, k in enumerate(keep)}
    return BatchResult(ps, met, kept_d, np.arange(n_keep) * decimate * p0.dt, dstep)


def lane_metrics(
    ps: Sequence[Params],
    workers: int = 1,
    f_ext: Sequence[float] | None = None,
    keep_idx: np.ndarray | None = None,
    decimate: int = 10,
    kept: np.ndarray | None = None,
    scheduler=None,
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The metrics and diverging steps (-1: never) of any lanes, in the order of ``ps``: one compiled batch per
    structure over the constant channel, network lanes one by one. With ``keep_idx``, the signals of those
    indices every ``decimate``-th step into ``kept`` (signals, lanes, samples). With ``scheduler`` (a Dask
    address or Client), chunks of the lanes run on that cluster instead (``cluster.lane_metrics``)."""
    ps = list(ps)
    f_ext = np.zeros(0) if f_ext is None else np.asarray(f_ext, dtype=float)
    keep_idx = np.zeros(0, dtype=np.int64) if keep_idx is None else keep_idx
    if kept is None:
        kept = np.zeros((len(keep_idx), len(ps), 1))
    if scheduler is not None:
        return cluster.lane_metrics(lane_metrics, ps, scheduler, f_ext, keep_idx, decimate, kept)
    sums = np.zeros((len(metrics.SUMS), len(ps)))  # one column per lane
    dstep = np.full(len(ps), -1, dtype=np.int64)
    groups: dict[str, list[int]] = {}
    for i, p in enumerate(ps):
        if p.network:
            _network_lane(p, f_ext, keep_idx, decimate, kept[:, i], sums[:, i], dstep[i : i + 1])
        else:
            groups.setdefault(p.structure, []).append(i)
    keep = keep_idx if keep_idx.size else None  # None: the loop without keeping (``kernel._block_run``)
    compiler.set_threads(workers)
    for structure, idx in groups.items():
        sub = [ps[i] for i in idx]
        rows = [(p.n_fwd, p.n_back, *metrics.shift_steps(p), p.steps) for p in sub]  # kernel.LANE_FIELDS
        lanes = np.array(rows, dtype=np.int64)
        limit = np.array([p.force_limit for p in sub], dtype=float)
        allow = np.array([stability.allowance(p.structure, p.E_m0, p.E_s0) for p in sub])
        cs = pipeline.coefficient_array(sub)
        run_blocks(structure, cs, lanes, limit, allow, f_ext, keep, decimate, sums, dstep, kept, np.array(idx))
    s = dict(zip(metrics.SUMS, sums))
    s["steps"] = s["steps"].astype(int)
    k_p, k_f = np.array([p.k_p for p in ps]), np.array([p.k_f for p in ps])
    return metrics.finish(s, k_p, k_f, dstep >= 0, scalar=False), dstep


def _network_lane(p: Params, f_ext, keep_idx, decimate, kept, sums, dstep) -> None:
    """One network-channel lane of a batch: its full run, reduced to the batch's sums and kept signals."""
    lane = Lane(p, f_ext=f_ext if f_ext.size else None)
    out = np.empty((len(NAMES), p.steps))
    data = out[:, : lane.step_into(p.steps, out)].T
    sums[:] = [metrics.trace_sums(p, data)[key] for key in metrics.SUMS]
    dstep[0] = data.shape[0] - 1 if lane.diverged else -1
    for q, i in enumerate(keep_idx):
        col = data[::decimate, i]
        kept[q, : col.size] = col
        kept[q, col.size :] = np.nan


def run_blocks(
    structure: str, cs, lanes, limit, allow, f_ext, keep, decimate: int, out_sums, out_dstep, out_kept, cols
) -> None:
    """Run lanes of one structure from rest through ``kernel.run_lanes``: cs their coefficients (``COEFF_DTYPE``
    records), lanes their rows of ``LANE_FIELDS``, limit their force limits, allow their allowances
    (``stability.allowance``); lane i's results go into column
    cols[i] of out_sums (SUMS x ...), out_dstep and out_kept (kept x ... x samples). Lanes that share a row go
    into blocks of up to ``BLOCK``, which the threads take one at a time (so a thread whose core another process
    holds takes fewer)."""
    n = len(cs)
    flat = cs.view(np.float64).reshape(n, N_COEFF)
    order = np.lexsort(lanes.T[::-1])  # lanes that share a row side by side
    sorted_rows = lanes[order]
    bounds = np.r_[np.flatnonzero(np.r_[True, np.any(sorted_rows[1:] != sorted_rows[:-1], axis=1)]), n]  # groups
    starts = np.concatenate([np.arange(a, b, BLOCK) for a, b in itertools.pairwise(bounds)])
    ends = np.minimum(starts + BLOCK, bounds[np.searchsorted(bounds, starts, side="right")])
    nb, n_keep = len(starts), 0 if keep is None else len(keep)
    col = np.arange(n) - np.repeat(starts, ends - starts)  # each sorted lane's column in its block
    blk = np.repeat(np.arange(nb), ends - starts)
    C, limits, allows = np.zeros((nb, N_COEFF, BLOCK)), np.zeros((nb, BLOCK)), np.zeros((nb, BLOCK))
    C[blk, :, col], limits[blk, col], allows[blk, col] = flat[order], limit[order], allow[order]
    where = np.full((nb, BLOCK), -1, dtype=np.int64)  # the lane in each column of each block (-1: padding)
    where[blk, col] = order
    blocks = np.empty(nb, dtype=BLOCK_DTYPE)
    for q, name in enumerate(LANE_FIELDS):
        blocks[name] = sorted_rows[starts, q]
    blocks["lanes"] = ends - starts
    sums, dstep = np.zeros((nb, len(metrics.SUMS), BLOCK)), np.full((nb, BLOCK), -1, dtype=np.int64)
    kept = np.zeros((nb, n_keep, BLOCK, out_kept.shape[2]))
    run = compiler.loops(structure).run_lanes
    args = (C.reshape(nb, -1), blocks, f_ext, limits, allows, keep, decimate, kept, sums.reshape(nb, -1), dstep)
    compiler.compile_vectorised(run, args)
    with numba.parallel_chunksize(1):
        run(*args)
    for b, n in enumerate(blocks["lanes"]):
        c = cols[where[b, :n]]
        out_sums[:, c], out_dstep[c], out_kept[:, c] = sums[b, :, :n], dstep[b, :n], kept[b, :, :n]
