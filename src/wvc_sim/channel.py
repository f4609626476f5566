"""Packet network models for the delayed channel: time-varying delay (jitter, random walk, recorded trace),
packet loss (Bernoulli, Gilbert-Elliott bursts) and reordering, plus the wave energy limiter that keeps the
wave channel passive under them: real networks are the paper's own future work (§6).

Packet semantics (one packet per tick and direction, the 1 kHz packet rate of the paper's experiments §5.1):

* At tick k the sender emits packet k (the structure's two values for that direction). It gets its own delay
  d_k >= 1 steps (``delay_steps``), or is lost. It arrives at tick k + d_k.
* At tick j the receiver uses the **newest** packet (highest send index) that has arrived so far. A packet
  older than one already used (it was overtaken) is dropped: reordering is handled as "keep newest".
* When nothing new arrived the receiver **holds** the last value it used (zero-order hold, the usual
  practice; 0 before the first packet).
* With a constant delay N this is exactly the FIFO of ``simulate.Lane``: packet j - N is used at tick j.

Delay of packet k, in whole steps, clipped to [1, capacity]:
    base_k = N (round(delay_s/dt), as the constant channel) or, with ``delay_trace``, the trace's delay at
             t = k dt (linear interpolation, the trace repeats), rounded to steps;
    d_k    = floor(base_k + J e_k + 1/2),  J = jitter_s/dt, with e_k by ``jitter_model``:
      none      e = 0
      uniform   e ~ U(-1, 1)                       (jitter_s = half-width)
      gaussian  e ~ standardised Irwin-Hall(4), a Gaussian truncated at +-2 sqrt 3 (jitter_s = std dev)
      walk      bounded random walk: an integer offset in [-floor(J), floor(J)] steps that moves by one step
                up or down with probability jitter_rate_hz*dt per tick (reflected at the bounds), so the
                delay drifts (Markov-modulated, a one-step-per-tick birth-death chain) and never reorders.
Loss of packet k: ``loss`` = long-run loss fraction. ``loss_burst`` = 0: independent (Bernoulli). loss_burst
= B >= 1: the Gilbert model (Gilbert-Elliott with a lossless good and an all-lost bad state): leave the bad
state with r = 1/B per packet (mean burst B packets), enter it with p = loss r/(1 - loss).

Randomness is a counter-based hash (SplitMix64 finaliser) of (seed, stream, k): no generator state, one
compiled draw (``draw``) for every lane, so batch lanes equal single runs, replay is exact, and a live change of
jitter/loss parameters needs no channel restart. Only the walk offset
and the Gilbert state are carried from tick to tick. Lanes of a batch with the same ``seed`` see the same
random numbers (common random numbers); give each lane its own seed for independent streams.

**Passivity: wave energy limiter** (``wave_energy_limit``, on by default). A time-varying delay, a held
(repeated) packet after a loss, or a duplicate can release more wave energy at the receiver than the sender
put in, and the wave channel stops being passive (Niemeyer & Slotine, "Towards force-reflecting
teleoperation over the internet", ICRA 1998; "Telemanipulation with time delays", IJRR 23(9), 2004;
Lozano, Chopra & Spong, "Passivation of force reflecting bilateral teleoperators with time varying delay",
Mechatronics 2002, who scale the received wave by sqrt(1 - dT/dt)). The remedy here is energy bounding of the
received wave, the passivity observer/controller of the time-domain passivity approach applied to the wave
channel (Ryu & Preusche, "Stable bilateral control of teleoperators under time-varying communication delay:
time domain passivity approach", ICRA 2007): each packet carries the sender's cumulative wave energy
S_k = sum_{i<=k} 1/2 w_i^2 dt; the receiver keeps the energy it has released, R = sum 1/2 w_recv^2 dt, and if
releasing the wave w this tick would give R + 1/2 w^2 dt > S (S of the newest packet it has), it releases
sign(w) sqrt(2 (S - R)/dt) instead. So for every direction sum 1/2 w_recv^2 dt <= sum 1/2 w_sent^2 dt, and as
F xdot = 1/2 u^2 - 1/2 v^2 at each port, E_ch = sum (1/2 u_m^2 - 1/2 u_s^2 + 1/2 v_s^2 - 1/2 v_m^2) dt >= 0.
With a constant delay and no loss the test never fires (R + e is computed from the same floats, in the same
order, as S), so results are bit-for-bit those of the constant channel. Wave energy the limiter withheld
(a lost or overtaken packet's share) stays available and is released with later waves.

**Passivity: rate scaling** (``wave_rate_scaling``, off by default; it replaces the limiter when on). Lozano, Chopra
and Spong's remedy for a time-varying delay T(t): the receiver scales the wave by sqrt(1 - dT/dt), so that the energy
it releases over dt is the energy sent over the span d(t - T) of send times it covers. Its discrete form here, exact in
energy: at each tick the receiver releases all the wave energy of the packets sent since the last one it used,
sign(w) sqrt(2 (S - R)/dt) with S and R as above (``rate_wave``): sqrt(1 - dT/dt) = sqrt(s_j - s_{j-1}) for equal
waves, 0 for a held packet (dT/dt = 1), sqrt(2) after an overtaken or lost one. So sum 1/2 w_recv^2 dt = sum 1/2
w_sent^2 dt over the packets used, E_ch >= 0 as with the limiter; at a constant delay and no loss it releases the
packet's own wave (sqrt(1) = 1, up to the rounding of the square root of a difference of sums).

The limiter acts on the **primary** wave of each direction (slot 1: u_m forward, v_s backward) of the wave
structures (``catalog.WAVE``: wvt, wvc, ye2009_force, ye2010_trajectory). WVC also
sends v_m forward and u_s backward for its compensation terms Delta u, Delta v; those are used as received
(held) and not limited: WVC's reservoirs are the passivity budget for the compensation, and they integrate
the *limited* primary waves (E'_s += dt (u_m(t-T)^2 - v_s^2) with u_m(t-T) the wave actually released), so
they account what was delivered. Power-variable structures (direct, bate2011) are not limited and show their
energy generation in E_ch; TDPA carries its own energy packets (E_in, held like any value) and its observers
work on the newest received energy, the Ryu-Preusche scheme itself. The side-local histories of ye2009/ye2010
(u_m(t-2T), v_s(t-2T)) stay one *nominal* round trip (n_fwd + n_back) long.
"""

