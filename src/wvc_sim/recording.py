"""Record a live session to a rerun ``.rrd`` file, read it back, and replay it exactly (issue 4).

Writing (``Recorder``): a thread that every ~100 ms copies the new rows of ``runner.ring`` (from its own
cursor) and sends them with ``send_columns`` on one multi-series entity, at full rate, on one timeline:
``sim_time`` (a duration in integer ns, the monotonic step index times dt, so it never goes back across a
Reset; the reader's step is sim_time // dt). Only the 14 independent signals are stored at 1 kHz; the six
that are exact functions of them and of the parameters in force (t, fp_md = k_f f_md, and the port waves
u_m, v_m, u_s, v_s = (+-f + b v)/sqrt(2b) with v = k_p xm_dot at the master, xsd_dot at the slave) are
rebuilt by ``read_recording`` from the initial parameters and the command log (t restarts at each Reset),
so ``Recording.signals`` keeps all 20 (the waves to rounding, ~1e-15). Every command of ``runner.log``
goes in as a ``TextLog`` (for people) and as JSON (for ``replay_recording``); the initial ``Params`` are static
JSON. The 3-D scene (master handle, tool, tissue surface) is decimated to >= 30 Hz. A default blueprint lays the
viewer out like the live UI.

The file carries everything exact replay needs: the runner's initial parameters and *every* command since
step 0 (also those before recording started), each with its step index. ``realtime.replay`` re-simulates
them; the recorded rows are then compared step by step.

Layout (entity: series; FORMAT 2, ~9 MB per minute at 1x)::

    /signals/lane     E_m E_s E_ch k_m k_s x_m x_sd x_s xm_dot xsd_dot xs_dot f_h f_md f_s   1 kHz, one entity
                      (each entity-row costs ~25 B of row id and timeline; the plots pick series by override)
    /signals/derived  fp_md u_m v_m u_s v_s   for the viewer only, at the scene rate (~30 Hz)
    /events          TextLog per command and per gap
    /events/notes    TextLog per note, bookmark and lesson caption (a ``Note`` command), at its step
    /session/initial_params, /session/info      static JSON (AnyValues ``json``)
    /session/command                            JSON per command (AnyValues ``json``) at its step
    /scene/...                                  3-D state at ~30 Hz
    /ghosts/<structure>  GHOST_SIGNALS          each ghost lane (``realtime`` module doc), at the steps it ran
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import shutil
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .params import ParamError, Params
from .realtime import (
    GHOST_K,
    GHOST_SIGNALS,
    GHOST_SLOT,
    Command,
    Note,
    Pause,
    Reset,
    Resume,
    SetGhosts,
    SetParams,
    SetRate,
    read_with_ghosts,
    replay_session,
)
from .signals import INDEX, NAMES

APP_ID = "wvc_sim"
FORMAT = 2  # bump when the layout changes in a way read_recording must know about
DEFAULT_FOLDER = "recordings"
NOTES = "/events/notes"  # TextLog of each Note (level NOTE, BOOKMARK or CAPTION), under the Commands view

GROUPS: dict[str, tuple[str, ...]] = {  # stored at the full rate: every independent signal
    "/signals/lane": (
        "E_m",
        "E_s",
        "E_ch",
        "k_m",
        "k_s",
        "x_m",
        "x_sd",
        "x_s",
        "xm_dot",
        "xsd_dot",
        "xs_dot",
        "f_h",
        "f_md",
        "f_s",
    ),
}
DERIVED = ("t", "fp_md", "u_m", "v_m", "u_s", "v_s")  # rebuilt by read_recording (``derive_signals``)
DISPLAY = "/signals/derived"  # fp_md and the waves at the scene rate, for the viewer only (the reader ignores it)
DISPLAY_NAMES = ("fp_md", "u_m", "v_m", "u_s", "v_s")
assert sorted([n for g in GROUPS.values() for n in g] + list(DERIVED)) == sorted(NAMES), "every signal once"
_COLS = {ent: np.array([INDEX[n] for n in names]) for ent, names in GROUPS.items()}
_DISPLAY_COLS = np.array([INDEX[n] for n in DISPLAY_NAMES])
STORED = np.array(sorted(INDEX[n] for g in GROUPS.values() for n in g))  # columns of signals read as written
# The plots of the default blueprint (the live UI's): title -> series, drawn from whichever entity holds them.
VIEWS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("Energy reservoirs E'_m, E'_s and channel energy", ("E_m", "E_s", "E_ch")),
    ("Scaled tracking: positions and velocities", ("x_m", "x_sd", "x_s", "xm_dot", "xsd_dot", "xs_dot")),
    ("Regulator gains k_m, k_s", ("k_m", "k_s")),
    ("Forces (f'_md at the scene rate)", ("f_h", "f_md", "fp_md", "f_s")),
    ("Wave variables (at the scene rate)", ("u_m", "v_m", "u_s", "v_s")),
)
# For reporting replay deviations (the CLI): signals by meaning.
REPORT_GROUPS: dict[str, tuple[str, ...]] = {
    "energy": ("E_m", "E_s", "E_ch"),
    "gains": ("k_m", "k_s"),
    "motion": ("x_m", "x_sd", "x_s", "xm_dot", "xsd_dot", "xs_dot", "t"),
    "forces": ("f_h", "f_md", "fp_md", "f_s"),
    "waves": ("u_m", "v_m", "u_s", "v_s"),
}
_COLORS = {
    "E_m": (40, 110, 200),
    "E_s": (220, 90, 40),
    "E_ch": (90, 90, 90),
    "k_m": (40, 110, 200),
    "k_s": (220, 90, 40),
    "x_m": (40, 110, 200),
    "x_sd": (120, 120, 120),
    "x_s": (220, 90, 40),
    "xm_dot": (110, 170, 240),
    "xsd_dot": (170, 170, 170),
    "xs_dot": (245, 160, 110),
    "t": (0, 0, 0),
    "f_h": (60, 160, 60),
    "f_md": (120, 120, 120),
    "fp_md": (40, 110, 200),
    "f_s": (220, 90, 40),
    "u_m": (40, 110, 200),
    "v_m": (110, 170, 240),
    "u_s": (220, 90, 40),
    "v_s": (245, 160, 110),
}

# Scene (display metres; the sim's cm of motion magnified GAIN times, tool axis vertical, +x_s is down).
GAIN = 10.0
Y_MASTER, Y_SLAVE, Z_HANDLE = -0.55, 0.55, 0.12
SCENE_HZ = 30.0
N_SURFACE = 21
TISSUE_W = 0.5
_SURF_Y = np.linspace(-TISSUE_W / 2, TISSUE_W / 2, N_SURFACE)
_SURF_PROFILE = np.exp(-(_SURF_Y**2) / (TISSUE_W / 6) ** 2)


class RecordingError(RuntimeError):
    """The recording could not be started or had to stop (unwritable folder, disk full, ...)."""


# --- commands <-> JSON --------------------------------------------------------------------------------


def encode_command(cmd: Command) -> dict[str, Any]:
    """A JSON-able dict for one of the five command types (floats round-trip exactly through ``json``)."""
    if isinstance(cmd, SetParams):
        return {
            "type": "SetParams",
            "changes": [[k, v] for k, v in cmd.changes],
            "restart_channel": cmd.restart_channel,
        }
    if isinstance(cmd, Reset):
        return {"type": "Reset", "params": None if cmd.params is None else cmd.params.to_dict()}
    if isinstance(cmd, Pause):
        return {"type": "Pause"}
    if isinstance(cmd, Resume):
        return {"type": "Resume"}
    if isinstance(cmd, SetRate):
        return {"type": "SetRate", "factor": cmd.factor}
    if isinstance(cmd, SetGhosts):
        return {"type": "SetGhosts", "structures": list(cmd.structures)}
    if isinstance(cmd, Note):
        return {"type": "Note", "kind": cmd.kind, "text": cmd.text}
    raise TypeError(f"not a command: {cmd!r}")


def decode_command(d: dict[str, Any]) -> Command:
    kind = d.get("type")
    if kind == "SetParams":
        return SetParams(tuple((str(k), v) for k, v in d["changes"]), bool(d.get("restart_channel", False)))
    if kind == "Reset":
        return Reset(None if d.get("params") is None else Params(**d["params"]))
    if kind == "Pause":
        return Pause()
    if kind == "Resume":
        return Resume()
    if kind == "SetRate":
        return SetRate(float(d["factor"]))
    if kind == "SetGhosts":
        return SetGhosts(tuple(str(x) for x in d["structures"]))
    if kind == "Note":
        return Note(str(d["kind"]), str(d["text"]))
    raise ValueError(f"unknown command type {kind!r}")


def describe_command(cmd: Command) -> str:
    """One line for the viewer's log."""
    if isinstance(cmd, SetParams):
        s = "set " + ", ".join(f"{k}={v!r}" if isinstance(v, str) else f"{k}={v:g}" for k, v in cmd.changes)
        return s + (" (channel restarted)" if cmd.restart_channel else "")
    if isinstance(cmd, Reset):
        return "reset" + ("" if cmd.params is None else f" with new parameters (structure={cmd.params.structure})")
    if isinstance(cmd, SetRate):
        return f"real-time factor {cmd.factor:g}"
    if isinstance(cmd, SetGhosts):
        return "ghosts: " + (", ".join(cmd.structures) or "none")
    if isinstance(cmd, Note):
        return f"{cmd.kind}: {cmd.text}"
    return type(cmd).__name__.lower()


