"""Recording files on disk: names checked as plain file names, the folder prepared with a clear error, free space,
and the repair of a file cut mid-message (``salvage``)."""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

from ..params import ParamError

DEFAULT_FOLDER = "recordings"


class RecordingError(RuntimeError):
    """The recording could not be started or had to stop (unwritable folder, disk full, ...)."""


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


def prepare(path: Path, overwrite: bool) -> Path:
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


STREAM_FOOTER = 32
"""rerun's stream footer, the file's last bytes after the end marker's payload (the RRD manifest): u64 offset and
u64 length of that payload, u32 checksum, b"RRF2FOOT", u32 version (0.41 and 0.47 alike)."""


def salvage(path: str | os.PathLike) -> int:
    """Cut an .rrd back to its last complete message; returns the bytes removed.

    The framing is rerun's (the same in 0.41 and 0.47): a 12-byte ``RRF2`` header, then messages of (kind u64,
    length u64, payload); kind 0 ends the stream, its payload the footer (the manifest), then ``STREAM_FOOTER``.
    A write that failed in the middle of a message (a full disk) leaves a partial one that no reader accepts; one
    that failed in the footer leaves an end marker whose footer is cut, which readers refuse too ("payload exceeds
    file size"). Both are cut back: to the last complete message, or to just before the end marker (the file then
    has no footer, and rerun's reader scans it whole, as after a SIGKILL)."""
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        if fh.read(12)[:4] != b"RRF2":
            return 0
        off = 12
        while off + 16 <= size:
            head = fh.read(16)
            kind, n = int.from_bytes(head[:8], "little"), int.from_bytes(head[8:], "little")
            if kind == 0:
                if _footer_complete(fh, off, n, size):
                    return 0
                break  # the end marker with a cut footer: cut before it
            if off + 16 + n > size:
                break
            off += 16 + n
            fh.seek(off)
    if off < size:
        os.truncate(path, off)
    return size - off


def _footer_complete(fh, off: int, n: int, size: int) -> bool:
    """Is the end marker at ``off`` (payload ``n`` bytes) followed by its whole footer, and nothing else?"""
    if off + 16 + n + STREAM_FOOTER != size:
        return False
    fh.seek(size - STREAM_FOOTER)
    tail = fh.read(STREAM_FOOTER)
    start, length = int.from_bytes(tail[:8], "little"), int.from_bytes(tail[8:16], "little")
    return start == off + 16 and length == n and tail[20:28] == b"RRF2FOOT"


def free_bytes(folder: Path) -> int | None:
    try:
        return shutil.disk_usage(folder).free
    except OSError:
        return None
