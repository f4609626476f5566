"""The regulator tuner: the settings (β, E'(0), b, ...) that minimise a metric (force RMSE by default) for a given
set-up (delay, tissue, operator input), among those that keep the paper's energy accounting and do not diverge.

Search (``search``): scipy's ``differential_evolution`` with ``vectorized=True``: each generation's whole
population is one compiled batch (``maps.batch_metrics``, one lane per candidate), so a generation of 45
candidates of 10 s costs about as much as 45 single runs at C speed. No polish (a gradient step through a
simulation is not worth its lanes); the best candidate is then refined along each parameter: one batch scans
every parameter over its bounds with the others fixed, and moves to a better point if a scan found one (at most
``REFINE_ROUNDS`` times).

Feasible (``feasible``), by default the paper's own accounting (``allowance``): the lane did not diverge, WVC's
reservoirs never went negative (Eqs. 23-24), and the energy the channel generated (−E_ch, Eq. 11) never exceeded
what the compensation was allowed, the reservoirs' initial energy plus what they collected (docs/analysis.md).
The last is ``stability``'s energy rule, which every lane steps through: a lane that breaks it diverges there. A
structure without reservoirs is allowed nothing: its channel energy never goes negative (Eq. 11). With
``max_energy`` J instead: stable, and at most that much generated whatever the reservoirs did (0 J leaves WVC only
β ≈ 0, plain WVT, since WVC with β > 0 spends its reservoirs). An infeasible candidate scores ``PENALTY`` plus how
far it broke the rule and, if it diverged, the energy it generated, in J (so the search is pulled back).

Degenerate (``DEGENERATE_GAIN``): a WVC optimum whose regulator gain stayed near 0 over the run is WVT with
another name; the result says so, and what it costs against the paper's choice.

Flatness (``flat_range``, from the refine's last scans around the optimum): the range of each parameter whose
metric stays within ``FLAT_TOL`` (5 %) of the optimum (feasible, contiguous around it, the others fixed) says how
much that parameter matters: a wide range, the metric barely depends on it. ``worst``: the worst feasible metric
of the scan over the bounds, as a ratio to the optimum's.

The regulator's gain is k = 1 − e^(−βE') (Eqs. 25–26), so β and E'(0) act mostly through their product: the
optimum is a curve βE'(0) ≈ const, and tuning either one alone reaches it (docs/analysis.md).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from . import budget, compiler
from .catalog import RESERVOIRS
from .maps import METRIC_CHOICES, batch_metrics, check_bounds, fields_of, split_range
from .metrics import Stream
from .params import ParamError, Params, check_value
from .signals import INDEX, NAMES
from .simulate import CHUNK, Lane
from .stability import VOID, void_tracking

DEFAULT_BOUNDS = {"reg_beta": (0.0, 2.0), "E0": (0.1, 50.0), "b": (1.0, 200.0)}
"""What ``tune`` searches when no bounds are given: β and E'(0) (b when asked)."""
PAPER = {"reg_beta": 0.2, "E0": 10.0, "b": 40.0}
"""The paper's simulation choice (§5.2: α = 1, β = 0.2, E'(0) = 10 J, b = 40 N s/m)."""
ENERGY_TOL = 1e-9  # J
"""The structures with energy reservoirs (Eqs. 23-26): their compensation is allowed the reservoirs' energy."""
FULL_GAIN = 0.99
"""A WVC optimum whose mean gain is above this is direct force feedback (k = 1 is Eq. 16; ρ < 0.005 leaves WVT's
bias terms cut 200-fold, docs/model.md §3.3): said in a note, since the force RMSE is then ~0 by its definition,
oscillating or not, and only the run's length speaks for its stability."""
DEGENERATE_GAIN = 0.1
"""A WVC optimum whose regulator gain k = (k_m + k_s)/2 (Eqs. 25-26) averaged below this over the run is
degenerate, the compensation effectively off: WVC is WVT with its bias terms (Eqs. 12-13) scaled by
ρ = (1 − k)/(1 + k) (docs/model.md §3.3), and k < 0.1 leaves ρ > 0.82, less than a fifth of the bias removed."""
PENALTY = 1e6
FLAT_TOL = 0.05
FLAT_POINTS = 41
FINE_POINTS = 21
REFINE_ROUNDS = 4
SEED_MAX = 2**32 - 1  # scipy's (numpy's legacy) seeds


