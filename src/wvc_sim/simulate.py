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

from . import channel, fused, metrics, ops, pipeline
from .params import ParamError, Params
from .signals import INDEX, NAMES
from .structures import REGISTRY

_FS = INDEX["f_s"]
_FMD = INDEX["f_md"]
_BLOWUP = fused.BLOWUP
_WAVES = ("u_m", "v_m", "u_s", "v_s")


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


def trace_samples(p: Params, steps: int, trace: tuple[np.ndarray, np.ndarray] | None = None) -> list[float] | None:
    """The operator's tabulated force at each step (linear interpolation, held at the ends), or None."""
    if trace is None and p.trace_file:
        trace = load_trace(p.trace_file)
    if trace is None:
        return None
    t = np.arange(steps) * p.dt
    return np.interp(t, trace[0], trace[1]).tolist()


def divergence_reason(fs: float, fmd: float, limit: float) -> str | None:
    """Why a step counts as diverged: a non-finite signal or the contact force past the safety limit."""
    if not (np.isfinite(fs) and np.isfinite(fmd) and abs(fmd) < _BLOWUP):
        return "a signal became non-finite (the loop is unstable)"
    if abs(fs) > limit:
        return f"contact force |f_s| = {abs(fs):.4g} N passed the safety limit {limit:g} N"
    return None


