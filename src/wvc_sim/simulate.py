"""One lane: ``Lane`` (stepped by the offline run, the 1 kHz runner and its ghosts), ``run`` (every signal of
every step kept) and ``run_streaming`` (metrics, the rows written to CSV as they come). Many lanes at once are
``wvc_sim.batch``.

A lane steps through the compiled loops of ``wvc_sim.kernel`` (``pipeline.tick`` and the structure laws, compiled).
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
from pathlib import Path

import numpy as np

from . import channel, compiler, kernel, metrics, pipeline, stability
from .catalog import WAVE
from .inputs import trace_samples
from .params import Params, restarts_channel
from .signals import INDEX, NAMES

_FS = INDEX["f_s"]
_FMD = INDEX["f_md"]
_ECH = INDEX["E_ch"]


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


DEVICE_MASTER = {"M_i": 1.0, "dt_i": 0.0, "G": 0.0, "amplitude": 0.0, "f_bias": 0.0, "hand": 0.0}
"""The master's coefficients while a device is the master (``Lane.set_device``, docs/device.md): in ``pipeline.tick``
X = k_p (M_i xm_dot + dt_i f_h) becomes k_p xm_dot, the device's own velocity, with G = 0 (a law's f_md does not
move a device within the step: the device's own dynamics do, in the world), and the master's update keeps xm_dot;
no model operator force."""


def _records(a: np.ndarray) -> tuple[_Fields]:
    """A one-record structured array as plain Python indexes and reads it (``compiler.plain_loops``: ``a[0].field``)."""
    return (_Fields(a),)


class Lane:
    """One simulated set-up stepped from tick to tick; the offline run, the 1 kHz runner and its ghosts use it.

    Its rows hold ``signals`` (default: all of SIGNALS). It steps with its structure's compiled loops
    (``compiler.loops``), or with ``compiled=False`` the same loops as plain Python (``compiler.plain_loops``, until
    ``use_compiled``): ``kernel.advance`` over the constant channel or the network channel,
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
        self.device = False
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
        """The coefficients of p (with a device as the master: ``DEVICE_MASTER``) and its structure's loops:
        compiled, or plain Python (``compiler.plain_loops``)."""
        self.p = p
        self.c = pipeline.coefficients(p)
        if self.device:
            self.c = self.c._replace(**DEVICE_MASTER)
        if self.compiled:
            rec = pipeline.coefficient_array([p])
            for name, value in DEVICE_MASTER.items() if self.device else ():
                rec[name] = value
            self._rec, self._loops = rec[0], compiler.loops(p.structure)
        else:
            self._rec, self._loops = self.c, compiler.plain_loops(p.structure)

    def set_device(self, on: bool) -> None:
        """From the next step, a device is the master (``DEVICE_MASTER``; ``drive`` gives its state) or, not ``on``,
        the model master and operator of the parameters again, from the state the device left."""
        if on != self.device:
            self.device = on
            self._build(self.p)

    def drive(self, x_m: float, xm_dot: float) -> None:
        """The master's position and velocity from a device sample, held until the next (``set_device``): each step
        then integrates x_m by xm_dot, as the row shows it."""
        self.x = self.x._replace(xm=x_m, xm_dot=xm_dot)

    def use_compiled(self) -> None:
        """From the next step on, the compiled loops (loaded: ``warmup.warm``) instead of the plain ones: the same
        state, the same doubles (``compiler.plain_loops``), so the hand-over between two steps is seamless."""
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
        self.rings = np.zeros((len(kernel.RING), p.n_fwd + p.n_back))  # kernel.RING: forward, backward, histories
        self.k0 = self.k  # ring index origin
        self.net = channel.Net(p, self.k) if p.network else None
        self._remedy = channel.remedy(p, p.structure in WAVE)

    def _fifo(self) -> tuple[np.ndarray, ...]:
        """The FIFO rings (``kernel.RING``'s order) as views of their lengths: forward 1-2 (nf), backward 1-2 (nb),
        histories (nf + nb)."""
        nf, nb = self.p.n_fwd, self.p.n_back
        r, K = self.rings, kernel
        return r[K.F1, :nf], r[K.F2, :nf], r[K.B1, :nb], r[K.B2, :nb], r[K.HM, : nf + nb], r[K.HS, : nf + nb]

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
        self._remedy = channel.remedy(p, p.structure in WAVE)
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

    def _net(self, rec) -> kernel.Net | None:
        """The network channel's state as the loops read it (``kernel.Net``; ``rec`` makes each one-record array
        what the loops index), or None over the FIFO rings."""
        if self.net is None:
            return None
        F, B = self.net.fwd, self.net.bwd
        fwd = kernel.Wire(F.h, F.arr, rec(F.held), rec(F.link.rec), F.link.tab)
        back = kernel.Wire(B.h, B.arr, rec(B.held), rec(B.link.rec), B.link.tab)
        return kernel.Net(fwd, back, self._remedy)

    def step_into(self, n: int, out: np.ndarray) -> int:
        """``advance``, column i of ``out`` (every signal x steps) <- step i. Returns the steps run."""
        p = self.p
        args = (self._rec, self.x, self.watch, self.rings, p.n_fwd, p.n_back, self.k, self.k - self.k0, n, self.f_ext)
        if self.compiled or self.net is None:
            r = self._loops.advance(*args, out, float(p.force_limit), self._net(_same))
        else:  # plain Python reads a record's fields as attributes; the hash's uint64 arithmetic wraps, as compiled
            with np.errstate(over="ignore"):
                r = self._loops.advance(*args, out, float(p.force_limit), self._net(_records))
        done, code = r.done, r.code
        self.k, self.x, self.watch = r.k, r.x, r.w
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
    lane = Lane(p, trace, compiled=compiler.compile_pays(p.structure, p.steps))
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
    lane, acc = Lane(p, compiled=compiler.compile_pays(p.structure, p.steps)), metrics.Stream(p)
    buf = np.empty((len(NAMES), chunk))
    if csv_file is not None:
        csv_file.write(",".join(NAMES) + "\n")
    while lane.k < p.steps and not lane.diverged:
        data = buf[:, : lane.step_into(min(chunk, p.steps - lane.k), buf)].T  # (steps, signals)
        acc.update(data)
        if csv_file is not None:
            write_csv_rows(csv_file, data)
    return acc.finish(lane.diverged), lane.diverged
