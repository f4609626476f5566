"""The demo in a real headless Chromium (Playwright + the system browser, no ``playwright install``).

The server runs in-process, so each check reads the running simulation itself (``demo.runner``).
Skipped without Chromium, except under CI, where a missing browser fails.
"""

from __future__ import annotations

import io
import time

import pytest

from tests.browser import GUARD_MS, advancing, browser_page, by_id, connect, require_browser, wait_for

pytestmark = pytest.mark.browser
require_browser()


@pytest.fixture(scope="module")
def page(demo):
    with browser_page(demo, 1400, 850) as pg:
        yield pg


def test_page_connects_and_canvas_renders(page, demo):
    import numpy as np
    from PIL import Image

    def drawn() -> bool:
        shot = page.locator("canvas").first.screenshot()
        return np.asarray(Image.open(io.BytesIO(shot)).convert("L"), dtype=float).std() > 5.0

    assert wait_for(drawn, 30.0), "3-D canvas looks blank"
    assert demo.server.get_clients()
    assert advancing(demo)


def _view_scale_and_samples(page) -> tuple[float, list]:
    """The 3-D canvas's pixels over its CSS width, and [antialias, SAMPLES] of its WebGL context."""
    view = "[...document.querySelectorAll('canvas')].find((c) => c.width > 0 && !c.closest('.uplot'))"  # three.js's
    canvas = f"() => {{ const c = {view}; return c ? [c.width, c.clientWidth] : null; }}"
    assert wait_for(lambda: page.evaluate(canvas) is not None, 10.0)
    width, css_width = page.evaluate(canvas)
    samples = "[gl.getContextAttributes().antialias, gl.getParameter(gl.SAMPLES)]"
    return width / css_width, page.evaluate(f"() => {{ const gl = {view}.getContext('webgl2'); return {samples}; }}")


def test_software_webgl_renders_the_3d_view_at_the_software_render_scale(page, demo):
    """Headless Chromium draws WebGL in SwiftShader: the page's script (app/page.py) sets viser's fixedDpr to
    SOFTWARE_RENDER_SCALE before the client starts, so the 3-D canvas holds that fraction of its pixels, and
    its WebGL context is not multisampled (three.js asks for antialiasing; the script takes it out). A reload
    of that address (its fixedDpr marked as the script's) gets the same. (An address with its own fixedDpr, the
    opt-out, is not loaded here: a full-resolution multisampled page in software slowed the browser so much
    that the next page in it did not connect in 90 s.)"""
    from wvc_demo.page import MARK, SOFTWARE_RENDER_SCALE

    for load in ("first", "reload"):
        if load == "reload":
            connect(page, page.url)  # the address the script marked: as a reload
        search = page.evaluate("() => location.search")
        assert f"fixedDpr={SOFTWARE_RENDER_SCALE:g}" in search and "=".join(MARK) in search, (load, search)
        scale, samples = _view_scale_and_samples(page)
        assert scale == pytest.approx(SOFTWARE_RENDER_SCALE, abs=0.01), load
        assert samples == [False, 0], load


def test_the_background_image_draw_is_skipped_while_no_image_is_set(page, demo):
    """viser draws a full-view background quad at every render, discarding each pixel while no image is set; the
    page's script makes its material visible only while an image is enabled, so three.js leaves it out of the
    render's draw calls (with it, the same render makes one call more). Both renders run in one script task, so
    the live scene cannot change between them (between two tasks the page applies the server's updates)."""
    bg = "window.__viserMutable.backgroundMaterial"
    hidden = f"() => !!(window.__viserMutable && {bg}) && {bg}.visible === false"
    assert wait_for(lambda: page.evaluate(hidden), 10.0)  # the script looks for it every 100 ms after a load
    both = f"""() => {{
      const m = window.__viserMutable, gl = m.scene.__r3f.root.getState().gl, enabled = {bg}.uniforms.enabled;
      const draw = () => {{
        (gl.render.unthrottled || gl.render)(m.scene, m.camera);  // now, whatever the page's render rate
        return [{bg}.visible, gl.info.render.calls];
      }};
      const off = draw();
      enabled.value = true;  // as when an image is set
      try {{
        return [off, draw()];
      }} finally {{
        enabled.value = false;
      }}
    }}"""
    (visible, calls), (shown, calls_shown) = page.evaluate(both)
    assert (visible, shown) == (False, True)
    assert calls_shown == calls + 1