from __future__ import annotations

import array
import math
import os
from functools import lru_cache

import numpy as np
from numba import njit

from . import resources, userfiles
from .params import ParamError, Params

M64 = (1 << 64) - 1
_GOLDEN = 0x9E3779B97F4A7C15
_C1 = 0xBF58476D1CE4E5B9
_C2 = 0x94D049BB133111EB
_SQRT3 = math.sqrt(3.0)
_2M32 = 2.0**-32
_2M16 = 2.0**-16
FORWARD, BACKWARD = 0, 1
_IH_SPREAD = 2.0 * _SQRT3  # |e| bound of the standardised Irwin-Hall(4)


def limit_wave(w, released, sent, dt):
    """The wave energy limiter (module doc): release at most the wave energy sent so far.

    With e = 1/2 w^2 dt: if released + e > sent, release sign(w) sqrt(2 (sent - released)/dt) (0 if none is
    left) and set released = sent; else pass w and add e. Returns (wave released, energy released so far).
    Plain Python that ``wvc_sim.kernel`` compiles."""
    e = 0.5 * dt * w * w
    if released + e > sent:
        a = sent - released
        return (math.copysign(math.sqrt(2.0 * a / dt), w) if a > 0.0 else 0.0), sent
    return w, released + e


def rate_wave(w, released, sent, dt):
    """Rate scaling (module doc): release all the wave energy sent since the last release, sign(w) sqrt(2 (sent -
    released)/dt) (0 if none), released = sent. Returns (wave released, energy released so far). Plain Python that
    ``wvc_sim.kernel`` compiles."""
    a = sent - released
    return (math.copysign(math.sqrt(2.0 * a / dt), w) if a > 0.0 else 0.0), sent


