"""What the Analysis tab's worker process runs: a map, a felt-impedance sweep or a tuning, computed and rendered
there (the compiled batch and matplotlib hold the GIL; in their own process they never stall the page's server
or the sim). Each job returns what the tab shows: picklable arrays and text. Imports only ``wvc_sim``.
"""

from __future__ import annotations

import os
import time

import numpy as np

from wvc_sim.impedance import felt_impedance, impedance_summary, phase_deg
from wvc_sim.maps import Axis, compute_map, map_rgba, map_summary
from wvc_sim.params import Params
from wvc_sim.tune import tune

SWEEP_MIN_PERIODS = 2
WORKERS = 1
"""Cores of a job's batch: one, the other is the 1 kHz sim's."""


def warm() -> bool:
    """The worker's start: niced (its jobs come after the page's frames and the sim, which share the two cores),
    then the compiled loops (from the disk cache, or compiled on a first start) and matplotlib loaded before the
    first real job."""
    os.nice(10)
    m = compute_map(Params(duration_s=0.01), Axis("delay_s", 0.1, 0.2, 2), Axis("b", 10.0, 20.0, 2))
    map_rgba(m, "rmse_force", size=(2.0, 2.0), dpi=20)
    return True


def map_job(base: Params, ax: Axis, ay: Axis, duration_s: float, metrics: tuple[str, ...], metric: str) -> dict:
    t0 = time.perf_counter()
    m = compute_map(base, ax, ay, duration_s=duration_s, metric_keys=metrics, workers=WORKERS)
    wall = time.perf_counter() - t0
    return {"map": m, "wall_s": wall, **render_job(m, metric, wall)}


def render_job(m: dict, metric: str, wall_s: float) -> dict:
    return {"image": map_rgba(m, metric), "text": map_summary(m, metric, wall_s), "metric": metric}


def sweep_job(base: Params, omegas: np.ndarray, settle_s: float) -> dict:
    t0 = time.perf_counter()
    res = felt_impedance(base, omegas, settle_s=settle_s, min_periods=SWEEP_MIN_PERIODS, workers=WORKERS)
    with np.errstate(invalid="ignore"):
        mags = [np.abs(res[k]).astype(np.float64) for k in ("Z_measured", "Z_theory", "Z_linear")]
    phases = [a.astype(np.float64) for a in phase_deg(res)]
    wall = time.perf_counter() - t0
    return {"res": res, "mags": mags, "phases": phases, "summary": impedance_summary(res), "wall_s": wall}


def tune_job(base: Params, bounds: list[tuple[str, float, float]], duration_s: float, max_energy: float | None) -> dict:
    """``wvc-sim tune``'s search: ``max_energy`` None keeps the paper's accounting (``tune.feasible``)."""
    r = tune(base, bounds, duration_s=duration_s, max_energy=max_energy, workers=WORKERS, maxiter=20)
    return {"best": r.best, "value": r.value, "feasible": r.feasible, "lines": r.lines(), "wall_s": r.wall_s}
