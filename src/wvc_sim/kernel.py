"""The compiled stepping loops: ``pipeline.tick`` and the structure laws, compiled by numba into the one loop
every run steps through (single runs, batches, maps with mixed delays, ghosts and the live 1 kHz lane).

The equations have one source, the plain Python of ``pipeline`` and ``structures``; this module only compiles
those same functions (``numba.njit`` of each) and writes the loops around them: FIFO rings of each lane's own
delays (so lanes of one batch may differ in their delays, structure and duration), the divergence test
(``stability``'s rule: the force limit, energy beyond the allowance, growth), and the metrics' running sums
(``metrics.SUMS``, the sums ``metrics.from_trace`` takes from a full trace).

The structure is a run-time number (``SID``), the coefficients a run-time record (``pipeline.COEFF_DTYPE``),
so each loop is compiled once for every structure and parameter value: a live structure or parameter switch
never compiles. Compiled code is cached on disk (``cache=True``, next to the package's bytecode, or in
``NUMBA_CACHE_DIR``), so a fresh process loads it instead of compiling; ``warm()`` loads (or compiles) every
loop before a real-time loop starts.

A batch runs its lanes in blocks of ``BLOCK`` that share their delays and duration, in lockstep (step k of
every lane of the block, then step k + 1), the blocks in parallel over the cores (``prange``). The laws' ``exp``
and ``sin`` are ``vecmath``'s inline arithmetic, not calls into libm, so a step over a block's lanes compiles
to vector instructions, ``VECTOR_WIDTH`` lanes at a time (``_block_run``; docs/performance.md).
"""

from __future__ import annotations

import hashlib
import itertools
import os
import subprocess
import sys
import tempfile
import threading
import time
import types
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import llvmlite.binding as llvm
import numba
import numpy as np
from numba import njit, prange
from numba.core.codegen import get_host_cpu_features
from numba.core.compiler import CompilerBase, DefaultPassBuilder

from . import channel, pipeline, stability, vecmath
from .metrics import SUMS, Sums
from .signals import NAMES
from .structures import REGISTRY

BLOWUP = stability.BLOWUP
"""|f_md| past this counts as non-finite: the run has blown up (``stability.limit_reason``)."""
SID = {name: i for i, name in enumerate(REGISTRY)}
"""The run-time structure number of each structure (REGISTRY order)."""
N_SIG = len(NAMES)


def sources(module: Path = Path(__file__)) -> list[Path]:
    """``module`` and every wvc_sim module it imports at module level, transitively: what the compiled loops are
    built from (``pipeline``, the structures, ``vecmath``, ``channel``, ``stability``, ``metrics``' ``Sums``
    layout, ``params``, ...), read from the code's own import statements (``ast``), not a hand-kept list."""
    package = Path(__file__).parent
    seen: dict[Path, None] = {}
    todo = [module.resolve()]
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen[f] = None
        todo.extend(_imports(f, package.resolve()))
    return sorted(seen, key=lambda f: f.relative_to(package.resolve()).as_posix())


def _imports(f: Path, package: Path) -> list[Path]:
    """The package's module files that ``f`` imports at module level (relative or ``wvc_sim.`` imports; those in
    functions are left out: a compiled loop sees only its module's globals)."""
    import ast

    here = f.parent.relative_to(package).parts  # f's package, within wvc_sim
    found = []
    for node in _module_level(ast.parse(f.read_bytes(), str(f)).body):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - node.level + 1]
            elif node.module and node.module.split(".")[0] == "wvc_sim":
                base = ()
            else:
                continue
            mod = (*base, *(node.module.split(".") if node.module else ()))
            if node.module and not node.level:
                mod = mod[1:]  # wvc_sim.x.y -> x, y
            found.append(mod)
            found.extend((*mod, alias.name) for alias in node.names)  # ``from . import channel``: a module
        elif isinstance(node, ast.Import):
            found.extend(tuple(a.name.split(".")[1:]) for a in node.names if a.name.split(".")[0] == "wvc_sim")
    out = []
    for parts in found:
        for candidate in (package.joinpath(*parts).with_suffix(".py"), package.joinpath(*parts, "__init__.py")):
            if parts and candidate.is_file():
                out.append(candidate)
    return out