@dataclass(frozen=True)
class Bound:
    key: str
    lo: float
    hi: float


def make_bound(spec: Any) -> Bound:
    """A bound from ``"KEY:LO:HI"`` or ``(key, lo, hi)``; refused (ParamError naming the field and its allowed
    range) when the key is not numeric, a bound is outside the field's range, or lo >= hi."""
    key, lo, hi = split_range(spec, "--param", "KEY:LO:HI")
    lo_f, hi_f, field_ = check_bounds("tune", key, lo, hi)
    if not lo_f < hi_f:
        raise ParamError(f"tune {key}: lo={lo_f:g} >= hi={hi_f:g} refused: need lo < hi within {field_.allowed()}")
    return Bound(key, lo_f, hi_f)


def candidates(base: Params, bounds: Sequence[Bound], x: np.ndarray) -> list[Params]:
    """One Params per column of x (parameters x candidates); each value is inside its checked bounds."""
    out = []
    for col in np.atleast_2d(x).T:
        over = {f: float(v) for b, v in zip(bounds, col) for f in fields_of(b.key)}
        out.append(base.replace_numbers(over))
    return out


def allowance(met: dict[str, np.ndarray], ps: Sequence[Params]) -> dict[str, np.ndarray]:
    """The paper's energy accounting of each lane, what ``feasible`` holds it to by default:

    (a) the reservoirs never negative, min_t min(E'_m, E'_s) >= 0 (Eqs. 23-24, the paper's J; the regulator,
        Eqs. 25-26, assumes they are not empty): ``reservoirs_min``, +inf for a structure without reservoirs;
    (b) the energy the channel generated, G(t) = −E_ch(t) (Eq. 11, physical J), never above what the compensation was
        allowed, A(t) = ½(E'_m(0) + E'_s(0) + C(t)) with C(t) = ∫ ([dE'_m/dt]⁺ + [dE'_s/dt]⁺) dt what the reservoirs
        collected (Eqs. 23-24; the ½: the paper's J are twice physical, docs/model.md §3.4). For WVC that is
        ``stability``'s energy rule, checked at every step in the compiled loops (``stability.step``): a lane that
        breaks it stops there and counts as diverged (``diverged_step`` >= 0). A structure without reservoirs is
        allowed nothing (Eq. 11: E_ch >= 0): ``energy_over`` is what it generated, 0 for WVC.

    Returns ``reservoirs_min`` and ``energy_over`` per lane."""
    res = np.array([p.structure in RESERVOIRS for p in ps])
    gen = np.asarray(met["energy_generated"], float)
    return {
        "reservoirs_min": np.where(res, np.minimum(met["E_m_min"], met["E_s_min"]), np.inf),
        "energy_over": np.where(res, 0.0, gen),
    }


def _excess(met: dict[str, np.ndarray], max_energy: float | None) -> np.ndarray:
    """How far (J, >= 0; NaN for a non-finite figure) each lane broke the energy rule: with ``max_energy``, the energy
    generated beyond it; by default (None) the reservoirs' debt plus what a structure without reservoirs generated
    (``allowance``; ``met`` holds its keys)."""
    if max_energy is not None:
        return np.maximum(np.asarray(met["energy_generated"], float) - max_energy, 0.0)
    return np.maximum(-np.asarray(met["reservoirs_min"], float), 0.0) + np.asarray(met["energy_over"], float)


def feasible(met: dict[str, np.ndarray], max_energy: float | None = None) -> np.ndarray:
    """Stable (no divergence by ``stability``'s rule, which for WVC holds the energy generated within its allowance)
    and within the rest of the paper's accounting (``allowance``; ``met`` holds its keys), or with ``max_energy``:
    at most that many J (+ ``ENERGY_TOL``) generated by the channel."""
    with np.errstate(invalid="ignore"):
        return (met["diverged_step"] < 0) & (_excess(met, max_energy) <= ENERGY_TOL)