def params_after(initial: Params, log: Iterable[tuple[int, Command]], step: int | None = None) -> Params:
    """The parameters in effect after applying every command with index <= step (all if None)."""
    p = initial
    for at, cmd in log:
        if step is not None and at > step:
            break
        if isinstance(cmd, SetParams):
            p = p.replace(**dict(cmd.changes))
        elif isinstance(cmd, Reset) and cmd.params is not None:
            p = cmd.params
    return p


# --- file names ---------------------------------------------------------------------------------------


def check_name(name: str) -> str:
    """A recording name is a plain file name: no path separators, no '..'; '.rrd' is added if missing."""
    if not isinstance(name, str) or not name.strip():
        raise ParamError(f"recording name={name!r} refused: must be a non-empty file name")
    if "/" in name or "\\" in name or os.sep in name or (os.altsep and os.altsep in name) or ".." in name:
        raise ParamError(f"recording name={name!r} refused: no path separators ('/', '\\\\') or '..' allowed")
    if "\x00" in name or name.startswith("."):
        raise ParamError(f"recording name={name!r} refused: no NUL and no leading '.'")
    if not name.isprintable() or len(name) > 120:  # no newline, no bidi override (U+202E) or other control
        raise ParamError(f"recording name={name[:40]!r} refused: printable single-line text of at most 120 characters")
    return name if name.endswith(".rrd") else name + ".rrd"


