"""Reading a recording back with rerun's own reader: the stored signals on their steps, the derived ones rebuilt
from the initial parameters and the command log (``derive_signals``), the commands, the notes, the ghosts."""

from __future__ import annotations

import itertools
import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..params import Params
from ..realtime import GHOST_SLOT, Command, Note, Reset
from ..realtime.clock import SessionTime, session_times
from ..signals import INDEX, NAMES
from ..userfiles import CAPS, regular_file
from .codec import decode_command, params_after, params_from_dict
from .layout import COLS, FORMAT, GROUPS, SIM_TIME

MAX_STEP = 10**10
"""The largest step a recording may name: 116 days of 1 kHz (what replay allocates is checked against
``--max-memory`` too)."""


@dataclass
class Recording:
    path: Path
    initial_params: Params
    commands: list[tuple[int, Command]]  # every command since step 0, by step
    steps: np.ndarray  # (n,) int64 step index of each row (the monotonic sim_time is steps * dt)
    signals: np.ndarray  # (n, len(NAMES)) in NAMES order
    dt: float
    first_step: int
    info: dict[str, Any]
    has_footer: bool
    has_blueprint: bool
    ghosts: dict[str, tuple[np.ndarray, np.ndarray]] = None  # structure -> (steps, (n, GHOST_K) GHOST_SIGNALS)

    @property
    def gaps(self) -> list[tuple[int, int]]:
        """(first missing step, count) wherever the step column jumps, counted from ``first_step``."""
        if self.steps.size == 0:
            return []
        d = np.diff(np.concatenate([[self.first_step - 1], self.steps]))
        return [(int(self.steps[i] - d[i] + 1), int(d[i] - 1)) for i in np.nonzero(d != 1)[0]]

    @property
    def end_step(self) -> int:
        return int(self.steps[-1]) + 1 if self.steps.size else self.first_step

    def params_at_end(self) -> Params:
        return params_after(self.initial_params, self.commands, self.end_step - 1)

    def column(self, name: str) -> np.ndarray:
        return self.signals[:, INDEX[name]]

    @property
    def notes(self) -> list[RecordedNote]:
        """Every note, bookmark and lesson caption, in order, with its log step and its session time."""
        times = session_times(self.commands, self.dt)
        return [
            RecordedNote(at, when, cmd.kind, cmd.text)
            for (at, cmd), when in zip(self.commands, times)
            if isinstance(cmd, Note)
        ]


@dataclass(frozen=True)
class RecordedNote:
    """A ``Note`` of a recording: at log step ``step`` (sim_time = step * dt), at ``when`` on the session clock."""

    step: int
    when: SessionTime
    kind: str
    text: str


def _any_json(batch) -> list[str]:
    for name in batch.schema.names:
        if name.endswith("json"):
            out = []
            for v in batch.column(name).to_pylist():
                while isinstance(v, list):
                    v = v[0] if v else None
                out.append(v)
            return out
    raise ValueError("no json column")


