"""The writer shared by the live ``Recorder`` and the offline re-run (``write_recording``): one rerun stream saved
to a file, static session data, commands (``TextLog`` for people, JSON for replay) and rows on the one timeline."""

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
from ..realtime import GHOST_K, GHOST_SIGNALS, GHOST_SLOT, Command, Note, Reset
from .codec import describe_command, encode_command, params_after
from .files import prepare
from .layout import APP_ID, COLORS, COLS, DISPLAY, DISPLAY_COLS, DISPLAY_NAMES, FORMAT, GROUPS, NOTES, blueprint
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
        self.rec.save(str(path), default_blueprint=blueprint())
        self.closed = False
        self.scene_every = max(1, int(1.0 / (SCENE_HZ * dt)))  # floor: at least SCENE_HZ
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
        for ent, names in GROUPS.items():
            rec.log(
                ent,
                rr.SeriesLines(names=list(names), colors=[COLORS[n] for n in names]),
                static=True,
            )
        rec.log(
            DISPLAY,
            rr.SeriesLines(
                names=[f"{n} (scene rate)" for n in DISPLAY_NAMES], colors=[COLORS[n] for n in DISPLAY_NAMES]
            ),
            static=True,
        )
        for s, _o in GHOST_SLOT.items():
            rec.log(f"/ghosts/{s}", rr.SeriesLines(names=[f"{n} ({s})" for n in GHOST_SIGNALS]), static=True)
        log_furniture(rr, rec, initial.surface)

    def command(self, step: int, cmd: Command) -> None:
        rr, rec = self.rr, self.rec
        rec.set_time("sim_time", duration=np.timedelta64(step * self.dt_ns, "ns"))
        if isinstance(cmd, Note):  # notes, bookmarks and captions: their own entity on the timeline
            rec.log(NOTES, rr.TextLog(cmd.text, level=cmd.kind.upper()))
        else:
            level = "WARN" if isinstance(cmd, Reset) else "INFO"
            rec.log("/events", rr.TextLog(f"step {step}: {describe_command(cmd)}", level=level))
        rec.log("/session/command", rr.AnyValues(json=json.dumps({"step": step, "command": encode_command(cmd)})))

    def note(self, step: int, text: str, level: str = "WARN") -> None:
        self.rec.set_time("sim_time", duration=np.timedelta64(step * self.dt_ns, "ns"))
        self.rec.log("/events", self.rr.TextLog(text, level=level))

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
        if ghosts is not None:
            self._ghosts(steps[: ghosts.shape[0]], ghosts)
        sel = np.nonzero(steps % self.scene_every == 0)[0]
        if sel.size:
            scene_idx = self._idx(steps[sel])
            send_scene(rr, rec, scene_idx, rows[sel], surface, unilateral)
            rec.send_columns(
                DISPLAY,
                indexes=scene_idx,
                columns=rr.Scalars.columns(scalars=rows[sel][:, DISPLAY_COLS]),
                strict=True,
            )

    def _idx(self, steps: np.ndarray) -> list:
        """The one timeline (no ``step`` sequence: ~5 B per entity-row; the reader divides sim_time by dt)."""
        return [self.rr.TimeColumn("sim_time", duration=(steps * self.dt_ns).astype("timedelta64[ns]"))]

    def _ghosts(self, steps: np.ndarray, ghosts: np.ndarray) -> None:
        rr, rec = self.rr, self.rec
        for s, o in GHOST_SLOT.items():
            vals = ghosts[:, o : o + GHOST_K]
            ok = np.isfinite(vals).all(axis=1)
            if not ok.any():
                continue
            st = steps[ok]
            idx = self._idx(st)
            rec.send_columns(f"/ghosts/{s}", indexes=idx, columns=rr.Scalars.columns(scalars=vals[ok]), strict=True)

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
