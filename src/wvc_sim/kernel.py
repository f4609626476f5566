"""The compiled stepping loops: ``pipeline.tick`` and the structure laws, compiled by numba into the one loop
every run steps through (single runs, batches, maps with mixed delays, ghosts and the live 1 kHz lane).

The equations have one source, the plain Python of ``pipeline`` and ``structures``; this module only compiles
those same functions (``numba.njit`` of each) and writes the loops around them: FIFO rings of each lane's own
delays (so lanes of one batch may differ in their delays, structure and duration), the divergence test, and
the metrics' running sums (``metrics.SUMS``, the sums ``metrics.from_trace`` takes from a full trace).

The structure is a run-time number (``SID``), the coefficients a run-time record (``pipeline.COEFF_DTYPE``),
so each loop is compiled once for every structure and parameter value: a live structure or parameter switch
never compiles. Compiled code is cached on disk (``cache=True``, next to the package's bytecode, or in
``NUMBA_CACHE_DIR``), so a fresh process loads it instead of compiling; ``warm()`` loads (or compiles) every
loop before a real-time loop starts. Batches run their lanes in parallel over the cores (``prange``).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numba
import numpy as np
from numba import njit, prange

from . import channel, pipeline
from .metrics import SUMS, Sums
from .signals import NAMES
from .structures import REGISTRY

BLOWUP = 1e12
"""|f_md| past this counts as non-finite: the run has blown up (``simulate.divergence_reason``)."""
SID = {name: i for i, name in enumerate(REGISTRY)}
"""The run-time structure number of each structure (REGISTRY order)."""
N_SIG = len(NAMES)

_FILES = (
    "pipeline.py",
    "kernel.py",
    "channel.py",
    "signals.py",
    "structures/outputs.py",
    *(f"structures/{n}.py" for n in REGISTRY),
)
_SOURCE = hashlib.sha1(b"".join((Path(__file__).parent / f).read_bytes() for f in _FILES)).hexdigest()[:10]
"""A hash of the equations' and loops' sources: in the compiled functions' names, so that the disk cache (which
watches only this file) never serves a loop compiled from other equations."""


_OPTS = {"error_model": "numpy", "inline": "always"}
_INLINE = {**_OPTS, "inline": "always"}
"""Compiled as numpy arithmetic (a division by zero gives inf/NaN, no exception check per division), and every
step's functions inlined into the loop."""
_initial_state = njit(pipeline.initial_state)


def _column_store(name: str, n: int):
    """``name(a, i, t)``: a[:, i] = t for an n-tuple t, as one unpacking assignment (straight stores; a loop
    over a tuple's index is ~3x slower)."""
    targets = ", ".join(f"a[{q}, i]" for q in range(n))
    ns: dict = {}
    exec(compile(f"def {name}(a, i, t):\n    {targets} = t\n", f"<{__name__}.{name}>", "exec"), ns)
    return njit(**_OPTS)(ns[name])


def _record_reader(name: str):
    """``name(r)``: the coefficients record r (a row of ``pipeline.COEFF_DTYPE``) as a ``pipeline.Coefficients``
    tuple, so that a loop holds them as values (loaded once, not re-read from memory at every step)."""
    fields = ", ".join(f"r.{f}" for f in pipeline.Coefficients._fields)
    ns: dict = {"Coefficients": pipeline.Coefficients}
    exec(compile(f"def {name}(r):\n    return Coefficients({fields})\n", f"<{__name__}.{name}>", "exec"), ns)
    return njit(**_OPTS)(ns[name])


_as_values = _record_reader("_as_values")
_store = _column_store("_store", N_SIG)
"""Rows are stored signal-major, (signals, steps): each signal's trace is contiguous for the metrics and plots."""
_store_sums = _column_store("_store_sums", len(SUMS))


