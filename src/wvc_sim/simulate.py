"""Offline runs: one lane (every signal kept) and a batch (metrics and a few decimated signals per lane).

Both step through the compiled loops of ``wvc_sim.kernel`` (``pipeline.tick`` and the structure laws, compiled).
The channel is the constant FIFO rings by default; with jitter, loss or a delay trace (``Params.network``)
the lane uses the packet network of ``wvc_sim.channel`` (counter-based random draws, keep-newest/hold rules,
the wave energy limiter), which at zero jitter and loss gives bit-for-bit the constant channel's results.
"""

from __future__ import annotations

import array
import copy
import operator
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from . import channel, kernel, metrics, pipeline, stability, userfiles
from .params import ParamError, Params, restarts_channel
from .signals import INDEX, NAMES
from .structures import REGISTRY

_FS = INDEX["f_s"]
_FMD = INDEX["f_md"]
_ECH = INDEX["E_ch"]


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


divergence_reason = stability.limit_reason
"""Why a step passed the force limit or blew up (``stability.limit_reason``; the whole rule: ``stability``)."""


def _same(a: np.ndarray) -> np.ndarray:
    return a


class _Fields:
    """Element 0 of a structured array, its fields read and written as attributes, as numba's records are (a numpy
    record's own attributes would shadow fields of the same name: ``base``)."""

    __slots__ = ("_a",)

    def __init__(self, a: np.ndarray):
        object.__setattr__(self, "_a", a)

    def __getattr__(self, name: str):
        return self._a[name][0]

    def __setattr__(self, name: str, value) -> None:
        self._a[name][0] = value


def _records(a: np.ndarray) -> tuple[_Fields]:
    """A one-record structured array as plain Python indexes and reads it (``kernel.plain_loops``: ``a[0].field``)."""
    return (_Fields(a),)


