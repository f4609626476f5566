"""The files a set-up names (``trace_file``: the operator's force; ``delay_trace``: recorded delays), read and
checked as one explicit step before anything runs: constructing ``Params`` reads no file. The operator's force
table is read here (``load_trace``) and sampled at each step (``trace_samples``); the delay trace by ``channel``.

A missing, unreadable or malformed file is refused with one line naming the field (``ParamError``). The loaders
cache what they read, so the run that follows does not read the files again.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from . import userfiles
from .channel import load_delay_trace
from .params import ParamError, Params


@lru_cache(maxsize=16)
def load_trace(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """A tabulated operator input: CSV rows of (t [s], f_h [N]), increasing t, optional header (read-only arrays).

    A missing file, a folder or an unreadable file is refused with one line (``ParamError``)."""
    text = userfiles.read_text(path, "trace_file", "a CSV file of t [s], f_h [N] rows", userfiles.CAPS["trace_file"])
    rows = []
    for line, rec in userfiles.csv_rows(text, f"trace_file {path}"):  # a refusal names the line, never its content
        if not rec or rec[0].strip().startswith("#"):
            continue
        try:
            rows.append((float(rec[0]), float(rec[1])))
        except (ValueError, IndexError):
            if rows:
                raise ParamError(f"trace_file {path}: line {line} is not t,f_h numbers") from None
    if len(rows) < 2:
        raise ParamError(f"trace_file {path}: needs at least two rows of t,f_h")
    t, f = np.asarray(rows).T
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(f)) and np.all(np.diff(t) > 0)):
        raise ParamError(f"trace_file {path}: t must increase strictly and values be finite")
    t.flags.writeable = f.flags.writeable = False
    return t, f


def trace_samples(p: Params, steps: int, trace: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray | None:
    """The operator's tabulated force at each step (linear interpolation, held at the ends), an array of 8 B a
    step (what the compiled loops read), or None."""
    if trace is None and p.trace_file:
        trace = load_trace(p.trace_file)
    if trace is None:
        return None
    t = np.arange(steps) * p.dt
    return np.interp(t, trace[0], trace[1])


def check_files(p: Params) -> Params:
    """Read every file p names now (``ParamError`` naming the field if one cannot be used); returns p."""
    if p.delay_trace:
        load_delay_trace(p.delay_trace)
    if p.trace_file:
        load_trace(p.trace_file)
    return p
