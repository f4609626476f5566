"""The page as served: viser's own client, with one script added that runs before the client starts. It picks the
3-D view's render scale and multisampling (``docs/live-page.md``, "Where a render's time goes"), it holds the 3-D
view to about one render per publisher frame in software WebGL (``_RENDER_RATE``), fewer on a machine too slow
for that (``_GOVERNOR``), and it skips viser's
background-image draw while no image is set (``_BACKGROUND``).

A browser without a GPU driver draws WebGL in software (SwiftShader, llvmpipe: headless Chromium, many school
laptops and virtual machines). There each render of the scene costs the page's main thread tens of milliseconds at
full resolution, and the page renders every frame the scene moves. viser's adaptive resolution lowers it to 0.75 of
the screen's at most, which is not enough there. So for such a browser the script sets viser's own ``fixedDpr``
setting (the address parameter ``?fixedDpr=``) to ``scale`` x the screen's pixel ratio: a quarter of the pixels at
0.5. It also asks for the 3-D view's WebGL context without multisampling (three.js asks for 4x antialiasing, which a
software rasteriser pays per sample: 18 -> 11 ms a render at scale 0.5, measured). A browser with a GPU keeps
viser's behaviour, and an address that sets ``fixedDpr`` itself keeps viser's rendering (its own scale, antialiased).
The script marks the ``fixedDpr`` it sets (``MARK``), so that a reload of its own address is detected again rather
than read as the address's choice.
"""

from __future__ import annotations

import gzip
import http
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

_BACKGROUND = """(function () {
  var tries = 0;
  var wait = setInterval(function () {
    var m = window.__viserMutable && window.__viserMutable.backgroundMaterial;
    if (!m && ++tries < %(bg_tries)s) return;
    clearInterval(wait);
    if (!m || !m.uniforms || !m.uniforms.enabled) return;
    Object.defineProperty(m, "visible", {
      get: function () { return m.uniforms.enabled.value === true; },
      set: function () {},
    });
  }, %(bg_poll_ms)s);
})();"""
"""viser draws a background-image quad over the whole view at every render, its shader discarding each pixel
while no image is set (never, in the demo): in software WebGL 2 ms of a 9 ms render here. The script makes its
material visible only while an image is enabled, so three.js skips the draw otherwise (every browser)."""

MIN_RENDER_INTERVAL_MS = 30
"""Least time between two renders of the 3-D view in a browser that draws WebGL in software: about one render per
publisher frame (30 Hz), instead of one at every display frame."""

MAX_RENDER_INTERVAL_MS = 100
"""The most the render governor (``_GOVERNOR``) stretches that interval to: 10 renders a second."""

DISPLAY_FPS = 60
"""What the governor takes the display's frame rate to be until the page shows otherwise."""

GOVERNOR_LOW = 0.85
"""A second in which the page drew fewer than this share of the display's frames stretches the render interval."""

GOVERNOR_WAIT = (3, 32)
"""Seconds at the display's rate before the governor shortens the interval, at first and at most."""

GOVERNOR_ARGS = (MIN_RENDER_INTERVAL_MS, MAX_RENDER_INTERVAL_MS, DISPLAY_FPS, GOVERNOR_LOW, *GOVERNOR_WAIT)
"""The arguments of ``window.__wvcGovernor`` (``_GOVERNOR``), in its order."""

