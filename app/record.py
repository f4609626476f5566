"""The record control: start/stop a rerun recording of the live session, its file and size, recent files;
notes and bookmarks into it; playback in rerun's web viewer.

The recorder (``wvc_sim.recording.Recorder``) is a reader thread of the runner's ring and command log; this
panel only starts and stops it and shows its status (refreshed by the publisher at a few Hz). A note or a
bookmark is a ``Note`` command: the runner logs it at the current step, so it lands on the recording's timeline.
Play back serves the last recording with ``wvc_sim.viewer.WebViewer`` (loopback) and links to the page.
"""

from __future__ import annotations

import os
import stat
import time
from pathlib import Path

import viser

from wvc_sim.params import ParamError
from wvc_sim.realtime.clock import SessionTime
from wvc_sim.recording import Recorder, RecordingError
from wvc_sim.viewer import ViewerError, WebViewer

RECENT = 5


def _mb(n: int) -> str:
    return f"{n / 1e6:.2f} MB"


def shown_name(path: str | Path, folder: str | Path) -> str:
    """A recording as the panel names it to every page: relative to the recordings folder when inside it, else
    its file name. A viewer never sees where the server keeps its files (the presenter's notifications do)."""
    p, d = Path(path).resolve(), Path(folder).resolve()
    return str(p.relative_to(d)) if p.is_relative_to(d) else p.name


def public(text: str, paths: list[Path], folder: str | Path) -> str:
    """``text`` (a recorder's error) with each of ``paths`` and the folder named as ``shown_name`` does."""
    subs = {}
    for p in paths:
        subs[str(p.parent.resolve())] = subs[str(p.parent)] = "its folder"
        subs[str(p.resolve())] = subs[str(p)] = shown_name(p, folder)
    subs[str(Path(folder).resolve())] = subs[str(folder)] = "the recordings folder"
    for server_path in sorted(subs, key=len, reverse=True):  # the longest first: a file before its folder
        text = text.replace(server_path, subs[server_path])
    return text


def listing(folder: Path) -> list[tuple[Path, os.stat_result]]:
    """The regular ``*.rrd`` files of the recordings folder with their stat, newest first. An entry that cannot be
    stat'ed (a broken symlink, removed meanwhile, no permission) or is not a regular file is left out: one such
    entry must not stop the panel, nor the publisher that refreshes it."""
    out = []
    try:
        entries = list(folder.glob("*.rrd"))
    except OSError:
        return []
    for f in entries:
        try:
            st = f.stat()
        except OSError:
            continue
        if stat.S_ISREG(st.st_mode):
            out.append((f, st))
    return sorted(out, key=lambda e: e[1].st_mtime, reverse=True)


