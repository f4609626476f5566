"""Play a recording back in rerun's own web viewer, served on loopback from the installed rerun-sdk.

The rerun-sdk wheel carries the ``rerun`` command-line viewer (package ``rerun_cli``) with the web viewer's
assets built in, so nothing is fetched from the network. ``rerun --serve-web --bind 127.0.0.1 FILE.rrd`` loads the
file into a gRPC server and serves the web viewer next to it, both on free loopback ports (the Python
``rerun.serve_web_viewer`` binds every interface instead). The page applies the recording's own blueprint.

The page is rerun's, served by ``PageServer`` on a third loopback port (every other file passed through from
rerun's server), with two changes that make it open on the recording:

- rerun's welcome page is hidden (rerun's own ``hide_welcome_screen`` option): until the recording's first
  message is in, the viewer says what it is loading;
- the viewer's debug-level console output is dropped. The web viewer logs at debug level, compiled in: while it
  starts, its shader validation alone writes thousands of lines, and each costs the page's main thread (most
  with DevTools open, or under automation: in Playwright's headless Chromium the viewer took in a few of the
  recording's messages per frame, each frame took seconds, and the welcome page showed for half a minute or
  more, the data long since received). ``debug_log`` in the page's address keeps them.

It also opens with ``persist=0``: a layout the browser kept from an earlier recording (rerun keeps one per
application id) would replace the file's own.
"""

from __future__ import annotations

import ctypes
import http.server
import importlib.util
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import urllib.error
import urllib.parse
import urllib.request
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


PRELUDE = (
    b"<script>/* wvc-sim view: the viewer's debug-level console output is dropped (see wvc_sim.viewer) */"
    b'if (!new URLSearchParams(location.search).has("debug_log")) console.debug = function () {};</script>'
)
"""Put first in the page's head, before rerun's scripts: ``console.debug`` does nothing unless ``debug_log``."""
OPTIONS = "hide_welcome_screen&persist=0"
"""Query options of rerun's page added to the relay's ``url``: no welcome page, no layout kept from before."""
PASSED_HEADERS = ("content-type", "content-encoding", "cache-control", "rerun-final-length")
"""Headers of rerun's server passed on with its files (rerun-final-length: the wasm's size, for its progress)."""


def with_prelude(page: bytes) -> bytes:
    """rerun's page with ``PRELUDE`` first in its head (at its very start if it has none)."""
    m = re.search(rb"<head(\s[^>]*)?>", page, re.IGNORECASE)
    at = m.end() if m else 0
    return page[:at] + PRELUDE + page[at:]


class PageServer(http.server.ThreadingHTTPServer):
    """Serves rerun's page with ``PRELUDE`` at ``/`` (fetched once, at start) and passes every other GET on to
    rerun's own web server at ``upstream`` (loopback), streamed."""

    daemon_threads = True

    def __init__(self, host: str, upstream: str, timeout: float = 30.0):
        self.upstream = upstream.rstrip("/")
        self.fetch_timeout = timeout
        with urllib.request.urlopen(f"{self.upstream}/", timeout=timeout) as r:
            self.page = with_prelude(r.read())
        super().__init__((host, 0), _PageHandler)

    @property
    def port(self) -> int:
        return self.server_address[1]

    def handle_error(self, request, client_address) -> None:
        """Quiet about a page that went away mid-file (a reload, a closed tab); anything else as http.server does."""
        if not isinstance(sys.exc_info()[1], ConnectionError):
            super().handle_error(request, client_address)


class _PageHandler(http.server.BaseHTTPRequestHandler):
    server: PageServer

    def do_GET(self) -> None:
        if urllib.parse.urlsplit(self.path).path in ("/", "/index.html"):
            self._send(200, {"content-type": "text/html; charset=utf-8"}, self.server.page)
            return
        try:
            up = urllib.request.urlopen(self.server.upstream + self.path, timeout=self.server.fetch_timeout)
        except urllib.error.HTTPError as e:
            self._send(e.code, {"content-type": e.headers.get("content-type", "text/plain")}, e.read())
            return
        except OSError:
            self._send(502, {"content-type": "text/plain"}, b"the rerun viewer's server did not answer")
            return
        with up:
            self.send_response(up.status)
            for k, v in up.headers.items():
                if k.lower() in PASSED_HEADERS:
                    self.send_header(k, v)
            self.end_headers()  # no length: the body ends when the connection closes (HTTP/1.0)
            shutil.copyfileobj(up, self.wfile, 1 << 20)

    def _send(self, code: int, headers: dict[str, str], body: bytes) -> None:
        self.send_response(code)
        for k, v in headers.items():
            self.send_header(k, v)
        self.send_header("content-length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, format, *args) -> None:
        pass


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
    """One served recording: ``start()`` returns the page's URL; ``stop()`` ends the servers (idempotent)."""

    def __init__(self, path: str | os.PathLike, host: str = "127.0.0.1"):
        self.path = Path(path)
        self.host = host
        self.url: str | None = None
        self.rerun_url: str | None = None  # rerun's own page, as rerun printed it
        self.proc: subprocess.Popen | None = None
        self.pages: PageServer | None = None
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
        if not found.wait(timeout) or self.rerun_url is None:
            self.stop()
            raise ViewerError(f"the rerun web viewer did not start: {' | '.join(self.output) or 'no output'}")
        page = urllib.parse.urlsplit(self.rerun_url)
        relay = urllib.parse.parse_qs(page.query).get("url")
        try:
            if not relay:
                raise ViewerError(f"the rerun web viewer named no recording: {self.rerun_url}")
            self.pages = PageServer(self.host, f"{page.scheme}://{page.netloc}", timeout)
        except (OSError, ViewerError) as e:
            self.stop()
            raise ViewerError(f"the viewer's page could not be served: {e}") from None
        threading.Thread(target=self.pages.serve_forever, name="wvc-view-page", daemon=True).start()
        self.url = f"http://{self.host}:{self.pages.port}/?url={urllib.parse.quote(relay[0], safe='')}&{OPTIONS}"
        return self.url

    def _drain(self, found: threading.Event) -> None:
        """Read the server's output until it ends (so its pipe never fills); note the page URL."""
        for line in self.proc.stdout:
            line = _ANSI.sub("", line).strip()
            if line:
                self.output.append(line)
            m = _URL.search(line)
            if m and self.rerun_url is None:
                self.rerun_url = m.group(1)
                found.set()
        found.set()

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def wait(self) -> int:
        return self.proc.wait() if self.proc is not None else 0

    def stop(self, timeout: float = 5.0) -> None:
        pages, self.pages = self.pages, None
        if pages is not None:
            pages.shutdown()
            pages.server_close()
        p = self.proc
        if p is None or p.poll() is not None:
            return
        p.terminate()
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout)
