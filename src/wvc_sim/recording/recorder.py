"""The live recorder: a thread that copies the runner's new ring rows and commands into a recording.

Every ~100 ms it copies the new rows of ``runner.ring`` (from its own cursor) and sends them with ``send_columns``
on one multi-series entity, at full rate (``layout``); every command of ``runner.log`` goes in at its step, also
those from before recording started, so the file carries everything exact replay needs. The 3-D scene is
decimated to >= 30 Hz (``scene``).
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..params import ParamError
from ..realtime import read_with_ghosts
from .files import DEFAULT_FOLDER, RecordingError, free_bytes, prepare, recording_path, salvage
from .reader import read_recording
from .writer import Writer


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
        self.on_disk = 0  # the first step not yet flushed to the file: rows before it survive a SIGKILL
        self.sends = 0
        self.send_time_s = 0.0  # wall time spent in this thread's sends (the cost measure)
        self._log_cursor = 0
        self._writer: Writer | None = None
        self._lock = threading.RLock()  # re-entrant: a stop() from a signal handler during stop() returns
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.started_at: float | None = None
        self._stopping = False  # stop() has begun, or the thread failed: no more sends (``stopped`` comes after)
        self.stopped = False
        """True once the file is complete: the last rows sent and the file closed (with its footer, or an error)."""

    # --- control ---------------------------------------------------------------------------------------

    def start(self) -> Recorder:
        """Open the file (raises ``RecordingError`` with a clear message if it cannot) and start the thread."""
        if self._writer is not None:
            raise RuntimeError("recorder already started")
        prepare(self.path, self.overwrite)
        try:
            free = free_bytes(self.path.parent)
            if free is not None and free < self.min_free_bytes:
                raise RecordingError(f"not enough free disk space for {str(self.path)!r}: {free / 1e6:.0f} MB free")
            r = self.runner
            self.cursor = self.first_step = self.on_disk = r.ring.count
            try:
                self._writer = Writer(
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
            if self._stopping:
                return
            self._stopping = True
            w = self._writer
            if w is None:
                self.stopped = True
                return
            failed = self.error is not None  # the thread failed and repaired the file already
            try:
                if not failed:
                    self._pump(final=True)
            except Exception as e:  # keep going: the footer matters more
                self._fail(f"recording: last write failed: {e}")
            finally:
                try:
                    if not w.close() and self.error is None:
                        self._fail(f"recording: rerun did not close {str(self.path)!r} in time; it has no footer")
                except Exception as e:
                    self._fail(f"recording: closing {str(self.path)!r} failed: {e}")
                if self.error is not None and not failed:  # the last rows or the footer failed (a full disk)
                    self.error += f"; {self._salvage()}"
                self.stopped = True

    def __enter__(self) -> Recorder:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # --- readouts --------------------------------------------------------------------------------------

    @property
    def recording(self) -> bool:
        return self._writer is not None and not self._stopping and self.error is None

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
                if self._stopping or self.error is not None:
                    return
                try:
                    now = time.monotonic()
                    if now >= next_free_check:
                        next_free_check = now + self.free_check_s
                        free = free_bytes(self.path.parent)
                        if free is not None and free < self.min_free_bytes:
                            raise RecordingError(f"disk nearly full ({free / 1e6:.0f} MB free): recording stopped")
                    self._pump(final=False)
                except Exception as e:
                    with contextlib.suppress(Exception):  # what was written stays readable (footer if possible)
                        self._writer.close()
                    self._fail(f"recording to {str(self.path)!r} stopped: {e}; {self._salvage()}")
                    self._stopping = self.stopped = True
                    return

    def _wait_s(self) -> float:
        """~period_s, but short enough that the ring (capacity rows) is read at least 4x per lap at any rate."""
        r = self.runner
        rows_per_s = max(r.snapshot.rate, 1e-3) / r.dt
        return max(0.005, min(self.period_s, r.ring.capacity / (4.0 * rows_per_s)))

    def _pump(self, final: bool) -> None:
        """Every new ring row, and the commands logged up to now written before the rows (they carry their own
        step): read after the rows, the log holds every command in force at them (the runner logs a command
        before the step it acts at), which the writer's plots need (k_p, k_f)."""
        r, w = self.runner, self._writer
        t0 = time.perf_counter()
        gring = getattr(r, "ghost_ring", None)
        if gring is None:
            (rows, first), ghosts = r.ring.read(self.cursor), None
        else:  # ghosts None if lapped between the two reads: rows go, ghosts skip
            rows, ghosts, first = read_with_ghosts(r.ring, gring, self.cursor)
        log = r.log
        n_log = len(log)
        while self._log_cursor < n_log:
            at, cmd = log[self._log_cursor]
            w.command(at, cmd)
            self._log_cursor += 1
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
            self.on_disk = self.cursor
        self.send_time_s += time.perf_counter() - t0

    def _salvage(self) -> str:
        """After a failed write: cut the file back to its last complete message (``salvage``), then read it back
        with rerun's reader; says what it keeps, and "readable" only if that read succeeded."""
        try:
            cut = salvage(self.path)
            kept = read_recording(self.path).signals.shape[0]
        except Exception as e:
            return f"{str(self.path)!r} could not be repaired and is NOT readable ({' '.join(str(e).split())[:200]})"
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