def score(met: dict[str, np.ndarray], metric: str, max_energy: float | None = None) -> np.ndarray:
    """The metric where feasible (and finite), else PENALTY + how far the lane broke the energy rule (J), and the
    energy generated by a lane that diverged (so the search is pulled back towards stable, passive lanes)."""
    v = np.asarray(met[metric], dtype=float)
    ok = feasible(met, max_energy) & np.isfinite(v)
    gen = np.nan_to_num(np.asarray(met["energy_generated"], float), nan=0.0, posinf=1e6)
    off = np.nan_to_num(_excess(met, max_energy), nan=0.0, posinf=1e6) + np.where(met["diverged_step"] >= 0, gen, 0.0)
    return np.where(ok, v, PENALTY + off)


def lane_figures(ps: Sequence[Params], workers: int = 1, scheduler=None) -> dict[str, np.ndarray]:
    """``maps.batch_metrics`` of the lanes with their ``allowance``."""
    met = batch_metrics(ps, workers=workers, scheduler=scheduler)
    met.update(allowance(met, ps))
    return met


def lane_report(p: Params, metric: str) -> dict[str, Any]:
    """What a result says of one lane, from running it again (in chunks, constant memory, as
    ``simulate.run_streaming``): its ``metric`` (NaN for a tracking figure of a run that ``stability`` stopped,
    ``stability.void_tracking``), ``energy_generated`` (the largest −E_ch, Eq. 11), ``energy_allowed``
    (``stability``'s allowance A at the run's end, ``allowance``; 0 for a structure without reservoirs),
    ``reservoirs_min``, ``gain_mean`` (k = (k_m + k_s)/2 averaged over the run, Eqs. 25-26),
    ``peak_contact_force``, ``unstable`` (why ``stability`` stopped it, or None) and ``stopped_s`` (when)."""
    lane, acc, gain = Lane(p), Stream(p), 0.0
    buf = np.empty((len(NAMES), CHUNK))
    while lane.k < p.steps and not lane.diverged:
        data = buf[:, : lane.step_into(min(CHUNK, p.steps - lane.k), buf)].T
        acc.update(data)
        gain += float(np.sum(data[:, INDEX["k_m"]] + data[:, INDEX["k_s"]]))
    m = void_tracking(acc.finish(lane.diverged), lane.diverged)  # a stopped run has no tracking figures
    res = p.structure in RESERVOIRS

    def num(v):
        return math.nan if v is None else float(v)

    return {
        metric: num(m[metric]),
        "energy_generated": num(m["energy_generated"]),
        "energy_allowed": float(lane.energy()[1]) if res else 0.0,
        "reservoirs_min": min(num(m["E_m_min"]), num(m["E_s_min"])) if res else math.inf,
        "gain_mean": 0.5 * gain / lane.k if lane.k else math.nan,
        "peak_contact_force": num(m["peak_contact_force"]),
        "unstable": lane.diverged,
        "stopped_s": lane.k * p.dt if lane.diverged else None,
    }


Evaluate = Callable[[np.ndarray], np.ndarray]
"""Scores of candidates: x (parameters x candidates) -> (candidates,)."""


def search(evaluate: Evaluate, lo: np.ndarray, hi: np.ndarray, seed: int = 0, popsize: int = 15, maxiter: int = 30):
    """scipy's differential evolution, each generation one call of ``evaluate`` (vectorized). Returns
    (best x, best score, generations, evaluations)."""
    from scipy.optimize import differential_evolution

    count = [0, 0]

    def f(x: np.ndarray) -> np.ndarray:
        count[0] += 1
        count[1] += np.atleast_2d(x).shape[1]
        return evaluate(np.atleast_2d(x))

    res = differential_evolution(
        f,
        list(zip(lo, hi)),
        vectorized=True,
        updating="deferred",
        polish=False,
        seed=seed,
        popsize=popsize,
        maxiter=maxiter,
        tol=1e-4,
    )
    return np.asarray(res.x, float), float(res.fun), count[0], count[1]


