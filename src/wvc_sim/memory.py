"""What a run, a batch or a map will hold in memory, estimated before it starts, and the limit it must fit.

The figures are per-step and per-lane costs measured with ``tracemalloc`` on this code (numbers below), so a
request that cannot fit is refused at once with its estimate instead of failing (or swapping) an hour later:

* one lane keeping every signal (``simulate.run``): ~210 B a step (the 20 doubles of the compiled loop's
  output, 160 B, and the metrics' temporaries, ``metrics.trace_sums``); streamed
  (``simulate.run_streaming``): ~1 MB whatever the length (one 4096-step chunk and its metric temporaries);
* an operator trace (``trace_file``): its per-step samples, 8 B a step, and the time axis they are
  interpolated at while they are built, 16 B a step in all;
* a delay trace: its two per-step delay tables, ``channel.TRACE_TABLE_BYTES`` a period step, plus ~0.5 MB of
  temporaries (it is built in blocks); the lanes of a batch share one table;
* a replay (``replay_estimate``): every step since the session began re-run and kept, the ghost ring beside it
  (``realtime.GHOST_WIDTH`` doubles a step), and the recording's own rows;
* a batch or map lane (``batch.run_blocks``): ~2 kB whatever its delays (its Params, ~0.4 kB, its
  coefficient record and its copy in its block, its sums and figures; measured 1.9-2.0 kB); the channel
  rings and metric histories live only while a block runs, one set per worker thread,
  8 BLOCK (4 (N_f + N_b) + 2 N_f + N_b) bytes. A network-channel lane of a batch runs as a single kept run
  (above), one at a time, plus 64 B per slot of its channel's capacity; kept signals 16 B per kept sample
  (the result and its blocks' copy while they run).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass

from . import channel
from .kernel import BLOCK
from .params import ParamError, Params
from .signals import NAMES

RUN_KEPT_BYTES_PER_STEP = 210
STREAM_BYTES = 1_000_000
F_EXT_BYTES_PER_STEP = 16
LANE_BYTES = 2_000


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


def _traces(p: Params) -> tuple[int, list[str]]:
    """Bytes and description of the operator trace samples and the delay trace tables (shared by all lanes)."""
    total, what = 0, []
    if p.trace_file:
        total += p.steps * F_EXT_BYTES_PER_STEP
        what.append(f"{p.steps} operator-trace samples")
    if p.delay_trace:
        period = channel.trace_period_steps(p.delay_trace, p.dt)
        total += period * channel.TRACE_TABLE_BYTES + 500_000
        what.append(f"a delay-trace table of {period} steps")
    return total, what


def run_estimate(p: Params, keep: bool) -> Estimate:
    """One lane for p.duration_s: every signal kept (``keep``) or streamed."""
    if keep:
        total, what = p.steps * RUN_KEPT_BYTES_PER_STEP, [f"{p.steps} steps x {len(NAMES)} signals kept"]
    else:
        total, what = STREAM_BYTES, ["streamed metrics"]
    if p.network:
        total += 64 * channel.max_delay_steps(p)
    extra, more = _traces(p)
    return Estimate(total + extra, ", ".join(what + more))


def replay_estimate(end_step: int) -> Estimate:
    """``wvc-sim replay`` of a recording whose last row is at ``end_step - 1``: the session re-run from step 0 with
    every signal and the ghost ring kept (``realtime.replay_session``), and the recorded rows beside them."""
    from .realtime import GHOST_WIDTH

    per_step = 2 * RUN_KEPT_BYTES_PER_STEP + 8 * GHOST_WIDTH
    return Estimate(end_step * per_step, f"{end_step} steps re-run, every signal and the ghosts kept")


def _lanes(ps: list[Params], L: int, per_lane: int, unit: str) -> tuple[int, list[str]]:
    """L lanes of ``per_lane`` bytes each, the worker threads' rings and one network lane's run at a time."""
    nf, nb = max(p.n_fwd for p in ps), max(p.n_back for p in ps)
    rings = (os.cpu_count() or 1) * 8 * BLOCK * (4 * (nf + nb) + 2 * nf + nb)
    total = L * per_lane + rings
    what = [f"{L} {unit} x {fmt(per_lane)} a lane"]
    net = [p for p in ps if p.network]
    if net:
        worst = max(net, key=lambda p: p.steps)
        total += worst.steps * RUN_KEPT_BYTES_PER_STEP + 64 * channel.max_delay_steps(worst)
        what.append(f"network lanes run one at a time ({worst.steps} steps kept)")
    extra, more = _traces(max(ps, key=lambda p: p.steps))
    return total + extra, what + more


def batch_estimate(ps: list[Params], keep: int = 0, decimate: int = 10, lanes: int | None = None) -> Estimate:
    """Lanes of the compiled batch (``run_batch``), ``keep`` signals kept every ``decimate`` steps;
    ``lanes`` lanes like those of ``ps`` (default: ``len(ps)``)."""
    L = len(ps) if lanes is None else lanes
    steps = max(p.steps for p in ps)
    per = LANE_BYTES + keep * 16 * (-(-steps // decimate))
    total, what = _lanes(ps, L, per, "lanes")
    if keep:
        what.insert(1, f"{keep} signals kept every {decimate} steps")
    return Estimate(total, ", ".join(what))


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
    total, what = _lanes(corners, x.n * y.n, LANE_BYTES, "cells")
    return Estimate(total, ", ".join(what))


def check(est: Estimate, limit: int, what: str, hint: str = "") -> None:
    """Refuse (``ParamError``, one line) what would not fit under ``limit`` bytes, naming the estimate."""
    if est.bytes > limit:
        raise ParamError(
            f"{what} refused: it would hold about {fmt(est.bytes)} ({est.what}), over the memory limit "
            f"{fmt(limit)} (--max-memory){'; ' + hint if hint else ''}"
        )
