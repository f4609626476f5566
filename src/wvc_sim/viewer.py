"""Play a recording back in rerun's own web viewer, served on loopback from the installed rerun-sdk.

The rerun-sdk wheel carries the ``rerun`` command-line viewer (package ``rerun_cli``) with the web viewer's
assets built in, so nothing is fetched from the network. ``rerun --serve-web --bind 127.0.0.1 FILE.rrd`` loads the
file into a gRPC server and serves the web viewer next to it, both on free loopback ports (the Python
``rerun.serve_web_viewer`` binds every interface instead). The page applies the recording's own blueprint.
"""

from __future__ import annotations

import ctypes
import importlib.util
import os
import re
import signal
import subprocess
import sys
import threading
from collections import deque
from pathlib import Path

_URL = re.compile(r"connect at (http://\S+)")
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _death_signal():
    """Linux: a function for the child (between fork and exec, resolved here in the parent so the child only
    calls it) that makes the viewer get SIGTERM when the thread that started it ends (with its process, however)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None).prctl
    except (OSError, AttributeError):
        return None
    return lambda: prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


class ViewerError(RuntimeError):
    """The web viewer could not be started (no rerun binary, not a file, it exited)."""


def rerun_binary() -> Path:
    """The ``rerun`` executable of the installed rerun-sdk (``rerun_cli``)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or not spec.submodule_search_locations:
        raise ViewerError("the rerun viewer (package rerun_cli, part of rerun-sdk) is not installed")
    name = "rerun.exe" if sys.platform.startswith("win") else "rerun"
    exe = Path(next(iter(spec.submodule_search_locations))) / name
    if not exe.is_file():
        raise ViewerError(f"the rerun viewer binary is missing: {exe}")
    return exe


class WebViewer:
    """One served recording: ``start()`` returns the page's URL; ``stop()`` ends the server (idempotent)."""

    def __init__(self, path: str | os.PathLike, host: str = "127.0.0.1"):
        self.path = Path(path)
        self.host = host
        self.url: str | None = None
        self.proc: subprocess.Popen | None = None
        self.output: deque[str] = deque(maxlen=40)  # the server's last lines, for error messages

    def start(self, timeout: float = 60.0) -> str:
        if not self.path.is_file():
            raise ViewerError(f"recording {str(self.path)!r}: no such file")
        cmd = [str(rerun_binary()), "--serve-web", "--bind", self.host, "--port", "0", "--web-viewer-port", "0"]
        self.proc = subprocess.Popen(
            [*cmd, str(self.path)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            errors="replace",
            preexec_fn=_death_signal(),
        )
        found = threading.Event()
        threading.Thread(target=self._drain, args=(found,), name="rerun-web-viewer", daemon=True).start()
        if not found.wait(timeout) or self.url is None:
            self.stop()
            raise ViewerError(f"the rerun web viewer did not start: {' | '.join(self.output) or 'no output'}")
        return self.url

    def _drain(self, found: threading.Event) -> None:
        """Read the server's output until it ends (so its pipe never fills); note the page URL."""
        for line in self.proc.stdout:
            line = _ANSI.sub("", line).strip()
            if line:
                self.output.append(line)
            m = _URL.search(line)
            if m and self.url is None:
                self.url = m.group(1)
                found.set()
        found.set()

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def wait(self) -> int:
        return self.proc.wait() if self.proc is not None else 0

    def stop(self, timeout: float = 5.0) -> None:
        p = self.proc
        if p is None or p.poll() is not None:
            return
        p.terminate()
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout)
