"""The writer shared by the live ``Recorder`` and the offline re-run (``write_recording``): one rerun stream saved
to a file, static session data, commands (``TextLog`` for people, JSON for replay) and rows on the one timeline,
with the demo's plots for the viewer (``layout.plots``: the parameters in force at each row are those of the
commands written so far, so a caller writes the commands up to a row before the row)."""

from __future__ import annotations

import json
import os
import threading
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..params import Params
from ..realtime import GHOST_INDEX, GHOST_K, GHOST_SIGNALS, GHOST_SLOT, Command, Note, Reset
from ..realtime.clock import SessionClock, SessionTime
from ..signals import INDEX
from .codec import describe_command, encode_command, params_after
from .files import prepare
from .layout import (
    APP_ID,
    COLS,
    EVENTS,
    FORMAT,
    GHOST_COLOR,
    GHOST_SERIES,
    GROUPS,
    NOTES,
    SESSION_TIME,
    SIM_TIME,
    blueprint,
    envelope,
    ghost_entity,
    plots,
)
from .scene import SCENE_HZ, log_furniture, send_scene

CLOSE_TIMEOUT_S = 10.0
"""How long ``Writer.close`` waits for rerun to write the footer and close the file."""


class Writer:
    """Owns one ``rerun.RecordingStream`` saving to a file; not thread-safe (the caller serialises)."""

    def __init__(
        self,
        path: Path,
        initial: Params,
        dt: float,
        first_step: int,
        flush_tick_s: float = 0.1,
        info: dict[str, Any] | None = None,
    ):
        import rerun as rr

        self.rr = rr
        self.path = path
        self.dt = dt
        self.dt_ns = round(dt * 1e9)  # the timeline in integer ns: exactly 1 ms per step, no float drift
        self.rec = rr.RecordingStream(
            APP_ID,
            recording_id=uuid.uuid4(),
            batcher_config=rr.ChunkBatcherConfig(flush_tick=flush_tick_s),
        )
        self.rec.set_log_time_enabled(False)
        self.rec.set_log_tick_enabled(False)
        self.rec.save(str(path), default_blueprint=blueprint(initial.structure))
        self.closed = False
        self.scene_every = max(1, int(1.0 / (SCENE_HZ * dt)))  # floor: at least SCENE_HZ
        self.log: list[tuple[int, Command]] = []  # the commands written, in order: the parameters at each row
        self.clock = SessionClock(dt)  # the session clock of the commands written (``realtime.clock``)
        self._params, self._folded = initial, 0  # the parameters after log[:_folded], all at or before the rows sent
        self.plots = plots(initial.structure)  # the demo's plots for the structure the recording starts with
        self._ghosts_named: set[str] = set()
        self._static(initial, dt, first_step, info or {})

    def _static(self, initial: Params, dt: float, first_step: int, info: dict[str, Any]) -> None:
        rr, rec = self.rr, self.rec
        meta = {
            "format": FORMAT,
            "dt": float(dt),
            "first_step": int(first_step),
            "groups": {k: list(v) for k, v in GROUPS.items()},
        }
        meta.update(info)
        rec.log("/session/initial_params", rr.AnyValues(json=json.dumps(initial.to_dict())), static=True)
        rec.log("/session/info", rr.AnyValues(json=json.dumps(meta)), static=True)
        for ent, names in GROUPS.items():  # no view shows these: a plot's series are on its own entity
            rec.log(ent, rr.SeriesLines(names=list(names)), static=True)
        for p in self.plots:
            rec.log(p.entity, rr.SeriesLines(names=list(p.series), colors=list(p.colors)), static=True)
        log_furniture(rr, rec, initial.surface)

    def command(self, step: int, cmd: Command) -> None:
        rr, rec = self.rr, self.rec
        self.log.append((step, cmd))
        when = self._at(step, cmd)
        if isinstance(cmd, Note):  # notes, bookmarks and captions: their own entity on the timeline
            rec.log(NOTES, rr.TextLog(cmd.text, level=cmd.kind.upper()))
        else:
            level = "WARN" if isinstance(cmd, Reset) else "INFO"
            rec.log(EVENTS, rr.TextLog(f"{when.label()}: {describe_command(cmd)}", level=level))
        rec.log("/session/command", rr.AnyValues(json=json.dumps({"step": step, "command": encode_command(cmd)})))

    def note(self, step: int, text: str, level: str = "WARN") -> None:
        self._at(step)
        self.rec.log(EVENTS, self.rr.TextLog(text, level=level))

    def _at(self, step: int, cmd: Command | None = None) -> SessionTime:
        """Set both timelines for an event at log step ``step`` (``layout``: sim_time, session_time)."""
        when = self.clock.at(step, cmd)
        self.rec.set_time(SIM_TIME, duration=np.timedelta64(step * self.dt_ns, "ns"))
        self.rec.set_time(SESSION_TIME, duration=np.timedelta64(when.k * self.dt_ns, "ns"))
        return when

    def rows(
        self,
        first: int,
        rows: np.ndarray,
        surface: float = 0.0,
        unilateral: bool = False,
        ghosts: np.ndarray | None = None,
    ) -> None:
        """Send rows for steps first .. first+len-1 (one send_columns per entity); ``ghosts``: the ghost ring rows
        of the same steps (a ghost's entity gets the steps where its slot is finite)."""
        rr, rec = self.rr, self.rec
        n = rows.shape[0]
        if n == 0:
            return
        steps = np.arange(first, first + n, dtype=np.int64)
        idx = self._idx(steps)
        for ent, cols in COLS.items():
            rec.send_columns(ent, indexes=idx, columns=rr.Scalars.columns(scalars=rows[:, cols]), strict=True)
        k_p, k_f = self._gains(first, n)
        if ghosts is not None:
            self._ghosts(steps[: ghosts.shape[0]], ghosts, k_p[: ghosts.shape[0]])
        sel = np.nonzero(steps % self.scene_every == 0)[0]
        if sel.size:
            send_scene(rr, rec, self._idx(steps[sel]), rows[sel], surface, unilateral)
        c = {name: rows[:, i] for name, i in INDEX.items()}
        for p in self.plots:
            self._envelope(p.entity, first, np.column_stack(p.values(c, k_p, k_f)))

    def _gains(self, first: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        """k_p and k_f in force at steps first .. first+n-1, from the commands written so far (in step order, as
        the runner logs them; rows come in step order too, so the commands before a batch are folded in once)."""
        log = self.log
        while self._folded < len(log) and log[self._folded][0] <= first:
            self._params = params_after(self._params, [log[self._folded]])
            self._folded += 1
        p = self._params
        k_p, k_f = np.full(n, p.k_p), np.full(n, p.k_f)
        for at, cmd in log[self._folded :]:
            if at >= first + n:
                break
            p = params_after(p, [(at, cmd)])
            k_p[at - first :], k_f[at - first :] = p.k_p, p.k_f
        return k_p, k_f

    def _envelope(self, entity: str, first: int, values: np.ndarray) -> None:
        """A plot's series for the viewer: each span of scene_every steps as its minimum and maximum."""
        steps, vals = envelope(first, values, self.scene_every)
        if steps.size:
            self.rec.send_columns(
                entity, indexes=self._idx(steps), columns=self.rr.Scalars.columns(scalars=vals), strict=True
            )

    def _idx(self, steps: np.ndarray) -> list:
        """The one timeline (no ``step`` sequence: ~5 B per entity-row; the reader divides sim_time by dt)."""
        return [self.rr.TimeColumn(SIM_TIME, duration=(steps * self.dt_ns).astype("timedelta64[ns]"))]

    def _ghosts(self, steps: np.ndarray, ghosts: np.ndarray, k_p: np.ndarray) -> None:
        """Each ghost's rows where it ran, and its series in the velocity and force plots (their names logged with
        the ghost's first rows: a ghost that never ran has no entity)."""
        rr, rec = self.rr, self.rec
        shown = [p.entity for p in self.plots if p.entity in GHOST_SERIES]
        for s, o in GHOST_SLOT.items():
            vals = ghosts[:, o : o + GHOST_K]
            ok = np.isfinite(vals).all(axis=1)
            if not ok.any():
                continue
            st = steps[ok]
            idx = self._idx(st)
            if s not in self._ghosts_named:
                rec.log(f"/ghosts/{s}", rr.SeriesLines(names=[f"{n} ({s})" for n in GHOST_SIGNALS]), static=True)
            rec.send_columns(f"/ghosts/{s}", indexes=idx, columns=rr.Scalars.columns(scalars=vals[ok]), strict=True)
            for ent in shown:
                sig, label = GHOST_SERIES[ent]
                if s not in self._ghosts_named:
                    names = rr.SeriesLines(names=[f"{label} {s}"], colors=[GHOST_COLOR])
                    rec.log(ghost_entity(ent, s), names, static=True)
                y = vals[:, GHOST_INDEX[sig]] / (k_p if sig == "xsd_dot" else 1.0)
                self._envelope(ghost_entity(ent, s), int(steps[0]), np.where(ok, y, np.nan)[:, None])
            self._ghosts_named.add(s)

    def flush(self, timeout_s: float = 2.0) -> None:
        self.rec.flush(timeout_sec=timeout_s)

    def close(self) -> bool:
        """Flush and write the footer (rerun's ``disconnect``); False when the disconnect did not return within
        ``CLOSE_TIMEOUT_S``. Seen after the file sink failed (EFBIG on a full disk): its flush then never ends
        and would hold the recorder (and rerun's own exit hook) forever. After a failed flush or a disconnect
        that did not return, rerun's exit hook is unregistered (it hung the process at exit in a CI dry run).
        The file is left without a footer; ``salvage`` cuts it to its last complete message, and rerun's reader
        scans it whole."""
        if self.closed:
            return True
        self.closed = True
        flushed = False
        try:
            self.rec.flush(timeout_sec=5.0)
            flushed = True
        finally:  # also when the flush raised (its sink failed): then the exception goes on after this
            closer = threading.Thread(target=self.rec.disconnect, name="wvc-rerun-close", daemon=True)
            closer.start()
            closer.join(CLOSE_TIMEOUT_S)
            if closer.is_alive() or not flushed:
                self.rr.unregister_shutdown()  # its exit hook would wait on the same dead sink, at exit
        return not closer.is_alive()


def write_recording(
    path: str | os.PathLike,
    initial: Params,
    log: Sequence[tuple[int, Command]],
    signals: np.ndarray,
    first_step: int = 0,
    *,
    overwrite: bool = False,
    info: dict[str, Any] | None = None,
    batch: int = 1000,
    ghosts: np.ndarray | None = None,
) -> Path:
    """Write rows for steps first_step.. (no gaps) and a command log as a recording with the same layout;
    ``ghosts``: the ghost-ring rows of the same steps (``replay_recording(..., ghost_rows=True)``), if any."""
    path = prepare(Path(path), overwrite)
    w = Writer(path, initial, initial.dt, first_step, info=info)
    try:
        for at, cmd in log:
            w.command(at, cmd)
        good = ~np.isnan(signals).any(axis=1)
        n = signals.shape[0] if good.all() else int(np.argmin(good))  # a diverged re-run ends at its last row
        for s in range(0, n, batch):
            q = params_after(initial, log, first_step + s)
            w.rows(
                first_step + s,
                signals[s : min(s + batch, n)],
                surface=q.surface,
                unilateral=q.contact == "unilateral",
                ghosts=None if ghosts is None else ghosts[s : min(s + batch, n)],
            )
    finally:
        w.close()
    return path