def _module_level(body: list) -> list:
    """The statements run when a module is imported: its body, into ``if``/``try`` blocks, not into functions or
    classes."""
    import ast

    out = []
    for node in body:
        out.append(node)
        if isinstance(node, (ast.If, ast.Try)):
            out.extend(_module_level(node.body + node.orelse + getattr(node, "finalbody", [])))
            for h in getattr(node, "handlers", []):
                out.extend(_module_level(h.body))
    return out


_SOURCE = hashlib.sha1(
    b"".join(
        f.relative_to(Path(__file__).parent.resolve()).as_posix().encode() + b"\0" + f.read_bytes() for f in sources()
    )
).hexdigest()[:10]
"""A hash of every module the loops are built from (``sources``): in the compiled functions' names, so that the
disk cache (which watches only this file) never serves a loop compiled from other code: a changed equation, layout
or field order gives other names, and the old entries are never looked up."""


_OPTS = {"error_model": "numpy", "inline": "always"}
"""Compiled as numpy arithmetic (a division by zero gives inf/NaN, no exception check per division), and every
step's functions inlined into the loop."""
_initial_state = njit(pipeline.initial_state)


def _column_store(name: str, n: int, stride: int | None = None):
    """``name(a, i, t)``: column i of a <- the n-tuple t, as one unpacking assignment (straight stores, which
    compile to faster code than a loop over the tuple's index: docs/performance.md). a: (n, columns), or with
    ``stride`` a flat array whose row q starts at q * stride (a compile-time stride: see ``_block_run``)."""
    targets = ", ".join(f"a[{q}, i]" if stride is None else f"a[{q * stride} + i]" for q in range(n))
    ns: dict = {}
    exec(compile(f"def {name}(a, i, t):\n    {targets} = t\n", f"<{__name__}.{name}>", "exec"), ns)
    return njit(**_OPTS)(ns[name])


def _column_reader(name: str, record, stride: int):
    """``name(a, i)``: column i of the flat array a (row q from q * stride on) as the named tuple ``record``."""
    fields = ", ".join(f"a[{q * stride} + i]" for q in range(len(record._fields)))
    ns: dict = {record.__name__: record}
    exec(compile(f"def {name}(a, i):\n    return {record.__name__}({fields})\n", f"<{__name__}.{name}>", "exec"), ns)
    return njit(**_OPTS)(ns[name])


BLOCK = 16
"""Lanes of one block (``_block_run``), the row stride of its flat arrays: four vectors of four lanes (AVX2) or
two of eight (AVX-512) at a time, their rings and histories in cache."""
N_STATE = len(pipeline.STATE)
N_COEFF = len(pipeline.COEFF_DTYPE)
LANE_FIELDS = ("nf", "nb", "sf", "sb", "steps")
"""What the lanes of one block share: forward and backward delays, metric shifts (``metrics.shift_steps``), steps."""
BLOCK_DTYPE = np.dtype([(name, np.int64) for name in (*LANE_FIELDS, "lanes")])
"""One block of ``run_lanes``: its lanes' shared ``LANE_FIELDS`` and how many lanes it holds (the rest of its
``BLOCK`` columns are padding)."""
_store = _column_store("_store", N_SIG)
"""Rows are stored signal-major, (signals, steps): each signal's trace is contiguous for the metrics and plots."""
_store_state = _column_store("_store_state", N_STATE, BLOCK)
_store_sums = _column_store("_store_sums", len(SUMS), BLOCK)
_store_watch = _column_store("_store_watch", len(stability.WATCH), BLOCK)
_coefficients = _column_reader("_coefficients", pipeline.Coefficients, BLOCK)
_state = _column_reader("_state", pipeline.State, BLOCK)
_sums = _column_reader("_sums", Sums, BLOCK)
_watch_row = _column_reader("_watch_row", stability.Watch, BLOCK)