def flat_range(values: np.ndarray, scores: np.ndarray, best: float, at: int, tol: float = FLAT_TOL):
    """The contiguous range of ``values`` around index ``at`` whose score is within ``tol`` of ``best``."""
    ok = scores <= best * (1.0 + tol) + 1e-15
    i = j = at
    while i > 0 and ok[i - 1]:
        i -= 1
    while j < len(values) - 1 and ok[j + 1]:
        j += 1
    return float(values[i]), float(values[j])


@dataclass
class TuneResult:
    metric: str
    best: dict[str, float]  # key -> value at the optimum
    value: float  # the metric there
    feasible: bool
    flat: dict[str, tuple[float, float]]  # key -> range within FLAT_TOL of the optimum (others fixed)
    worst: dict[str, float]  # key -> the worst feasible metric of its scan over the bounds, / the optimum's
    paper: dict[str, float]  # the paper's choice (those keys searched) ...
    paper_value: float  # ... its metric (NaN if infeasible or not comparable)
    paper_feasible: bool
    generations: int
    lanes: int
    wall_s: float
    params: Params
    bounds: tuple[Bound, ...]
    max_energy: float | None = None  # the rule: None the paper's accounting (``allowance``), else at most this many J
    figures: dict[str, Any] = field(default_factory=dict)  # the optimum's ``lane_report``
    paper_figures: dict[str, Any] = field(default_factory=dict)  # the paper's choice's (even infeasible)
    degenerate: bool = False  # a WVC optimum with its mean gain below DEGENERATE_GAIN: WVT

    def to_dict(self) -> dict[str, Any]:
        def fin(v):
            return v if not isinstance(v, float) or math.isfinite(v) else None

        return {
            "structure": self.params.structure,
            "delay_s": self.params.delay_s,
            "metric": self.metric,
            "constraint": "reservoirs" if self.max_energy is None else {"max_energy": self.max_energy},
            "best": self.best,
            "value": fin(self.value),
            "feasible": self.feasible,
            "figures": {k: fin(v) for k, v in self.figures.items()},
            "degenerate": self.degenerate,
            "flat_within_5pct": {k: list(v) for k, v in self.flat.items()},
            "worst_over_bounds_ratio": {k: fin(v) for k, v in self.worst.items()},
            "paper": self.paper,
            "paper_value": fin(self.paper_value),
            "paper_feasible": self.paper_feasible,
            "paper_figures": {k: fin(v) for k, v in self.paper_figures.items()},
            "generations": self.generations,
            "lanes": self.lanes,
            "wall_s": self.wall_s,
        }

    def _energy(self, f: dict[str, float]) -> str:
        """The energy rule's figures of one lane, in words."""
        gen = f"generated {f['energy_generated']:.3g} J"
        if self.max_energy is not None:
            return f"{gen} of the {self.max_energy:g} J allowed (--max-energy)"
        if self.params.structure not in RESERVOIRS:
            return f"{gen}, none allowed (no reservoirs: E_ch >= 0, Eq. 11)"
        return (
            f"{gen}, allowed {f['energy_allowed']:.3g} J (E'(0) and what the reservoirs collected), reservoirs' "
            f"lowest {f['reservoirs_min']:.3g} J"
        )

    def _broken(self, f: dict[str, float]) -> str:
        """Why a lane is infeasible, in words."""
        if f["unstable"]:
            return f"unstable, stopped at {f['stopped_s']:.3g} s: {f['unstable']}"
        if self.max_energy is not None:
            return f"it generates {f['energy_generated']:.3g} J > {self.max_energy:g} J"
        if f["reservoirs_min"] < -ENERGY_TOL:
            return f"a reservoir falls to {f['reservoirs_min']:.3g} J"
        if self.params.structure not in RESERVOIRS and f["energy_generated"] > ENERGY_TOL:
            return f"it generates {f['energy_generated']:.3g} J, none allowed"
        return "its metric is not finite"

    def lines(self) -> list[str]:
        best = ", ".join(f"{k} = {v:.4g}" for k, v in self.best.items())
        f, pf = self.figures, self.paper_figures
        out = [
            f"{self.params.structure}, T = {self.params.delay_s * 1e3:g} ms, {self.params.duration_s:g} s runs: "
            f"optimum {best}: {self.metric} = {self.value:.4g}"
            + ("" if self.feasible else " (NO feasible candidate found: " + self._broken(f) + ")"),
        ]
        if f:
            out.append(f"  energy: {self._energy(f)}; mean regulator gain k = {f['gain_mean']:.3g}")
        for k, (a, b) in self.flat.items():
            bound = next(b_ for b_ in self.bounds if b_.key == k)
            share = (b - a) / (bound.hi - bound.lo)
            out.append(
                f"  flat: {k} in [{a:.4g}, {b:.4g}] keeps {self.metric} within 5 % ({share:.0%} of its bounds); "
                f"over its bounds the feasible worst is {self.worst[k]:.3g}x the optimum"
            )
        if self.paper and pf:
            pm, pe = pf[self.metric], pf["energy_generated"]
            head = "  paper's choice " + ", ".join(f"{k} = {v:g}" for k, v in self.paper.items())
            out.append(
                f"{head}: {self.metric} = {_fmt(pm)}{_times(pm, self.value)}, energy generated {pe:.3g} J"
                f"{_times(pe, f['energy_generated'])}, k = {pf['gain_mean']:.3g}"
                + ("" if self.paper_feasible else f"; infeasible: {self._broken(pf)}")
            )
        if self.degenerate:
            cost = ""
            if pf and math.isfinite(pf[self.metric]) and pf[self.metric] > 0:
                cost = (
                    f"; its {self.metric} is {self.value / pf[self.metric]:.3g}x the paper's choice's, for "
                    f"{f['energy_generated']:.3g} J generated against {pf['energy_generated']:.3g} J"
                )
            out.append(
                f"  DEGENERATE optimum: its regulator gain k averages {f['gain_mean']:.3g} < {DEGENERATE_GAIN:g} over "
                f"the run, the compensation is effectively off: this is plain WVT (docs/analysis.md){cost}"
            )
        if self.params.structure in RESERVOIRS and f and f["gain_mean"] > FULL_GAIN:
            peak = f"peak |f_s| {f['peak_contact_force']:.3g} N"
            if pf:
                peak += f" against the paper's choice's {pf['peak_contact_force']:.3g} N"
            out.append(
                f"  note: full gain (k averages {f['gain_mean']:.4g}): WVC is direct force feedback here (Eq. 16), so "
                "f_md = f_s(t - T) and the force RMSE is ~0 by its definition, oscillating or not; "
                f"{peak}; that it is stable is only what {self.params.duration_s:g} s runs showed (docs/analysis.md)"
            )
        out.append(f"  {self.lanes} lanes in {self.generations} batches, {self.wall_s:.2f} s")
        return out