class RecordPanel:
    """Widgets in the Session folder; ``start``/``stop`` are also used by ``wvc-demo --record``."""

    def __init__(self, gui: viser.GuiApi, runner, folder: str | Path):
        self.runner, self.folder = runner, Path(folder)
        self.recorder: Recorder | None = None
        self._recent = ""
        self._recent_at = 0.0
        self._failed_shown: str | None = None
        self.name = gui.add_text("recording name", "", hint="empty: session-<date>-<time>.rrd; no / or ..")
        self.button = gui.add_button("Record", color="red", icon=viser.Icon.PLAYER_RECORD)
        self.status = gui.add_markdown("")
        self.button.on_click(self._on_click)
        self.note = gui.add_text("note", "", hint="a line for the recording's timeline, at the current sim time")
        self.add_note = gui.add_button("Add note", icon=viser.Icon.NOTE)
        self.bookmark = gui.add_button("Bookmark", icon=viser.Icon.BOOKMARK)
        self.play = gui.add_button("Play back", icon=viser.Icon.MOVIE)
        self.playback = gui.add_markdown("")
        self.viewer: WebViewer | None = None
        self._bookmarks = 0
        self.add_note.on_click(lambda e: self._note(e.client, "note", self.note.value))
        self.bookmark.on_click(lambda e: self._note(e.client, "bookmark", None))
        self.play.on_click(self._on_play)

    def start(self, name: str | None = None, path: str | Path | None = None) -> Recorder:
        """Start recording (raises ParamError for a bad name, RecordingError for an unwritable place)."""
        if self.recorder is not None and self.recorder.recording:
            raise RecordingError(f"already recording to {self.recorder.path}")
        if path is None:
            self.folder.mkdir(parents=True, exist_ok=True)
        rec = (
            Recorder(self.runner, path, name=name or None, folder=self.folder)
            if path
            else Recorder(self.runner, name=name or None, folder=self.folder)
        )
        self.recorder = rec.start()
        return rec

    def adopt(self, other: RecordPanel) -> None:
        """Take over ``other``'s recording (a lab's page reloaded: the same session, a new panel)."""
        self.recorder, self._bookmarks = other.recorder, other._bookmarks

    def stop(self) -> Recorder | None:
        rec = self.recorder
        if rec is not None:
            rec.stop()
        if self.viewer is not None:
            self.viewer.stop()
        return rec

    def _note(self, client, kind: str, text: str | None) -> None:
        """A note (the text box) or a numbered bookmark, at the runner's current step."""
        snap = self.runner.snapshot
        when = SessionTime(snap.run, snap.k, snap.sim_time).label(2, "≈")  # it lands at the next step boundary
        if text is None:
            self._bookmarks += 1
            text = f"bookmark {self._bookmarks}" + (f": {self.note.value.strip()}" if self.note.value.strip() else "")
        try:
            self.runner.note(kind, text)
        except ParamError as e:
            if client is not None:
                client.add_notification("Note refused", str(e), auto_close_seconds=6.0, color="red")
            return
        self.note.value = ""
        if client is not None:
            recording = self.recorder is not None and self.recorder.recording
            where = "in the recording" if recording else "in the session log"
            client.add_notification(f"{kind.capitalize()} added", f"at {when}, {where}", auto_close_seconds=3.0)

    def playable(self) -> Path | None:
        """The last recording of this session once stopped, else the newest file in the folder."""
        rec = self.recorder
        if rec is not None and not rec.recording and rec.path.is_file():
            return rec.path
        busy = rec.path.resolve() if rec is not None and rec.recording else None
        return next((f for f, _ in listing(self.folder) if f.resolve() != busy), None)

    def play_back(self) -> str:
        """Serve ``playable()`` in rerun's web viewer (one at a time) and return the page's URL."""
        path = self.playable()
        if path is None:
            raise ViewerError("nothing to play back yet: record a session first (and stop it)")
        if self.viewer is not None:
            self.viewer.stop()
        self.viewer = WebViewer(path)
        url = self.viewer.start()
        self.playback.content = f"▶ [**Open the playback of `{path.name}`**]({url}) — rerun's web viewer, this machine"
        return url

    def _on_play(self, event) -> None:
        try:
            url = self.play_back()
        except ViewerError as e:
            if event.client is not None:
                event.client.add_notification("Play back refused", str(e), auto_close_seconds=8.0, color="red")
            return
        if event.client is not None:
            event.client.add_notification("Playback ready", f"open {url}", auto_close_seconds=8.0, color="green")

    def _on_click(self, event) -> None:
        client = event.client
        try:
            if self.recorder is not None and self.recorder.recording:
                rec = self.stop()
                if client is not None and rec is not None and not rec.path.is_file():
                    client.add_notification(
                        "Recording lost",
                        f"{rec.path} was removed while recording: nothing was kept",
                        color="red",
                        with_close_button=True,
                    )
                elif client is not None and rec is not None:
                    client.add_notification(
                        "Recording saved",
                        f"{rec.path} ({_mb(rec.bytes_written())}); view it with `wvc-sim view {rec.path}`",
                        auto_close_seconds=8.0,
                        color="green",
                    )
            else:
                rec = self.start(self.name.value.strip())
                if client is not None:
                    client.add_notification("Recording", f"to {rec.path}", auto_close_seconds=4.0, color="blue")
        except (ParamError, RecordingError, OSError) as e:
            if client is not None:
                client.add_notification("Recording refused", str(e), auto_close_seconds=10.0, color="red")
        self._recent_at = 0.0

    def refresh(self, clients) -> None:
        """Status line (file, size, recorded sim time) and the recent recordings; publisher thread."""
        rec = self.recorder
        lines = []
        if rec is not None and rec.recording:
            s = rec.status()
            self.button.label = "Stop recording"
            self.button.icon = viser.Icon.PLAYER_STOP
            gaps = f", {s['lost_rows']} rows LOST" if s["gaps"] else ""
            shown = shown_name(rec.path, self.folder)
            lines.append(f"● recording `{shown}` — {_mb(s['bytes'])}, {s['sim_seconds']:.1f} s{gaps}")
        else:
            self.button.label = "Record"
            self.button.icon = viser.Icon.PLAYER_RECORD
            if rec is not None and rec.error:
                error = public(rec.error, [rec.path], self.folder)
                lines.append(f"⚠️ {error}")
                if self._failed_shown != rec.error:
                    for c in clients:
                        c.add_notification("Recording stopped", error, color="red", with_close_button=True)
                    self._failed_shown = rec.error
        now = time.monotonic()
        if now - self._recent_at > 2.0:
            self._recent = "  \n".join(f"`{f.name}` {_mb(st.st_size)}" for f, st in listing(self.folder)[:RECENT])
            self._recent_at = now
        if self._recent:
            head = "**Recent**, in the recordings folder (view: `wvc-sim view FILE`, re-run: `wvc-sim replay FILE`):"
            lines.append(f"{head}  \n" + self._recent)
        text = "  \n".join(lines)
        if self.status.content != text:
            self.status.content = text