def default_name() -> str:
    return time.strftime("session-%Y%m%d-%H%M%S.rrd")


def recording_path(name: str | None = None, folder: str | os.PathLike = DEFAULT_FOLDER) -> Path:
    """``folder/name`` with the name checked (``check_name``); a default ``session-YYYYmmdd-HHMMSS.rrd``."""
    return Path(folder) / check_name(name if name is not None else default_name())


# --- the writer (shared by the live Recorder and the offline re-run) ------------------------------------


def blueprint():
    """The default viewer layout, like the live UI: energy, tracking, gains | 3-D scene, forces/waves, events."""
    import rerun.blueprint as rrb

    window = rrb.VisibleTimeRange(
        "sim_time",
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-10.0),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )

    def ts(origin: str, name: str):
        return rrb.TimeSeriesView(origin=origin, name=name, time_ranges=window)

    import rerun as rr

    def plot(name: str, series: tuple[str, ...]):
        """A subset of the series of one or two multi-series entities: per-view ``visible_series`` overrides."""
        ents = {ent: names for ent, names in [*GROUPS.items(), (DISPLAY, DISPLAY_NAMES)] if set(names) & set(series)}
        over = {
            ent: rr.SeriesLines.from_fields(visible_series=[n in series for n in names]) for ent, names in ents.items()
        }
        return rrb.TimeSeriesView(origin="/signals", contents=list(ents), name=name, time_ranges=window, overrides=over)

    v = [plot(name, series) for name, series in VIEWS]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(v[0], v[1], v[2]),
            rrb.Vertical(
                rrb.Spatial3DView(origin="/scene", name="Scene (motion x10)"),
                rrb.Tabs(v[3], v[4], ts("/ghosts", "Ghost lanes (side by side)")),
                rrb.TextLogView(origin="/events", name="Commands"),
                row_shares=[3, 2, 1],
            ),
        ),
        collapse_panels=True,
    )