@njit(**_OPTS)
def _no_sums(c):
    """The running sums before the first step."""
    return Sums(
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
        min_em=np.inf,
        min_es=np.inf,
        steps=0.0,
    )


@njit(**_OPTS)
def _force(f_ext, k):
    """The tabulated operator force at step k (held after its end; 0 without a table)."""
    n = f_ext.shape[0]
    if k < n:
        return f_ext[k]
    return f_ext[n - 1] if n else 0.0


_watch = njit(**_OPTS)(stability.step)
"""The divergence test after each step (``stability.step``): (the lane's new ``Watch``, its code; 0: none)."""
_start = njit(**_OPTS)(stability.start)
_window_steps = njit(**_OPTS)(stability.window_steps)


def _fifo_step(c, x, rings, i_f, i_b, i_r, k, f_ext):
    """Step k over the FIFO rings: read the packets of slots (i_f, i_b, i_r), tick, write the sent ones there.

    rings: (6, >= nf + nb) slots: forward 1-2 (nf long), backward 1-2 (nb), histories h_m, h_s (nf + nb)."""
    rx = pipeline.Packets(rings[0, i_f], rings[1, i_f], rings[2, i_b], rings[3, i_b], rings[4, i_r], rings[5, i_r])
    x, tx, row = tick(c, x, rx, k * c.dt, _force(f_ext, k))  # noqa: F821 (bound per structure)
    rings[0, i_f], rings[1, i_f], rings[2, i_b], rings[3, i_b] = tx.f1, tx.f2, tx.b1, tx.b2
    rings[4, i_r], rings[5, i_r] = tx.h_m, tx.h_s
    return x, row


def advance_lane(c, x, w, rings, nf, nb, k, j, n, f_ext, rows, limit):
    """One lane (the offline run, the live lane, a ghost): up to n steps from step k, state x, watch w
    (``stability.Watch``), over the FIFO rings (``_fifo_step``) at phase j = k - k0; column i of ``rows``
    (signals x steps) <- step k + i. Stops after a step that counts as unstable (``stability.step``, force
    limit ``limit``). Returns (steps done, next k, state, watch, the stopping step's code or 0)."""
    nr = nf + nb
    i_f, i_b, i_r = j % nf, j % nb, j % nr
    for i in range(n):
        x, row = _fifo_step(c, x, rings, i_f, i_b, i_r, k, f_ext)
        _store(rows, i, row)
        k += 1
        i_f = 0 if i_f + 1 == nf else i_f + 1
        i_b = 0 if i_b + 1 == nb else i_b + 1
        i_r = 0 if i_r + 1 == nr else i_r + 1
        w, code = _watch(w, row, limit)
        if code:
            return i + 1, k, x, w, code
    return n, k, x, w, 0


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
    c, x, w, rings, nf, nb, k, j, n, f_ext, rows, limit, lim, fh, farr, fheld, flink, ftab, bh, barr, bheld, blink, btab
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
        w, code = _watch(w, row, limit)
        if code:
            return i + 1, k, x, w, code
    return n, k, x, w, 0


@njit(**_OPTS)
def _add_sample(a, row, k, k_p, dt, nf, nb, dv, dx, df):
    """The running sums a (``metrics.Sums``) with step k's row added (``metrics`` module doc; E_sc by Eq. 30 as
    ``metrics.scaling_power``), given xm_dot and x_m of step k - nf (dv, dx; nf = N_fwd) and f_s of step
    k - nb (df; nb = N_back): the shifts, read from the lane's histories before this step is written there."""
    xsdd = row.xsd_dot
    s_ev, s_ex, s_vnd, s_vdd, n_v = a.s_ev, a.s_ex, a.s_vnd, a.s_vdd, a.n_v
    s_ef, s_fnd, s_fdd, n_f = a.s_ef, a.s_fnd, a.s_fdd, a.n_f
    if k >= nf:
        ev = xsdd - k_p * dv
        ex = row.x_sd - k_p * dx
        s_ev += ev * ev
        s_ex += ex * ex
        s_vnd += xsdd * dv
        s_vdd += dv * dv
        n_v += 1.0
    if k >= nb:
        ef = row.f_md - df
        s_ef += ef * ef
        s_fnd += row.fp_md * df
        s_fdd += df * df
        n_f += 1.0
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
        min_em=min(a.min_em, row.E_m),
        min_es=min(a.min_es, row.E_s),
        steps=a.steps + 1.0,
    )