@njit(**_OPTS)
def _force(f_ext, k):
    """The tabulated operator force at step k (held after its end; 0 without a table)."""
    n = f_ext.shape[0]
    if k < n:
        return f_ext[k]
    return f_ext[n - 1] if n else 0.0


@njit(**_OPTS)
def _ok(row, limit):
    return -limit <= row.f_s <= limit and -BLOWUP < row.f_md < BLOWUP


def _fifo_step(c, x, rings, i_f, i_b, i_r, k, f_ext):
    """Step k over the FIFO rings: read the packets of slots (i_f, i_b, i_r), tick, write the sent ones there.

    rings: (6, >= nf + nb) slots: forward 1-2 (nf long), backward 1-2 (nb), histories h_m, h_s (nf + nb)."""
    rx = pipeline.Packets(rings[0, i_f], rings[1, i_f], rings[2, i_b], rings[3, i_b], rings[4, i_r], rings[5, i_r])
    x, tx, row = tick(c, x, rx, k * c.dt, _force(f_ext, k))  # noqa: F821 (bound per structure)
    rings[0, i_f], rings[1, i_f], rings[2, i_b], rings[3, i_b] = tx.f1, tx.f2, tx.b1, tx.b2
    rings[4, i_r], rings[5, i_r] = tx.h_m, tx.h_s
    return x, row


def advance_lane(c, x, rings, nf, nb, k, j, n, f_ext, rows, limit):
    """One lane (the offline run, the live lane, a ghost): up to n steps from step k, state x, over the FIFO
    rings (``_fifo_step``) at phase j = k - k0; column i of ``rows`` (signals x steps) <- step k + i. Stops
    after a step whose |f_s| passes ``limit`` or whose f_md is not finite. Returns (steps done, next k, state,
    diverged)."""
    nr = nf + nb
    i_f, i_b, i_r = j % nf, j % nb, j % nr
    for i in range(n):
        x, row = _fifo_step(c, x, rings, i_f, i_b, i_r, k, f_ext)
        _store(rows, i, row)
        k += 1
        i_f = 0 if i_f + 1 == nf else i_f + 1
        i_b = 0 if i_b + 1 == nb else i_b + 1
        i_r = 0 if i_r + 1 == nr else i_r + 1
        if not _ok(row, limit):
            return i + 1, k, x, True
    return n, k, x, False


_limit_wave = njit(**_OPTS)(channel.limit_wave)
_draw = channel.draw


@njit(**_OPTS)
def _receive(h, arr, held, slot, lim, dt):
    """The newest packet that arrived at ``slot``, if newer than the one held, becomes the held one; the slot
    empties. Returns (value 1, through the wave energy limiter if ``lim``, value 2)."""
    s = arr[slot]
    if s > held.last:
        cap = arr.shape[0]
        j = s % cap
        held.last, held.v1, held.v2, held.vS = s, h[0, j], h[1, j], h[2, j]
    arr[slot] = channel.EMPTY
    v1 = held.v1
    if lim:
        v1, held.rel = _limit_wave(v1, held.rel, held.vS, dt)
    return v1, held.v2


@njit(**_OPTS)
def _send(h, arr, held, link, tab, slot, k, v1, v2, dt):
    """Packet k (v1, v2, the cumulative primary-wave energy) into the sender's history; its arrival slot."""
    held.sent = held.sent + 0.5 * dt * v1 * v1
    h[0, slot], h[1, slot], h[2, slot] = v1, v2, held.sent
    a = _draw(link, tab, k)
    if a >= 0:
        arr[a % arr.shape[0]] = k