class _Writer:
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
                rr.SeriesLines(names=list(names), colors=[_COLORS[n] for n in names]),
                static=True,
            )
        rec.log(
            DISPLAY,
            rr.SeriesLines(
                names=[f"{n} (scene rate)" for n in DISPLAY_NAMES], colors=[_COLORS[n] for n in DISPLAY_NAMES]
            ),
            static=True,
        )
        for s, _o in GHOST_SLOT.items():
            rec.log(f"/ghosts/{s}", rr.SeriesLines(names=[f"{n} ({s})" for n in GHOST_SIGNALS]), static=True)
        # Scene furniture (static): master base, handle knob, tissue block, tool shaft.
        rec.log(
            "/scene/master/base",
            rr.Boxes3D(centers=[[0, Y_MASTER, -0.24]], half_sizes=[[0.11, 0.11, 0.02]], colors=[(70, 75, 85)]),
            static=True,
        )
        rec.log(
            "/scene/master/handle/knob",
            rr.Ellipsoids3D(
                centers=[[0, 0, 0.03]], half_sizes=[[0.045] * 3], colors=[(40, 110, 200)], fill_mode="solid"
            ),
            static=True,
        )
        z0 = -GAIN * initial.surface
        rec.log(
            "/scene/slave/tissue/block",
            rr.Boxes3D(
                centers=[[0, Y_SLAVE, z0 - 0.11]],
                half_sizes=[[TISSUE_W / 2, TISSUE_W / 2, 0.11]],
                colors=[(236, 170, 160, 90)],
                fill_mode="solid",
            ),
            static=True,
        )
        rec.log(
            "/scene/slave/tool/shaft",
            rr.Capsules3D(lengths=[0.4], radii=[0.012], colors=[(180, 180, 190)]),
            static=True,
        )
        rec.log("/scene/slave/tool/tip", rr.Points3D([[0, 0, 0]], radii=[0.02], colors=[(220, 90, 40)]), static=True)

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
        for ent, cols in _COLS.items():
            rec.send_columns(ent, indexes=idx, columns=rr.Scalars.columns(scalars=rows[:, cols]), strict=True)
        if ghosts is not None:
            self._ghosts(steps[: ghosts.shape[0]], ghosts)
        sel = np.nonzero(steps % self.scene_every == 0)[0]
        if sel.size:
            self._scene(steps[sel], rows[sel], surface, unilateral)
            rec.send_columns(
                DISPLAY,
                indexes=self._idx(steps[sel]),
                columns=rr.Scalars.columns(scalars=rows[sel][:, _DISPLAY_COLS]),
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

    def _scene(self, steps: np.ndarray, rows: np.ndarray, surface: float, unilateral: bool) -> None:
        rr, rec = self.rr, self.rec
        m = steps.size
        idx = self._idx(steps)
        x_m, x_s = rows[:, INDEX["x_m"]], rows[:, INDEX["x_s"]]
        hand = np.stack([np.zeros(m), np.full(m, Y_MASTER), Z_HANDLE - GAIN * x_m], axis=1)
        tool = np.stack([np.zeros(m), np.full(m, Y_SLAVE), -GAIN * x_s], axis=1)
        rec.send_columns(
            "/scene/master/handle", indexes=idx, columns=rr.Transform3D.columns(translation=hand), strict=True
        )
        rec.send_columns(
            "/scene/slave/tool", indexes=idx, columns=rr.Transform3D.columns(translation=tool), strict=True
        )
        depth = x_s - surface
        if unilateral:
            depth = np.maximum(depth, 0.0)
        z = -GAIN * (surface + depth[:, None] * _SURF_PROFILE[None, :])  # (m, N_SURFACE)
        pts = np.stack([np.zeros_like(z), np.broadcast_to(Y_SLAVE + _SURF_Y, z.shape), z], axis=2).astype(np.float32)
        rec.send_columns(
            "/scene/slave/tissue/surface",
            indexes=idx,
            columns=rr.LineStrips3D.columns(strips=list(pts)).partition(lengths=[1] * m),
            strict=True,
        )

    def flush(self, timeout_s: float = 2.0) -> None:
        self.rec.flush(timeout_sec=timeout_s)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            self.rec.flush(timeout_sec=5.0)
        finally:
            self.rec.disconnect()  # writes the footer


def _prepare(path: Path, overwrite: bool) -> Path:
    """Create the folder and prove the file can be written now, with a clear error if not."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RecordingError(f"cannot create the recording folder {str(path.parent)!r}: {e.strerror or e}") from e
    if path.exists() and not overwrite:
        raise RecordingError(f"recording {str(path)!r} already exists: choose another name")
    try:
        with open(path, "wb"):
            pass
    except OSError as e:
        raise RecordingError(f"cannot write the recording {str(path)!r}: {e.strerror or e}") from e
    return path


# --- the live recorder ----------------------------------------------------------------------------------


class Recorder:
    """Records a running ``Runner`` to ``path`` from ``start()`` to ``stop()``; see the module docstring.

    ``path`` is used as given (a CLI argument); ``name`` (a UI text field) is checked with ``check_name``
    and placed in ``folder``. With neither, ``folder/session-YYYYmmdd-HHMMSS.rrd``.

    The thread never touches the runner except to read ``ring``, ``log``, ``snapshot``, ``dt`` and
    ``initial_params``. If writing fails (or the disk is nearly full) the recorder stops itself, keeps what
    was written readable, and sets ``error``; the runner is unaffected.
    """

    def __init__(
        self,
        runner,
        path: str | os.PathLike | None = None,
        *,
        name: str | None = None,
        folder: str | os.PathLike = DEFAULT_FOLDER,
        period_s: float = 0.25,
        flush_each: bool = True,
        min_free_bytes: int = 50 << 20,
        overwrite: bool = False,
        on_error: Callable[[str], None] | None = None,
    ):
        if path is not None and name is not None:
            raise ValueError("give path or name, not both")
        self.runner = runner
        self.path = Path(path) if path is not None else recording_path(name, folder)
        if self.path.suffix != ".rrd":
            raise ParamError(f"recording path={str(self.path)!r} refused: must end in .rrd")
        self.period_s, self.flush_each, self.min_free_bytes = period_s, flush_each, min_free_bytes
        self.free_check_s = 1.0  # how often the free disk space is checked
        self.overwrite = overwrite
        self.on_error = on_error
        self.error: str | None = None
        self.gaps: list[tuple[int, int]] = []  # (first missing step, rows missing): ring lapped the cursor
        self.rows_written = 0
        self.first_step: int | None = None
        self.cursor = 0
        self.sends = 0
        self.send_time_s = 0.0  # wall time spent in this thread's sends (the cost measure)
        self._log_cursor = 0
        self._writer: _Writer | None = None
        self._lock = threading.RLock()  # re-entrant: a stop() from a signal handler during stop() returns
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.started_at: float | None = None
        self.stopped = False

    # --- control ---------------------------------------------------------------------------------------

    def start(self) -> Recorder:
        """Open the file (raises ``RecordingError`` with a clear message if it cannot) and start the thread."""
        if self._writer is not None:
            raise RuntimeError("recorder already started")
        _prepare(self.path, self.overwrite)
        try:
            free = _free_bytes(self.path.parent)
            if free is not None and free < self.min_free_bytes:
                raise RecordingError(f"not enough free disk space for {str(self.path)!r}: {free / 1e6:.0f} MB free")
            r = self.runner
            self.cursor = self.first_step = r.ring.count
            try:
                self._writer = _Writer(
                    self.path,
                    r.initial_params,
                    r.dt,
                    self.first_step,
                    info={"recorder_period_s": self.period_s, "started": time.strftime("%Y-%m-%dT%H:%M:%S")},
                )
            except Exception as e:  # rerun refused the file
                raise RecordingError(f"cannot record to {str(self.path)!r}: {e}") from e
        except RecordingError:
            with contextlib.suppress(OSError):  # a refused start leaves no file (it would block the retry)
                self.path.unlink()
            raise
        self.started_at = time.monotonic()
        self._thread = threading.Thread(target=self._loop, name="wvc-recorder", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Send the remaining rows and commands, flush, write the footer. Idempotent; safe in ``finally``
        (after SIGTERM mapped to SystemExit, or KeyboardInterrupt). Call it after ``runner.stop()`` to
        capture every step up to the end."""
        self._stop.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout)
        with self._lock:
            if self.stopped:
                return
            self.stopped = True
            w = self._writer
            if w is None:
                return
            try:
                if self.error is None:
                    self._pump(final=True)
            except Exception as e:  # keep going: the footer matters more
                self._fail(f"recording: last write failed: {e}")
            finally:
                try:
                    w.close()
                except Exception as e:
                    self._fail(f"recording: closing {str(self.path)!r} failed: {e}")

    def __enter__(self) -> Recorder:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # --- readouts --------------------------------------------------------------------------------------

    @property
    def recording(self) -> bool:
        return self._writer is not None and not self.stopped and self.error is None

    def bytes_written(self) -> int:
        try:
            return os.path.getsize(self.path)
        except OSError:
            return 0

    def lost_rows(self) -> int:
        return sum(n for _, n in self.gaps)

    def status(self) -> dict[str, Any]:
        """For a UI readout: file, size, rows, duration, gaps, error."""
        return {
            "path": str(self.path),
            "bytes": self.bytes_written(),
            "rows": self.rows_written,
            "sim_seconds": self.rows_written * self.runner.dt,
            "gaps": len(self.gaps),
            "lost_rows": self.lost_rows(),
            "recording": self.recording,
            "error": self.error,
        }

    # --- the thread -------------------------------------------------------------------------------------

    def _loop(self) -> None:
        next_free_check = 0.0
        while not self._stop.is_set():
            self._stop.wait(self._wait_s())
            if self._stop.is_set():
                break
            with self._lock:
                if self.stopped or self.error is not None:
                    return
                try:
                    now = time.monotonic()
                    if now >= next_free_check:
                        next_free_check = now + self.free_check_s
                        free = _free_bytes(self.path.parent)
                        if free is not None and free < self.min_free_bytes:
                            raise RecordingError(f"disk nearly full ({free / 1e6:.0f} MB free): recording stopped")
                    self._pump(final=False)
                except Exception as e:
                    with contextlib.suppress(Exception):  # what was written stays readable (footer if possible)
                        self._writer.close()
                    self._fail(f"recording to {str(self.path)!r} stopped: {e}; {self._salvage()}")
                    self.stopped = True
                    return

    def _wait_s(self) -> float:
        """~period_s, but short enough that the ring (capacity rows) is read at least 4x per lap at any rate."""
        r = self.runner
        rows_per_s = max(r.snapshot.rate, 1e-3) / r.dt
        return max(0.005, min(self.period_s, r.ring.capacity / (4.0 * rows_per_s)))

    def _pump(self, final: bool) -> None:
        """Commands first (they carry their own step), then every new ring row."""
        r, w = self.runner, self._writer
        t0 = time.perf_counter()
        log = r.log
        n_log = len(log)
        while self._log_cursor < n_log:
            at, cmd = log[self._log_cursor]
            w.command(at, cmd)
            self._log_cursor += 1
        gring = getattr(r, "ghost_ring", None)
        if gring is None:
            (rows, first), ghosts = r.ring.read(self.cursor), None
        else:  # ghosts None if lapped between the two reads: rows go, ghosts skip
            rows, ghosts, first = read_with_ghosts(r.ring, gring, self.cursor)
        if first > self.cursor:  # the ring lapped us
            self.gaps.append((self.cursor, first - self.cursor))
            w.note(self.cursor, f"gap: {first - self.cursor} rows lost (steps {self.cursor}..{first - 1})")
        if rows.shape[0]:
            p = r.snapshot.params
            w.rows(first, rows, surface=p.surface, unilateral=p.contact == "unilateral", ghosts=ghosts)
            self.cursor = first + rows.shape[0]
            self.rows_written += rows.shape[0]
            self.sends += 1
        if self.flush_each or final:
            w.flush()
        self.send_time_s += time.perf_counter() - t0

    def _salvage(self) -> str:
        """After a failed write: cut the file back to its last complete message; says what it keeps."""
        try:
            cut = salvage(self.path)
            kept = read_recording(self.path).signals.shape[0] if cut else self.rows_written
        except Exception as e:
            return f"the file could not be repaired ({e})"
        dt = self.runner.dt
        return (
            f"{str(self.path)!r} keeps {kept * dt:.1f} s of the {self.rows_written * dt:.1f} s sent"
            + (f" (cut back {cut} B to its last complete message)" if cut else "")
            + " and is readable"
        )

    def _fail(self, msg: str) -> None:
        if self.error is None:
            self.error = msg
        if self.on_error is not None:
            with contextlib.suppress(Exception):
                self.on_error(msg)