def _block_run(
    C, n, nf, nb, sf, sb, steps, f_ext, limit, allow, keep, decimate, kept, sums, dstep,
    X, WT, f1, f2, b1, b2, hm, hs, hv, hx, hf, alive,
):  # fmt: skip
    """The first n lanes of a block, which share their delays (nf, nb), metric shifts (sf, sb) and steps, from
    rest in lockstep: step k of every lane, then step k + 1. C: the lanes' coefficients (``COEFF_DTYPE`` fields
    x BLOCK, flat); out: metric sums (SUMS x BLOCK, flat), the diverging steps (-1: never), kept signals (kept x lanes x
    samples, every ``decimate``-th step; NaN after a divergence); limit, allow: the lanes' force limits and
    ``stability.allowance``; work arrays: X the states, WT their watches (``stability``), alive (lanes), the
    FIFO rings f1, f2 (nf x lanes), b1, b2 (nb), hm, hs (nf + nb) and the metrics' histories hv, hx (sf), hf (sb).

    A step over the lanes is a loop over contiguous columns without a call in it (``vecmath``'s exp and sin are
    inline arithmetic), which the compiler vectorises if it can tell that no store of one lane feeds a load of
    another: C, X and sums are flat, row q at q * BLOCK (``_column_reader``: a compile-time distance), each ring
    is an array of its own whose one slot per step is read, then written, and the arrays never overlap
    (``_NoAlias``). A lane that diverged steps on unseen: its sums and dstep stay as they were at its diverging
    step.
    ``keep=None`` (nothing kept) compiles a loop without the keeping branches (numba prunes a branch on an
    argument that is None): the row's signals that no metric reads are then never computed."""
    length = float(_window_steps(nf, nb, _coefficients(C, 0).dt))
    for l in range(n):
        c = _coefficients(C, l)
        _store_state(X, l, _initial_state(c))
        _store_watch(WT, l, _start(0.0, c.E_m0, c.E_s0, allow[l], length))
        _store_sums(sums, l, _no_sums(c))
        dstep[l] = -1
        alive[l] = True
    nr = nf + nb
    i_f = i_b = i_r = iv = jf = 0
    for k in range(steps):
        for l in range(n):
            c = _coefficients(C, l)
            rx = pipeline.Packets(f1[i_f, l], f2[i_f, l], b1[i_b, l], b2[i_b, l], hm[i_r, l], hs[i_r, l])
            x, tx, row = tick(c, _state(X, l), rx, k * c.dt, _force(f_ext, k))  # noqa: F821 (bound per structure)
            _store_state(X, l, x)
            f1[i_f, l], f2[i_f, l], b1[i_b, l], b2[i_b, l], hm[i_r, l], hs[i_r, l] = tx
            was = _sums(sums, l)
            now = _add_sample(was, row, k, c.k_p, c.dt, sf, sb, hv[iv, l], hx[iv, l], hf[jf, l])
            live = alive[l]
            _store_sums(sums, l, now if live else was)
            wn, code = _watch(_watch_row(WT, l), row, limit[l])
            _store_watch(WT, l, wn)
            ok = code == 0
            dstep[l] = dstep[l] if ok or not live else k
            alive[l] = live and ok
            hv[iv, l], hx[iv, l], hf[jf, l] = row.xm_dot, row.x_m, row.f_s
            if keep is not None and k % decimate == 0:
                for q in range(keep.shape[0]):
                    kept[q, l, k // decimate] = row[keep[q]]
        if k % 64 == 63 and not np.any(alive[:n]):  # every lane diverged: stop
            break
        i_f = 0 if i_f + 1 == nf else i_f + 1
        i_b = 0 if i_b + 1 == nb else i_b + 1
        i_r = 0 if i_r + 1 == nr else i_r + 1
        iv = 0 if iv + 1 == sf else iv + 1
        jf = 0 if jf + 1 == sb else jf + 1
    if keep is not None:
        for l in range(n):
            if dstep[l] >= 0:
                kept[:, l, dstep[l] // decimate + 1 :] = np.nan


def run_lanes(C, blocks, f_ext, limit, allow, keep, decimate, kept, sums, dstep):
    """Many blocks of lanes from rest (``_block_run``), in parallel over the cores: block b has the lanes'
    coefficients C[b] (fields x BLOCK, flat), its delays, metric shifts and steps in the record blocks[b]
    (``BLOCK_DTYPE``), force limits limit[b] and allowances allow[b] (``stability.allowance``); out: sums[b] (SUMS x
    BLOCK, flat), dstep[b], kept[b] (kept x BLOCK x samples); keep: the kept signals' indices, or None for none."""
    for b in prange(C.shape[0]):
        r = blocks[b]
        nf, nb, sf, sb, steps, n = r.nf, r.nb, r.sf, r.sb, r.steps, r.lanes
        X, alive = np.empty(N_STATE * BLOCK), np.empty(BLOCK, dtype=np.bool_)
        WT = np.empty(len(stability.WATCH) * BLOCK)
        f1, f2, b1, b2 = np.zeros((nf, BLOCK)), np.zeros((nf, BLOCK)), np.zeros((nb, BLOCK)), np.zeros((nb, BLOCK))
        hm, hs = np.zeros((nf + nb, BLOCK)), np.zeros((nf + nb, BLOCK))
        hv, hx, hf = np.zeros((sf, BLOCK)), np.zeros((sf, BLOCK)), np.zeros((sb, BLOCK))
        _block_run(
            C[b], n, nf, nb, sf, sb, steps, f_ext, limit[b], allow[b], keep, decimate, kept[b], sums[b], dstep[b],
            X, WT, f1, f2, b1, b2, hm, hs, hv, hx, hf, alive
        )  # fmt: skip


def batch(
    structure: str, cs, lanes, limit, allow, f_ext, keep, decimate: int, out_sums, out_dstep, out_kept, cols
) -> None:
    """Run lanes of one structure from rest through ``run_lanes``: cs their coefficients (``COEFF_DTYPE``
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
    sums, dstep = np.zeros((nb, len(SUMS), BLOCK)), np.full((nb, BLOCK), -1, dtype=np.int64)
    kept = np.zeros((nb, n_keep, BLOCK, out_kept.shape[2]))
    run = loops(structure).run_lanes
    args = (C.reshape(nb, -1), blocks, f_ext, limits, allows, keep, decimate, kept, sums.reshape(nb, -1), dstep)
    _compile_vectorised(run, args)
    with numba.parallel_chunksize(1):
        run(*args)
    for b, n in enumerate(blocks["lanes"]):
        c = cols[where[b, :n]]
        out_sums[:, c], out_dstep[c], out_kept[:, c] = sums[b, :, :n], dstep[b, :n], kept[b, :, :n]


def _vector_width(features: str) -> int:
    """Lanes per vector instruction in the batch's loop for a CPU with LLVM's ``features`` ("+avx2,+avx512f,..."):
    eight float64 in AVX-512's 512 bits, else four in AVX2's 256."""
    return 8 if "+avx512f" in features.split(",") else 4


VECTOR_WIDTH = _vector_width(numba.config.CPU_FEATURES or get_host_cpu_features())
"""Lanes per vector instruction in the batch's loop, for the CPU numba compiles for (``NUMBA_CPU_FEATURES`` or
the host's). LLVM vectorises ``_block_run``'s lane loop by itself only for AVX-512 CPUs: for AVX2 ones (haswell,
znver3) its cost model leaves it scalar. Forced, the loop is vectorised on both, with the same doubles, at the
width the CPU's registers hold, which is where the batch runs fastest (the figures of each width:
docs/performance.md)."""
_FORCING = threading.Lock()


def _compile_vectorised(dispatcher, args) -> None:
    """Load ``dispatcher``'s specialisation for ``args`` from the disk cache, or compile it with LLVM's vector
    width forced to ``VECTOR_WIDTH`` (an LLVM option, so process-wide: set for this compilation only, under a
    lock, and reset to LLVM's own choice after it)."""
    sig = tuple(numba.typeof(a) for a in args)
    if sig in dispatcher.overloads:
        return
    with _FORCING, _without_llvm_remarks():
        llvm.set_option("wvc-sim", f"--force-vector-width={VECTOR_WIDTH}")
        try:
            dispatcher.compile(sig)
        finally:
            llvm.set_option("wvc-sim", "--force-vector-width=0")


@contextmanager
def _without_llvm_remarks():
    """Hold back what is written to stderr (the file descriptor: LLVM writes there directly) and then pass on
    every line but LLVM's remarks. With the vector width forced, LLVM prints a "remark: ... loop not vectorized"
    for each loop it leaves scalar: noise for the user, who can do nothing about it."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no stderr to hold back
        yield
        return
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            held.seek(0)
            lines = held.read().decode(errors="replace").splitlines(keepends=True)
            sys.stderr.write("".join(line for line in lines if not line.startswith("remark: ")))


def set_threads(workers: int) -> None:
    """Use up to ``workers`` threads (at most the cores numba found) for ``run_lanes``."""
    numba.set_num_threads(max(1, min(int(workers), numba.config.NUMBA_NUM_THREADS)))


class _NoAlias(CompilerBase):
    """numba's pipeline, compiling a function whose array arguments never overlap (``_block_run``'s, which
    ``run_lanes`` passes): without that promise the compiler would have to check the lanes' arrays against each
    other before vectorising, and with ~60 arrays' columns in the loop it gives up instead."""

    def define_pipelines(self):
        self.state.flags.noalias = True
        return [DefaultPassBuilder.define_nopython_pipeline(self.state)]


_LOOPS = (  # (function, njit options), each bound to the ones before it
    (_fifo_step, _OPTS),
    (advance_lane, {"error_model": "numpy", "cache": True}),
    (advance_net, {"error_model": "numpy", "cache": True}),
    (_block_run, {"error_model": "numpy", "pipeline_class": _NoAlias}),  # called, not inlined: see _NoAlias
    (run_lanes, {"error_model": "numpy", "cache": True, "parallel": True, "nogil": True}),  # see maps.load_plotting
)
_ONE_LANE = (_fifo_step, advance_net)
"""The loops that step one lane (``advance_lane`` through ``_fifo_step``): their tick calls ``vecmath.CALLED``'s exp
and sin instead of inlining them: a loop over one lane gains nothing from inlining, which copies their IR into
every call site and makes each loop longer to compile (docs/performance.md); the doubles and the speed are the
same. The batch's ``_block_run`` inlines them, so that its loop over a block's lanes vectorises."""
_BUILT: dict[str, SimpleNamespace] = {}


def loops(structure: str) -> SimpleNamespace:
    """The compiled loops of one structure: ``tick`` with its laws bound, ``advance_lane`` and ``run_lanes``
    (each compiled on its first call, or loaded from the disk cache)."""
    ns = _BUILT.get(structure)
    if ns is None:
        tag = f"{structure}_{_SOURCE}"
        g = pipeline.bind(structure, tag, vecmath, njit(**_OPTS))
        lane_tick = pipeline.bind(structure, f"{tag}_lane", vecmath.CALLED, njit(**_OPTS))["tick"]
        for fn, opts in _LOOPS:
            scope = {**g, "tick": lane_tick} if fn in _ONE_LANE else g
            g[fn.__name__] = njit(**opts)(pipeline.with_globals(fn, tag, **scope))
        ns = _BUILT[structure] = SimpleNamespace(**g)
    return ns


_PLAIN: dict[str, SimpleNamespace] = {}


def plain_loops(structure: str) -> SimpleNamespace:
    """The one-lane loops of ``loops``, not compiled: the same functions bound the same way, run as plain Python
    (``prange`` is ``range`` there). They give the compiled loops' doubles bit for bit (no fast-math; ``vecmath``'s
    exp and sin are the same arithmetic) at ~40-50 k steps/s, 40x the live lane's 1 kHz: what the live lane runs
    until its compiled loops are on disk and loaded (``realtime.compiling``). Called with the coefficients as
    ``pipeline.Coefficients`` (floats; a numpy record's fields are slow to read from Python)."""
    ns = _PLAIN.get(structure)
    if ns is None:
        tag = f"{structure}_plain"
        g = pipeline.bind(structure, tag, vecmath)
        for fn, _ in _LOOPS:
            if fn is not run_lanes and fn is not _block_run:
                g[fn.__name__] = pipeline.with_globals(fn, tag, **g)
        memo: dict[int, object] = {}
        ns = _PLAIN[structure] = SimpleNamespace(**{k: _plain(v, memo) for k, v in g.items()})
    return ns


def _plain(obj, memo: dict[int, object]):
    """``obj`` with no compiled code reachable from it: a numba dispatcher becomes its Python function; a function
    or module of this package whose globals reach a dispatcher becomes a copy whose globals are plain the same
    way (recursively; ``memo`` by id). Else ``obj`` itself. What ``plain_loops`` runs: pure Python, nothing to
    compile."""
    if id(obj) in memo:
        return memo[id(obj)]
    memo[id(obj)] = obj  # a cycle (a function that reaches itself) stops here
    if _hashable(obj) and obj in vecmath.PLAIN_INTRINSICS:
        out = vecmath.PLAIN_INTRINSICS[obj]
    elif isinstance(obj, numba.core.registry.CPUDispatcher):
        out = _plain(obj.py_func, memo)
    elif isinstance(obj, types.FunctionType) and (obj.__module__ or "wvc_sim").startswith("wvc_sim"):
        names = {n: _plain(obj.__globals__[n], memo) for n in _global_names(obj.__code__) if n in obj.__globals__}
        changed = {n: v for n, v in names.items() if v is not obj.__globals__[n]}
        out = obj
        if changed:
            out = types.FunctionType(obj.__code__, {**obj.__globals__, **changed}, obj.__name__, obj.__defaults__)
            out.__qualname__, out.__module__ = obj.__qualname__, obj.__module__
    elif isinstance(obj, types.ModuleType) and obj.__name__.startswith("wvc_sim"):
        attrs = {k: _plain(v, memo) for k, v in vars(obj).items() if not k.startswith("__")}
        changed = {k: v for k, v in attrs.items() if v is not getattr(obj, k)}
        out = SimpleNamespace(**{**vars(obj), **changed}) if changed else obj
    else:
        out = obj
    memo[id(obj)] = out
    return out


def _hashable(obj) -> bool:
    try:
        hash(obj)
    except TypeError:
        return False
    return True


def _global_names(code: types.CodeType) -> set[str]:
    """The global names a function's code (and the code nested in it) may read."""
    names = set(code.co_names)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            names |= _global_names(const)
    return names


PLAIN_MAX_STEPS = 400_000
"""The longest one-lane run that steps as plain Python when its loops are not compiled yet (~10 s at ~40 k
steps/s; compiling a structure's one-lane loops takes 20-60 s here)."""


def compile_pays(structure: str, steps: int) -> bool:
    """Whether a one-lane run of ``steps`` steps should use the compiled loops: they are on disk (loaded in a
    fraction of a second), or the run is longer than ``PLAIN_MAX_STEPS``; else ``plain_loops`` finish it sooner."""
    return steps > PLAIN_MAX_STEPS or on_disk(structure, batch=False)


def say_if_cold(structures, say=None) -> None:
    """Tell ``say`` (if given) that the batch loops of ``structures`` compile first (those not on disk yet): a
    line before a batch job's first run on this machine, not a silent minute."""
    cold = [s for s in structures if not on_disk(s, batch=True)]
    if cold and say is not None:
        say(
            f"compiling the batch loops of {', '.join(cold)} for this machine first (once, about a minute each; "
            "cached on disk for later runs) ..."
        )


def start_compiling(structures=tuple(REGISTRY), say=None) -> subprocess.Popen | None:
    """A process that compiles the one-lane loops of ``structures`` into the disk cache (``warm``, spread over the
    cores), if any is not there yet; else None. Start it before this process raises its priority or pins its
    core (``process_runner``): it inherits both."""
    cold = [s for s in structures if not on_disk(s, batch=False)]
    if not cold:
        return None
    if say is not None:
        say("compiling the simulation loops for this machine in the background (once; cached on disk) ...")
    code = f"import os; os.nice(10); from wvc_sim import kernel; kernel.warm({tuple(cold)!r}, batch=False)"
    # niced: the page comes first; a session of its own, so that a stop ends it and the helper it spreads to
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, start_new_session=True)


