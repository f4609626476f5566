// wvc-demo's script in viser's page: app/page.py puts it first in the <head> of viser's index.html, after the
// line that sets its parameters (window.__wvcConfig: page.py's config()), so it runs before viser's client starts.
//
// It is written for viser 1.1.1's client and reaches into its private parts (window.__viserMutable: the
// background material, the react-three-fiber root, getRenderRequestState). Besides app/viser_compat.py it is the
// one place that does; docs/live-page.md ("What viser lacks") lists what each part stands in for.
//
// Four parts: the background draw left out while no image is set (every browser); in a browser that draws WebGL
// in software, the render rate and its governor, and the render scale without multisampling. In a lab's page, first
// of all, its session's address (the first part).

// And, in every browser, the sliders' accessible names (the part that names them is below the render scale's), and
// a disabled slider's number box disabled too (the last part).

// A lab's page (wvc-demo --lab: cfg.session) is a session of its own, named in its address: .../s/<id>/ (or a
// teacher's .../watch/<id>/). An address without one gets a new random id before viser's client starts, so that
// the client's websocket (opened at the page's address) carries it, and a reload of the tab returns to it.
(function (cfg) {
  if (!cfg.session) return;
  var id = cfg.session.chars + "{" + cfg.session.length[0] + "," + cfg.session.length[1] + "}";
  if (new RegExp("/(s|watch)/" + id + "/?$").test(location.pathname)) return;
  var bytes = crypto.getRandomValues(new Uint8Array(cfg.session.bytes));
  var fresh = btoa(String.fromCharCode.apply(null, bytes)).replace(/\+/g, "-").replace(/\//g, "_").replace(/=+$/, "");
  var base = location.pathname.replace(/[^/]*$/, "");
  history.replaceState(history.state, "", base + "s/" + fresh + "/" + location.search + location.hash);
})(window.__wvcConfig);

// viser draws a background-image quad over the whole view at every render, its shader discarding each pixel while
// no image is set (never, in the demo). Its material is made visible only while an image is enabled, so three.js
// leaves the draw out otherwise.
(function (cfg) {
  var tries = 0;
  var wait = setInterval(function () {
    var m = window.__viserMutable && window.__viserMutable.backgroundMaterial;
    if (!m && ++tries < cfg.pollTries) return;
    clearInterval(wait);
    if (!m || !m.uniforms || !m.uniforms.enabled) return;
    Object.defineProperty(m, "visible", {
      get: function () { return m.uniforms.enabled.value === true; },
      set: function () {},
    });
  }, cfg.pollMs);
})(window.__wvcConfig);

// The render governor, window.__wvcGovernor(base, most, display, low, wait0, waitMax) (page.py GOVERNOR_ARGS):
// step(fps) takes the frames the page drew in the last second and returns the least interval between renders for
// the next. A second below `low` of the display's rate stretches the interval 1.5 to 2 times (by the frames
// missed), up to `most`; `wait` seconds at the display's rate shorten it 1.5 times, and a shortening the page could
// not keep up with (a drop within 2 s) makes the next one wait twice as long, up to `waitMax`. If the page draws no
// more frames at `most` than it did at `base` (within 10 %), the renders were not what held it: the governor takes
// that rate as the display's (a laptop's energy saver halves requestAnimationFrame to 30 fps) and goes back to
// `base`.
window.__wvcGovernor = function (base, most, display, low, wait0, waitMax) {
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
};

// The render rate, in a browser that draws WebGL in software. viser renders the 3-D view on demand, but each
// update it applies asks for every display frame of the next 250 ms (its "settle window"), and React-driven updates
// (line points, mesh props) ask for frames of their own: while the sim runs the page renders at every display
// frame, more often than the publisher's 30 frames a second. A software render is dear, so those renders of an
// unchanged scene cost the page frames. Here a render goes through only an interval after the last one, and one
// asked for sooner is drawn at that time (a timer asks for a frame then), so the newest state is always drawn.
// Renders to a render target, of a resized canvas and viser's own captures (get_render) are never held;
// gl.render.unthrottled draws at once.
//
// The interval is the governor's (gl.render.governor), fed the page's frames each second while renders are asked
// for (not while the sim is paused): its base while the page keeps up with its display, longer on a machine too
// slow for that, so the panel, the plots and the controls keep their rate and the 3-D view drops to what the
// machine can draw, back to the base when it can.
(function (cfg) {
  var tries = 0;
  var wait = setInterval(function () {
    var m = window.__viserMutable;
    var root = m && m.scene && m.scene.__r3f && m.scene.__r3f.root;
    if (!root && ++tries < cfg.pollTries) return;
    clearInterval(wait);
    if (!root) return;
    var state = root.getState(), gl = state.gl, ctx = gl.getContext();
    var info = ctx.getExtension("WEBGL_debug_renderer_info");
    var name = String(ctx.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : ctx.RENDERER));
    if (!new RegExp(cfg.softwareRenderers, "i").test(name)) return;
    var gov = window.__wvcGovernor.apply(null, cfg.governor);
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
  }, cfg.pollMs);
})(window.__wvcConfig);

