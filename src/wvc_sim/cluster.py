"""Lanes on a Dask cluster: a batch cut into chunks of lanes, each chunk one task running the same compiled batch
(``batch.lane_metrics``) on a worker, the results put back in the order of the lanes.

Every lane is independent of the others (its own delay rings, state and sums), so a chunk's lanes give on a
worker exactly what they give inside one big batch: the cluster's result equals the single-machine run bit for
bit. Optional: ``pip install 'wvc-sim[dask]'`` (``dask[distributed]``); the workers need wvc-sim installed (the
same version) and load its compiled loops from their own disk cache (or compile them once, on their first task).
docs/cluster.md says how to start a scheduler and workers and point ``wvc-sim map --scheduler`` at it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .params import ParamError, Params

CHUNK_LANES = 1000
"""Lanes per task: 1000 lanes of 10 s are 1e7 lane-steps, a fraction of a second of a core but large next to a
task's overhead (of the order of a millisecond), and small enough to spread 10 000 lanes over 10 workers."""


CONNECT_TIMEOUT_S = 5


def client_for(scheduler: Any):
    """A ``distributed.Client`` for a scheduler address (``tcp://host:8786``), or the given Client as is.

    Dask missing, or no scheduler answering at the address, is refused with one line (ParamError)."""
    try:
        from distributed import Client
    except ImportError:
        raise ParamError(
            "--scheduler needs Dask: pip install 'wvc-sim[dask]' (dask[distributed]) on this machine and the workers"
        ) from None
    if isinstance(scheduler, Client):
        return scheduler
    if not isinstance(scheduler, str) or not scheduler.strip():
        raise ParamError(f"scheduler={scheduler!r} refused: allowed a Dask scheduler address such as tcp://host:8786")
    try:
        return Client(scheduler.strip(), timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError) as e:
        raise ParamError(f"scheduler={scheduler!r}: no Dask scheduler answered ({e})") from None


def _chunk(local, ps, f_ext, keep_idx, decimate, n_keep):
    """One task: the lanes' metrics, diverging steps and kept signals (what ``local`` fills in)."""
    kept = np.zeros((len(keep_idx), len(ps), n_keep))
    met, dstep = local(ps, 1, f_ext, keep_idx, decimate, kept)
    return met, dstep, kept


def lane_metrics(
    local: Callable,
    ps: Sequence[Params],
    scheduler: Any,
    f_ext: np.ndarray,
    keep_idx: np.ndarray,
    decimate: int,
    kept: np.ndarray,
    chunk: int = CHUNK_LANES,
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """``local`` (``batch.lane_metrics``: ``local(ps, workers, f_ext, keep_idx, decimate, kept)``) with the lanes'
    chunks run as tasks on the cluster at ``scheduler``."""
    ps = list(ps)
    if not (isinstance(chunk, int) and chunk >= 1):
        raise ParamError(f"chunk={chunk!r} refused: allowed a whole number >= 1")
    client = client_for(scheduler)
    try:
        starts = range(0, len(ps), chunk)
        f_ext_f = client.scatter(f_ext, broadcast=True) if f_ext.size else f_ext
        futures = [
            client.submit(_chunk, local, ps[s : s + chunk], f_ext_f, keep_idx, decimate, kept.shape[2], pure=False)
            for s in starts
        ]
        parts = client.gather(futures)
    finally:
        if client is not scheduler:
            client.close()
    met: dict[str, np.ndarray] = {}
    for key in parts[0][0]:
        met[key] = np.concatenate([np.asarray(m[key]) for m, _, _ in parts])
    dstep = np.concatenate([d for _, d, _ in parts])
    for s, (_, _, k) in zip(starts, parts):
        kept[:, s : s + k.shape[1]] = k
    return met, dstep