class Lane:
    """One simulated set-up stepped in plain Python floats; the offline run and the 1 kHz runner both use it.

    Its rows hold ``signals`` (default: all of SIGNALS; they must include f_s and f_md). Over the constant
    channel it steps with the fused kernel (``wvc_sim.fused``), over the network channel with the tick itself."""

    def __init__(
        self,
        p: Params,
        trace: tuple[np.ndarray, np.ndarray] | None = None,
        f_ext: list | None = None,
        signals: Sequence[str] = NAMES,
    ):
        self._set_signals(signals)
        self.f_ext = f_ext if f_ext is not None else trace_samples(p, p.steps, trace)
        self._build(p)
        self.reset()

    def _set_signals(self, signals: Sequence[str]) -> None:
        self.signals = tuple(signals)
        self._pick = None if self.signals == NAMES else operator.itemgetter(*(INDEX[s] for s in self.signals))
        self._i_fs, self._i_fmd = self.signals.index("f_s"), self.signals.index("f_md")
        self._pack = struct.Struct(f"={len(self.signals)}d").pack

    def fork(self, p: Params, signals: Sequence[str] | None = None) -> Lane:
        """A new lane from this one's plant state and step, switched to p with its channel restarted (what a
        structure switch does to a lane); rows of ``signals`` (default: this lane's)."""
        g = copy.copy(self)  # shares only the read-only f_ext; rings and network are made anew below
        g._set_signals(self.signals if signals is None else signals)
        g.diverged = None
        g.set_params(p, restart_channel=True)
        return g

    def _build(self, p: Params) -> None:
        """The step function of p (waves only if a row holds them) and its fused loop."""
        self.p = p
        c = pipeline.coefficients(p)
        waves = any(s in self.signals for s in _WAVES)
        self.tick = pipeline.make_tick(c, ops.SCALAR, *REGISTRY[p.structure].laws(c, ops.SCALAR), waves=waves)
        self._fused = fused.build(self.tick, p.dt, p.force_limit, self.signals, self.f_ext is not None)

    def reset(self) -> None:
        p = self.p
        self.k = 0
        self.x = pipeline.initial_state(p)
        self.reset_channel()
        self.diverged: str | None = None
        self.last_row: tuple[float, ...] | None = None

    def reset_channel(self) -> None:
        """Empty delay lines and histories (a new delay or structure restarts the channel)."""
        p = self.p
        nf, nb = p.n_fwd, p.n_back
        self.rings = ([0.0] * nf, [0.0] * nf, [0.0] * nb, [0.0] * nb, [0.0] * (nf + nb), [0.0] * (nf + nb))
        self.k0 = self.k  # ring index origin
        self.net = channel.Net(p, self.k) if p.network else None
        self._limit = p.wave_energy_limit and REGISTRY[p.structure].WAVE_CHANNEL

    def set_params(self, p: Params, restart_channel: bool = False) -> None:
        """Change parameters between steps; the plant state is kept.

        A new structure or (nominal) delay restarts the channel; jitter, loss, trace, seed and the energy
        limiter change live: packets in flight keep their arrival ticks, and a switch between the constant
        FIFO and the network channel carries them over (``channel.Net``)."""
        old = self.p
        self._build(p)
        if restart_channel or (old.n_fwd, old.n_back, old.structure) != (p.n_fwd, p.n_back, p.structure):
            self.reset_channel()
            x = list(self.x)
            x[7:13] = [p.E_m0, 0.0, 0.0, p.E_s0, 0.0, 0.0]
            self.x = tuple(x)
            return
        self._limit = p.wave_energy_limit and REGISTRY[p.structure].WAVE_CHANNEL
        if p.network and self.net is None:
            self.net = channel.Net(p, self.k, self.rings, self.k0)
        elif p.network:
            self.net.configure(p, self.k)
        elif self.net is not None:
            self.net.to_rings(self.k, self.k0, self.rings)
            self.net = None

    def advance(self, n: int, rows: list | array.array | None = None) -> int:
        """Run up to n steps, adding each step's row (of ``signals``) to ``rows``; stops at divergence.

        ``rows``: a list (gets one tuple per step) or an ``array.array('d')`` (gets the values, row after row:
        no tuple outlives its step, and ``np.frombuffer`` reads the lot without a copy). Returns the steps run."""
        if self.diverged:
            return 0
        packed = isinstance(rows, array.array)
        chunks: list[bytes] = []  # an array sink gets each row packed as doubles (~3x cheaper than array.extend)
        sink = None if rows is None else chunks.append if packed else rows.append
        pack = self._pack if packed else None
        done = self._advance_net(n, sink, pack) if self.net is not None else self._advance_fifo(n, sink, pack)
        if chunks:
            rows.frombytes(b"".join(chunks))
        return done

    def _advance_fifo(self, n: int, append, pack) -> int:
        """``advance`` over the constant-delay channel: the fused loop (``wvc_sim.fused``)."""
        done, self.k, self.x, row, bad = self._fused(n, self.k, self.x, self.rings, self.k0, self.f_ext, append, pack)
        if done:
            self.last_row = row
        if bad:
            self.diverged = divergence_reason(row[self._i_fs], row[self._i_fmd], self.p.force_limit) or "diverged"
        return done

    def _advance_net(self, n: int, append, pack) -> int:
        """``advance`` over the network channel (``channel`` module doc): per-packet delay and loss, newest
        packet kept, hold when nothing new, and the wave energy limiter on the primary waves."""
        tick = self.tick
        net = self.net
        hm, hs = self.rings[4], self.rings[5]
        nr, cap = len(hm), net.cap
        F, B = net.fwd, net.bwd
        fh1, fh2, fhS, farr, fdraw = F.h1, F.h2, F.hS, F.arr, F.link.draw
        bh1, bh2, bhS, barr, bdraw = B.h1, B.h2, B.hS, B.arr, B.link.draw
        flast, fv1, fv2, fvS, frel, fsent = F.last, F.v1, F.v2, F.vS, F.rel, F.sent
        blast, bv1, bv2, bvS, brel, bsent = B.last, B.v1, B.v2, B.vS, B.rel, B.sent
        k, x, dt, f_ext, limit = self.k, self.x, self.p.dt, self.f_ext, self.p.force_limit
        lim = self._limit
        hdt = 0.5 * dt
        o, limit_wave = ops.SCALAR, channel.limit_wave  # the limiter: channel.limit_wave, one source for both paths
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
                rf1, frel = limit_wave(o, rf1, frel, fvS, dt)
                rb1, brel = limit_wave(o, rb1, brel, bvS, dt)
            x, tx, row = tick(x, (rf1, fv2, rb1, bv2, hm[i_r], hs[i_r]), k * dt, fe)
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
    rows = array.array("d")
    lane.advance(p.steps, rows)
    data = np.frombuffer(rows).reshape(-1, len(NAMES))
    return Trace(p, data, lane.diverged, metrics.from_trace(p, data, lane.diverged))