_GOVERNOR = """window.__wvcGovernor = function (base, most, display, low, wait0, waitMax) {
  var g = {interval: base, display: display, calm: 0, wait: wait0, sinceShorter: Infinity, fpsAtBase: null, seconds: 0};
  g.step = function (fps) {
    g.seconds += 1;
    g.sinceShorter += 1;
    if (fps >= low * g.display) {
      g.display = Math.max(g.display, fps);
      if (++g.calm >= g.wait && g.interval > base) {
        g.interval = Math.max(base, g.interval / 1.5);
        g.calm = 0;
        g.sinceShorter = 0;
      }
      return g.interval;
    }
    g.calm = 0;
    if (g.interval === base) {
      g.fpsAtBase = fps;
    } else if (g.interval >= most && fps < 1.1 * g.fpsAtBase) {
      g.display = fps;  // fewer renders drew no more frames: this is the display's rate (or another limit)
      g.interval = base;
      return g.interval;
    }
    if (g.sinceShorter <= 2) g.wait = Math.min(2 * g.wait, waitMax);
    g.interval = Math.min(most, g.interval * Math.min(2, Math.max(1.5, g.display / fps)));
    g.sinceShorter = Infinity;
    return g.interval;
  };
  return g;
};"""
"""The render governor, ``window.__wvcGovernor(base, most, display, low, wait0, waitMax)``: ``step(fps)`` takes the
frames the page drew in the last second and returns the least interval between renders for the next. A second
below ``low`` of the display's rate stretches the interval 1.5 to 2 times (by the frames missed), up to ``most``;
``wait`` seconds at the display's rate shorten it 1.5 times, and a shortening the page could not keep up with (a
drop within 2 s) makes the next one wait twice as long, up to ``waitMax``. If the page draws no more frames at
``most`` than it did at ``base`` (within 10 %), the renders were not what held it: the governor takes that rate as
the display's (a laptop's energy saver halves requestAnimationFrame to 30 fps) and goes back to ``base``."""

_RENDER_RATE = """(function () {
  var tries = 0;
  var wait = setInterval(function () {
    var m = window.__viserMutable;
    var root = m && m.scene && m.scene.__r3f && m.scene.__r3f.root;
    if (!root && ++tries < %(tries)s) return;
    clearInterval(wait);
    if (!root) return;
    var state = root.getState(), gl = state.gl, ctx = gl.getContext();
    var info = ctx.getExtension("WEBGL_debug_renderer_info");
    var name = String(ctx.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : ctx.RENDERER));
    if (!new RegExp(%(pattern)s, "i").test(name)) return;
    var gov = window.__wvcGovernor.apply(null, %(governor_args)s);
    var frames = 0, since = 0, asked = -Infinity, counting = false;
    var count = function (now) {  // the page's frames, while the view is asked for renders
      if (now - asked > 1000) {
        counting = false;  // an idle page (the sim paused): nothing to judge, and no frame asked for
        return;
      }
      frames += 1;
      if (now - since >= 1000) {
        if (now - since < 2000) gov.step(1000 * frames / (now - since));  // longer: the tab was hidden
        frames = 0;
        since = now;
      }
      requestAnimationFrame(count);
    };
    var render = gl.render.bind(gl), last = -Infinity, size = "", later = null;
    var throttled = function (scene, camera) {
      var c = gl.domElement, now = performance.now(), left = gov.interval - (now - last);
      asked = now;
      if (!counting) {
        counting = true;
        frames = 0;
        since = now;
        requestAnimationFrame(count);
      }
      var same = c.width + "x" + c.height === size && gl.getRenderTarget() === null;
      if (left > 0 && same && m.getRenderRequestState !== "capture") {
        if (later === null) later = setTimeout(function () { later = null; state.invalidate(); }, left);
        return;
      }
      last = now;
      size = c.width + "x" + c.height;
      return render(scene, camera);
    };
    throttled.unthrottled = render;
    throttled.governor = gov;
    gl.render = throttled;
  }, %(poll_ms)s);
})();"""
"""viser renders the 3-D view on demand, but each update it applies asks for every display frame of the next
250 ms (its "settle window"), and React-driven updates (line points, mesh props) ask for frames of their own: while
the sim runs the page rendered at every display frame, ~55 a second, for 30 publisher frames. In software WebGL a
render costs ~17 ms of CPU in the GPU process, so the page lost frames to renders of an unchanged scene. In such a
browser the script lets a render through only an interval after the last one and moves a render asked for sooner
to that time (a timer asks for a frame then), so the newest state is always drawn. Renders to a render target, of
a resized canvas and viser's own captures (``get_render``) are never held. ``gl.render.unthrottled`` draws at once.

The interval is ``MIN_RENDER_INTERVAL_MS`` while the page keeps up with its display; on a machine too slow for
that (a slowed VM here: 0.44–0.55 of the paused frame rate) the governor (``_GOVERNOR``, ``gl.render.governor``),
fed the page's frames each second while renders are asked for (not while the sim is paused), stretches it, so
the panel, the plots and the controls keep their rate and the 3-D view drops to what the machine can draw, back
to 30 Hz when it can."""

