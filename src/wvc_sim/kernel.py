"""The compiled stepping loops: ``pipeline.tick`` and the structure laws, compiled by numba into the one loop
every run steps through (single runs, batches, maps with mixed delays, ghosts and the live 1 kHz lane).

The equations have one source, the plain Python of ``pipeline`` and ``structures``; this module only compiles
those same functions (``numba.njit`` of each) and writes the loops around them: FIFO rings of each lane's own
delays (so lanes of one batch may differ in their delays, structure and duration), the divergence test
(``stability``'s rule: the force limit, energy beyond the allowance, growth), and the metrics' running sums
(``metrics.SUMS``, the sums ``metrics.from_trace`` takes from a full trace).

Each structure has a set of these loops of its own, its laws bound in (``compiler.loops``); the coefficients are a
run-time record (``pipeline.COEFF_DTYPE``), so a parameter change never compiles, and every structure's loops are
loaded before a real-time loop starts (``warmup.warm``), so a live structure switch never compiles either.
Compiled code is cached on disk (``cache=True``, next to the package's bytecode, or in ``NUMBA_CACHE_DIR``): a
fresh process loads it instead of compiling. This module holds the loops alone: how they are compiled is
``compiler``, packing a batch's lanes into blocks is ``batch``.

A batch runs its lanes in blocks of ``BLOCK`` that share their delays and duration, in lockstep (step k of
every lane of the block, then step k + 1), the blocks in parallel over the cores (``prange``). The laws' ``exp``
and ``sin`` are ``vecmath``'s inline arithmetic, not calls into libm, so a step over a block's lanes compiles
to vector instructions, ``compiler.VECTOR_WIDTH`` lanes at a time (``_block_run``; docs/performance.md).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange

from . import channel, pipeline, stability
from .metrics import SUMS, Sums
from .signals import NAMES

BLOWUP = stability.BLOWUP
"""|f_md| past this counts as non-finite: the run has blown up (``stability.limit_reason``)."""
N_SIG = len(NAMES)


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
        s_exn=0.0,
        s_efn=0.0,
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


RING = ("f1", "f2", "b1", "b2", "h_m", "h_s", "p_v", "p_u")
"""The rows of a lane's FIFO rings (``Lane.rings``: len(RING) x (nf + nb) slots): the forward waves 1-2 (their
first nf slots), the backward waves 1-2 (nb slots), the histories h_m, h_s (nf + nb slots), wvc_predict's modelled
backward waves (nb slots, a FIFO of the master's own, ``pipeline.predict``); ``F1`` .. ``PU`` name the rows."""
F1, F2, B1, B2, HM, HS, PV, PU = range(len(RING))


class Slots(NamedTuple):
    """The ring slots step k reads and writes: forward (of nf), backward (of nb), history (of nf + nb)."""

    f: int
    b: int
    r: int


class Wire(NamedTuple):
    """One direction of the network channel (``channel.Side``, ``channel.Link``): the sender's history h (v1, v2,
    the cumulative primary-wave energy, per packet), the arrival slots arr, the receiver's held packet (a
    one-record array), the link's record (one-record array) and its delay trace table."""

    h: np.ndarray
    arr: np.ndarray
    held: np.ndarray
    link: np.ndarray
    tab: np.ndarray


class Net(NamedTuple):
    """The network channel of one lane: both directions, and the primary waves' remedy (``channel.REMEDIES``: 0
    none, 1 the wave energy limiter, 2 rate scaling)."""

    fwd: Wire
    back: Wire
    remedy: int


class Advanced(NamedTuple):
    """What ``advance`` returns: the steps done, the next step, the lane's state and watch
    (``stability.Watch``), and the stopping step's code (``stability.step``; 0: it did not stop)."""

    done: int
    k: int
    x: pipeline.State
    w: stability.Watch
    code: int


@njit(**_OPTS)
def _next(i, n):
    """The slot after slot i of a ring of n slots."""
    return 0 if i + 1 == n else i + 1


def _fifo_step(c, x, rings, s, k, f_ext):
    """Step k over the FIFO rings (``RING``): read the packets of slots s (``Slots``), tick, write the sent ones
    there."""
    f, b, r = s.f, s.b, s.r
    rx = pipeline.Packets(
        rings[F1, f], rings[F2, f], rings[B1, b], rings[B2, b], rings[HM, r], rings[HS, r], rings[PV, b], rings[PU, b]
    )  # fmt: skip
    x, tx, row = tick(c, x, rx, k * c.dt, _force(f_ext, k))  # noqa: F821 (bound per structure)
    rings[F1, f], rings[F2, f], rings[B1, b], rings[B2, b] = tx.f1, tx.f2, tx.b1, tx.b2
    rings[HM, r], rings[HS, r], rings[PV, b], rings[PU, b] = tx.h_m, tx.h_s, tx.p_v, tx.p_u
    return x, row


_limit_wave = njit(**_OPTS)(channel.limit_wave)
_rate_wave = njit(**_OPTS)(channel.rate_wave)
_draw = channel.draw


@njit(**_OPTS)
def _receive(wire, slot, remedy, dt):
    """The newest packet that arrived at ``slot``, if newer than the one held, becomes the held one; the slot
    empties. Returns (value 1, through the ``remedy``: 1 the wave energy limiter, 2 rate scaling; value 2)."""
    h, arr, held = wire.h, wire.arr, wire.held[0]
    s = arr[slot]
    if s > held.last:
        cap = arr.shape[0]
        j = s % cap
        held.last, held.v1, held.v2, held.vS = s, h[0, j], h[1, j], h[2, j]
    arr[slot] = channel.EMPTY
    v1 = held.v1
    if remedy == 1:
        v1, held.rel = _limit_wave(v1, held.rel, held.vS, dt)
    elif remedy == 2:
        v1, held.rel = _rate_wave(v1, held.rel, held.vS, dt)
    return v1, held.v2


@njit(**_OPTS)
def _send(wire, slot, k, v1, v2, dt):
    """Packet k (v1, v2, the cumulative primary-wave energy) into the sender's history; its arrival slot."""
    h, arr, held = wire.h, wire.arr, wire.held[0]
    held.sent = held.sent + 0.5 * dt * v1 * v1
    h[0, slot], h[1, slot], h[2, slot] = v1, v2, held.sent
    a = _draw(wire.link[0], wire.tab, k)
    if a >= 0:
        arr[a % arr.shape[0]] = k


def _net_step(c, x, rings, s, k, f_ext, net):
    """Step k over the network channel (``channel`` module doc): per-packet delay and loss, the newest packet
    kept, held when nothing new, the remedy ``net.remedy`` on the primary waves; the histories h_m,
    h_s stay rings ``HM``, ``HS`` of one nominal round trip."""
    dt = c.dt
    slot = k % net.fwd.arr.shape[0]
    rf1, rf2 = _receive(net.fwd, slot, net.remedy, dt)
    rb1, rb2 = _receive(net.back, slot, net.remedy, dt)
    rx = pipeline.Packets(rf1, rf2, rb1, rb2, rings[HM, s.r], rings[HS, s.r], rings[PV, s.b], rings[PU, s.b])
    x, tx, row = tick(c, x, rx, k * dt, _force(f_ext, k))  # noqa: F821 (bound per structure)
    rings[HM, s.r], rings[HS, s.r], rings[PV, s.b], rings[PU, s.b] = tx.h_m, tx.h_s, tx.p_v, tx.p_u
    _send(net.fwd, slot, k, tx.f1, tx.f2, dt)
    _send(net.back, slot, k, tx.b1, tx.b2, dt)
    return x, row


def advance(c, x, w, rings, nf, nb, k, j, n, f_ext, rows, limit, net):
    """One lane (the offline run, the live lane, a ghost): up to n steps from step k, state x, watch w
    (``stability.Watch``), at phase j = k - k0 of its rings (``RING``), over the FIFO rings (``net`` None:
    ``_fifo_step``) or the network channel (``net``, a ``Net``: ``_net_step``); column i of ``rows`` (signals x
    steps) <- step k + i. Stops after a step that counts as unstable (``stability.step``, force limit
    ``limit``). Returns ``Advanced``. The one driver of both channels: numba compiles one loop for each (the
    branch on ``net is None`` is decided when it compiles)."""
    nr = nf + nb
    s = Slots(j % nf, j % nb, j % nr)
    for i in range(n):
        if net is None:
            x, row = _fifo_step(c, x, rings, s, k, f_ext)
        else:
            x, row = _net_step(c, x, rings, s, k, f_ext, net)
        _store(rows, i, row)
        k += 1
        s = Slots(_next(s.f, nf), _next(s.b, nb), _next(s.r, nr))
        w, code = _watch(w, row, limit)
        if code:
            return Advanced(i + 1, k, x, w, code)
    return Advanced(n, k, x, w, 0)


@njit(**_OPTS)
def _add_sample(a, row, k, k_p, k_f, dt, nf, nb, dv, dx, df):
    """The running sums a (``metrics.Sums``) with step k's row added (``metrics`` module doc: the shifted errors and
    the errors now; E_sc by Eq. 30 as ``metrics.scaling_power``), given xm_dot and x_m of step k - nf (dv, dx;
    nf = N_fwd) and f_s of step k - nb (df; nb = N_back): the shifts, read from the lane's histories before this step
    is written there."""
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
    exn = row.x_sd - k_p * row.x_m
    efn = row.fp_md - k_f * row.f_s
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
        s_exn=a.s_exn + exn * exn,
        s_efn=a.s_efn + efn * efn,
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
    X, WT, f1, f2, b1, b2, hm, hs, pv, pu, hv, hx, hf, alive,
):  # fmt: skip
    """The first n lanes of a block, which share their delays (nf, nb), metric shifts (sf, sb) and steps, from
    rest in lockstep: step k of every lane, then step k + 1. C: the lanes' coefficients (``COEFF_DTYPE`` fields
    x BLOCK, flat); out: metric sums (SUMS x BLOCK, flat), the diverging steps (-1: never), kept signals (kept x lanes x
    samples, every ``decimate``-th step; NaN after a divergence); limit, allow: the lanes' force limits and
    ``stability.allowance``; work arrays: X the states, WT their watches (``stability``), alive (lanes), the
    FIFO rings f1, f2 (nf x lanes), b1, b2, pv, pu (nb), hm, hs (nf + nb) and the metrics' histories hv, hx (sf),
    hf (sb).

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
            rx = pipeline.Packets(
                f1[i_f, l], f2[i_f, l], b1[i_b, l], b2[i_b, l], hm[i_r, l], hs[i_r, l], pv[i_b, l], pu[i_b, l]
            )  # fmt: skip
            x, tx, row = tick(c, _state(X, l), rx, k * c.dt, _force(f_ext, k))  # noqa: F821 (bound per structure)
            _store_state(X, l, x)
            f1[i_f, l], f2[i_f, l], b1[i_b, l], b2[i_b, l], hm[i_r, l], hs[i_r, l], pv[i_b, l], pu[i_b, l] = tx
            was = _sums(sums, l)
            now = _add_sample(was, row, k, c.k_p, c.k_f, c.dt, sf, sb, hv[iv, l], hx[iv, l], hf[jf, l])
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
        i_f, i_b, i_r, iv, jf = _next(i_f, nf), _next(i_b, nb), _next(i_r, nr), _next(iv, sf), _next(jf, sb)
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
        pv, pu = np.zeros((nb, BLOCK)), np.zeros((nb, BLOCK))
        hv, hx, hf = np.zeros((sf, BLOCK)), np.zeros((sf, BLOCK)), np.zeros((sb, BLOCK))
        _block_run(
            C[b], n, nf, nb, sf, sb, steps, f_ext, limit[b], allow[b], keep, decimate, kept[b], sums[b], dstep[b],
            X, WT, f1, f2, b1, b2, hm, hs, pv, pu, hv, hx, hf, alive
        )  # fmt: skip
