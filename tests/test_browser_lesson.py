"""Teaching in a real browser: ``wvc-sim view`` serves rerun's web viewer with the recording loaded (no network
beyond loopback), and it opens on the recording and its layout, never on rerun's welcome page; a second page on the
same demo follows the lesson's captions as the presenter advances; the Record panel's Play back links to the served
viewer; a viewer's every input is disabled, the slider's number boxes too; the presenter layout shows the caption,
the 3-D view and a plot together at 1280x720."""

from __future__ import annotations

import base64
import contextlib
import io
import re
import subprocess
import sys
import time

import numpy as np
import pytest

from tests.browser import (
    ARGS,
    CHROMIUM,
    PlaywrightTimeout,
    browser_page,
    by_id,
    guard_of,
    printed_url,
    require_browser,
    running_demo,
    sync_playwright,
    wait_for,
)
from tests.test_demo_headless import ENV
from wvc_demo.lesson import BACK, NEXT, START, WAITING
from wvc_sim.lessons import load_lesson, plan_log
from wvc_sim.realtime import replay_session
from wvc_sim.recording import plots, write_recording

pytestmark = [pytest.mark.browser, pytest.mark.slow]
require_browser()

OFFLINE = ["--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE localhost, EXCLUDE 127.0.0.1"]  # no network but loopback
NO_CANVAS = "canvas { display: none !important; }"  # two software-WebGL pages starve a loaded machine
HIDE_CANVAS = (
    "document.addEventListener('DOMContentLoaded', () => {"
    f" const s = document.createElement('style'); s.textContent = '{NO_CANVAS}'; document.head.appendChild(s); }});"
)
ORANGE = np.array([220, 90, 40])  # E_s, x_s, f_s in the recording's plots (recording.layout.COLORS)
WELCOME = np.array([24, 106, 221])  # rerun's welcome page: its source "Welcome to rerun", selected, at the top left


def orange_pixels(png: bytes) -> int:
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=int)
    return int((np.abs(img - ORANGE).max(axis=2) < 25).sum())