def advance_net(
    c, x, rings, nf, nb, k, j, n, f_ext, rows, limit, lim, fh, farr, fheld, flink, ftab, bh, barr, bheld, blink, btab
):
    """``advance_lane`` over the network channel (``channel`` module doc): per-packet delay and loss, newest
    packet kept, hold when nothing new, the wave energy limiter on the primary waves if ``lim``. Each direction:
    the sender's history h, arrival slots arr, the receiver's held record, the link record and its trace table
    (``channel.Side``, ``channel.Link``); histories h_m, h_s stay rings 4-5 of one nominal round trip."""
    nr = nf + nb
    i_r = j % nr
    cap = farr.shape[0]
    dt = c.dt
    F, B = fheld[0], bheld[0]
    FL, BL = flink[0], blink[0]
    for i in range(n):
        slot = k % cap
        rf1, rf2 = _receive(fh, farr, F, slot, lim, dt)
        rb1, rb2 = _receive(bh, barr, B, slot, lim, dt)
        rx = pipeline.Packets(rf1, rf2, rb1, rb2, rings[4, i_r], rings[5, i_r])
        x, tx, row = tick(c, x, rx, k * dt, _force(f_ext, k))  # noqa: F821 (bound per structure)
        rings[4, i_r], rings[5, i_r] = tx.h_m, tx.h_s
        _send(fh, farr, F, FL, ftab, slot, k, tx.f1, tx.f2, dt)
        _send(bh, barr, B, BL, btab, slot, k, tx.b1, tx.b2, dt)
        _store(rows, i, row)
        k += 1
        i_r = 0 if i_r + 1 == nr else i_r + 1
        if not _ok(row, limit):
            return i + 1, k, x, True
    return n, k, x, False


@njit(**_OPTS)
def _add_sample(a, row, k, k_p, dt, hv, hx, hf, iv, jf):
    """The running sums a (``metrics.Sums``) with step k's row added (``metrics`` module doc; E_sc by Eq. 30 as
    ``metrics.scaling_power``), given the
    histories of the last len(hv) = N_fwd steps of xm_dot and x_m and of the last len(hf) = N_back steps of f_s
    (the shifts); slot iv of hv, hx and jf of hf hold step k - N_fwd and k - N_back (k mod the lengths)."""
    nf, nb = hv.shape[0], hf.shape[0]
    xsdd = row.xsd_dot
    s_ev, s_ex, s_vnd, s_vdd, n_v = a.s_ev, a.s_ex, a.s_vnd, a.s_vdd, a.n_v
    s_ef, s_fnd, s_fdd, n_f = a.s_ef, a.s_fnd, a.s_fdd, a.n_f
    if k >= nf:
        dv = hv[iv]
        ev = xsdd - k_p * dv
        ex = row.x_sd - k_p * hx[iv]
        s_ev += ev * ev
        s_ex += ex * ex
        s_vnd += xsdd * dv
        s_vdd += dv * dv
        n_v += 1.0
    if k >= nb:
        df = hf[jf]
        ef = row.f_md - df
        s_ef += ef * ef
        s_fnd += row.fp_md * df
        s_fdd += df * df
        n_f += 1.0
    hv[iv], hx[iv], hf[jf] = row.xm_dot, row.x_m, row.f_s
    E_sc = a.E_sc + dt * row.xm_dot * (row.fp_md - k_p * row.f_md)
    return Sums(
        n_v=n_v,
        n_f=n_f,
        s_ev=s_ev,
        s_ex=s_ex,
        s_ef=s_ef,
        s_vnd=s_vnd,
        s_vdd=s_vdd,
        s_fnd=s_fnd,
        s_fdd=s_fdd,
        peak_fs=max(a.peak_fs, abs(row.f_s)),
        min_ech=min(a.min_ech, row.E_ch),
        E_m=row.E_m,
        E_s=row.E_s,
        E_ch=row.E_ch,
        E_sc=E_sc,
        min_esc=min(a.min_esc, E_sc),
        steps=a.steps + 1.0,
    )


