"""Presenter and viewer URLs in a real Chromium (app/guard.py): the token page controls the session, the plain
page watches live with its controls disabled."""

from __future__ import annotations

import pytest

from tests.browser import ARGS, CHROMIUM, by_id, guard_of, require_browser, wait_for

from .test_guard import live

pytestmark = pytest.mark.browser
require_browser()


def test_presenter_controls_and_viewer_watches():
    from playwright.sync_api import sync_playwright

    with live(guard_of("--require-token")) as d, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            base = f"http://127.0.0.1:{d.port}"
            presenter = browser.new_context().new_page()
            viewer = browser.new_context().new_page()
            for pg, path in ((presenter, f"/{d.guard.token}/"), (viewer, "/")):  # one at a time: a page in
                pg.goto(base + path)  # the background may not render
                pg.get_by_text("running at").first.wait_for(timeout=60000)  # the live status line
            assert wait_for(lambda: d.guard.counts() == {"presenter": 1, "viewer": 1}, 30)
            reset = viewer.get_by_role("button", name="Reset", exact=True)
            assert wait_for(reset.is_disabled, 20), "the viewer's controls stay enabled"
            assert not presenter.get_by_role("button", name="Reset", exact=True).is_disabled()
            presenter.bring_to_front()
            presenter.get_by_role("tab", name="Method").click()
            thumb = by_id(presenter, d.ui.k_p).get_by_role("slider")
            thumb.focus()
            presenter.keyboard.press("ArrowLeft")
            assert wait_for(lambda: abs(d.runner.snapshot.params.k_p - 0.49) < 1e-9)
            viewer.bring_to_front()
            viewer.get_by_role("tab", name="Method").click()  # the viewer sees the change live
            viewer.wait_for_function("() => document.body.textContent.includes('k_p = 0.49')", timeout=20000)
            assert not d.records.has("refused from presenter")  # a real page's messages have viser's shapes
        finally:
            browser.close()
