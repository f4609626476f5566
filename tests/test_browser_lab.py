"""``wvc-demo --lab`` in a real Chromium: two pages get two sessions; a k_p typed into one page's Method tab (the number
box beside "k_p (motion scale)") leaves the other page's value alone, and both sessions keep stepping; a reload of a
page returns to its session."""

from __future__ import annotations

import pytest

from tests.browser import ARGS, CHROMIUM, GUARD_MS, connect, require_browser, wait_for

from .test_lab_demo import Running, lab_of

pytestmark = pytest.mark.browser
require_browser()

K_P = "k_p (motion scale)"


def join(pg, name: str) -> None:
    """Give the join dialog a name (the one thing a student is asked)."""
    box = pg.get_by_role("dialog").locator("input")
    box.fill(name)
    pg.get_by_role("button", name="Join").click()
    pg.get_by_role("dialog").wait_for(state="detached")


def test_two_pages_two_sessions_a_k_p_typed_in_one_leaves_the_other(tmp_path):
    from playwright.sync_api import sync_playwright

    with Running(lab_of(tmp_path)) as lab, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            pages = {}
            for name in ("Ada", "Bob"):  # one at a time: a page in the background may not render
                pg = browser.new_context(viewport={"width": 1280, "height": 720}).new_page()
                pg.set_default_timeout(GUARD_MS)
                connect(pg, f"http://127.0.0.1:{lab.port}/")
                join(pg, name)
                pages[name] = pg
            assert wait_for(lambda: sorted(s.name for s in lab.sessions.values()) == ["Ada", "Bob"], 60)
            by = {s.name: s for s in lab.sessions.values()}
            ada, bob = pages["Ada"], pages["Bob"]
            assert "/s/" + by["Ada"].sid + "/" in ada.url and "/s/" + by["Bob"].sid + "/" in bob.url
            ada.bring_to_front()
            ada.get_by_role("tab", name="Method").click()
            box = ada.get_by_role("textbox", name=K_P)
            box.fill("0.4")
            box.press("Enter")
            assert wait_for(lambda: by["Ada"].runner.snapshot.params.k_p == 0.4, 60)
            steps = {n: s.runner.snapshot.steps for n, s in by.items()}
            assert wait_for(lambda: all(s.runner.snapshot.steps > steps[n] + 500 for n, s in by.items()), 60)
            assert by["Bob"].runner.snapshot.params.k_p == 0.5
            bob.bring_to_front()
            bob.get_by_role("tab", name="Method").click()
            assert bob.get_by_role("textbox", name=K_P).input_value() == "0.5"
            assert not any(s.runner.snapshot.diverged for s in by.values())
            ada.bring_to_front()
            ada.reload()  # the same address: the same session, no second question
            ada.get_by_role("tab", name="Method").click()
            assert wait_for(lambda: ada.get_by_role("textbox", name=K_P).input_value() == "0.4", 60)
            assert len(lab.sessions) == 2 and by["Ada"].client_id is not None
            assert ada.get_by_role("dialog").count() == 0
        finally:
            browser.close()