CHUNK = 4096
"""Steps per chunk of a streamed run (``run_streaming``): 4096 rows of every signal, 655 kB."""


def run_streaming(p: Params, csv_file=None, chunk: int = CHUNK) -> tuple[dict, str | None]:
    """Simulate one lane keeping only what the metrics need (``metrics.Stream``): constant memory for any
    duration. ``csv_file``: an open text file that gets every signal at every step, chunk by chunk
    (as ``Trace.to_csv``). Returns (metrics as ``run``'s, divergence reason)."""
    lane, acc = Lane(p), metrics.Stream(p)
    rows = array.array("d")
    if csv_file is not None:
        csv_file.write(",".join(NAMES) + "\n")
    while lane.k < p.steps and not lane.diverged:
        del rows[:]
        lane.advance(min(chunk, p.steps - lane.k), rows)
        data = np.frombuffer(rows).reshape(-1, len(NAMES))
        acc.update(data)
        if csv_file is not None:
            write_csv_rows(csv_file, data)
        del data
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


_LOCKSTEP = {
    "structure": "structure",
    "dt": "step dt",
    "n_fwd": "forward delay (steps)",
    "n_back": "backward delay (steps)",
    "steps": "duration (steps)",
    "ideal_slave": "ideal_slave setting",
}


def _check_lockstep(ps: Sequence[Params]) -> None:
    first = ps[0]
    for p in ps[1:]:
        for key, label in _LOCKSTEP.items():
            if getattr(p, key) != getattr(first, key):
                raise ParamError(f"batch lanes must share the {label}: {getattr(p, key)!r} != {getattr(first, key)!r}")


def run_batch(
    ps: Sequence[Params],
    keep: Sequence[str] = (),
    decimate: int = 10,
    trace: tuple[np.ndarray, np.ndarray] | None = None,
    workers: int = 1,
) -> BatchResult:
    """Simulate many parameter sets in lockstep (numpy over lanes). Every lane equals ``run`` of its params.

    Lanes must share structure, dt, delays, duration and ideal_slave. A lane that diverges stops counting in
    its metrics at the step it diverged (its physics keeps going, masked). ``workers`` > 1 splits the lanes
    into groups stepped in threads (numpy releases the GIL inside each array operation)."""
    ps = list(ps)
    _check_lockstep(ps)
    p0 = ps[0]
    f_ext = trace_samples(p0, p0.steps, trace)
    keep_idx = [INDEX[k] for k in keep]
    groups = [g for g in np.array_split(np.arange(len(ps)), max(1, min(workers, len(ps)))) if g.size]
    if len(groups) == 1:
        parts = [_run_group(ps, keep_idx, decimate, f_ext)]
    else:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(len(groups)) as pool:
            parts = list(pool.map(lambda g: _run_group([ps[i] for i in g], keep_idx, decimate, f_ext), groups))
    met = {k: np.concatenate([m[k] for m, _, _ in parts]) for k in parts[0][0]}
    kept = {k: np.concatenate([kp[j] for _, kp, _ in parts]) for j, k in enumerate(keep)}
    n_keep = (p0.steps + decimate - 1) // decimate
    return BatchResult(ps, met, kept, np.arange(n_keep) * decimate * p0.dt, np.concatenate([d for _, _, d in parts]))