def warm(structures=tuple(REGISTRY), batch: bool = True, say=None, spread: bool = True) -> float:
    """Load (or, the first time on this machine, compile) the loops of ``structures`` with the argument types
    the runs use, so that no run compiles afterwards; ``batch=False``: the one-lane loops only, constant and
    network channel (what the live lane and its ghosts use). ``say(text)`` hears what is happening when
    something has to be compiled. When several structures are not on disk yet (a cold cache) and the machine
    has more than one core, a second process compiles every other one of them into the disk cache meanwhile
    (``spread``), and this one then loads them. Returns the seconds it took."""
    t0 = time.perf_counter()
    cold = [s for s in structures if not on_disk(s, batch)]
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


def on_disk(structure: str, batch: bool) -> bool:
    """Whether the disk cache has an index for each of the structure's cached loops (``warm``'s guess of a
    cold cache; a stale entry is still recompiled when loaded)."""
    ns = loops(structure)
    names = [fn.__name__ for fn, opts in _LOOPS if opts.get("cache") and (batch or fn is not run_lanes)]
    return all(os.path.exists(getattr(ns, name)._cache._cache_file._index_path) for name in names)


HELPER_TIMEOUT_S = 600.0
"""How long ``warm`` waits for its helper process: a hang guard, far longer than its share of the loops takes to
compile."""


def load_batch(structure: str) -> None:
    """Load (or compile) the batch loop of ``structure`` without kept signals, what a map runs: a thread can do
    it while the caller builds the map's cells (most of a load is numba's first-use set-up, which then overlaps
    the cells' Python work: docs/performance.md)."""
    from .params import Params
    from .simulate import run_batch

    run_batch([Params(structure=structure, duration_s=0.002)])


def _warm_one(structure: str, batch: bool) -> None:
    """Load or compile one structure's loops (``warm``)."""
    from .params import Params
    from .simulate import Lane, run_batch

    p = Params(structure=structure, duration_s=0.01)
    Lane(p, compiled=True).advance(2)
    Lane(p.replace(jitter_model="uniform"), compiled=True).advance(2)
    if batch:
        run_batch([p])
        run_batch([p], keep=("f_s",))


def signatures() -> int:
    """How many compiled specialisations the loops of this process hold (grows by one per compilation or
    cache load): a test that nothing compiles on the real-time path compares it before and after."""
    return sum(
        len(getattr(ns, fn.__name__).signatures) for ns in _BUILT.values() for fn, opts in _LOOPS if opts.get("cache")
    )