def salvage(path: str | os.PathLike) -> int:
    """Cut an .rrd back to its last complete message; returns the bytes removed. A write that failed in the middle
    of a message (a full disk) leaves a partial one that no reader accepts. The framing is rerun 0.41's: a 12-byte
    ``RRF2`` header, then messages of (kind u64, length u64, payload); kind 0 ends the stream (a footer follows)."""
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        if fh.read(12)[:4] != b"RRF2":
            return 0
        off = 12
        while off + 16 <= size:
            head = fh.read(16)
            kind, n = int.from_bytes(head[:8], "little"), int.from_bytes(head[8:], "little")
            if kind == 0:
                return 0  # the stream's end marker: complete
            if off + 16 + n > size:
                break
            off += 16 + n
            fh.seek(off)
    if off < size:
        os.truncate(path, off)
    return size - off


def _free_bytes(folder: Path) -> int | None:
    try:
        return shutil.disk_usage(folder).free
    except OSError:
        return None


# --- reading back --------------------------------------------------------------------------------------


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
    def notes(self) -> list[tuple[int, str, str]]:
        """(step, kind, text) of every note, bookmark and lesson caption, in order (sim_time = step * dt)."""
        return [(at, cmd.kind, cmd.text) for at, cmd in self.commands if isinstance(cmd, Note)]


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
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {ent: [] for ent in GROUPS}
    parts.update({f"/ghosts/{s}": [] for s in GHOST_SLOT})
    initial = info = None
    commands: list[tuple[int, dict]] = []
    for chunk in reader.stream().to_chunks():
        ent = str(chunk.entity_path)
        if ent in parts and not chunk.is_static:
            b = chunk.to_record_batch()
            if "sim_time" not in b.schema.names:
                continue
            col = next((n for n in b.schema.names if n.endswith("scalars")), None)
            if col is None:
                continue
            steps = (
                np.asarray(b.column("sim_time").to_numpy(zero_copy_only=False))
                .astype("timedelta64[ns]")
                .astype(np.int64)
            )
            vals = np.stack(b.column(col).to_numpy(zero_copy_only=False)).astype(float)
            parts[ent].append((steps, vals.reshape(len(steps), -1)))
        elif ent == "/session/initial_params":
            initial = Params(**json.loads(_any_json(chunk.to_record_batch())[-1]))
        elif ent == "/session/info":
            info = json.loads(_any_json(chunk.to_record_batch())[-1])
        elif ent == "/session/command":
            for s in _any_json(chunk.to_record_batch()):
                d = json.loads(s)
                commands.append((int(d["step"]), d["command"]))
    if initial is None or info is None:
        raise ValueError(f"{str(path)!r} is not a wvc-sim recording (no /session/initial_params)")
    if int(info.get("format", 1)) != FORMAT:
        raise ValueError(
            f"{str(path)!r} has recording format {info.get('format', 1)}; this version reads format {FORMAT}"
        )
    dt_ns = round(float(info["dt"]) * 1e9)
    parts = {ent: [(ns // dt_ns, v) for ns, v in ps] for ent, ps in parts.items()}  # sim_time is exactly step * dt_ns
    # Assemble (n, 20): each group sorted by step, all groups on the same steps.
    steps_ref: np.ndarray | None = None
    out: np.ndarray | None = None
    for ent, names in GROUPS.items():
        if parts[ent]:
            st = np.concatenate([s for s, _ in parts[ent]])
            va = np.concatenate([v for _, v in parts[ent]])
        else:
            st, va = np.zeros(0, np.int64), np.zeros((0, len(names)))
        order = np.argsort(st, kind="stable")
        st, va = st[order], va[order]
        if steps_ref is None:
            steps_ref = st
            out = np.full((st.size, len(NAMES)), np.nan)
        elif not np.array_equal(st, steps_ref):  # a torn tail (SIGKILL): keep the steps every group has
            common = np.intersect1d(steps_ref, st)
            keep = np.isin(steps_ref, common)
            steps_ref, out = steps_ref[keep], out[keep]
            va = va[np.isin(st, common)]
        out[:, _COLS[ent]] = va
    ghosts = {}
    for s in GHOST_SLOT:
        if parts[f"/ghosts/{s}"]:
            st = np.concatenate([a for a, _ in parts[f"/ghosts/{s}"]])
            va = np.concatenate([v for _, v in parts[f"/ghosts/{s}"]])
            order = np.argsort(st, kind="stable")
            ghosts[s] = (st[order], va[order])
    # Commands in log order (stable by step; the file may hold them in any chunk order).
    log = [(at, decode_command(d)) for at, d in sorted(commands, key=lambda x: x[0])]
    derive_signals(out, steps_ref, initial, log)
    return Recording(
        path,
        initial,
        log,
        steps_ref,
        out,
        float(info["dt"]),
        int(info["first_step"]),
        info,
        has_footer,
        has_blueprint,
        ghosts,
    )


# --- exact replay ----------------------------------------------------------------------------------------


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
        sq2b = math.sqrt(2.0 * p.b)
        bx, bs = p.b * (p.k_p * r[:, XMD]), p.b * r[:, XSDD]
        r[:, INDEX["u_m"]], r[:, INDEX["v_m"]] = (fmd + bx) / sq2b, (bx - fmd) / sq2b
        r[:, INDEX["u_s"]], r[:, INDEX["v_s"]] = (fs + bs) / sq2b, (bs - fs) / sq2b
    return out


def override_log(log: Sequence[tuple[int, Command]], overrides: dict[str, Any]) -> list[tuple[int, Command]]:
    """The same command log under overrides that stick: a SetParams no longer touches an overridden key,
    and a Reset's full parameter set takes the overrides too."""
    out: list[tuple[int, Command]] = []
    for at, cmd in log:
        if isinstance(cmd, SetParams):
            kept = tuple((k, v) for k, v in cmd.changes if k not in overrides)
            if not kept and not cmd.restart_channel:
                continue
            cmd = SetParams(kept, cmd.restart_channel)
        elif isinstance(cmd, Reset) and cmd.params is not None:
            cmd = Reset(cmd.params.replace(**overrides))
        out.append((at, cmd))
    return out


def replay_log(rec: Recording, overrides: dict[str, Any] | None = None) -> tuple[Params, list[tuple[int, Command]]]:
    if not overrides:
        return rec.initial_params, list(rec.commands)
    try:
        p = rec.initial_params.replace(**overrides)
    except TypeError as e:
        raise ParamError(str(e)) from None
    return p, override_log(rec.commands, overrides)


def replay_recording(
    path: str | os.PathLike | Recording,
    overrides: dict[str, Any] | None = None,
    *,
    ghosts: bool = False,
    ghost_rows: bool = False,
):
    """Re-simulate a recording from its initial parameters and command log.

    Returns (original_signals, replayed_signals, params): both (n, 20) over the recorded steps (rows the
    re-run did not reach, because it diverged, are NaN), and the initial parameters of the re-run. With
    ``overrides=None`` the two agree to rounding (exactly, in practice). With ``ghosts=True`` a fourth item:
    {structure: (recorded, replayed)} for each recorded ghost, both (n, GHOST_K) over its recorded steps.
    With ``ghost_rows=True`` (instead) a fourth item: the re-run's ghost-ring rows (n, GHOST_WIDTH) over the
    recorded steps (NaN where no ghost ran), as ``write_recording`` takes them."""
    rec = path if isinstance(path, Recording) else read_recording(path)
    p, log = replay_log(rec, overrides)
    full, gfull = replay_session(p, log, rec.end_step)
    replayed = np.full_like(rec.signals, np.nan)
    ok = rec.steps < full.shape[0]
    replayed[ok] = full[rec.steps[ok]]
    if ghost_rows:
        grows = np.full((rec.steps.size, gfull.shape[1]), np.nan)
        grows[ok] = gfull[rec.steps[ok]]
        return rec.signals, replayed, p, grows
    if not ghosts:
        return rec.signals, replayed, p
    out = {}
    for s, (st, va) in (rec.ghosts or {}).items():
        again = np.full_like(va, np.nan)
        ok = st < gfull.shape[0]
        again[ok] = gfull[st[ok], GHOST_SLOT[s] : GHOST_SLOT[s] + GHOST_K]
        out[s] = (va, again)
    return rec.signals, replayed, p, out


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
    path = _prepare(Path(path), overwrite)
    w = _Writer(path, initial, initial.dt, first_step, info=info)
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


# --- summary figures (for the CLI) --------------------------------------------------------------------------

GROUP_OF = {n: g for g, names in REPORT_GROUPS.items() for n in names}
_REPORT_COLS = {g: np.array([INDEX[n] for n in names]) for g, names in REPORT_GROUPS.items()}


def deviation_by_group(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """Max abs difference per signal group (NaN where one side is missing counts as inf)."""
    out = {}
    for g, cols in _REPORT_COLS.items():
        d = np.abs(a[:, cols] - b[:, cols])
        d[np.isnan(d)] = np.inf
        out[g] = float(d.max()) if d.size else 0.0
    return out


def session_figures(
    initial: Params, log: Sequence[tuple[int, Command]], steps: np.ndarray, data: np.ndarray
) -> dict[str, Any]:
    """Shifted RMSE (velocity, position, force), peak force, final reservoirs, min channel energy of a session.

    The session is cut into epochs at each Reset (where the lane's t restarts at 0); each epoch is scored by
    ``metrics.from_trace`` with the parameters in effect at its end, and the RMSEs are pooled over epochs
    (weighted by their sample counts). Rows a diverged re-run never reached (NaN) are left out."""
    from .metrics import from_trace, shift_steps

    good = ~np.isnan(data).any(axis=1)
    n = data.shape[0] if good.all() else int(np.argmin(good))
    data, steps = data[:n], steps[:n]
    t = data[:, INDEX["t"]]
    starts = sorted({0, *np.nonzero(t == 0.0)[0].tolist()}) if n else []
    bounds = list(zip(starts, starts[1:] + [n]))
    sq = {"rmse_velocity": [0.0, 0], "rmse_position": [0.0, 0], "rmse_force": [0.0, 0]}
    peak, e_min, last = 0.0, None, None
    for a, b in bounds:
        p = params_after(initial, log, int(steps[b - 1]))
        m = from_trace(p, data[a:b], None)
        nf_, nb_ = shift_steps(p)
        nv, nf = max(b - a - nf_, 0), max(b - a - nb_, 0)
        for key, w in (("rmse_velocity", nv), ("rmse_position", nv), ("rmse_force", nf)):
            if w and m[key] is not None:
                sq[key][0] += w * m[key] ** 2
                sq[key][1] += w
        peak = max(peak, m["peak_contact_force"] or 0.0)
        if m["channel_energy_min"] is not None:
            e_min = m["channel_energy_min"] if e_min is None else min(e_min, m["channel_energy_min"])
        last = m
    out: dict[str, Any] = {k: (float(np.sqrt(v / w)) if w else None) for k, (v, w) in sq.items()}
    out["peak_contact_force"] = peak
    for k in ("E_m_final", "E_s_final", "channel_energy_final"):
        out[k] = last[k] if last else None
    out["channel_energy_min"] = e_min
    out["structure"] = params_after(initial, log).structure
    out["rows"] = n
    out["epochs"] = len(bounds)
    return out