REMEDIES = ("none", "limit", "rate")
"""What a wave receiver does to the primary wave (``remedy``): nothing, the energy limiter, rate scaling."""


def remedy(p: Params, wave: bool) -> int:
    """The index in ``REMEDIES`` of the primary-wave remedy for set-up p (``wave``: its structure's channel carries
    waves; else none)."""
    if not wave:
        return 0
    return 2 if p.wave_rate_scaling else 1 if p.wave_energy_limit else 0


_U30, _U27, _U31, _U32, _U16, _U48 = (np.uint64(n) for n in (30, 27, 31, 32, 16, 48))
_UC1, _UC2, _UGOLDEN = np.uint64(_C1), np.uint64(_C2), np.uint64(_GOLDEN)
_U_LO32, _U_LO16 = np.uint64(0xFFFFFFFF), np.uint64(0xFFFF)


@njit(cache=True)
def _mix(z):
    """SplitMix64 finaliser (a bijection of 64-bit words; uint64 multiplication wraps mod 2^64)."""
    z = (z ^ (z >> _U30)) * _UC1
    z = (z ^ (z >> _U27)) * _UC2
    return z ^ (z >> _U31)


def seed_key(seed: int, stream: int) -> int:
    """The per-(seed, stream) key; stream 0..3: forward/backward x (delay+loss word, Gaussian word)."""
    with np.errstate(over="ignore"):
        return int(_mix(_mix(np.uint64(int(seed) & M64)) + np.uint64(((stream + 1) * _C2) & M64)))


@njit(cache=True)
def hash64(key, k):
    """The random 64-bit word of packet k of a stream (key: uint64)."""
    return _mix(key + np.uint64(k + 1) * _UGOLDEN)


# --- delay traces ------------------------------------------------------------------------------------------


MAX_DELAY_S = 5.0
"""The longest one-way delay a trace may hold (the range of ``delay_s``)."""


MAX_TRACE_PERIOD_S = 3600.0
"""The longest period a delay trace may have: its per-step tables hold one period (8 B a step: 29 MB at 1 ms)."""

_TRACE_ALLOWED = "a CSV file of t_s, fwd_s, back_s (or t_s, rtt_s) rows, or a shipped trace name"


def _trace_text(path: str) -> str:
    """The text of a delay trace: a shipped trace by name (``wvc_sim.resources``), else a file path as given, read by
    ``userfiles.read_text`` (a regular file under its cap)."""
    if not os.path.lexists(path):
        shipped = resources.find("delay_traces", path)
        if shipped is None:
            names = ", ".join(resources.names("delay_traces"))
            raise ParamError(f"delay_trace={path!r} refused: no such file, and no shipped trace of that name ({names})")
        return shipped.read_text()
    return userfiles.read_text(path, "delay_trace", _TRACE_ALLOWED, userfiles.CAPS["delay_trace"])