class Lane:
    """One simulated set-up stepped from tick to tick; the offline run, the 1 kHz runner and its ghosts use it.

    Its rows hold ``signals`` (default: all of SIGNALS). It steps with its structure's compiled loops
    (``kernel.loops``), or with ``compiled=False`` the same loops as plain Python (``kernel.plain_loops``, until
    ``use_compiled``): ``advance_lane`` over the constant channel, ``advance_net`` over the network channel,
    and stops at a step that counts as unstable (``stability``; ``watch`` is the rule's state since the channel
    started, ``diverged`` says why)."""

    def __init__(
        self,
        p: Params,
        trace: tuple[np.ndarray, np.ndarray] | None = None,
        f_ext: Sequence[float] | None = None,
        signals: Sequence[str] = NAMES,
        compiled: bool = True,
    ):
        self.compiled = compiled
        self._set_signals(signals)
        f_ext = f_ext if f_ext is not None else trace_samples(p, p.steps, trace)
        self.f_ext = np.zeros(0) if f_ext is None else np.asarray(f_ext, dtype=float)
        self._buf = np.zeros((len(NAMES), 0))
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
        g._buf = np.zeros((len(NAMES), 0))
        g.diverged = None
        g.set_params(p, restart_channel=True)
        return g

    def _build(self, p: Params) -> None:
        """The coefficients of p and its structure's loops: compiled, or plain Python (``kernel.plain_loops``)."""
        self.p = p
        self.c = pipeline.coefficients(p)
        if self.compiled:
            self._rec, self._loops = pipeline.coefficient_array([p])[0], kernel.loops(p.structure)
        else:
            self._rec, self._loops = self.c, kernel.plain_loops(p.structure)

    def use_compiled(self) -> None:
        """From the next step on, the compiled loops (loaded: ``kernel.warm``) instead of the plain ones: the same
        state, the same doubles (``kernel.plain_loops``), so the hand-over between two steps is seamless."""
        if not self.compiled:
            self.compiled = True
            self._build(self.p)

    def reset(self) -> None:
        self.k = 0
        self.x = pipeline.initial_state(self.c)
        self.reset_channel()
        self._start_watch()
        self.diverged: str | None = None
        self.last_row: tuple[float, ...] | None = None

    def _start_watch(self) -> None:
        """The stability rule's state for a channel that starts now (a reset or a restart: ``stability``)."""
        p, x = self.p, self.x
        allow = stability.allowance(p.structure, x.E_m, x.E_s)
        length = stability.window_steps(p.n_fwd, p.n_back, p.dt)
        self.watch = stability.start(float(x.E_ch), float(x.E_m), float(x.E_s), allow, float(length))

    def energy(self) -> tuple[float, float]:
        """(G, A): the energy the channel has generated since it started and what the compensation was allowed
        so far (J; A = inf for a structure without reservoirs), as the stability rule counts them."""
        return stability.generated(self.watch, float(self.x.E_ch)), stability.allowed(self.watch)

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
        if restart_channel or restarts_channel(old, p):
            self.reset_channel()
            self.x = self.x._replace(E_m=float(p.E_m0), Ein_m=0.0, Eout_m=0.0, E_s=float(p.E_s0), Ein_s=0.0, Eout_s=0.0)
            self._start_watch()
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
        if self._buf.shape[1] < n:
            self._buf = np.zeros((len(NAMES), n))
        done = self.step_into(n, self._buf)
        out = (self._buf[:, :done] if self._cols is None else self._buf[self._cols, :done]).T
        if isinstance(rows, array.array):
            rows.frombytes(out.tobytes())
        elif rows is not None:
            rows.extend(map(tuple, out.tolist()))
        return done

    def _net(self, p: Params, args: tuple, F, B, rec) -> tuple:
        """``advance_net`` of the loops, with the two directions' state (``channel.Side``)."""
        return self._loops.advance_net(
            *args,
            float(p.force_limit),
            bool(self._limit),
            F.h,
            F.arr,
            rec(F.held),
            rec(F.link.rec),
            F.link.tab,
            B.h,
            B.arr,
            rec(B.held),
            rec(B.link.rec),
            B.link.tab,
        )

    def step_into(self, n: int, out: np.ndarray) -> int:
        """``advance``, column i of ``out`` (every signal x steps) <- step i. Returns the steps run."""
        p, net = self.p, self.net
        args = (self._rec, self.x, self.watch, self.rings, p.n_fwd, p.n_back, self.k, self.k - self.k0, n, self.f_ext)
        args = (*args, out)
        if net is None:
            done, self.k, self.x, self.watch, code = self._loops.advance_lane(*args, float(p.force_limit))
        else:
            F, B = net.fwd, net.bwd
            if self.compiled:
                done, self.k, self.x, self.watch, code = self._net(p, args, F, B, _same)
            else:  # plain Python reads a record's fields as attributes; the hash's uint64 arithmetic wraps, as compiled
                with np.errstate(over="ignore"):
                    done, self.k, self.x, self.watch, code = self._net(p, args, F, B, _records)
        if done:
            row = out[:, done - 1]
            self.last_row = tuple(row.tolist()) if self._pick is None else self._pick(row.tolist())
        if code:
            why = stability.reason(code, self.watch, row[_FS], row[_FMD], row[_ECH], p.force_limit, p.dt)
            self.diverged = why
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
    lane = Lane(p, trace, compiled=kernel.compile_pays(p.structure, p.steps))
    out = np.empty((len(NAMES), p.steps))
    data = out[:, : lane.step_into(p.steps, out)].T  # (steps, signals), each signal contiguous
    return Trace(p, data, lane.diverged, metrics.from_trace(p, data, lane.diverged))


CHUNK = 4096
"""Steps per chunk of a streamed run (``run_streaming``): 4096 rows of every signal, 655 kB."""


def run_streaming(p: Params, csv_file=None, chunk: int = CHUNK) -> tuple[dict, str | None]:
    """Simulate one lane keeping only what the metrics need (``metrics.Stream``): constant memory for any
    duration, the compiled loop stepping ``chunk`` steps at a time into one buffer. ``csv_file``: an open text
    file that gets every signal at every step, chunk by chunk (as ``Trace.to_csv``). Returns (metrics as
    ``run``'s, divergence reason)."""
    lane, acc = Lane(p, compiled=kernel.compile_pays(p.structure, p.steps)), metrics.Stream(p)
    buf = np.empty((len(NAMES), chunk))
    if csv_file is not None:
        csv_file.write(",".join(NAMES) + "\n")
    while lane.k < p.steps and not lane.diverged:
        data = buf[:, : lane.step_into(min(chunk, p.steps - lane.k), buf)].T  # (steps, signals)
        acc.update(data)
        if csv_file is not None:
            write_csv_rows(csv_file, data)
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
    scheduler=None,
) -> BatchResult:
    """Simulate many parameter sets, lanes in parallel over ``workers`` cores (``kernel.run_lanes``); every
    lane equals ``run`` of its params.

    Lanes must share dt and duration (the kept signals' time axis); structures, delays and everything else
    may differ. A lane that diverges stops at the step it diverged: its metrics count up to that step, its
    kept signals are NaN after it. ``scheduler``: a Dask scheduler address or Client; the lanes then run in
    chunks on that cluster (``wvc_sim.cluster``), with the same results."""
    ps = list(ps)
    _check_lockstep(ps)
    p0 = ps[0]
    f_ext = trace_samples(p0, p0.steps, trace)
    keep_idx = np.array([INDEX[k] for k in keep], dtype=np.int64)
    n_keep = (p0.steps + decimate - 1) // decimate
    kept = np.zeros((len(keep_idx), len(ps), n_keep))
    met, dstep = lane_metrics(ps, workers, f_ext, keep_idx, decimate, kept, scheduler)
    kept_d = {k: kept[j] for j, k in enumerate(keep)}
    return BatchResult(ps, met, kept_d, np.arange(n_keep) * decimate * p0.dt, dstep)