def read_recording(path: str | os.PathLike) -> Recording:
    """Everything in a recording, read with rerun's own ``RrdReader`` (works without a footer too)."""
    from rerun.chunk import RrdReader

    path = Path(path)
    allowed = f"a .rrd recording of wvc-demo of at most {CAPS['recording'] >> 30} GiB"
    regular_file(path, "recording", allowed, CAPS["recording"])  # never a FIFO (it would hang) or a device
    reader = RrdReader(path)
    try:
        reader.store()
        has_footer = True
    except Exception:
        has_footer = False
    try:
        has_blueprint = any(True for _ in reader.blueprints())
    except Exception:
        has_blueprint = False
    c = _read_chunks(reader)
    dt_ns = _check_session(path, c.initial, c.info)
    parts = {ent: [(ns // dt_ns, v) for ns, v in ps] for ent, ps in c.parts.items()}  # sim_time is step * dt_ns
    steps, out = _assemble(parts)
    ghosts = {s: _sorted(parts[f"/ghosts/{s}"]) for s in GHOST_SLOT if parts[f"/ghosts/{s}"]}
    if steps.size and not 0 <= steps[0] <= steps[-1] <= MAX_STEP:
        raise ValueError(f"{str(path)!r}: a row's step is outside [0, {MAX_STEP}]")
    # Commands in log order (stable by step; the file may hold them in any chunk order).
    ordered = sorted(c.commands, key=lambda x: x[0])
    log = [(at, _content(f"its command at step {at}", decode_command, d)) for at, d in ordered]
    derive_signals(out, steps, c.initial, log)
    info = c.info
    return Recording(
        path,
        c.initial,
        log,
        steps,
        out,
        float(info["dt"]),
        _step(info.get("first_step")),
        info,
        has_footer,
        has_blueprint,
        ghosts,
    )


@dataclass
class _Chunks:
    """What ``_read_chunks`` found: each signal group's (sim_time ns, values) parts, the session's records, the
    commands as (step, encoded command)."""

    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]]
    initial: Params | None = None
    info: dict | None = None
    commands: list[tuple[int, dict]] = field(default_factory=list)


def _read_chunks(reader) -> _Chunks:
    """Every chunk of the recording, sorted into ``_Chunks``."""
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {ent: [] for ent in GROUPS}
    parts.update({f"/ghosts/{s}": [] for s in GHOST_SLOT})
    c = _Chunks(parts)
    for chunk in reader.stream().to_chunks():
        ent = str(chunk.entity_path)
        if ent in parts and not chunk.is_static:
            b = chunk.to_record_batch()
            if SIM_TIME not in b.schema.names:
                continue
            col = next((n for n in b.schema.names if n.endswith("scalars")), None)
            if col is None:
                continue
            steps = (
                np.asarray(b.column(SIM_TIME).to_numpy(zero_copy_only=False)).astype("timedelta64[ns]").astype(np.int64)
            )
            vals = np.stack(b.column(col).to_numpy(zero_copy_only=False)).astype(float)
            parts[ent].append((steps, vals.reshape(len(steps), -1)))
        elif ent == "/session/initial_params":
            c.initial = _content(
                "its initial parameters", params_from_dict, json.loads(_any_json(chunk.to_record_batch())[-1])
            )
        elif ent == "/session/info":
            c.info = json.loads(_any_json(chunk.to_record_batch())[-1])
        elif ent == "/session/command":
            for s in _any_json(chunk.to_record_batch()):
                d = json.loads(s)
                c.commands.append((_step(d.get("step")), d.get("command")))
    return c


def _check_session(path: Path, initial: Params | None, info: dict | None) -> int:
    """The recording's session records are there and of this format; returns its step in ns (dt)."""
    if initial is None or info is None:
        raise ValueError(f"{str(path)!r} is not a wvc-sim recording (no /session/initial_params)")
    if int(info.get("format", 1)) != FORMAT:
        raise ValueError(
            f"{str(path)!r} has recording format {info.get('format', 1)}; this version reads format {FORMAT}"
        )
    dt = info.get("dt")
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or dt != initial.dt:
        raise ValueError(f"{str(path)!r}: its dt {dt!r} is not its parameters' dt {initial.dt!r}")
    return round(float(dt) * 1e9)


def _sorted(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """One entity's (step, values) parts as one pair, sorted by step (stable)."""
    st = np.concatenate([a for a, _ in parts])
    va = np.concatenate([v for _, v in parts])
    order = np.argsort(st, kind="stable")
    return st[order], va[order]


def _assemble(parts: dict[str, list[tuple[np.ndarray, np.ndarray]]]) -> tuple[np.ndarray, np.ndarray]:
    """The signal groups as (steps, rows of every signal): each group sorted by step, all on the same steps (a
    torn tail, after a SIGKILL, keeps the steps every group has)."""
    steps_ref: np.ndarray | None = None
    out: np.ndarray | None = None
    for ent, names in GROUPS.items():
        st, va = _sorted(parts[ent]) if parts[ent] else (np.zeros(0, np.int64), np.zeros((0, len(names))))
        if steps_ref is None:
            steps_ref = st
            out = np.full((st.size, len(NAMES)), np.nan)
        elif not np.array_equal(st, steps_ref):
            common = np.intersect1d(steps_ref, st)
            keep = np.isin(steps_ref, common)
            steps_ref, out = steps_ref[keep], out[keep]
            va = va[np.isin(st, common)]
        out[:, COLS[ent]] = va
    return steps_ref, out


def _content(what: str, parse, d: Any):
    """``parse(d)``, its refusal a plain ``ValueError`` saying which part of the file it is (a ``ParamError``
    is the caller's own input; a recording's content is not)."""
    try:
        return parse(d)
    except (ValueError, TypeError) as e:
        raise ValueError(f"{what}: {e}") from None


def _step(v: Any) -> int:
    """A command's step: a whole number in [0, MAX_STEP] (a recording is a file from anywhere)."""
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= MAX_STEP:
        raise ValueError(f"a command's step {str(v)[:40]} refused: allowed a whole number in [0, {MAX_STEP}]")
    return v


def derive_signals(
    out: np.ndarray, steps: np.ndarray, initial: Params, log: Sequence[tuple[int, Command]]
) -> np.ndarray:
    """Fill the DERIVED columns of ``out`` (n, 20) in place from the stored ones and the parameters in force at
    each step (a command at step k acts before step k runs), as ``pipeline``'s tick computes them: t = (step -
    last Reset) dt exactly, fp_md = k_f f_md exactly, u_s, v_s exactly, u_m, v_m with the port velocity
    k_p xm_dot (the tick's own x'_m_dot agrees to rounding)."""
    if steps.size == 0:
        return out
    T, FMD, XMD, XSDD, FS = (INDEX[n] for n in ("t", "f_md", "xm_dot", "xsd_dot", "f_s"))
    cuts = sorted({0, *(at for at, _ in log), int(steps[-1]) + 1})
    p, reset_at, j = initial, 0, 0
    for a, b in itertools.pairwise(cuts):
        while j < len(log) and log[j][0] <= a:  # every command with index <= a is in force from step a on
            at, cmd = log[j]
            p = params_after(p, [(at, cmd)])
            if isinstance(cmd, Reset):
                reset_at = at
            j += 1
        lo, hi = np.searchsorted(steps, a), np.searchsorted(steps, b)
        if lo == hi:
            continue
        r = out[lo:hi]
        r[:, T] = (steps[lo:hi] - reset_at).astype(np.float64) * p.dt
        fmd, fs = r[:, FMD], r[:, FS]
        r[:, INDEX["fp_md"]] = p.k_f * fmd
        isq = 1.0 / math.sqrt(2.0 * p.b)  # as pipeline.tick computes them (c.inv_sq2b), so bit-exact
        bx, bs = p.b * (p.k_p * r[:, XMD]), p.b * r[:, XSDD]
        r[:, INDEX["u_m"]], r[:, INDEX["v_m"]] = (fmd + bx) * isq, (bx - fmd) * isq
        r[:, INDEX["u_s"]], r[:, INDEX["v_s"]] = (fs + bs) * isq, (bs - fs) * isq
    return out
