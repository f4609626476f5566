"""The page as served: viser's own client, with one script added that runs before the client starts
(``app/page.js``, shipped as package data; its parameters in ``window.__wvcConfig``, from ``config``).

The script picks the 3-D view's render scale and multisampling in a browser that draws WebGL in software
(``docs/live-page.md``, "Where a render's time goes"), holds the 3-D view to about one render per publisher frame
there, fewer on a machine too slow for that (the render governor), and skips viser's background-image draw while
no image is set. What each part does, and why, is said next to it in ``page.js``.

A browser without a GPU driver draws WebGL in software (SwiftShader, llvmpipe: headless Chromium, many school
laptops and virtual machines), and there a render costs the page per pixel drawn and per sample: so the render
scale (``SOFTWARE_RENDER_SCALE``, a quarter of the pixels at 0.5) and no multisampling. A browser with a GPU keeps
viser's behaviour, and an address that sets ``fixedDpr`` itself keeps viser's rendering (its own scale,
antialiased). The script marks the ``fixedDpr`` it sets (``MARK``), so that a reload of its own address is
detected again rather than read as the address's choice.
"""

from __future__ import annotations

import gzip
import http
import importlib.resources
import json

from websockets.datastructures import Headers
from websockets.http11 import Response

SOFTWARE_RENDER_SCALE = 0.5
"""Render scale of the 3-D view in a browser that draws WebGL in software (1: full resolution)."""
SCALE_RANGE = (0.25, 1.0)
SOFTWARE_RENDERERS = r"swiftshader|llvmpipe|softpipe|software|basic render"
"""WebGL renderer names (case-insensitive, a regular expression) of software rasterisers."""

MARK = ("fixedDprBy", "wvc-demo")
"""Address parameter the script adds next to the ``fixedDpr`` it sets: that scale is the script's, not the
address's own choice, so a reload (or the same address on another machine) detects the renderer again."""

BACKGROUND_POLL_MS, BACKGROUND_WAIT_MS = 100, 60_000
"""How often, and how long, the script looks for viser's background material and renderer once the page loads."""

MIN_RENDER_INTERVAL_MS = 30
"""Least time between two renders of the 3-D view in a browser that draws WebGL in software: about one render per
publisher frame (30 Hz), instead of one at every display frame."""

MAX_RENDER_INTERVAL_MS = 100
"""The most the render governor stretches that interval to: 10 renders a second."""

DISPLAY_FPS = 60
"""What the governor takes the display's frame rate to be until the page shows otherwise."""

GOVERNOR_LOW = 0.85
"""A second in which the page drew fewer than this share of the display's frames stretches the render interval."""

GOVERNOR_WAIT = (3, 32)
"""Seconds at the display's rate before the governor shortens the interval, at first and at most."""

GOVERNOR_ARGS = (MIN_RENDER_INTERVAL_MS, MAX_RENDER_INTERVAL_MS, DISPLAY_FPS, GOVERNOR_LOW, *GOVERNOR_WAIT)
"""The arguments of ``window.__wvcGovernor`` (``page.js``), in its order."""

SCRIPT_FILE = "page.js"
"""The page's script, package data of ``wvc_demo``."""
PAGE_JS = importlib.resources.files(__package__).joinpath(SCRIPT_FILE).read_text(encoding="utf-8")
if "</script" in PAGE_JS.lower():  # it goes inline into viser's <head>
    raise ValueError(f"{SCRIPT_FILE} must not hold '</script'")


def check_scale(scale: float) -> float:
    """``scale`` if it is in ``SCALE_RANGE``, else ValueError naming the field and its range."""
    lo, hi = SCALE_RANGE
    if not lo <= scale <= hi:
        raise ValueError(f"software_render_scale must be in [{lo:g}, {hi:g}], got {scale!r}")
    return scale


SESSION_CHARS = r"[A-Za-z0-9_-]"
"""The characters of a lab session's id (``app/lab.py``), in the page's address: ``.../s/<id>/``."""
SESSION_LENGTH = (8, 64)
NEW_SESSION_BYTES = 16
"""Random bytes of a session id the page makes (base64url: 22 characters), so no one guesses another's."""


def config(scale: float, lab: bool = False) -> dict:
    """The script's parameters (``window.__wvcConfig``) for render scale ``scale`` (checked: ``check_scale``);
    at full scale ``"scale"`` is None and the render-scale part does nothing. ``lab``: the page is a lab's
    (``wvc-demo --lab``): an address without a session gets a new one (``session``)."""
    check_scale(scale)
    session = {"chars": SESSION_CHARS, "length": list(SESSION_LENGTH), "bytes": NEW_SESSION_BYTES}
    return {
        "session": session if lab else None,
        "scale": float(scale) if scale < 1.0 else None,
        "softwareRenderers": SOFTWARE_RENDERERS,
        "governor": list(GOVERNOR_ARGS),
        "mark": list(MARK),
        "pollMs": BACKGROUND_POLL_MS,
        "pollTries": BACKGROUND_WAIT_MS // BACKGROUND_POLL_MS,
    }


def script(scale: float, lab: bool = False) -> str:
    """The page's ``<script>`` element: ``window.__wvcConfig`` set to ``config(scale, lab)``, then ``page.js``."""
    cfg = json.dumps(config(scale, lab), separators=(",", ":")).replace("<", "\\u003c")  # nothing closes the element
    return f"<script>window.__wvcConfig = {cfg};\n{PAGE_JS}</script>"


class IndexPage:
    """Adds the page's script to viser's ``index.html`` responses (each body rewritten once, then cached)."""

    def __init__(self, scale: float = SOFTWARE_RENDER_SCALE, lab: bool = False):
        self.scale = scale
        self._tag = script(scale, lab).encode()
        self._done: dict[bytes, bytes] = {}  # viser's body -> ours

    def __call__(self, response: Response | None) -> Response | None:
        if response is None or response.status_code != http.HTTPStatus.OK:
            return response
        if not response.headers.get("Content-Type", "").startswith("text/html"):
            return response
        body = self._done.get(response.body)
        if body is None:
            zipped = response.headers.get("Content-Encoding") == "gzip"
            html = gzip.decompress(response.body) if zipped else response.body
            head = html.find(b"<head>")
            if head < 0:
                return response
            at = head + len(b"<head>")
            html = html[:at] + self._tag + html[at:]
            body = self._done[response.body] = gzip.compress(html) if zipped else html
        headers = Headers(response.headers)
        del headers["Content-Length"]
        headers["Content-Length"] = str(len(body))
        return Response(response.status_code, response.reason_phrase, headers, body)