_GL_RENDER = "window.__viserMutable.scene.__r3f.root.getState().gl.render"
"""The 3-D view's render function, as the page's script wraps it."""

_RENDERS = """() => {
  const m = window.__viserMutable, gl = m.scene.__r3f.root.getState().gl, frame = () => gl.info.render.frame;
  const before = frame();
  for (let i = 0; i < 3; i++) gl.render(m.scene, m.camera);
  const now = frame();
  return new Promise((done) => setTimeout(() => done([now - before, frame() - now]), 150));
}"""
"""Three renders asked for at once, then 150 ms: [renders drawn at once, renders drawn in the 150 ms after]."""


def test_software_webgl_draws_at_most_one_render_of_three_asked_at_once_and_the_next_soon_after(page, demo):
    """In software WebGL the page's script lets a render through only MIN_RENDER_INTERVAL_MS after the last one
    (viser otherwise renders at every display frame while the sim runs) and draws one asked for sooner at that
    time, so the newest state is shown."""
    from wvc_demo.page import MAX_RENDER_INTERVAL_MS, MIN_RENDER_INTERVAL_MS
    from wvc_sim.realtime import Pause, Resume

    ready = f"() => !!window.__viserMutable && !!{_GL_RENDER}.unthrottled"
    assert wait_for(lambda: page.evaluate(ready), 10.0)  # the script looks for the renderer every 100 ms
    demo.runner.submit(Pause())  # no updates: what renders is what the check asks for (and viser's 1 Hz heartbeat)
    try:
        assert wait_for(lambda: demo.runner.snapshot.paused, 10.0)
        page.evaluate(_IDLE)  # past viser's settle window of the last update: the page has stopped rendering
        at_once, after = page.evaluate(_RENDERS)
    finally:
        demo.runner.submit(Resume())
    assert at_once <= 1  # unthrottled: 3
    assert after >= 1  # the held one, MIN_RENDER_INTERVAL_MS later (at most MAX_RENDER_INTERVAL_MS on a slow machine)
    assert MIN_RENDER_INTERVAL_MS < MAX_RENDER_INTERVAL_MS < 150


_IDLE = """() => new Promise((done) => {
  const gl = window.__viserMutable.scene.__r3f.root.getState().gl;
  let last = gl.info.render.frame;
  const poll = setInterval(() => {
    const now = gl.info.render.frame;
    if (now === last) {
      clearInterval(poll);
      done(now);
    }
    last = now;
  }, 300);
})"""
"""Resolves once the page has drawn no render for 300 ms (viser renders for 250 ms after each update it applies)."""


_GOVERN = """([args, fps]) => {
  const g = window.__wvcGovernor(...args);
  return fps.map((f) => { g.step(f); return {interval: g.interval, display: g.display, wait: g.wait}; });
}"""
"""A new governor of the page's script fed one second's frame rate at a time: its state after each."""


def test_the_page_feeds_its_render_governor_a_frame_rate_each_second_while_the_sim_runs(page):
    """In software WebGL the live governor (``gl.render.governor``) is stepped once per second of the page's frames
    while the view is asked for renders, and its interval stays within its bounds."""
    from wvc_demo.page import MAX_RENDER_INTERVAL_MS, MIN_RENDER_INTERVAL_MS

    governor = f"{_GL_RENDER}.governor"
    assert wait_for(lambda: page.evaluate(f"() => !!window.__viserMutable && !!{governor}"), 10.0)
    assert wait_for(lambda: page.evaluate(f"() => {governor}.seconds") >= 2, 30.0)
    assert MIN_RENDER_INTERVAL_MS <= page.evaluate(f"() => {governor}.interval") <= MAX_RENDER_INTERVAL_MS


