"""`wvc-sim bench`: throughput of the paper's WVC set-up, one lane (every signal kept) and a batch (metrics only)."""

from __future__ import annotations

import resource
import time

import numpy as np

from .params import Params
from .simulate import run, run_batch


def bench_params(batch_seconds: float, reg_beta: float = 1.0) -> Params:
    """One lane of the benchmark's batch."""
    return Params(structure="wvc", reg_beta=reg_beta, duration_s=batch_seconds)


def measure(lanes: int = 10_000, batch_seconds: float = 2.0, repeats: int = 3, workers: int = 1) -> dict:
    """Best-of-``repeats`` wall time of a 40 s single-lane run, and one batch of ``lanes`` lanes."""
    p = Params(structure="wvc")
    best = min(_timed(lambda: run(p)) for _ in range(repeats))
    ps = [bench_params(batch_seconds, b) for b in np.linspace(0.05, 1.0, lanes)]
    t0 = time.perf_counter()
    res = run_batch(ps, workers=workers)
    batch_wall = time.perf_counter() - t0
    result_bytes = sum(v.nbytes for v in res.metrics.values() if isinstance(v, np.ndarray))
    return {
        "setup": "paper WVC (T = 0.2 s, b = 40, alpha = 1, E(0) = 10 J, stiff slave, bonded tissue), dt = 1 ms",
        "single_lane_steps": p.steps,
        "single_lane_wall_s": best,
        "single_lane_steps_per_s": p.steps / best,
        "single_lane_realtime_factor": p.steps * p.dt / best,
        "batch_lanes": lanes,
        "batch_steps": ps[0].steps,
        "batch_workers": workers,
        "batch_wall_s": batch_wall,
        "batch_lane_steps_per_s": lanes * ps[0].steps / batch_wall,
        "batch_result_bytes": result_bytes,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0
