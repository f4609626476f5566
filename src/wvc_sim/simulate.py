"""Offline runs: one lane (plain Python floats, every signal kept) and a batch (numpy, vectorised over lanes).

Both drive the same ``pipeline.tick`` with the same structure laws; only the math namespace differs.
The channel is the constant FIFO rings by default; with jitter, loss or a delay trace (``Params.network``)
both paths use the packet network of ``wvc_sim.channel`` (same random draws, same keep-newest/hold rules,
same wave energy limiter), which at zero jitter and loss gives bit-for-bit the constant channel's results.
"""

from __future__ import annotations

import array
import copy
import csv
import operator
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from . import channel, kernel, metrics, pipeline
from .params import ParamError, Params
from .signals import INDEX, NAMES
from .structures import REGISTRY

_FS = INDEX["f_s"]
_FMD = INDEX["f_md"]
_BLOWUP = kernel.BLOWUP


@lru_cache(maxsize=16)
def load_trace(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """A tabulated operator input: CSV rows of (t [s], f_h [N]), increasing t, optional header (read-only arrays).

    A missing file, a folder or an unreadable file is refused with one line (``ParamError``)."""
    rows = []
    allowed = "allowed a readable CSV file of t [s], f_h [N] rows"
    try:
        with open(path, newline="") as fh:
            for rec in csv.reader(fh):
                if not rec or rec[0].strip().startswith("#"):
                    continue
                try:
                    rows.append((float(rec[0]), float(rec[1])))
                except (ValueError, IndexError):
                    if rows:
                        raise ParamError(f"trace_file {path}: bad row {rec!r}; expected t,f_h numbers") from None
    except FileNotFoundError:
        raise ParamError(f"trace_file={str(path)!r} refused: no such file; {allowed}") from None
    except IsADirectoryError:
        raise ParamError(f"trace_file={str(path)!r} refused: it is a folder; {allowed}") from None
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise ParamError(f"trace_file={str(path)!r} refused: cannot read it ({e}); {allowed}") from None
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


def divergence_reason(fs: float, fmd: float, limit: float) -> str | None:
    """Why a step counts as diverged: a non-finite signal or the contact force past the safety limit."""
    if not (np.isfinite(fs) and np.isfinite(fmd) and abs(fmd) < _BLOWUP):
        return "a signal became non-finite (the loop is unstable)"
    if abs(fs) > limit:
        return f"contact force |f_s| = {abs(fs):.4g} N passed the safety limit {limit:g} N"
    return None


class Lane:
    """One simulated set-up stepped from tick to tick; the offline run, the 1 kHz runner and its ghosts use it.

    Its rows hold ``signals`` (default: all of SIGNALS). Over the constant channel it steps with the compiled
    loop (``kernel.loops(structure).advance_lane``), over the network channel with the tick itself."""

    def __init__(
        self,
        p: Params,
        trace: tuple[np.ndarray, np.ndarray] | None = None,
        f_ext: Sequence[float] | None = None,
        signals: Sequence[str] = NAMES,
    ):
        self._set_signals(signals)
        f_ext = f_ext if f_ext is not None else trace_samples(p, p.steps, trace)
        self.f_ext = np.zeros(0) if f_ext is None else np.asarray(f_ext, dtype=float)
        self._buf = np.zeros((0, len(NAMES)))
        self._build(p)
        self.reset()

    def _set_signals(self, signals: Sequence[str]) -> None:
        self.signals = tuple(signals)
        self._cols = None if self.signals == NAMES else np.array([INDEX[s] for s in self.signals])
        self._pick = None if self._cols is None else operator.itemgetter(*self._cols.tolist())

    def fork(self, p: Params, signals: Sequence[str] | None = None) -> Lane:
        """A new lane from this one's plant state and step, switched to p with its channel restarted (what a
        structure switch does to a lane); rows of ``signals`` (default: this lane's)."""
        g = copy.copy(self)  # shares only the read-only f_ext; rings, buffer and network are made anew
        g._set_signals(self.signals if signals is None else signals)
        g._buf = np.zeros((0, len(NAMES)))
        g.diverged = None
        g.set_params(p, restart_channel=True)
        return g

    def _build(self, p: Params) -> None:
        """The coefficients of p and its structure's compiled loops."""
        self.p = p
        self.c = pipeline.coefficients(p)
        self._rec = pipeline.coefficient_array([p])[0]
        self._loops = kernel.loops(p.structure)
        self.tick = pipeline.bound_tick(p.structure)

    def reset(self) -> None:
        self.k = 0
        self.x = pipeline.initial_state(self.c)
        self.reset_channel()
        self.diverged: str | None = None
        self.last_row: tuple[float, ...] | None = None

    def reset_channel(self) -> None:
        """Empty delay lines and histories (a new delay or structure restarts the channel)."""
        p = self.p
        self.rings = np.zeros((6, p.n_fwd + p.n_back))  # slots: forward 1-2, backward 1-2, histories h_m, h_s
        self.k0 = self.k  # ring index origin
        self.net = channel.Net(p, self.k) if p.network else None
        self._limit = p.wave_energy_limit and REGISTRY[p.structure].WAVE_CHANNEL

    def _fifo(self) -> tuple[np.ndarray, ...]:
        """The six FIFO rings as views of their lengths (forward 1-2, backward 1-2, histories)."""
        nf, nb = self.p.n_fwd, self.p.n_back
        r = self.rings
        return r[0, :nf], r[1, :nf], r[2, :nb], r[3, :nb], r[4, : nf + nb], r[5, : nf + nb]

    def set_params(self, p: Params, restart_channel: bool = False) -> None:
        """Change parameters between steps; the plant state is kept.

        A new structure or (nominal) delay restarts the channel; jitter, loss, trace, seed and the energy
        limiter change live: packets in flight keep their arrival ticks, and a switch between the constant
        FIFO and the network channel carries them over (``channel.Net``)."""
        old = self.p
        self._build(p)
        if restart_channel or (old.n_fwd, old.n_back, old.structure) != (p.n_fwd, p.n_back, p.structure):
            self.reset_channel()
            self.x = self.x._replace(E_m=float(p.E_m0), Ein_m=0.0, Eout_m=0.0, E_s=float(p.E_s0), Ein_s=0.0, Eout_s=0.0)
            return
        self._limit = p.wave_energy_limit and REGISTRY[p.structure].WAVE_CHANNEL
        if p.network and self.net is None:
            self.net = channel.Net(p, self.k, self._fifo(), self.k0)
        elif p.network:
            self.net.configure(p, self.k)
        elif self.net is not None:
            self.net.to_rings(self.k, self.k0, self._fifo())
            self.net = None

    def advance(self, n: int, rows: list | array.array | None = None) -> int:
        """Run up to n steps, adding each step's row (of ``signals``) to ``rows``; stops at divergence.

        ``rows``: a list (gets one tuple per step) or an ``array.array('d')`` (gets the values, row after row,
        and ``np.frombuffer`` reads the lot without a copy). Returns the steps run."""
        if self.diverged or n <= 0:
            return 0
        if self.net is not None:
            append = None if rows is None else rows.append
            pack = struct.Struct(f"={len(self.signals)}d").pack if isinstance(rows, array.array) else None
            if pack is not None:
                chunks: list[bytes] = []
                done = self._advance_net(n, chunks.append, pack)
                rows.frombytes(b"".join(chunks))
                return done
            return self._advance_net(n, append, None)
        if self._buf.shape[0] < n:
            self._buf = np.zeros((n, len(NAMES)))
        done = self.step_into(n, self._buf)
        out = self._buf[:done] if self._cols is None else self._buf[:done, self._cols]
        if isinstance(rows, array.array):
            rows.frombytes(out.tobytes())
        elif rows is not None:
            rows.extend(map(tuple, out.tolist()))
        return done

    def step_into(self, n: int, out: np.ndarray) -> int:
        """``advance`` over the constant channel, row i of ``out`` (every signal) <- step i. Returns steps run."""
        p = self.p
        done, self.k, self.x, bad = self._loops.advance_lane(
            self._rec,
            self.x,
            self.rings,
            p.n_fwd,
            p.n_back,
            self.k,
            self.k - self.k0,
            n,
            self.f_ext,
            out,
            p.force_limit,
        )
        if done:
            row = out[done - 1]
            self.last_row = tuple(row.tolist()) if self._pick is None else self._pick(row.tolist())
        if bad:
            self.diverged = divergence_reason(row[_FS], row[_FMD], p.force_limit) or "diverged"
        return done

    def _advance_net(self, n: int, append, pack) -> int:
        """``advance`` over the network channel (``channel`` module doc): per-packet delay and loss, newest
        packet kept, hold when nothing new, and the wave energy limiter on the primary waves."""
        tick = self.tick
        net = self.net
        hm, hs = self._fifo()[4:]
        nr, cap = len(hm), net.cap
        F, B = net.fwd, net.bwd
        fh1, fh2, fhS, farr, fdraw = F.h1, F.h2, F.hS, F.arr, F.link.draw
        bh1, bh2, bhS, barr, bdraw = B.h1, B.h2, B.hS, B.arr, B.link.draw
        flast, fv1, fv2, fvS, frel, fsent = F.last, F.v1, F.v2, F.vS, F.rel, F.sent
        blast, bv1, bv2, bvS, brel, bsent = B.last, B.v1, B.v2, B.vS, B.rel, B.sent
        k, x, dt, f_ext, limit = self.k, self.x, self.p.dt, self.f_ext, self.p.force_limit
        lim = self._limit
        hdt = 0.5 * dt
        limit_wave = channel.limit_wave
        n_ext = len(f_ext) if f_ext is not None else 0
        i_r = (k - self.k0) % nr
        pick = self._pick
        row = None
        done = 0
        while done < n:
            fe = f_ext[k] if k < n_ext else (f_ext[-1] if n_ext else 0.0)
            slot = k % cap
            # Receive: the newest packet that arrived this tick, if newer than the one held.
            s = farr[slot]
            if s > flast:
                flast, j = s, s % cap
                fv1, fv2, fvS = fh1[j], fh2[j], fhS[j]
            farr[slot] = channel.EMPTY
            s = barr[slot]
            if s > blast:
                blast, j = s, s % cap
                bv1, bv2, bvS = bh1[j], bh2[j], bhS[j]
            barr[slot] = channel.EMPTY
            rf1, rb1 = fv1, bv1
            if lim:
                rf1, frel = limit_wave(rf1, frel, fvS, dt)
                rb1, brel = limit_wave(rb1, brel, bvS, dt)
            x, tx, row = tick(self.c, x, pipeline.Packets(rf1, fv2, rb1, bv2, hm[i_r], hs[i_r]), k * dt, fe)
            tf1, tf2, tb1, tb2, hm[i_r], hs[i_r] = tx
            # Send: history by send index, cumulative primary-wave energy, arrival slot of this packet.
            fsent = fsent + hdt * tf1 * tf1
            fh1[slot], fh2[slot], fhS[slot] = tf1, tf2, fsent
            bsent = bsent + hdt * tb1 * tb1
            bh1[slot], bh2[slot], bhS[slot] = tb1, tb2, bsent
            a = fdraw(k)
            if a >= 0:
                farr[a % cap] = k
            a = bdraw(k)
            if a >= 0:
                barr[a % cap] = k
            if append is not None:
                out = row if pick is None else pick(row)
                append(out if pack is None else pack(*out))
            k += 1
            done += 1
            i_r += 1
            if i_r == nr:
                i_r = 0
            fs, fmd = row[_FS], row[_FMD]
            if not (-limit <= fs <= limit and -_BLOWUP < fmd < _BLOWUP):
                self.diverged = divergence_reason(fs, fmd, limit) or "diverged"
                break
        F.last, F.v1, F.v2, F.vS, F.rel, F.sent = flast, fv1, fv2, fvS, frel, fsent
        B.last, B.v1, B.v2, B.vS, B.rel, B.sent = blast, bv1, bv2, bvS, brel, bsent
        self.k, self.x = k, x
        if row is not None:
            self.last_row = row if pick is None else pick(row)
        return done


@dataclass
class Trace:
    """A single-lane run: every signal at every step, plus its metrics."""

    params: Params
    data: np.ndarray  # (steps, len(NAMES))
    diverged: str | None
    metrics: dict = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[:, INDEX[name]]

    @property
    def steps(self) -> int:
        return self.data.shape[0]

    def to_csv(self, path: str | Path) -> None:
        with open(path, "w") as fh:
            write_csv_rows(fh, self.data, header=True)


def write_csv_rows(fh, data: np.ndarray, header: bool = False) -> None:
    """Rows of every signal as CSV (``%.10g``), with the header of signal names first if asked."""
    if header:
        fh.write(",".join(NAMES) + "\n")
    np.savetxt(fh, data, delimiter=",", fmt="%.10g")


def run(p: Params, trace: tuple[np.ndarray, np.ndarray] | None = None) -> Trace:
    """Simulate one lane for ``p.duration_s`` (or until it diverges) keeping every signal."""
    lane = Lane(p, trace)
    if lane.net is None:
        data = np.empty((p.steps, len(NAMES)))
        data = data[: lane.step_into(p.steps, data)]
    else:
        rows = array.array("d")
        lane.advance(p.steps, rows)
        data = np.frombuffer(rows).reshape(-1, len(NAMES))
    return Trace(p, data, lane.diverged, metrics.from_trace(p, data, lane.diverged))


CHUNK = 4096
"""Steps per chunk of a streamed run (``run_streaming``): 4096 rows of every signal, 655 kB."""


def run_streaming(p: Params, csv_file=None, chunk: int = CHUNK) -> tuple[dict, str | None]:
    """Simulate one lane keeping only what the metrics need (``metrics.Stream``): constant memory for any
    duration, the compiled loop stepping ``chunk`` steps at a time into one buffer. ``csv_file``: an open text
    file that gets every signal at every step, chunk by chunk (as ``Trace.to_csv``). Returns (metrics as
    ``run``'s, divergence reason)."""
    lane, acc = Lane(p), metrics.Stream(p)
    buf = np.empty((chunk, len(NAMES)))
    rows = array.array("d")
    if csv_file is not None:
        csv_file.write(",".join(NAMES) + "\n")
    while lane.k < p.steps and not lane.diverged:
        n = min(chunk, p.steps - lane.k)
        if lane.net is None:
            data = buf[: lane.step_into(n, buf)]
        else:
            del rows[:]
            lane.advance(n, rows)
            data = np.frombuffer(rows).reshape(-1, len(NAMES))
        acc.update(data)
        if csv_file is not None:
            write_csv_rows(csv_file, data)
        del data  # releases the view of rows before they are cleared
    return acc.finish(lane.diverged), lane.diverged


@dataclass
class BatchResult:
    """Metrics of every lane, and the kept signals decimated (memory: lanes x steps/decimate x kept)."""

    params: list[Params]
    metrics: dict[str, np.ndarray]  # each (lanes,)
    kept: dict[str, np.ndarray]  # each (lanes, n_kept)
    t_kept: np.ndarray
    diverged_step: np.ndarray  # (lanes,), -1 where the lane never diverged

    def lane_metrics(self, i: int) -> dict:
        return {k: (v[i].item() if hasattr(v[i], "item") else v[i]) for k, v in self.metrics.items()}


_LOCKSTEP = {"dt": "step dt", "steps": "duration (steps)"}


def _check_lockstep(ps: Sequence[Params]) -> None:
    first = ps[0]
    want = (first.dt, first.steps)
    for p in ps[1:]:
        if (p.dt, p.steps) != want:
            for key, label in _LOCKSTEP.items():
                if getattr(p, key) != getattr(first, key):
                    raise ParamError(
                        f"batch lanes must share the {label}: {getattr(p, key)!r} != {getattr(first, key)!r}"
                    )


def run_batch(
    ps: Sequence[Params],
    keep: Sequence[str] = (),
    decimate: int = 10,
    trace: tuple[np.ndarray, np.ndarray] | None = None,
    workers: int = 1,
) -> BatchResult:
    """Simulate many parameter sets, lanes in parallel over ``workers`` cores (``kernel.run_lanes``); every
    lane equals ``run`` of its params.

    Lanes must share dt and duration (the kept signals' time axis); structures, delays and everything else
    may differ. A lane that diverges stops at the step it diverged: its metrics count up to that step, its
    kept signals are NaN after it."""
    ps = list(ps)
    _check_lockstep(ps)
    p0 = ps[0]
    f_ext = trace_samples(p0, p0.steps, trace)
    keep_idx = np.array([INDEX[k] for k in keep], dtype=np.int64)
    n_keep = (p0.steps + decimate - 1) // decimate
    kept = np.zeros((len(keep_idx), len(ps), n_keep))
    met, dstep = lane_metrics(ps, workers, f_ext, keep_idx, decimate, kept)
    kept_d = {k: kept[j] for j, k in enumerate(keep)}
    return BatchResult(ps, met, kept_d, np.arange(n_keep) * decimate * p0.dt, dstep)


def lane_metrics(
    ps: Sequence[Params],
    workers: int = 1,
    f_ext: Sequence[float] | None = None,
    keep_idx: np.ndarray | None = None,
    decimate: int = 10,
    kept: np.ndarray | None = None,
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The metrics and diverging steps (-1: never) of any lanes, in the order of ``ps``: one compiled batch per
    structure over the constant channel, network lanes one by one. With ``keep_idx``, the signals of those
    indices every ``decimate``-th step into ``kept`` (signals, lanes, samples)."""
    ps = list(ps)
    f_ext = np.zeros(0) if f_ext is None else np.asarray(f_ext, dtype=float)
    keep_idx = np.zeros(0, dtype=np.int64) if keep_idx is None else keep_idx
    if kept is None:
        kept = np.zeros((len(keep_idx), len(ps), 1))
    sums = np.zeros(len(ps), kernel.SUMS_DTYPE)
    dstep = np.full(len(ps), -1, dtype=np.int64)
    groups: dict[str, list[int]] = {}
    for i, p in enumerate(ps):
        if p.network:
            _network_lane(p, f_ext, keep_idx, decimate, kept[:, i], sums[i : i + 1], dstep[i : i + 1])
        else:
            groups.setdefault(p.structure, []).append(i)
    kernel.set_threads(workers)
    for structure, idx in groups.items():
        sub = [ps[i] for i in idx]
        lanes = np.array([(p.n_fwd, p.n_back, *metrics.shift_steps(p), p.steps) for p in sub], dtype=np.int64)
        nf, nb, sf, sb, steps = (np.ascontiguousarray(col) for col in lanes.T)
        k_sub, s_sub, d_sub = kept[:, idx], sums[idx], dstep[idx]
        limit = np.array([p.force_limit for p in sub], dtype=float)
        loops = kernel.loops(structure)
        cs = pipeline.coefficient_array(sub)
        loops.run_lanes(cs, nf, nb, sf, sb, steps, f_ext, limit, keep_idx, decimate, k_sub, s_sub, d_sub)
        kept[:, idx], sums[idx], dstep[idx] = k_sub, s_sub, d_sub
    s = {key: sums[key] for key in metrics.SUMS}
    s["steps"] = s["steps"].astype(int)
    k_p, k_f = np.array([p.k_p for p in ps]), np.array([p.k_f for p in ps])
    return metrics.finish(s, k_p, k_f, dstep >= 0, scalar=False), dstep


def _network_lane(p: Params, f_ext, keep_idx, decimate, kept, sums, dstep) -> None:
    """One network-channel lane of a batch: its full run, reduced to the batch's sums and kept signals."""
    lane = Lane(p, f_ext=f_ext if f_ext.size else None)
    rows = array.array("d")
    lane.advance(p.steps, rows)
    data = np.frombuffer(rows).reshape(-1, len(NAMES))
    for key, v in metrics.trace_sums(p, data).items():
        sums[key] = v
    dstep[0] = data.shape[0] - 1 if lane.diverged else -1
    for q, i in enumerate(keep_idx):
        col = data[::decimate, i]
        kept[q, : col.size] = col
        kept[q, col.size :] = np.nan