def lane_metrics(
    ps: Sequence[Params],
    workers: int = 1,
    f_ext: Sequence[float] | None = None,
    keep_idx: np.ndarray | None = None,
    decimate: int = 10,
    kept: np.ndarray | None = None,
    scheduler=None,
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The metrics and diverging steps (-1: never) of any lanes, in the order of ``ps``: one compiled batch per
    structure over the constant channel, network lanes one by one. With ``keep_idx``, the signals of those
    indices every ``decimate``-th step into ``kept`` (signals, lanes, samples). With ``scheduler`` (a Dask
    address or Client), chunks of the lanes run on that cluster instead (``cluster.lane_metrics``)."""
    ps = list(ps)
    f_ext = np.zeros(0) if f_ext is None else np.asarray(f_ext, dtype=float)
    keep_idx = np.zeros(0, dtype=np.int64) if keep_idx is None else keep_idx
    if kept is None:
        kept = np.zeros((len(keep_idx), len(ps), 1))
    if scheduler is not None:
        from . import cluster

        return cluster.lane_metrics(ps, scheduler, f_ext, keep_idx, decimate, kept)
    sums = np.zeros((len(metrics.SUMS), len(ps)))  # one column per lane
    dstep = np.full(len(ps), -1, dtype=np.int64)
    groups: dict[str, list[int]] = {}
    for i, p in enumerate(ps):
        if p.network:
            _network_lane(p, f_ext, keep_idx, decimate, kept[:, i], sums[:, i], dstep[i : i + 1])
        else:
            groups.setdefault(p.structure, []).append(i)
    keep = keep_idx if keep_idx.size else None  # None: the loop without keeping (``kernel._block_run``)
    kernel.set_threads(workers)
    for structure, idx in groups.items():
        sub = [ps[i] for i in idx]
        rows = [(p.n_fwd, p.n_back, *metrics.shift_steps(p), p.steps) for p in sub]  # kernel.LANE_FIELDS
        lanes = np.array(rows, dtype=np.int64)
        limit = np.array([p.force_limit for p in sub], dtype=float)
        allow = np.array([stability.allowance(p.structure, p.E_m0, p.E_s0) for p in sub])
        cs = pipeline.coefficient_array(sub)
        kernel.batch(structure, cs, lanes, limit, allow, f_ext, keep, decimate, sums, dstep, kept, np.array(idx))
    s = dict(zip(metrics.SUMS, sums))
    s["steps"] = s["steps"].astype(int)
    k_p, k_f = np.array([p.k_p for p in ps]), np.array([p.k_f for p in ps])
    return metrics.finish(s, k_p, k_f, dstep >= 0, scalar=False), dstep


def _network_lane(p: Params, f_ext, keep_idx, decimate, kept, sums, dstep) -> None:
    """One network-channel lane of a batch: its full run, reduced to the batch's sums and kept signals."""
    lane = Lane(p, f_ext=f_ext if f_ext.size else None)
    out = np.empty((len(NAMES), p.steps))
    data = out[:, : lane.step_into(p.steps, out)].T
    sums[:] = [metrics.trace_sums(p, data)[key] for key in metrics.SUMS]
    dstep[0] = data.shape[0] - 1 if lane.diverged else -1
    for q, i in enumerate(keep_idx):
        col = data[::decimate, i]
        kept[q, : col.size] = col
        kept[q, col.size :] = np.nan