def test_the_render_governor_stretches_renders_only_while_they_cost_frames(page):
    """The page's own governor function (``app/page.py`` ``_GOVERNOR``), fed frame rates: a machine whose renders
    cost it frames gets fewer renders until it keeps up, then 30 Hz again; a page held to 30 fps by something else
    (an energy saver) goes back to 30 Hz renders and takes 30 fps as its display's rate; a fast page is untouched."""
    from wvc_demo.page import GOVERNOR_ARGS, GOVERNOR_WAIT, MAX_RENDER_INTERVAL_MS, MIN_RENDER_INTERVAL_MS

    base, most, wait0 = MIN_RENDER_INTERVAL_MS, MAX_RENDER_INTERVAL_MS, GOVERNOR_WAIT[0]

    def steps(fps):
        return page.evaluate(_GOVERN, [list(GOVERNOR_ARGS), fps])

    assert [s["interval"] for s in steps([59, 60, 58, 60, 59])] == [base] * 5
    slow = steps([26, 45, 50, 50] + [60] * 9)
    assert [s["interval"] for s in slow[:4]] == [2 * base, 3 * base, most, most]  # 26 fps: x2, 45: x1.5, capped
    assert base < slow[6]["interval"] < most  # three seconds at the display's rate: shorter
    assert slow[-1]["interval"] == base  # and back to 30 Hz
    saver = steps([30, 30, 30, 30, 30])
    assert [s["interval"] for s in saver[:3]] == [2 * base, most, base]  # no more frames at the most: not renders
    assert saver[2]["display"] == 30 and saver[-1]["interval"] == base
    fell = steps([26, 60, 60, 60, 40])
    assert fell[3]["interval"] < fell[4]["interval"] and fell[4]["wait"] == 2 * wait0  # shortened too soon


def test_k_p_slider_changes_the_running_simulation(page, demo):
    page.get_by_role("tab", name="Method").click()
    thumb = by_id(page, demo.ui.k_p).get_by_role("slider")
    thumb.focus()
    page.keyboard.press("ArrowLeft")
    assert wait_for(lambda: abs(demo.runner.snapshot.params.k_p - 0.49) < 1e-9)
    page.keyboard.press("ArrowRight")
    assert wait_for(lambda: abs(demo.runner.snapshot.params.k_p - 0.5) < 1e-9)


def test_invalid_entry_is_refused_and_the_sim_keeps_going(page, demo):
    page.get_by_role("tab", name="Method").click()
    thumb = by_id(page, demo.ui.k_p).get_by_role("slider")
    thumb.focus()
    page.keyboard.press("Home")  # k_p = 0
    page.get_by_text("Value refused").first.wait_for(timeout=GUARD_MS)
    assert page.get_by_text("(0, 1000]").first.is_visible()
    assert demo.runner.snapshot.params.k_p == 0.5
    assert wait_for(lambda: thumb.get_attribute("aria-valuenow") == "0.5"), "slider was not set back"
    assert advancing(demo)


def test_switching_structure(page, demo):
    page.get_by_role("tab", name="Method").click()
    by_id(page, demo.ui.structure).click()
    page.get_by_role("option", name="WVT (wave variables)").click()
    assert wait_for(lambda: demo.runner.snapshot.params.structure == "wvt")
    page.get_by_text("Channel restarted").first.wait_for(timeout=GUARD_MS)
    assert advancing(demo)


def test_key_press_reaches_the_sim_and_the_indicator(page, demo):
    """Key press on the k_p slider -> browser -> sim applies it -> the publisher's next frame -> the indicator text
    in the DOM. How long that takes is a benchmark (``python -m tests.benchmarks.measure latency``), not a test."""
    page.get_by_role("tab", name="Method").click()
    thumb = by_id(page, demo.ui.k_p).get_by_role("slider")
    for key, target in (("ArrowLeft", 0.49), ("ArrowRight", 0.5)):
        thumb.focus()
        page.keyboard.press(key)
        page.wait_for_function(f"() => document.body.textContent.includes('k_p = {target:g}')", polling=50)
        assert wait_for(lambda t=target: abs(demo.runner.snapshot.params.k_p - t) < 1e-9)


def test_direct_feedback_goes_unstable_pauses_and_reset_recovers(page, demo):
    page.get_by_role("tab", name="Plant").click()
    limit = by_id(page, demo.ui.force_limit)
    limit.fill("3")
    limit.press("Enter")
    assert wait_for(lambda: demo.runner.snapshot.params.force_limit == 3.0)
    page.get_by_role("tab", name="Method").click()
    by_id(page, demo.ui.structure).click()
    page.get_by_role("option", name="direct force feedback").click()
    page.get_by_role("button", name="10×").click()
    assert wait_for(lambda: demo.runner.snapshot.diverged is not None), "direct feedback did not diverge"
    page.get_by_text("Unstable: the simulation paused itself").first.wait_for(timeout=GUARD_MS)
    assert page.get_by_text("not passive").first.is_visible()
    assert demo.runner.snapshot.paused
    by_id(page, demo.ui.reset).click()
    assert wait_for(lambda: demo.runner.snapshot.diverged is None and not demo.runner.snapshot.paused)
    assert advancing(demo)
    demo.runner.set_params(structure="wvc", force_limit=100.0)  # leave a stable session for the next test
    demo.runner.set_rate(1.0)