def _fmt(v: float) -> str:
    """A figure, or ``stability.VOID`` where there is none."""
    return f"{v:.4g}" if math.isfinite(v) else VOID


def _times(a: float, b: float, what: str = "x the optimum's") -> str:
    """' (a/b x the optimum's)', or '' when the ratio means nothing."""
    if not (math.isfinite(a) and math.isfinite(b)) or abs(b) <= 1e-12:
        return ""
    return f" ({a / b:.3g}{what})"


def tune(
    base: Params,
    bounds: Sequence[Any] | None = None,
    metric: str = "rmse_force",
    duration_s: float | None = None,
    seed: int = 0,
    popsize: int = 15,
    maxiter: int = 30,
    workers: int = 1,
    scheduler=None,
    max_energy: float | None = None,
    max_lane_steps: int = budget.DEFAULT_MAX_LANE_STEPS,
    say=None,
) -> TuneResult:
    """Minimise ``metric`` over ``bounds`` (``"KEY:LO:HI"`` or (key, lo, hi); default β and E'(0)) for ``base``
    among the lanes that do not diverge and keep the paper's energy accounting (``allowance``), or with
    ``max_energy`` generate at most that many J; see the module doc. ``say(text)`` hears that the batch loops
    compile first, on a first run on this machine."""
    t0 = time.perf_counter()
    base, bl = _checked(base, bounds, metric, duration_s, seed, popsize, maxiter, max_energy, max_lane_steps)
    compiler.say_if_cold([base.structure], say)  # checked: now the compile (first run) is worth a line
    if isinstance(scheduler, str):  # one connection for every batch of the search, not one each
        from .cluster import client_for

        client = client_for(scheduler)
        try:
            return tune(base, bl, metric, None, seed, popsize, maxiter, workers, client, max_energy, max_lane_steps)
        finally:
            client.close()
    lanes = [0]

    def run(x: np.ndarray) -> dict[str, np.ndarray]:
        lanes[0] += x.shape[1]
        return lane_figures(candidates(base, bl, x), workers=workers, scheduler=scheduler)

    lo, hi = np.array([b.lo for b in bl]), np.array([b.hi for b in bl])
    x, _, gens, _ = search(
        lambda x: score(run(x), metric, max_energy), lo, hi, seed=seed, popsize=popsize, maxiter=maxiter
    )
    keys = [b.key for b in bl]
    paper = {k: PAPER[k] for k in keys if k in PAPER and bl[keys.index(k)].lo <= PAPER[k] <= bl[keys.index(k)].hi}
    x, scans, rounds = _refine(run, metric, max_energy, bl, x, paper)
    return _result(base, bl, metric, max_energy, x, scans, paper, gens + rounds, lanes[0], time.perf_counter() - t0)