// The render scale, in a browser that draws WebGL in software (cfg.scale below 1; null: full resolution, this part
// does nothing). There each render costs the page's main thread per pixel drawn, and viser's adaptive resolution
// goes down to 0.75 of the screen's at most. So viser's own fixedDpr setting (the address parameter ?fixedDpr=) is
// set to cfg.scale x the screen's pixel ratio, and the 3-D view's WebGL context is asked for without multisampling
// (three.js asks for 4x antialiasing, which a software rasteriser pays per sample). A browser with a GPU keeps
// viser's behaviour, and an address that sets fixedDpr itself keeps viser's rendering (its own scale,
// antialiased). The fixedDpr set here is marked in the address (cfg.mark), so that a reload of that address
// detects the renderer again rather than taking the scale for the address's own choice.
(function (cfg) {
  if (cfg.scale === null) return;
  var q = new URLSearchParams(location.search);
  var ours = q.get(cfg.mark[0]) === cfg.mark[1];
  if (q.has("fixedDpr") && !ours) return;
  var gl = document.createElement("canvas").getContext("webgl");
  var info = gl && gl.getExtension("WEBGL_debug_renderer_info");
  var name = gl ? String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER)) : "";
  var lose = gl && gl.getExtension("WEBGL_lose_context");
  if (lose) lose.loseContext();
  var software = gl && new RegExp(cfg.softwareRenderers, "i").test(name);
  if (software) {
    q.set("fixedDpr", String(cfg.scale * (window.devicePixelRatio || 1)));
    q.set(cfg.mark[0], cfg.mark[1]);
  } else if (ours) {
    q.delete("fixedDpr");
    q.delete(cfg.mark[0]);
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
  console.log("wvc-demo: software WebGL (" + name + "): 3-D view rendered at scale " + cfg.scale + ", not multisampled");
})(window.__wvcConfig);

// The sliders' accessible names. viser labels each input with a <label for=its id>, but a slider's id is that of
// its root <div>, which a label cannot name, and Mantine gives the thumb (role=slider) an empty aria-label and the
// number box beside it none: a screen reader announced "slider" alone. Here each thumb and its number box are named
// by the slider's label text (aria-label), checked whenever the panel changes (at most every 100 ms): a tab shown
// mounts its sliders anew.
(function () {
  var name = function (el, text) {
    if (el && el.getAttribute("aria-label") !== text) el.setAttribute("aria-label", text);
  };
  var sync = function () {
    var roots = document.querySelectorAll(".mantine-Slider-root[id]");
    for (var i = 0; i < roots.length; i++) {
      var label = document.querySelector('label[for="' + CSS.escape(roots[i].id) + '"]');
      var text = label ? label.textContent.trim() : "";
      if (!text) continue;
      name(roots[i].querySelector('[role="slider"]'), text);
      var row = roots[i].parentElement;
      name(row ? row.querySelector("input.mantine-NumberInput-input") : null, text);
    }
  };
  var timer = null;
  var later = function () {
    if (timer === null) timer = setTimeout(function () { timer = null; sync(); }, 100);
  };
  var start = function () {
    var what = {subtree: true, childList: true, characterData: true, attributes: true, attributeFilter: ["aria-label"]};
    new MutationObserver(later).observe(document.body, what);
    sync();
  };
  if (document.body) start();
  else document.addEventListener("DOMContentLoaded", start);
})();

// A disabled slider's number box. viser's slider draws a number box beside its track but passes `disabled` to the
// track only, so on a viewer's page (every input disabled by the guard, app/guard.py) the box looked editable and
// answered a typed value with a refusal. Here each box follows its slider: disabled while the slider is, checked
// whenever the panel changes (at most every 100 ms).
(function () {
  var sync = function () {
    var sliders = document.querySelectorAll(".mantine-Slider-root");
    for (var i = 0; i < sliders.length; i++) {
      var off = sliders[i].querySelector(".mantine-Slider-trackContainer[data-disabled]") !== null;
      var row = sliders[i].parentElement;
      var boxes = row ? row.querySelectorAll("input.mantine-NumberInput-input") : [];
      for (var j = 0; j < boxes.length; j++) if (boxes[j].disabled !== off) boxes[j].disabled = off;
    }
  };
  var timer = null;
  var later = function () {
    if (timer === null) timer = setTimeout(function () { timer = null; sync(); }, 100);
  };
  var start = function () {
    var what = {subtree: true, childList: true, attributes: true, attributeFilter: ["data-disabled"]};
    new MutationObserver(later).observe(document.body, what);
    sync();
  };
  if (document.body) start();
  else document.addEventListener("DOMContentLoaded", start);
})();