def test_a_loop_gain_of_4_65_pauses_and_says_why(page, demo):
    """k_p = 1, k_f = 4.65 on the demo's set-up swung on and on (636 J generated, the master out of view) under a
    ✅ Eq. 33 mark. Its channel now generates more than WVC's reservoirs allowed within seconds: the sim pauses
    itself, the notification says so with what was measured, and the Method tab's Eq. 33 mark says it too."""
    from wvc_sim.realtime import Pause, Resume
    from wvc_sim.stability import SAYS_ENERGY

    demo.runner.submit(Pause())  # both scales change at one step boundary
    assert wait_for(lambda: demo.runner.snapshot.paused)
    page.get_by_role("tab", name="Method").click()
    for name, value in (("k_f (force scale)", "4.65"), ("k_p (motion scale)", "1")):
        box = page.get_by_role("textbox", name=name)
        box.fill(value)
        box.press("Enter")
    assert wait_for(lambda: (demo.runner.snapshot.params.k_p, demo.runner.snapshot.params.k_f) == (1.0, 4.65))
    page.get_by_role("button", name="10×").click()
    demo.runner.submit(Resume())
    assert wait_for(lambda: demo.runner.snapshot.diverged is not None), "k_p k_f = 4.65 did not stop"
    snap = demo.runner.snapshot
    assert snap.paused and snap.diverged.startswith(SAYS_ENERGY)
    page.get_by_text("Unstable: the simulation paused itself").first.wait_for(timeout=GUARD_MS)
    assert page.get_by_text(SAYS_ENERGY).first.is_visible()
    page.wait_for_function(
        "() => document.body.textContent.includes('Eq. 33 holds (k_f = 4.65 \u2265 k_p = 1), yet this run generated')",
        polling=100,
        timeout=GUARD_MS,
    )
    assert demo.runner.snapshot.steps == snap.steps  # it stays paused until Reset


def test_record_button_starts_and_stops_a_readable_recording(page, demo):
    from wvc_sim.recording import read_recording

    name = (
        page.get_by_text("recording name", exact=True)
        .locator("xpath=ancestor::*[.//input[contains(@class, 'TextInput')]][1]")
        .locator("input")
    )  # text inputs carry no uuid
    name.fill("lesson-1")
    name.press("Enter")
    assert wait_for(lambda: demo.ui.record.name.value == "lesson-1")
    by_id(page, demo.ui.record.button).click()
    assert wait_for(lambda: demo.ui.record.recorder is not None and demo.ui.record.recorder.recording)
    page.get_by_text("lesson-1.rrd").first.wait_for(timeout=GUARD_MS)  # file name and size shown while recording
    assert advancing(demo)
    by_id(page, demo.ui.record.button).click()
    rec = demo.ui.record.recorder
    assert wait_for(lambda: rec.stopped)
    back = read_recording(rec.path)
    assert back.has_footer and back.signals.shape[0] > 50
    name.fill("../escape")
    name.press("Enter")
    assert wait_for(lambda: demo.ui.record.name.value == "../escape")
    by_id(page, demo.ui.record.button).click()
    page.get_by_text("Recording refused").first.wait_for(timeout=GUARD_MS)