def _checked(base, bounds, metric, duration_s, seed, popsize, maxiter, max_energy, max_lane_steps):
    """``tune``'s request checked (``ParamError`` naming what is refused) before anything runs: (base with the
    duration applied, the bounds as ``Bound``s)."""
    defaults = [(k, *v) for k, v in DEFAULT_BOUNDS.items() if k != "b"]
    bl = tuple(b if isinstance(b, Bound) else make_bound(b) for b in (bounds or defaults))
    keys = [b.key for b in bl]
    if len(set(keys)) != len(keys) or any(set(fields_of(a)) & set(fields_of(b)) for a in keys for b in keys if a != b):
        raise ParamError(f"tune: each parameter once: got {', '.join(keys)}")
    if metric not in METRIC_CHOICES:
        raise ParamError(f"tune: unknown metric {metric!r}: allowed {', '.join(METRIC_CHOICES)}")
    for name, v, lo, hi in (("popsize", popsize, 2, 1000), ("maxiter", maxiter, 1, 1000), ("seed", seed, 0, SEED_MAX)):
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise ParamError(f"tune: {name}={v!r} refused: allowed a whole number in [{lo}, {hi}]")
    if max_energy is not None and (
        isinstance(max_energy, bool) or not isinstance(max_energy, (int, float)) or not 0 <= max_energy <= 1e9
    ):
        raise ParamError(f"tune: max_energy={max_energy!r} refused: allowed [0, 1e9] J, or None for the reservoirs'")
    if duration_s is not None:
        check_value("duration_s", duration_s)
        base = base.replace(duration_s=float(duration_s))
    lo, hi = np.array([b.lo for b in bl]), np.array([b.hi for b in bl])
    candidates(base, bl, np.stack([lo, hi]).T)  # the corners pass the rules between fields, or refused now
    scan = len(bl) * (FLAT_POINTS + FINE_POINTS + 1) + 1  # a refine round's batch (``_scans``)
    lanes = popsize * len(bl) * (maxiter + 1) + (REFINE_ROUNDS + 1) * scan  # at most: the search, then the refine
    budget.check(lanes * base.steps, max_lane_steps, "tune", "a smaller --popsize or --maxiter, or shorter runs")
    return base, bl


class Scans(NamedTuple):
    """One refine round's scans (``_scans``): each parameter's grid, the scores of every lane of the round (the
    grids' lanes one after the other, then the paper's choice), the index of x itself in each grid, and where each
    grid's scores start (``offsets``, one more than the grids: the last is the paper's lane)."""

    grids: list[np.ndarray]
    scores: np.ndarray
    at: list[int]
    offsets: np.ndarray

    @property
    def best(self) -> float:
        return float(self.scores[self.offsets[0] + self.at[0]])  # every scan holds x itself: the same score