_RENDER_SCALE = """(function () {
  var q = new URLSearchParams(location.search);
  var ours = q.get(%(mark_key)s) === %(mark_value)s;
  if (q.has("fixedDpr") && !ours) return;
  var gl = document.createElement("canvas").getContext("webgl");
  var info = gl && gl.getExtension("WEBGL_debug_renderer_info");
  var name = gl ? String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER)) : "";
  var lose = gl && gl.getExtension("WEBGL_lose_context");
  if (lose) lose.loseContext();
  var software = gl && new RegExp(%(pattern)s, "i").test(name);
  if (software) {
    q.set("fixedDpr", String(%(scale)s * (window.devicePixelRatio || 1)));
    q.set(%(mark_key)s, %(mark_value)s);
  } else if (ours) {
    q.delete("fixedDpr");
    q.delete(%(mark_key)s);
  } else {
    return;
  }
  var search = q.toString();
  history.replaceState(history.state, "", location.pathname + (search ? "?" + search : "") + location.hash);
  if (!software) return;
  var get = HTMLCanvasElement.prototype.getContext;
  HTMLCanvasElement.prototype.getContext = function (type, attrs) {
    if (type === "webgl2" || type === "webgl") attrs = Object.assign({}, attrs, {antialias: false});
    return get.call(this, type, attrs);
  };
  console.log("wvc-demo: software WebGL (" + name + "): 3-D view rendered at scale %(scale)s, not multisampled");
})();"""


def check_scale(scale: float) -> float:
    """``scale`` if it is in ``SCALE_RANGE``, else ValueError naming the field and its range."""
    lo, hi = SCALE_RANGE
    if not lo <= scale <= hi:
        raise ValueError(f"software_render_scale must be in [{lo:g}, {hi:g}], got {scale!r}")
    return scale


def script(scale: float) -> str:
    """The page's script: the background fix, the render rate and its governor in software WebGL, and below full
    scale the render-scale part for ``scale`` (checked: ``check_scale``)."""
    check_scale(scale)
    tries = BACKGROUND_WAIT_MS // BACKGROUND_POLL_MS
    background = _BACKGROUND % {"bg_tries": tries, "bg_poll_ms": BACKGROUND_POLL_MS}
    rate = _RENDER_RATE % {
        "tries": tries,
        "poll_ms": BACKGROUND_POLL_MS,
        "pattern": json.dumps(SOFTWARE_RENDERERS),
        "governor_args": json.dumps(GOVERNOR_ARGS),
    }
    render_scale = _RENDER_SCALE % {
        "pattern": json.dumps(SOFTWARE_RENDERERS),
        "scale": repr(float(scale)),
        "mark_key": json.dumps(MARK[0]),
        "mark_value": json.dumps(MARK[1]),
    }
    parts = [background, _GOVERNOR, rate] + ([render_scale] if scale < 1.0 else [])
    return "<script>" + "\n".join(parts) + "</script>"


class IndexPage:
    """Adds the page's script to viser's ``index.html`` responses (each body rewritten once, then cached)."""

    def __init__(self, scale: float = SOFTWARE_RENDER_SCALE):
        self.scale = scale
        self._tag = script(scale).encode()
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