def _lane_run(c, nf, nb, sf, sb, steps, f_ext, limit, keep, decimate, kept, sums, lane):
    """One batch lane from rest for ``steps`` steps: metric sums (shifts sf, sb) into column ``lane`` of sums
    (SUMS x lanes), kept signals (every ``decimate``-th step; NaN after a divergence) into kept (signals x
    samples). Returns the diverging step, or -1. The sums stay in registers (a Sums tuple) while it runs.

    ``keep=None`` (nothing kept) compiles a loop without the keeping branches (numba prunes a branch on an
    argument that is None): the row's signals that no metric reads are then never computed (5-12 % faster)."""
    c = _as_values(c)
    rings = np.zeros((6, nf + nb))
    hv, hx, hf = np.zeros(sf), np.zeros(sf), np.zeros(sb)
    x = _initial_state(c)
    acc = Sums(
        n_v=0.0,
        n_f=0.0,
        s_ev=0.0,
        s_ex=0.0,
        s_ef=0.0,
        s_vnd=0.0,
        s_vdd=0.0,
        s_fnd=0.0,
        s_fdd=0.0,
        peak_fs=0.0,
        min_ech=np.inf,
        E_m=c.E_m0,
        E_s=c.E_s0,
        E_ch=0.0,
        E_sc=0.0,
        min_esc=np.inf,
        steps=0.0,
    )
    nr = nf + nb
    i_f = i_b = i_r = iv = jf = 0
    out = -1
    for k in range(steps):
        x, row = _fifo_step(c, x, rings, i_f, i_b, i_r, k, f_ext)
        acc = _add_sample(acc, row, k, c.k_p, c.dt, hv, hx, hf, iv, jf)
        if keep is not None and k % decimate == 0:
            for q in range(keep.shape[0]):
                kept[q, k // decimate] = row[keep[q]]
        if not _ok(row, limit):
            if keep is not None:
                kept[:, k // decimate + 1 :] = np.nan
            out = k
            break
        i_f = 0 if i_f + 1 == nf else i_f + 1
        i_b = 0 if i_b + 1 == nb else i_b + 1
        i_r = 0 if i_r + 1 == nr else i_r + 1
        iv = 0 if iv + 1 == sf else iv + 1
        jf = 0 if jf + 1 == sb else jf + 1
    _store_sums(sums, lane, acc)
    return out


def run_lanes(cs, nf, nb, sf, sb, steps, f_ext, limit, keep, decimate, kept, sums, dstep):
    """Many lanes from rest, in parallel over the cores: lane l has coefficients cs[l], delays nf[l], nb[l],
    metric shifts sf[l], sb[l], steps[l] steps and force limit limit[l] (``_lane_run``); sums: (SUMS x lanes),
    dstep: the diverging steps (-1: never), kept: (signals, lanes, samples); keep: the kept signals' indices,
    or None for none."""
    for l in prange(cs.shape[0]):
        dstep[l] = _lane_run(
            cs[l], nf[l], nb[l], sf[l], sb[l], steps[l], f_ext, limit[l], keep, decimate, kept[:, l], sums, l
        )


def set_threads(workers: int) -> None:
    """Use up to ``workers`` threads (at most the cores numba found) for ``run_lanes``."""
    numba.set_num_threads(max(1, min(int(workers), numba.config.NUMBA_NUM_THREADS)))


LANE_CHUNK = 16
"""Lanes a thread of ``run_lanes`` takes at a time (``numba.parallel_chunksize``): threads that finish early, or
whose core another process holds, take fewer chunks, where numba's default of one equal share per thread waits
for the slowest (both cores: 1.48 -> 1.62x the C loop on a loaded machine, ``docs/performance.md``)."""


_LOOPS = (  # (function, njit options), each bound to the ones before it
    (_fifo_step, _OPTS),
    (advance_lane, {"error_model": "numpy", "cache": True}),
    (advance_net, {"error_model": "numpy", "cache": True}),
    (_lane_run, {"error_model": "numpy"}),  # a call of the parallel loop (inlined, it defeats numba's parfors)
    (run_lanes, {"error_model": "numpy", "cache": True, "parallel": True, "nogil": True}),  # see maps.load_plotting
)
_BUILT: dict[str, SimpleNamespace] = {}


def loops(structure: str) -> SimpleNamespace:
    """The compiled loops of one structure: ``tick`` with its laws bound, ``advance_lane`` and ``run_lanes``
    (each compiled on its first call, or loaded from the disk cache)."""
    ns = _BUILT.get(structure)
    if ns is None:
        law = REGISTRY[structure]
        tag = f"{structure}_{_SOURCE}"
        g = {"master": njit(**_INLINE)(law.master), "slave": njit(**_INLINE)(law.slave)}
        g["tick"] = njit(**_INLINE)(pipeline.with_globals(pipeline.tick, tag, **g))
        for fn, opts in _LOOPS:
            g[fn.__name__] = njit(**opts)(pipeline.with_globals(fn, tag, **g))
        ns = _BUILT[structure] = SimpleNamespace(**g)
    return ns


def warm(structures=tuple(REGISTRY), batch: bool = True, say=None, spread: bool = True) -> float:
    """Load (or, the first time on this machine, compile) the loops of ``structures`` with the argument types
    the runs use, so that no run compiles afterwards; ``batch=False``: the one-lane loops only, constant and
    network channel (what the live lane and its ghosts use). ``say(text)`` hears what is happening when
    something has to be compiled. When several structures are not on disk yet (a cold cache) and the machine
    has more than one core, a second process compiles every other one of them into the disk cache meanwhile
    (``spread``), and this one then loads them. Returns the seconds it took."""
    t0 = time.perf_counter()
    cold = [s for s in structures if not _on_disk(s, batch)]
    if cold and say is not None:
        say("compiling the simulation loops for this machine (once; cached on disk for later starts) ...")
    helper, theirs = None, []
    if spread and len(cold) > 1 and (os.cpu_count() or 1) > 1:
        theirs = cold[1::2]
        code = f"from wvc_sim import kernel; kernel.warm({tuple(theirs)!r}, batch={batch!r}, spread=False)"
        helper = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL)
    for structure in structures:
        if structure not in theirs:
            _warm_one(structure, batch)
    if helper is not None:
        try:
            helper.wait(timeout=HELPER_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            helper.kill()
            helper.wait()
    for structure in theirs:  # from the disk cache, or compiled here if the helper failed
        _warm_one(structure, batch)
    wall = time.perf_counter() - t0
    if cold and say is not None:
        say(f"compiled loops ready in {wall:.1f} s")
    return wall


def _on_disk(structure: str, batch: bool) -> bool:
    """Whether the disk cache has an index for each of the structure's cached loops (``warm``'s guess of a
    cold cache; a stale entry is still recompiled when loaded)."""
    ns = loops(structure)
    names = [fn.__name__ for fn, opts in _LOOPS if opts.get("cache") and (batch or fn is not run_lanes)]
    return all(os.path.exists(getattr(ns, name)._cache._cache_file._index_path) for name in names)


HELPER_TIMEOUT_S = 600.0
"""How long ``warm`` waits for its helper process (it compiles a few loops: ~1-2 s each)."""


def _warm_one(structure: str, batch: bool) -> None:
    """Load or compile one structure's loops (``warm``)."""
    from .params import Params
    from .simulate import Lane, run_batch

    p = Params(structure=structure, duration_s=0.01)
    Lane(p).advance(2)
    Lane(p.replace(jitter_model="uniform")).advance(2)
    if batch:
        run_batch([p])
        run_batch([p], keep=("f_s",))


def signatures() -> int:
    """How many compiled specialisations the loops of this process hold (grows by one per compilation or
    cache load): a test that nothing compiles on the real-time path compares it before and after."""
    return sum(
        len(getattr(ns, fn.__name__).signatures) for ns in _BUILT.values() for fn, opts in _LOOPS if opts.get("cache")
    )