@lru_cache(maxsize=16)
def load_delay_trace(path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A recorded delay trace: CSV rows ``t_s, fwd_s, back_s`` (one-way delays of the packet sent at t) or
    ``t_s, rtt_s`` (split equally), '#' comments and a header row allowed, strictly increasing t."""
    rows = []  # a refusal names the line, never its content (the file may not be a trace at all)
    for line, rec in userfiles.csv_rows(_trace_text(path), f"delay_trace {path}"):
        if not rec or rec[0].strip().startswith("#"):
            continue
        try:
            vals = [float(v) for v in rec[:3]]
        except ValueError:
            if rows:
                raise ParamError(f"delay_trace {path}: line {line} is not t,fwd,back numbers") from None
            continue  # header
        if len(vals) == 2:
            vals = [vals[0], vals[1] / 2.0, vals[1] / 2.0]
        if len(vals) != 3:
            raise ParamError(f"delay_trace {path}: line {line} is not t,fwd,back or t,rtt")
        rows.append(vals)
    if len(rows) < 2:
        raise ParamError(f"delay_trace {path}: needs at least two rows")
    t, f, b = np.asarray(rows).T
    if not (np.all(np.isfinite(rows)) and np.all(np.diff(t) > 0) and f.min() >= 0 and b.min() >= 0):
        raise ParamError(f"delay_trace {path}: t must increase strictly and delays be finite and >= 0")
    if max(f.max(), b.max()) > MAX_DELAY_S:
        raise ParamError(
            f"delay_trace {path}: a delay of {max(f.max(), b.max()):.4g} s refused; allowed [0, {MAX_DELAY_S:g}] s "
            "one way (the delay_s range)"
        )
    span = (t[-1] - t[0]) * len(t) / (len(t) - 1)  # the period: trace_period_steps
    if span > MAX_TRACE_PERIOD_S:
        raise ParamError(
            f"delay_trace {path}: its period (t_last - t_first + the mean spacing) is {span:.4g} s; allowed at most "
            f"{MAX_TRACE_PERIOD_S:g} s (one table entry per step of it)"
        )
    t.flags.writeable = f.flags.writeable = b.flags.writeable = False
    return t, f, b


def trace_period_steps(path: str, dt: float) -> int:
    """Steps in one period of a delay trace at step dt: the length of its tables (``trace_steps``)."""
    t = load_delay_trace(path)[0]
    return max(1, round((t[-1] - t[0] + (t[-1] - t[0]) / (len(t) - 1)) / dt))


TRACE_TABLE_BYTES = 8
"""Bytes per period step of ``trace_steps``'s two tables (4 each way), for the memory estimate."""


@lru_cache(maxsize=32)
def trace_steps(path: str, dt: float) -> tuple[array.array, array.array]:
    """The trace's base delay of the packet sent at step k (index k mod period), in steps >= 1, both ways
    (compact int arrays: 4 bytes a step each way).

    The trace repeats with period t_last - t_first + (mean sample spacing); delays are linearly interpolated
    at k dt and rounded to whole steps."""
    t, f, b = load_delay_trace(path)
    n = trace_period_steps(path, dt)
    out = []
    for d in (f, b):
        tab = array.array("i", bytes(4 * n))
        for a in range(0, n, 1 << 16):  # in blocks: the float temporaries stay small for a long trace
            tk = t[0] + np.arange(a, min(n, a + (1 << 16))) * dt
            s = np.maximum(np.floor(np.interp(tk, t, d) / dt + 0.5), 1).astype(np.int32)
            tab[a : a + s.size] = array.array("i", s.tobytes())
        out.append(tab)
    return out[0], out[1]


# --- per-direction models ----------------------------------------------------------------------------------


def _jitter_steps(p: Params) -> float:
    return 0.0 if p.jitter_model == "none" else p.jitter_s / p.dt


def _gilbert(p: Params) -> tuple[float, float]:
    """(p_enter, r_leave) of the Gilbert chain for loss_burst >= 1."""
    r = 1.0 / p.loss_burst
    return p.loss * r / (1.0 - p.loss), r


def max_delay_steps(p: Params) -> int:
    """An upper bound of any packet's delay (steps), both directions: sizes the arrival rings."""
    if p.delay_trace:  # from the samples, not the tables (not built here): an interpolated delay is at most the
        _, f, b = load_delay_trace(p.delay_trace)  # largest sample, rounded to steps as ``trace_steps`` does, +1
        base = math.floor(max(f.max(), b.max()) / p.dt + 0.5) + 1  # for the interpolation's last bit
    else:
        base = max(p.n_fwd, p.n_back)
    J = _jitter_steps(p)
    spread = {"none": 0.0, "uniform": 1.0, "gaussian": _IH_SPREAD, "walk": 1.0}[p.jitter_model]
    return int(base + math.ceil(J * spread)) + 2


MODELS = ("none", "uniform", "gaussian", "walk")
LINK_DTYPE = np.dtype(
    [
        ("base", np.int64),  # nominal delay (steps), without a trace
        ("period", np.int64),  # length of the trace's delay table (0: no trace)
        ("cap", np.int64),  # largest delay (steps)
        ("model", np.int64),  # index in MODELS
        ("J", np.float64),  # jitter size (steps)
        ("q", np.float64),  # walk: probability of a step down (= of a step up) per tick
        ("off_max", np.int64),  # walk: offset bound (steps)
        ("off", np.int64),  # walk: offset now (state)
        ("loss", np.float64),
        ("burst", np.int64),  # 1: Gilbert losses
        ("bad", np.int64),  # Gilbert: 1 in the bad state (state)
        ("p_enter", np.float64),
        ("r_leave", np.float64),
        ("key", np.uint64),  # delay+loss stream
        ("key_g", np.uint64),  # Gaussian stream
    ]
)
"""One direction's delay and loss model (``Link``), and its two state values, as a record the kernel reads."""


@njit(cache=True)
def draw(L, tab, k):
    """Arrival tick of packet k on link L (a LINK_DTYPE record; its walk offset and Gilbert state advance), or
    -1 if it is lost (module doc). ``tab``: the delay trace's table (steps), empty without a trace."""
    z = hash64(L.key, k) if (L.loss > 0.0 or L.J > 0.0) else np.uint64(0)
    lost = False
    if L.loss > 0.0:
        u = float(z & _U_LO32) * _2M32
        if L.burst:
            L.bad = (u >= L.r_leave) if L.bad else (u < L.p_enter)
            lost = L.bad != 0
        else:
            lost = u < L.loss
    base = tab[k % L.period] if L.period > 0 else L.base
    if L.model == 0 or L.J == 0.0:
        d = base
    elif L.model == 3:  # walk
        u = float(z >> _U32) * _2M32
        off = L.off
        if u < L.q:
            off -= 1
        elif u >= 1.0 - L.q:
            off += 1
        m = L.off_max
        if off > m:  # reflect at the bounds (clamped: a zero-width band stays at 0)
            off = max(-m, 2 * m - off)
        elif off < -m:
            off = min(m, -2 * m - off)
        L.off = off
        d = base + off
    else:
        if L.model == 1:  # uniform
            e = 2.0 * (float(z >> _U32) * _2M32) - 1.0
        else:  # gaussian: standardised sum of four 16-bit uniforms
            g = hash64(L.key_g, k)
            w = (g & _U_LO16) + ((g >> _U16) & _U_LO16) + ((g >> _U32) & _U_LO16) + (g >> _U48)
            e = ((float(w) + 2.0) * _2M16 - 2.0) * _SQRT3
        d = math.floor(base + L.J * e + 0.5)
    if d < 1:
        d = 1
    elif d > L.cap:
        d = L.cap
    return -1 if lost else k + d


_NO_TABLE = np.zeros(0, np.int32)


class Link:
    """One direction of the channel, one lane: its model as a LINK_DTYPE record (``rec``) and trace table."""

    def __init__(self, p: Params, direction: int, cap: int):
        self.direction = direction
        self.rec = np.zeros(1, LINK_DTYPE)
        self.configure(p, cap)

    def configure(self, p: Params, cap: int) -> None:
        """New parameters between ticks; the walk offset and the Gilbert state are kept (clamped)."""
        d, r = self.direction, self.rec
        # a view of the cached int32 table (no per-lane copy: ``memory``'s estimate counts one table)
        self.tab = np.frombuffer(trace_steps(p.delay_trace, p.dt)[d], np.int32) if p.delay_trace else _NO_TABLE
        J = _jitter_steps(p)
        walk = p.jitter_model == "walk"
        off_max = math.floor(J) if walk else 0
        burst = p.loss_burst > 0.0 and p.loss > 0.0
        p_enter, r_leave = _gilbert(p) if burst else (0.0, 1.0)
        r["base"] = p.n_fwd if d == FORWARD else p.n_back
        r["period"] = self.tab.size
        r["cap"] = cap
        r["model"] = MODELS.index(p.jitter_model)
        r["J"] = J
        r["q"] = min(1.0, p.jitter_rate_hz * p.dt) * 0.5
        r["off_max"] = off_max
        r["off"] = max(-off_max, min(off_max, int(r["off"][0])))
        r["loss"] = p.loss
        r["burst"] = burst
        if not burst:
            r["bad"] = 0
        r["p_enter"], r["r_leave"] = p_enter, r_leave
        r["key"] = seed_key(p.seed, d)
        r["key_g"] = seed_key(p.seed, d + 2)

    def draw(self, k: int) -> int:
        """Arrival tick of packet k, or -1 (``draw``)."""
        return int(draw(self.rec[0], self.tab, k))


# --- channel state of one lane (plain Python) ---------------------------------------------------------------

EMPTY = -(1 << 62)
"""Arrival slot with no packet (below any send index, also the negative ones of a converted constant ring)."""


HELD_DTYPE = np.dtype(
    [
        ("last", np.int64),
        ("v1", np.float64),
        ("v2", np.float64),
        ("vS", np.float64),
        ("rel", np.float64),
        ("sent", np.float64),
    ]
)
"""A receiver's held packet (send index ``last``, values v1, v2, the sender's energy vS), the wave energy it has
released (``rel``), and the sender's cumulative primary-wave energy (``sent``)."""


class Side:
    """One direction of one lane: the sender's history ``h`` (rows v1, v2, cumulative primary-wave energy S; by
    send index mod cap), the arrival slots ``arr`` (by arrival tick mod cap: newest send index arriving then),
    and the receiver's ``held`` record (HELD_DTYPE)."""

    def __init__(self, cap: int, link: Link):
        self.h = np.zeros((3, cap))
        self.arr = np.full(cap, EMPTY, dtype=np.int64)
        self.held = np.zeros(1, HELD_DTYPE)
        self.held["last"] = EMPTY
        self.link = link

    def resize(self, k: int, old: int, new: int) -> None:
        """Grow the rings from ``old`` to ``new`` slots between ticks (the next tick is k), keeping everything."""
        h, arr = np.zeros((3, new)), np.full(new, EMPTY, dtype=np.int64)
        for s in range(k - old + 1, k):
            h[:, s % new] = self.h[:, s % old]
        for a in range(k, k + old):
            arr[a % new] = self.arr[a % old]
        self.h, self.arr = h, arr


class Net:
    """The network channel of one lane (both directions), stepped inline by ``simulate.Lane``."""

    def __init__(self, p: Params, k: int, rings: tuple | None = None, k0: int = 0):
        self.cap = max_delay_steps(p)
        self.fwd = Side(self.cap, Link(p, FORWARD, self.cap - 1))
        self.bwd = Side(self.cap, Link(p, BACKWARD, self.cap - 1))
        if rings is not None:  # continue a constant channel: its packets in flight keep their arrival ticks
            for side, r1, r2 in ((self.fwd, rings[0], rings[1]), (self.bwd, rings[2], rings[3])):
                n = len(r1)
                i0 = (k - k0) % n
                S = 0.0
                for m in range(n):
                    s, v1 = k - n + m, float(r1[(i0 + m) % n])
                    j = s % self.cap
                    S = S + 0.5 * p.dt * v1 * v1
                    side.h[:, j] = v1, r2[(i0 + m) % n], S
                    side.arr[(k + m) % self.cap] = s
                side.held["sent"] = S
                side.held["last"] = k - n - 1

    def configure(self, p: Params, k: int) -> None:
        """New jitter/loss/trace/seed between ticks: links re-read, rings grown if delays can now be longer."""
        cap = max_delay_steps(p)
        if cap > self.cap:
            for side in (self.fwd, self.bwd):
                side.resize(k, self.cap, cap)
            self.cap = cap
        for side in (self.fwd, self.bwd):
            side.link.configure(p, self.cap - 1)

    def to_rings(self, k: int, k0: int, rings: tuple) -> None:
        """Back to the constant FIFO: its slots get the last n sent values (packets in flight are re-timed to
        the constant delay; a packet may be used twice or skipped at the change-over)."""
        for side, r1, r2 in ((self.fwd, rings[0], rings[1]), (self.bwd, rings[2], rings[3])):
            n = len(r1)
            i0 = (k - k0) % n
            for m in range(n):
                j = (k - n + m) % self.cap
                r1[(i0 + m) % n], r2[(i0 + m) % n] = side.h[0, j], side.h[1, j]
