"""`wvc-sim bench`: throughput of the paper's WVC set-up, one lane (every signal kept) and a batch (metrics only),
each against the plain C loop of the same set-up (``bench_c/wvc_c_loop.c``, built with ``cc -O2`` when a C
compiler exists) measured in the same run, phases alternated so that a loaded machine slows all alike. On a
shared machine the ``*_per_cpu_s`` figures (steps per CPU second of the process) compare more fairly."""

from __future__ import annotations

import os
import resource
import shutil
import subprocess
import tempfile
import time
from importlib import resources

import numpy as np

from . import warmup
from .batch import run_batch
from .params import Params
from .simulate import run

C_STEPS = 5_000_000


def c_loop() -> str | None:
    """Build the C reference loop into a temporary folder; its path, or None without a compiler."""
    cc = shutil.which(os.environ.get("CC", "cc"))
    if cc is None:
        return None
    src = resources.files("wvc_sim") / "bench_c" / "wvc_c_loop.c"
    exe = os.path.join(tempfile.mkdtemp(prefix="wvc-c-loop-"), "wvc_c_loop")
    with resources.as_file(src) as path:
        done = subprocess.run([cc, "-O2", "-o", exe, str(path), "-lm"], capture_output=True, timeout=120)
    return exe if done.returncode == 0 else None


def c_steps_per_s(exe: str, steps: int = C_STEPS) -> tuple[float, float]:
    """One run of the C loop: steps per second by its own wall-clock timing (it prints "... <M> Msteps/s ..."),
    and per CPU second (the child's user + system time)."""
    before = _child_cpu()
    out = subprocess.run([exe, str(steps)], capture_output=True, text=True, timeout=600, check=True).stdout.split()
    return float(out[out.index("Msteps/s") - 1]) * 1e6, steps / max(_child_cpu() - before, 1e-9)


def _child_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def bench_params(batch_seconds: float, reg_beta: float = 1.0) -> Params:
    """One lane of the benchmark's batch."""
    return Params(structure="wvc", reg_beta=reg_beta, duration_s=batch_seconds)


def measure(lanes: int = 10_000, batch_seconds: float = 2.0, repeats: int = 3, workers: int = 1) -> dict:
    """Best-of-``repeats`` wall time of a 40 s single-lane run and of one batch of ``lanes`` lanes on
    ``workers`` cores, on one core and on all cores, and of the C loop, alternated."""
    warm_s = warmup.warm(("wvc",))
    exe = c_loop()
    cores = numba_cores()
    p = Params(structure="wvc")
    ps = [bench_params(batch_seconds, b) for b in np.linspace(0.05, 1.0, lanes)]
    best = {"single": np.inf, "batch": np.inf, "batch_1": np.inf, "batch_all": np.inf}
    cpu = {"single": np.inf, "batch_1": np.inf}
    c_rate = c_cpu_rate = 0.0
    for _ in range(repeats):
        if exe is not None:
            wall, per_cpu = c_steps_per_s(exe)
            c_rate, c_cpu_rate = max(c_rate, wall), max(c_cpu_rate, per_cpu)
        t, c = _timed(lambda: run(p))
        best["single"], cpu["single"] = min(best["single"], t), min(cpu["single"], c)
        for key, w in (("batch", workers), ("batch_1", 1), ("batch_all", cores)):
            t, c = _timed(lambda w=w: run_batch(ps, workers=w))
            best[key] = min(best[key], t)
            if key == "batch_1":
                cpu[key] = min(cpu[key], c)
    per_lane = sum(v.nbytes for v in run_batch(ps[:1]).metrics.values() if isinstance(v, np.ndarray))
    lane_steps = lanes * ps[0].steps
    out = {
        "setup": "paper WVC (T = 0.2 s, b = 40, alpha = 1, E(0) = 10 J, stiff slave, bonded tissue), dt = 1 ms",
        "single_lane_steps": p.steps,
        "single_lane_wall_s": best["single"],
        "single_lane_steps_per_s": p.steps / best["single"],
        "single_lane_realtime_factor": p.steps * p.dt / best["single"],
        "batch_lanes": lanes,
        "batch_steps": ps[0].steps,
        "batch_workers": workers,
        "batch_wall_s": best["batch"],
        "batch_lane_steps_per_s": lane_steps / best["batch"],
        "batch_result_bytes": per_lane * lanes,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "warm_s": warm_s,
        "cores": cores,
        "batch_1core_lane_steps_per_s": lane_steps / best["batch_1"],
        "batch_all_cores_lane_steps_per_s": lane_steps / best["batch_all"],
        "c_loop_steps_per_s": c_rate or None,
        "single_lane_steps_per_cpu_s": p.steps / cpu["single"],
        "batch_1core_lane_steps_per_cpu_s": lane_steps / cpu["batch_1"],
        "c_loop_steps_per_cpu_s": c_cpu_rate or None,
    }
    if c_rate:
        out["single_lane_vs_c"] = out["single_lane_steps_per_s"] / c_rate
        out["batch_vs_c"] = out["batch_lane_steps_per_s"] / c_rate
        out["batch_1core_vs_c"] = out["batch_1core_lane_steps_per_s"] / c_rate
        out["batch_all_cores_vs_c"] = out["batch_all_cores_lane_steps_per_s"] / c_rate
        out["single_lane_vs_c_per_cpu_s"] = out["single_lane_steps_per_cpu_s"] / c_cpu_rate
        out["batch_1core_vs_c_per_cpu_s"] = out["batch_1core_lane_steps_per_cpu_s"] / c_cpu_rate
    return out


def numba_cores() -> int:
    """The cores the compiled batch may use."""
    import numba

    return int(numba.config.NUMBA_NUM_THREADS)


def _timed(fn) -> tuple[float, float]:
    """(wall seconds, CPU seconds of this process) of fn()."""
    t0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t0, time.process_time() - c0