def test_ghost_checkboxes_add_side_by_side_lanes(page, demo):
    """Tick two structures in the Compare tab: the runner runs them as ghost lanes (a logged command), the
    table gets their rows, and their signals advance; untick to leave the session as it was."""
    import numpy as np

    from wvc_sim.realtime import GHOST_SLOT, SetGhosts

    page.get_by_role("tab", name="Compare").click()
    boxes = demo.ui.compare.boxes
    by_id(page, boxes["wvt"]).click()
    by_id(page, boxes["tdpa"]).click()
    try:
        assert wait_for(lambda: tuple(s for s, _ in demo.runner.snapshot.ghosts) == ("wvt", "tdpa"))
        assert wait_for(
            lambda: any(isinstance(c, SetGhosts) and c.structures == ("wvt", "tdpa") for _, c in demo.runner.log)
        )
        page.get_by_text("WVT (ghost)").first.wait_for(timeout=GUARD_MS)
        page.get_by_text("TDPA (ghost)").first.wait_for(timeout=GUARD_MS)
        n0 = demo.scores.ghosts["wvt"].rows
        # the scores count rows the UI has read from the ring, so the ring holds at least as many: once TDPA's
        # score has more than 300 rows, the ring's last 300 are all TDPA's own (none from before it started)
        assert wait_for(lambda: demo.scores.ghosts["wvt"].rows > n0 + 300 and demo.scores.ghosts["tdpa"].rows > 300)
        g, _ = demo.runner.ghost_ring.read(demo.runner.snapshot.ring_count - 300, demo.runner.snapshot.ring_count)
        x_s = g[:, GHOST_SLOT["tdpa"]]
        assert np.isfinite(x_s).all() and np.ptp(x_s) > 0  # the ghost tool moves
        assert "tdpa" in demo._ghost_xs and demo.scene._ghost_shown["tdpa"]
    finally:  # untick, so that the next tests find the session as it was, whatever happened here
        by_id(page, boxes["wvt"]).click()
        by_id(page, boxes["tdpa"]).click()
    assert wait_for(lambda: demo.runner.snapshot.ghosts == ())
    assert advancing(demo)


def test_page_shows_the_moving_tool_the_five_plots_and_the_live_indicators(page, demo):
    """What the bounded stream must still show: the tool's pose as the page applies it, the tissue's dent, the
    waves in flight, five uPlots (energy, position, velocity, force, regulator gains) fed float32 min/max buckets
    whose window advances, and the status line's sim time."""
    from wvc_demo.plots import BUCKETS
    from wvc_demo.scene import N_DOTS

    page.get_by_role("tab", name="Plots").click()
    tool = "() => window.__viserMutable.nodePoseData['/slave/tool']?.position?.[2] ?? null"
    dent = "() => window.__viserSceneTree.getState()['/slave/tissue_top']?.message?.props?.scale ?? null"
    plots = """() => Object.values(window.__viserTestpoints?.uplots ?? {}).map((u) => ({
        n: u.chart.data[0].length, x_end: u.chart.data[0][u.chart.data[0].length - 1],
        f32: u.chart.data.every((a) => a instanceof Float32Array), series: u.chart.data.length,
        created: u.createCount}))"""
    status = "() => document.body.textContent.match(/t = ([0-9.]+) s/)?.[1] ?? null"
    wave = "() => Array.from(window.__viserSceneTree.getState()['/channel/waves']?.message?.props?.points ?? [])"
    assert wait_for(lambda: page.evaluate(tool) is not None and len(page.evaluate(plots)) == 5, 10.0)
    z0, p0, s0 = page.evaluate(tool), page.evaluate(plots), page.evaluate(status)
    zs = {z0}
    assert wait_for(lambda: zs.add(page.evaluate(tool)) or len(zs) >= 5, 10.0), "the tool does not move"
    assert page.evaluate(dent) is not None
    w0 = page.evaluate(wave)
    assert len(w0) == 2 * (2 * (N_DOTS - 1)) * 3, "the channel's waves are not on the page"
    assert wait_for(lambda: page.evaluate(wave) != w0, 10.0), "the waves in flight do not move"
    assert wait_for(lambda: all(b["x_end"] > a["x_end"] for a, b in zip(p0, page.evaluate(plots))), 10.0)
    p1 = page.evaluate(plots)
    assert [p["series"] for p in p1] == [4, 3, 3, 3, 3]
    for p in p1:
        assert p["f32"] and 2 <= p["n"] <= 2 * (BUCKETS + 1)
    assert [p["created"] for p in p1] == [p["created"] for p in p0]  # data pushed, charts not rebuilt
    assert wait_for(lambda: page.evaluate(status) != s0, 5.0), "the status line is not live"


TISSUE_TOP = ((0.15, 0.1), (0.15, -0.12), (0.08, 0.18), (-0.1, -0.15), (0.0, -0.18))
"""Points of the tissue's top face (the block's frame, on its rest surface), clear of the tool, the tip's arrow
and the labels in the initial view."""
PROJECT = """(pts) => { const m = window.__viserMutable, cam = m.camera, obj = m.nodeRefFromName['/slave/tissue'];
    if (!cam || !obj || !m.canvas) return null;
    obj.updateWorldMatrix(true, false);
    const r = m.canvas.getBoundingClientRect();
    return pts.map(([x, y]) => { const v = cam.position.clone().set(x, y, 0); obj.localToWorld(v); v.project(cam);
      return [r.left + (v.x + 1) / 2 * r.width, r.top + (1 - v.y) / 2 * r.height]; }); }"""