def _run_group(ps: list[Params], keep_idx: list[int], decimate: int, f_ext: list | None):
    p0, L = ps[0], len(ps)
    c = pipeline.batch_coefficients(ps)
    tick = pipeline.make_tick(
        c,
        ops.BATCH,
        *REGISTRY[p0.structure].laws(c, ops.BATCH),
        waves=any(i in keep_idx for i in (INDEX["u_m"], INDEX["v_m"], INDEX["u_s"], INDEX["v_s"])),
    )
    nf, nb, steps, dt = p0.n_fwd, p0.n_back, p0.steps, p0.dt
    nr = nf + nb
    init = np.array([pipeline.initial_state(p) for p in ps], dtype=float).T
    x = tuple(init[i].copy() for i in range(len(pipeline.STATE)))
    rings = [np.zeros((n, L)) for n in (nf, nf, nb, nb, nr, nr)]
    acc = metrics.Accumulator(ps, L)
    limit = np.array([p.force_limit for p in ps])
    alive = np.ones(L, dtype=bool)
    diverged_step = np.full(L, -1)
    kept = np.zeros((len(keep_idx), L, (steps + decimate - 1) // decimate))
    net = _BatchNet(ps) if any(p.network for p in ps) else None
    with np.errstate(all="ignore"):
        for k in range(steps):
            if net is None:
                idx = (k % nf, k % nf, k % nb, k % nb, k % nr, k % nr)
                rx = tuple(r[i].copy() for r, i in zip(rings, idx))
                x, tx, row = tick(x, rx, k * dt, f_ext[k] if f_ext is not None else 0.0)
                for r, i, v in zip(rings, idx, tx):
                    r[i] = v
            else:  # the network channel, as Lane._advance_net; histories stay nominal-round-trip rings
                i = k % nr
                rf1, rf2, rb1, rb2 = net.receive(k)
                x, tx, row = tick(
                    x,
                    (rf1, rf2, rb1, rb2, rings[4][i].copy(), rings[5][i].copy()),
                    k * dt,
                    f_ext[k] if f_ext is not None else 0.0,
                )
                net.send(k, tx)
                rings[4][i], rings[5][i] = tx[4], tx[5]
            acc.update(k, row)
            if keep_idx and k % decimate == 0:
                for j, i in enumerate(keep_idx):
                    kept[j, :, k // decimate] = row[i]
            bad = ~((np.abs(row[_FS]) <= limit) & (np.abs(row[_FMD]) < _BLOWUP)) & alive
            if bad.any():
                diverged_step[bad] = k
                acc.freeze(bad)
                alive &= ~bad
    return acc.finish(diverged_step), kept, diverged_step


class _BatchSide:
    """``channel.Side`` over lanes: rows are ring slots, columns lanes."""

    def __init__(self, cap: int, L: int, link: channel.BatchLink):
        self.h = np.zeros((3, cap, L))  # sent value 1, value 2, cumulative primary-wave energy S
        self.arr = np.full((cap, L), channel.EMPTY, dtype=np.int64)
        self.last = np.full(L, channel.EMPTY, dtype=np.int64)
        self.v = np.zeros((3, L))  # held packet (v1, v2, S)
        self.rel = np.zeros(L)
        self.sent = np.zeros(L)
        self.link = link


class _BatchNet:
    """The network channel of a batch (``channel`` module doc); equals ``Lane._advance_net`` lane by lane."""

    def __init__(self, ps: list[Params]):
        L = len(ps)
        self.cap = max(channel.max_delay_steps(p) for p in ps)
        self.dt = ps[0].dt
        self.lanes = np.arange(L)
        self.lim = np.array([p.wave_energy_limit for p in ps]) & bool(REGISTRY[ps[0].structure].WAVE_CHANNEL)
        self.any_lim = bool(self.lim.any())
        self.sides = [
            _BatchSide(self.cap, L, channel.BatchLink(ps, d, self.cap - 1)) for d in (channel.FORWARD, channel.BACKWARD)
        ]

    def receive(self, k: int):
        slot = k % self.cap
        out = []
        for sd in self.sides:
            s = sd.arr[slot]
            new = s > sd.last
            if new.any():
                sd.last = np.where(new, s, sd.last)
                sd.v = np.where(new, sd.h[:, s % self.cap, self.lanes], sd.v)
            sd.arr[slot] = channel.EMPTY
            r1 = sd.v[0]
            if self.any_lim:
                r1, sd.rel = channel.limit_wave(ops.BATCH, r1, sd.rel, sd.v[2], self.dt, self.lim)
            out += [r1, sd.v[1].copy()]
        return out

    def send(self, k: int, tx) -> None:
        slot = k % self.cap
        for sd, v1, v2 in ((self.sides[0], tx[0], tx[1]), (self.sides[1], tx[2], tx[3])):
            sd.sent = sd.sent + 0.5 * self.dt * v1 * v1
            sd.h[0, slot], sd.h[1, slot], sd.h[2, slot] = v1, v2, sd.sent
            a = sd.link.draw(k)
            ok = a >= 0
            sd.arr[a[ok] % self.cap, self.lanes[ok]] = k
