"""What a run, a batch or a map will hold in memory, estimated before it starts, and the limit it must fit.

The figures are per-step and per-lane costs measured with ``tracemalloc`` on this code (numbers below), so a
request that cannot fit is refused at once with its estimate instead of failing (or swapping) an hour later:

* one lane keeping every signal (``simulate.run``): ~640 B a step (20 doubles = 160 B, the growing buffer
  and the metrics' temporaries); streamed (``simulate.run_streaming``): ~2.5 MB whatever the length;
* an operator trace (``trace_file``): its per-step samples, a Python list, 32 B a step;
* a delay trace: its two per-step delay tables, ``channel.TRACE_TABLE_BYTES`` a period step, plus ~0.5 MB of
  temporaries (it is built in blocks); a batch lane holds its own table, 16 B a period step;
* a batch or map lane: its six channel rings and the shifted-RMSE histories, 8 (2 N_f + 2 N_b + 2 (N_f + N_b))
  + 8 (2 N_f + N_b) bytes, plus ~2 kB (its Params, its state and the step's temporaries); 19.4 kB at
  N = 200 (measured 19.4 kB). A network channel adds 64 B per ring slot of its capacity, kept signals
  8 B per kept sample.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass

from . import channel
from .params import ParamError, Params
from .signals import NAMES

RUN_KEPT_BYTES_PER_STEP = 640
STREAM_BYTES = 2_500_000
F_EXT_BYTES_PER_STEP = 32
LANE_OVERHEAD_BYTES = 2_000


def _default_limit() -> int:
    """The smaller of 4 GB and half the physical memory (where the OS tells it)."""
    try:
        phys = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        phys = 8 * 10**9
    return min(4 * 10**9, phys // 2)


DEFAULT_LIMIT = _default_limit()
_UNITS = {"": 1, "K": 10**3, "M": 10**6, "G": 10**9, "T": 10**12}


def parse_size(text: str) -> int:
    """'512M', '4G', '1.5GB', '2e9' -> bytes (decimal units); refused with the allowed form."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([kKmMgGtT]?)[bB]?\s*", str(text))
    value = float(m.group(1)) * _UNITS[m.group(2).upper()] if m else math.nan
    if not (math.isfinite(value) and value >= 1):
        raise ParamError(f"--max-memory={text!r} refused: allowed a size such as 512M, 4G or a number of bytes (>= 1)")
    return int(value)


def fmt(n: float) -> str:
    """Bytes in decimal units, 3 significant digits."""
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:.0f} B"


@dataclass(frozen=True)
class Estimate:
    bytes: int
    what: str  # what it is made of, e.g. "180000000 steps x 20 signals kept"


def _traces(p: Params, lanes: int = 1) -> tuple[int, list[str]]:
    """Bytes and description of the operator trace samples and the delay trace tables of ``lanes`` lanes."""
    total, what = 0, []
    if p.trace_file:
        total += p.steps * F_EXT_BYTES_PER_STEP
        what.append(f"{p.steps} operator-trace samples")
    if p.delay_trace:
        period = channel.trace_period_steps(p.delay_trace, p.dt)
        per = channel.TRACE_TABLE_BYTES if lanes == 1 else 16 * lanes
        total += period * per + 500_000
        what.append(f"a delay-trace table of {period} steps" + (f" per lane ({lanes} lanes)" if lanes > 1 else ""))
    return total, what


def run_estimate(p: Params, keep: bool) -> Estimate:
    """One lane for p.duration_s: every signal kept (``keep``) or streamed."""
    if keep:
        total, what = p.steps * RUN_KEPT_BYTES_PER_STEP, [f"{p.steps} steps x {len(NAMES)} signals kept"]
    else:
        total, what = STREAM_BYTES, ["streamed metrics"]
    extra, more = _traces(p)
    return Estimate(total + extra, ", ".join(what + more))


def lane_bytes(p: Params, n_fwd: int | None = None, n_back: int | None = None) -> int:
    """One batch lane (module doc); ring sizes from the given (largest) delays in steps."""
    nf, nb = n_fwd or p.n_fwd, n_back or p.n_back
    b = 8 * (2 * nf + 2 * nb + 2 * (nf + nb)) + 8 * (2 * nf + nb) + LANE_OVERHEAD_BYTES
    if p.network:
        b += 64 * channel.max_delay_steps(p)
    return b


def batch_estimate(ps: list[Params], keep: int = 0, decimate: int = 10, lanes: int | None = None) -> Estimate:
    """Lanes stepped in lockstep (``run_batch``, ``maps``), ``keep`` signals kept every ``decimate`` steps;
    ``lanes`` lanes like those of ``ps`` (default: ``len(ps)``)."""
    nf, nb = max(p.n_fwd for p in ps), max(p.n_back for p in ps)
    worst = max(ps, key=lambda p: (p.steps, p.network))
    L = len(ps) if lanes is None else lanes
    total = L * lane_bytes(worst, nf, nb) + L * keep * 8 * (-(-worst.steps // decimate))
    extra, more = _traces(worst, L)
    what = [f"{L} lanes x {fmt(lane_bytes(worst, nf, nb))} (delays up to {nf}/{nb} steps)"]
    if keep:
        what.append(f"{keep} signals kept every {decimate} steps")
    return Estimate(total + extra, ", ".join(what + more))


def map_estimate(base: Params, x, y, duration_s: float | None = None) -> Estimate:
    """An nx x ny map (``maps.compute_map``), from the axes' corners (the longest delays, the smallest dt) and
    the cell count, before any cell's Params is built."""
    from .maps import Axis, cell_params

    corners = [
        p
        for row in cell_params(
            base,
            Axis(x.key, x.lo, x.hi, 1 if x.lo == x.hi else 2, x.log),
            Axis(y.key, y.lo, y.hi, 1 if y.lo == y.hi else 2, y.log),
            duration_s,
        )
        for p in row
    ]
    nf, nb = max(p.n_fwd for p in corners), max(p.n_back for p in corners)
    worst = max(corners, key=lambda p: (lane_bytes(p, nf, nb), p.steps))
    cells = x.n * y.n
    per = lane_bytes(worst, nf, nb)
    extra, more = _traces(worst, cells)
    return Estimate(
        cells * per + extra, ", ".join([f"{cells} cells x {fmt(per)} a lane (delays up to {nf}/{nb} steps)"] + more)
    )


def check(est: Estimate, limit: int, what: str, hint: str = "") -> None:
    """Refuse (``ParamError``, one line) what would not fit under ``limit`` bytes, naming the estimate."""
    if est.bytes > limit:
        raise ParamError(
            f"{what} refused: it would hold about {fmt(est.bytes)} ({est.what}), over the memory limit "
            f"{fmt(limit)} (--max-memory){'; ' + hint if hint else ''}"
        )
