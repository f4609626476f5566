"""Driving a real headless browser against the demo (Debian's Chromium through Playwright, no browser download),
shared by the browser tests and the page benchmarks (``tests.benchmarks.measure``): an in-process Demo whose runner
each check reads. Without Chromium the tests skip, except under CI. Playwright is a test extra, imported here only."""

from __future__ import annotations

import os
import shutil
import threading
import time
from contextlib import contextmanager

import pytest

CANDIDATES = ("/usr/lib/chromium/chromium", "/usr/bin/chromium", shutil.which("chromium") or "")
CHROMIUM = next((c for c in CANDIDATES if c and os.access(c, os.X_OK)), None)
ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-dev-shm-usage",
    "--disable-background-networking",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--no-first-run",
    "--mute-audio",
]

GUARD_MS = 60_000
"""How long a browser check waits for what it expects: a hang guard (>= 10x the usual time on a loaded 2-core
machine), never a performance bound. Speed is measured by ``tests.benchmarks.measure``."""

try:
    from playwright.sync_api import TimeoutError as PlaywrightTimeout
    from playwright.sync_api import sync_playwright
except ImportError:  # pragma: no cover
    sync_playwright = None


CONNECTED = "svg.tabler-icon-cloud-check"
"""viser's connection icon, mounted while its websocket is connected. Not the word "Connected": the panel shows it
only until the server's panel label arrives (~0.25 s here), and under load both came in one render, so a wait for
the word found none (a CI run's page fixture failed so, its console saying "Connected!" at each of 3 loads)."""


def connect(pg, url: str, console: list[str] | None = None, timeout_ms: float = 30000) -> None:
    """Load ``url`` until viser's client is connected (``CONNECTED``): a page that did not connect in ``timeout_ms``
    is reloaded, twice."""
    pg.goto(url)
    for attempt in range(3):
        try:
            pg.locator(CONNECTED).first.wait_for(state="attached", timeout=timeout_ms)
            return
        except PlaywrightTimeout:
            if attempt == 2:
                raise RuntimeError(
                    f"the page at {url} never connected; browser console: {(console or [])[-10:]}"
                ) from None
            pg.reload()


@contextmanager
def browser_page(demo, width: int, height: int, css: str | None = None):
    """A headless Chromium page connected to ``demo`` (``css`` added once connected)."""
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        pg = browser.new_page(viewport={"width": width, "height": height})
        pg.set_default_timeout(GUARD_MS)
        console: list[str] = []
        pg.on("console", lambda msg: console.append(f"{msg.type}: {msg.text}"))
        connect(pg, f"http://127.0.0.1:{demo.port}/", console)
        if css:
            pg.add_style_tag(content=css)
        try:
            yield pg
        finally:
            browser.close()


def by_id(page, handle):
    """An input's DOM id is its viser handle's uuid (text inputs excepted)."""
    from wvc_demo.viser_compat import element_id

    return page.locator(f'[id="{element_id(handle)}"]')


__all__ = [
    "GUARD_MS",
    "advancing",
    "browser_page",
    "by_id",
    "guard_of",
    "require_browser",
    "restore_session",
    "running_demo",
    "wait_for",
]


def require_browser() -> None:
    """Skip the calling test module without a browser; under CI a missing browser is a failure."""
    if CHROMIUM is None or sync_playwright is None:
        reason = "needs Debian chromium (/usr/lib/chromium/chromium) and the playwright package"
        if os.environ.get("CI"):
            pytest.fail(f"CI is set but the browser tests cannot run: {reason}", pytrace=False)
        pytest.skip(reason, allow_module_level=True)


def guard_of(*flags: str):
    """The guard ``wvc-demo *flags`` builds (``--require-token``: the token model on 127.0.0.1, the default host)."""
    from wvc_demo.main import _parse, guard_from

    return guard_from(_parse(list(flags)))


@contextmanager
def running_demo(recordings_dir: str = "recordings", **kw):
    """A Demo on a free port with its publisher thread, stopped on exit (``kw``: more ``Demo`` arguments)."""
    from wvc_demo.main import Demo

    d = Demo(port=0, recordings_dir=recordings_dir, **kw)
    d.start()
    stop = threading.Event()
    th = threading.Thread(target=d.publish, args=(stop.is_set,), daemon=True)
    th.start()
    try:
        yield d
    finally:
        stop.set()
        th.join(5)
        d.close()


def restore_session(demo, timeout: float = GUARD_MS / 1000) -> None:
    """Put a demo shared by a module's tests back as it started (its initial parameters at 1x, running, no ghosts,
    no lesson, no recording) and wait until the sim runs so: what one test changed never reaches the next."""
    import dataclasses

    from wvc_sim.realtime import Reset

    demo.ui.lesson.stop()
    demo.ui.record.stop()
    r = demo.runner
    init, snap = r.initial_params, r.snapshot
    changes = {
        f.name: getattr(init, f.name)
        for f in dataclasses.fields(init)
        if f.init and getattr(snap.params, f.name) != getattr(init, f.name)
    }
    if changes:
        r.set_params(**changes)
    if snap.rate != 1.0:
        r.set_rate(1.0)
    if snap.ghosts:
        r.set_ghosts(())
    if snap.paused or snap.diverged:
        r.submit(Reset())  # also resumes; the only way out of a diverged run

    def restored() -> bool:
        s = r.snapshot
        return s.params == init and s.rate == 1.0 and not s.ghosts and not s.paused and s.diverged is None

    assert wait_for(restored, timeout), f"the shared demo was not restored: {r.snapshot}"


def printed_url(proc, timeout: float = 120.0) -> str | None:
    """The first ``... at http://...`` address a subprocess (``wvc-sim view``) prints on its stdout, read in a
    thread; None if it printed none within ``timeout`` s or ended first."""
    import queue
    import re

    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(ln) for ln in proc.stdout], daemon=True).start()
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None:
        try:
            found = re.search(r" at (http://\S+)", lines.get(timeout=1.0))
        except queue.Empty:
            continue
        if found:
            return found.group(1)
    return None


def wait_for(cond, timeout=GUARD_MS / 1000) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def advancing(demo) -> bool:
    s0 = demo.runner.snapshot.steps
    return wait_for(lambda: demo.runner.snapshot.steps > s0 + 50)