def test_the_tissue_top_is_drawn_pressed_and_pulled_through_a_whole_cycle(page, demo):
    """Screenshots of the page over one period of the operator's sinusoid: at every one, pressed or pulled up
    (bonded contact), each point of the tissue's top face shows the tissue's colour (red over green and blue),
    not the floor behind it (grey: the top's faces turned away and culled, as a negative scale did). The sim's
    x_s before and after each screenshot tells its phase; the cycle must have been seen both ways."""
    import math

    import numpy as np
    from PIL import Image

    from wvc_sim.signals import INDEX

    assert wait_for(lambda: page.evaluate(PROJECT, TISSUE_TOP) is not None, 10.0)
    points = page.evaluate(PROJECT, TISSUE_TOP)
    r = demo.runner
    p = r.snapshot.params
    period = 2 * math.pi / p.omega
    t0 = r.snapshot.sim_time
    phases = {"pressed": 0, "pulled": 0}
    end = time.monotonic() + GUARD_MS / 1000
    while r.snapshot.sim_time < t0 + period or min(phases.values()) < 2:
        assert time.monotonic() < end, f"one cycle with both phases not seen: {phases}"
        x0 = r.snapshot.row[INDEX["x_s"]]
        shot = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"), dtype=float)
        x1 = r.snapshot.row[INDEX["x_s"]]
        tissue = []
        for x, y in points:
            patch = shot[round(y) - 3 : round(y) + 4, round(x) - 3 : round(x) + 4]
            tissue.append(float(np.median(patch[..., 0] - patch[..., 1:].mean(axis=-1))))
        assert min(tissue) > 15, f"the tissue's top is missing at x_s = {x0 * 1e3:.2f}..{x1 * 1e3:.2f} mm: {tissue}"
        if min(x0, x1) > 1.5e-3:
            phases["pressed"] += 1
        elif max(x0, x1) < -1.5e-3:
            phases["pulled"] += 1


def test_the_panel_title_plots_and_controls_follow_the_structure(page, demo):
    """WVT: the title names it, the energy plot shows E_ch alone, the regulator gains plot and the WVC regulator's
    controls are gone; back to WVC, all of them return."""
    plots = "() => Object.values(window.__viserTestpoints?.uplots ?? {}).map((u) => u.chart.series.length)"
    text = "(s) => document.body.textContent.includes(s)"
    page.get_by_role("tab", name="Plots").click()
    for structure, title, series in (
        ("wvt", "wvc-sim: WVT (wave variables)", [2, 3, 3, 3]),
        ("wvc", "wvc-sim: WVC (this paper)", [4, 3, 3, 3, 3]),
    ):
        demo.runner.set_params(structure=structure)
        assert wait_for(lambda s=series: sorted(page.evaluate(plots)) == sorted(s), 20.0), page.evaluate(plots)
        assert page.evaluate(text, title)
        page.get_by_role("tab", name="Method").click()
        regulator = page.get_by_text("α (gain cap)")
        if structure == "wvc":
            regulator.first.wait_for(state="visible")
        else:
            regulator.first.wait_for(state="detached")
        page.get_by_role("tab", name="Plots").click()


def test_every_slider_is_named_by_its_label(page, demo):
    """Each slider's thumb (role=slider) and its number box carry the slider's label as their accessible name."""
    names = """() => [...document.querySelectorAll('.mantine-Slider-root[id]')].map((root) => [
        document.querySelector(`label[for="${CSS.escape(root.id)}"]`)?.textContent.trim() ?? null,
        root.querySelector('[role="slider"]')?.getAttribute('aria-label') ?? null,
        root.parentElement.querySelector('input.mantine-NumberInput-input')?.getAttribute('aria-label') ?? null])"""

    def named() -> bool:
        found = page.evaluate(names)
        return bool(found) and all(label and label == thumb == box for label, thumb, box in found)

    for tab in ("Method", "Operator", "Plant"):
        page.get_by_role("tab", name=tab).click()
        assert wait_for(named, 10.0), page.evaluate(names)
    page.get_by_role("tab", name="Method").click()
    page.get_by_role("slider", name="k_p (motion scale)").wait_for()
    page.get_by_role("textbox", name="k_f (force scale)").wait_for()