def _refine(run, metric, max_energy, bl, x, paper) -> tuple[np.ndarray, Scans, int]:
    """Each parameter scanned over its bounds (the others at x) in one batch, with the paper's choice; x moves to
    the best scanned point while one is better (the last round's scans are around the final x). Returns (x, the
    last round's ``Scans``, rounds)."""
    for round_ in range(REFINE_ROUNDS):
        grids, sc, at = _scans(run, metric, max_energy, bl, x, paper)
        scans = Scans(grids, sc, at, np.cumsum([0] + [g.size for g in grids]))
        off = scans.offsets
        j = int(np.argmin(sc[: off[-1]]))
        if not sc[j] < scans.best * (1.0 - 1e-9) or round_ == REFINE_ROUNDS - 1:
            break
        i = int(np.searchsorted(off, j, side="right")) - 1  # the scan that found a better point: move there
        x = x.copy()
        x[i] = grids[i][j - off[i]]
    return x, scans, round_ + 1


def _result(base, bl, metric, max_energy, x, scans: Scans, paper, gens: int, lanes: int, wall_s: float):
    """The ``TuneResult`` of the optimum x and the last round's scans around it."""
    best_val, sc, off = scans.best, scans.scores, scans.offsets
    ok = best_val < PENALTY
    flat = {
        b.key: flat_range(g, sc[off[i] : off[i + 1]], best_val, scans.at[i]) if ok else (math.nan, math.nan)
        for i, (b, g) in enumerate(zip(bl, scans.grids))
    }
    worst = {}
    for i, b in enumerate(bl):
        s_i = sc[off[i] : off[i + 1]]
        s_i = s_i[s_i < PENALTY]
        worst[b.key] = float(s_i.max() / best_val) if ok and best_val > 0 else math.nan
    pp = float(sc[-1])
    p_ok = bool(pp < PENALTY) and bool(paper)
    params = candidates(base, bl, x[:, None])[0]
    at_paper = candidates(base, bl, _at_paper(bl, x, paper)[:, None])[0]
    figs = [lane_report(params, metric), lane_report(at_paper, metric) if paper else {}]
    return TuneResult(
        metric=metric,
        best={b.key: float(v) for b, v in zip(bl, x)},
        value=best_val if ok else math.nan,
        feasible=ok,
        flat=flat,
        worst=worst,
        paper=paper,
        paper_value=pp if p_ok else math.nan,
        paper_feasible=p_ok,
        generations=gens,
        lanes=lanes,
        wall_s=wall_s,
        params=params,
        bounds=bl,
        max_energy=max_energy,
        figures=figs[0],
        paper_figures=figs[1],
        degenerate=base.structure in RESERVOIRS and bool(figs[0]["gain_mean"] < DEGENERATE_GAIN),
    )


def _scans(run, metric, max_energy, bl, x, paper):
    """One batch: each parameter over its bounds (``FLAT_POINTS`` values, ``FINE_POINTS`` more within one coarse
    step of x, and x's own) with the others at x, and
    the paper's choice (the last lane). Returns (each scan's values, every lane's score, x's index in each)."""
    grids = []
    for i, b in enumerate(bl):
        step = (b.hi - b.lo) / (FLAT_POINTS - 1)  # the coarse scan, and a fine one over x +- one coarse step
        fine = np.linspace(max(b.lo, x[i] - step), min(b.hi, x[i] + step), FINE_POINTS)
        grids.append(np.union1d(np.union1d(np.linspace(b.lo, b.hi, FLAT_POINTS), fine), [x[i]]))
    cols = []
    for i, g in enumerate(grids):
        c = np.repeat(x[:, None], g.size, axis=1)
        c[i] = g
        cols.append(c)
    met = run(np.concatenate([*cols, _at_paper(bl, x, paper)[:, None]], axis=1))
    return grids, score(met, metric, max_energy), [int(np.searchsorted(g, x[i])) for i, g in enumerate(grids)]


def _at_paper(bl, x, paper):
    """x with the paper's choice of the parameters it has."""
    px = x.copy()
    for k, v in paper.items():
        px[[b.key for b in bl].index(k)] = v
    return px