def welcome_pixels(png: bytes) -> int:
    """Pixels of rerun's welcome page: the selected "Welcome to rerun" in the sources panel (x < 200, y 40-120)."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=int)[40:120, :200]
    return int((np.abs(img - WELCOME).max(axis=2) < 20).sum())


class Frames:
    """Every frame the page draws from now on, as (welcome_pixels, orange_pixels): Chromium's screencast, each frame
    acknowledged so that the next is sent (a frame drawn meanwhile is dropped, none is held longer than one)."""

    def __init__(self, page):
        from playwright.sync_api import Error

        self.error = Error
        self.seen: list[tuple[int, int]] = []
        self.cdp = page.context.new_cdp_session(page)
        self.cdp.on("Page.screencastFrame", self._frame)
        self.cdp.send("Page.startScreencast", {"format": "png", "everyNthFrame": 1})

    def _frame(self, event) -> None:
        png = base64.b64decode(event["data"])
        self.seen.append((welcome_pixels(png), orange_pixels(png)))
        with contextlib.suppress(self.error):  # the page may be closing
            self.cdp.send("Page.screencastFrameAck", {"sessionId": event["sessionId"]})

    def stop(self) -> None:
        with contextlib.suppress(self.error):
            self.cdp.send("Page.stopScreencast")


def _fields(buf: bytes):
    """(field number, bytes or int) of a protobuf message, in order."""
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        if key & 7 == 0:
            v, i = _varint(buf, i)
        elif key & 7 == 2:
            n, i = _varint(buf, i)
            v, i = buf[i : i + n], i + n
        else:
            i += {1: 8, 5: 4}[key & 7]
            continue
        yield key >> 3, v


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    out = shift = 0
    while True:
        b = buf[i]
        out, shift, i = out | (b & 0x7F) << shift, shift + 7, i + 1
        if b < 0x80:
            return out, i


def viewer_state(page) -> tuple[str, list[str]] | None:
    """What the viewer shows, from its page handle (rerun 0.47's viewer_state message): its route and the titles
    of the views of its layout (None before the viewer runs)."""
    raw = page.evaluate("() => window._handle ? Array.from(window._handle.viewer_state()) : null")
    if raw is None:
        return None
    state = list(_fields(bytes(raw)))
    route = next((v.decode() for f, v in state if f == 1), "")
    return route, [dict(_fields(v)).get(3, b"").decode() for f, v in state if f == 5]


def press(locator) -> None:
    """Click; if the panel's layout keeps moving under load (Playwright's "stable" check), send the click event."""
    try:
        locator.click(timeout=10000)
    except PlaywrightTimeout:
        locator.dispatch_event("click")


def select_tab(page, name: str) -> None:
    tab = page.get_by_role("tab", name=name)
    for _ in range(5):
        press(tab)
        if wait_for(lambda: tab.get_attribute("aria-selected") == "true", 3.0):
            return
    raise AssertionError(f"the {name} tab never opened")


def test_wvc_sim_view_serves_the_recording_in_reruns_web_viewer(tmp_path):
    """The page ``wvc-sim view`` prints opens on the recording: no frame it draws before the data shows rerun's
    welcome page (which rerun's page without a recording shows: the oracle), and the viewer is on the recording with
    the recording's own layout. Every frame is looked at (the screencast); every wait is on a condition (a
    screenshot is of the next frame)."""
    p, log, _ = plan_log(load_lesson("b_wvc_reservoirs"), 8.0)
    rows, ghosts = replay_session(p, log, 10_000)
    path = write_recording(tmp_path / "lesson.rrd", p, [e for e in log if e[0] < 10_000], rows, ghosts=ghosts)
    proc = subprocess.Popen(
        [sys.executable, "-m", "wvc_sim.cli", "view", str(path), "--no-open"],
        env=ENV,
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        url = printed_url(proc, 60)
        assert url is not None and url.startswith("http://127.0.0.1:"), "wvc-sim view printed no loopback URL"
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS + OFFLINE)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            served = []
            page.on("response", lambda r: served.append((r.status, r.url)))
            viewer = lambda r: r.status == 200 and r.url.split("?")[0].endswith(".wasm")  # noqa: E731
            with page.expect_response(viewer, timeout=120000):  # rerun's viewer, from the wheel
                page.goto(url.split("?")[0])  # the viewer with nothing loaded: the oracles below can fail
            frames = Frames(page)
            end, png = time.monotonic() + 180, page.screenshot(timeout=120000)
            while time.monotonic() < end and welcome_pixels(png) < 1000:
                png = page.screenshot(timeout=120000)  # the viewer's next frame
            assert welcome_pixels(png) >= 1000, "rerun's page without a recording never showed its welcome page"
            assert max(w for w, _ in frames.seen) >= 1000, "the screencast missed the welcome page"
            empty = orange_pixels(png)
            page.goto(url)  # loaded long before the viewer runs (its wasm is fetched by a script)
            shown = len(frames.seen)  # what this page draws from here on
            seen = []
            end = time.monotonic() + 180
            while time.monotonic() < end and (not seen or seen[-1][1] <= 500):
                png = page.screenshot(timeout=120000)  # the viewer's next frame: the recording streams in
                seen.append((welcome_pixels(png), orange_pixels(png)))
            frames.stop()
            drawn = frames.seen[shown:] + seen
            state = viewer_state(page)
            browser.close()
        assert empty < 100 and seen[-1][1] > 500, f"the recording never showed: orange {empty} empty, then {seen}"
        assert len(drawn) > len(seen), "the screencast sent no frame of the page"
        assert all(w < 100 for w, _ in drawn), f"rerun's welcome page showed before the recording: {drawn}"
        route, views = state
        assert route.startswith("about:recording?app_id=wvc_sim"), route
        titles = [pl.title for pl in plots(p.structure)]
        assert sorted(t for t in views if t in titles) == sorted(titles), f"not the recording's layout: {views}"
        assert any(s == 200 and u.split("?")[0].endswith(".wasm") for s, u in served)  # the viewer, from the wheel
        assert any(s == 200 and "ReadMessages" in u for s, u in served)  # the recording streamed from loopback
    finally:
        proc.terminate()
        proc.wait(20)
    assert proc.returncode is not None


def test_a_viewer_page_follows_the_presenters_lesson_and_play_back_links(demo):
    panel = demo.ui.lesson
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        pages = []
        for _ in range(2):  # presenter, viewer: two browser contexts (separate sessions)
            ctx = browser.new_context(viewport={"width": 1400, "height": 850})
            ctx.add_init_script(HIDE_CANVAS)  # from the first paint: a second rendering page starves the first
            pg = ctx.new_page()
            pg.set_default_navigation_timeout(120000)
            n = len(demo.server.get_clients())
            pg.goto(f"http://127.0.0.1:{demo.port}/")
            for attempt in range(3):  # a page that did not connect (under load) is reloaded, as in browser_page
                if wait_for(lambda n=n: len(demo.server.get_clients()) > n, 60.0):
                    break
                assert attempt < 2, "a page never connected"
                pg.reload()
            by_id(pg, demo.ui.reset).wait_for(timeout=120000)  # the panel is there
            pages.append(pg)
        presenter, viewer = pages
        lesson = load_lesson(panel.choice.value)
        select_tab(presenter, "Lesson")
        press(by_id(presenter, panel.start_button))
        assert wait_for(lambda: panel.run is not None and panel.run.step is not None, 20.0)

        def follows() -> bool:  # the viewer shows the caption of the step the presenter is on (timed steps move on)
            return viewer.get_by_text(panel.run.step.title).first.is_visible()

        assert wait_for(follows, 30.0), "the viewer never showed the first caption"
        first = panel.run.index
        press(presenter.get_by_role("button", name=NEXT, exact=True))  # the row under the caption
        assert wait_for(lambda: panel.run.index > first, 20.0)
        assert wait_for(follows, 30.0), "the viewer did not follow Next"
        assert not viewer.get_by_text(lesson.steps[first].title).first.is_visible()
        assert f"step {panel.run.index + 1}/{len(lesson.steps)}" in panel.caption.content
        now = panel.run.index
        press(presenter.get_by_role("button", name=BACK, exact=True))
        assert wait_for(lambda: panel.run.index == now - 1, 20.0)
        assert wait_for(follows, 30.0), "the viewer did not follow Back"
        # Record a moment, stop, play it back: the panel links to rerun's viewer on loopback.
        rec_button = by_id(presenter, demo.ui.record.button)
        press(rec_button)
        assert wait_for(lambda: demo.ui.record.recorder is not None and demo.ui.record.recorder.rows_written > 500)
        press(rec_button)
        assert wait_for(lambda: not demo.ui.record.recorder.recording)
        press(by_id(presenter, demo.ui.record.play))
        link = presenter.get_by_role("link", name=re.compile("Open the playback"))
        link.wait_for(timeout=60000)
        assert link.get_attribute("href").startswith("http://127.0.0.1:")
        browser.close()
    assert demo.ui.record.viewer.running
    demo.ui.record.viewer.stop()
    assert not demo.ui.record.viewer.running


ENABLED = """() => {
  const out = [];
  for (const el of document.querySelectorAll('input, textarea, button, [role=slider]')) {
    const r = el.getBoundingClientRect();
    if (r.width === 0 || r.height === 0 || el.type === 'hidden') continue;
    if (el.closest('.mantine-Notification-root') || el.classList.contains('mantine-ActionIcon-root')) continue;
    const off = el.disabled || el.hasAttribute('data-disabled') || el.getAttribute('aria-disabled') === 'true';
    if (!off) out.push(el.getAttribute('aria-label') || el.textContent.trim() || el.tagName + '.' + el.className);
  }
  return out;
}"""
"""The page's inputs a person could use (visible, not disabled), but viser's own chrome (a notification's close
button, the panel's header icons)."""
SHOWN = ENABLED.replace("if (!off) out.push(", "out.push(")
"""The page's visible inputs, usable or not (``ENABLED`` without its test of being disabled)."""


SETTLED = f"""(frames) => {{
  const now = JSON.stringify(({SHOWN})());
  if (window.__shown !== now) {{ window.__shown = now; window.__same = 0; return false; }}
  return ++window.__same >= frames;
}}"""
"""True once the page's visible inputs (``SHOWN``) have been the same for ``frames`` animation frames in a row."""


def settled(page, frames: int = 10) -> list[str]:
    """The page's visible inputs (``SHOWN``) once a tab is drawn: unchanged over ``frames`` frames it painted."""
    page.wait_for_function(SETTLED, arg=frames, polling="raf", timeout=10_000)
    return page.evaluate(SHOWN)


def test_a_viewer_sees_every_input_disabled(tmp_path):
    """On a viewer's page (no presenter token) no input of any tab, nor the lesson's row, can be used: buttons,
    sliders and their number boxes, number and text boxes, dropdowns, checkboxes. A presenter's are live."""
    with running_demo(str(tmp_path), guard=guard_of("--require-token")) as d, sync_playwright() as pw:
        d.ui.lesson.prepare("b_wvc_reservoirs")
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            base = f"http://127.0.0.1:{d.port}"
            pages = {}
            for role, path in (("viewer", "/"), ("presenter", f"/{d.guard.token}/")):  # one at a time
                ctx = browser.new_context(viewport={"width": 1280, "height": 900})
                ctx.add_init_script(HIDE_CANVAS)
                pg = ctx.new_page()
                pg.set_default_timeout(60000)
                pg.goto(base + path)
                pg.get_by_text(WAITING.split(":")[0].strip("*")).first.wait_for()
                pages[role] = pg
            viewer, presenter = pages["viewer"], pages["presenter"]
            assert wait_for(lambda: d.guard.counts() == {"presenter": 1, "viewer": 1}, 30)
            assert wait_for(lambda: viewer.get_by_role("button", name=START, exact=True).is_disabled(), 20)
            assert not presenter.get_by_role("button", name=START, exact=True).is_disabled()
            d.ui.lesson.next()  # the lesson starts: Back and Next replace Start on every page
            viewer.get_by_role("button", name=NEXT, exact=True).wait_for()
            tabs = [t.inner_text().strip() for t in viewer.get_by_role("tab").all()]
            assert {"Plots", "Method", "Operator", "Plant", "Lesson"} <= set(tabs)
            live = {}
            for tab in tabs:
                select_tab(viewer, tab)
                select_tab(presenter, tab)
                settled(presenter)  # each tab drawn (its inputs appear a frame or more after the click)
                settled(viewer)
                assert viewer.evaluate(ENABLED) == [], f"{tab}: {viewer.evaluate(ENABLED)}"
                live[tab] = presenter.evaluate(ENABLED)
            assert "k_p (motion scale)" in live["Method"]  # the presenter's slider box is live (the check sees it)
            assert NEXT in live["Plots"] and "Reset" in live["Plots"]
        finally:
            browser.close()


def test_the_presenter_layout_shows_caption_scene_and_a_plot_at_1280x720(tmp_path):
    """``--layout presenter`` on a projector's 1280x720: the caption whole beside the 3-D view (in its panel on the
    left), the view between the panels, and a whole plot (the Plots tab) in the panel on the right, at once. (The
    default layout fails this: its plots start below the caption and the open folders, past 720 px.)"""
    with running_demo(str(tmp_path), layout="presenter") as d:
        d.ui.lesson.prepare("b_wvc_reservoirs")
        with browser_page(d, 1280, 720) as pg:
            caption = pg.get_by_text(WAITING.split(":")[0].strip("*")).first
            caption.wait_for()
            d.ui.lesson.next()  # step 1 runs: the plots draw
            first = load_lesson("b_wvc_reservoirs").steps[0]
            pg.get_by_text(first.title).first.wait_for()
            pg.wait_for_function("() => document.querySelectorAll('.uplot canvas').length > 0")
            pg.screenshot(path=str(tmp_path / "presenter-1280x720.png"))
            boxes = pg.evaluate(
                """(TITLE) => {
              const box = (el) => { const r = el.getBoundingClientRect();
                return {x: r.left, y: r.top, r: r.right, b: r.bottom, w: r.width, h: r.height}; };
              const md = [...document.querySelectorAll('*')].filter((el) => el.textContent.includes(TITLE)
                && el.textContent.includes("Fig. 14's set-up")).map(box).sort((a, b) => a.w * a.h - b.w * b.h);
              const scene = [...document.querySelectorAll('canvas')].filter((c) => !c.closest('.uplot')).map(box)
                .sort((a, b) => b.w * b.h - a.w * a.h)[0];
              const plots = [...document.querySelectorAll('.uplot')].map(box);
              return {caption: md[0], scene: scene, plots: plots, W: innerWidth, H: innerHeight};
            }""",
                first.title,
            )
        W, H = boxes["W"], boxes["H"]
        assert (W, H) == (1280, 720)
        cap = boxes["caption"]  # the caption's text, title to its last line ("... Fig. 14's set-up ...")
        scene = boxes["scene"]
        beside = cap["r"] <= scene["x"] + 1 or cap["x"] >= scene["r"] - 1  # not over the view
        assert beside and cap["y"] >= 0 and cap["b"] <= H, f"the caption is not whole beside the view: {boxes}"
        assert scene["w"] >= 0.4 * W and scene["h"] >= 0.9 * H, f"the 3-D view is squeezed: {scene}"
        whole = [p for p in boxes["plots"] if p["x"] >= scene["r"] - 1 and p["y"] >= 0 and p["b"] <= H]
        assert whole, f"no whole plot on screen beside the view: {boxes['plots']}"
        assert whole[0]["h"] >= 100
