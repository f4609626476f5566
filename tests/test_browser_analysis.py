"""The Network and Analysis tabs in a real headless Chromium (same set-up as ``test_browser.py``: Playwright
with the system browser, an in-process Demo whose runner each check reads). Skipped without Chromium, except
under CI."""

from __future__ import annotations

import os
import re
import time

import pytest

from tests.browser import GUARD_MS, advancing, browser_page, by_id, require_browser, wait_for

pytestmark = pytest.mark.browser
require_browser()

SHOTS = os.environ.get("WVC_SHOTS")  # a folder: save screenshots of the tabs there
# These tests are about the panel: hide the 3-D canvas once connected (software WebGL starves 2 cores, making
# every action ~2 s; test_browser.py checks the scene).
HIDE_SCENE = "canvas:not(.uplot canvas) { display: none !important; }"


@pytest.fixture(scope="module")
def page(demo):
    with browser_page(demo, 1400, 1000, HIDE_SCENE) as pg:
        yield pg


def enter(page, handle, text: str) -> None:
    """Type ``text`` into a number box and press Enter. The box is emptied first: after the server has set the box
    (a restored session writes its values back), a single fill of the new text was not seen by the page's input as
    a change and nothing was sent (a person typing sends it)."""
    box = by_id(page, handle)
    box.fill("")
    box.fill(text)
    box.press("Enter")


def test_network_controls_change_the_running_simulation(page, demo):
    net = demo.ui.network
    page.get_by_role("tab", name="Network").click()
    enter(page, net.loss, "0.1")
    assert wait_for(lambda: demo.runner.snapshot.params.loss == 0.1)
    assert demo.runner.snapshot.params.network
    page.get_by_text("network channel active").first.wait_for(timeout=GUARD_MS)
    by_id(page, net.jitter_model).click()
    page.get_by_role("option", name="uniform", exact=True).click()
    enter(page, net.jitter_ms, "5")
    assert wait_for(
        lambda: (demo.runner.snapshot.params.jitter_model, demo.runner.snapshot.params.jitter_s) == ("uniform", 0.005)
    )
    by_id(page, net.limit).click()
    assert wait_for(lambda: demo.runner.snapshot.params.wave_energy_limit is False)
    page.get_by_text("wave energy limit off").first.wait_for(timeout=GUARD_MS)
    by_id(page, net.limit).click()
    assert wait_for(lambda: demo.runner.snapshot.params.wave_energy_limit is True)
    by_id(page, net.trace).click()  # the Zigbee trace; T set to its mean (channel restart)
    assert wait_for(lambda: demo.runner.snapshot.params.delay_trace == "zigbee_rtt135.csv")
    assert demo.runner.snapshot.params.delay_s == 0.067
    page.get_by_text("Channel restarted").first.wait_for(timeout=GUARD_MS)
    if SHOTS:
        page.screenshot(path=os.path.join(SHOTS, "network_tab.png"))
    by_id(page, net.trace).click()
    assert wait_for(
        lambda: demo.runner.snapshot.params.delay_trace == "" and demo.runner.snapshot.params.delay_s == 0.2
    )
    assert advancing(demo)


def test_invalid_network_entries_are_refused_and_snap_back(page, demo):
    net = demo.ui.network
    page.get_by_role("tab", name="Network").click()
    before = demo.runner.snapshot.params
    enter(page, net.loss, "0.95")
    page.get_by_text("Value refused").first.wait_for(timeout=GUARD_MS)
    assert page.get_by_text("allowed [0, 0.9]").first.is_visible()
    shown = lambda: float(by_id(page, net.loss).input_value() or "nan")  # noqa: E731  (the box shows 0 for 0.0)
    assert wait_for(lambda: shown() == before.loss), f"loss did not snap back: {shown()} for {before.loss}"
    enter(page, net.loss_burst, "0.5")  # cross-field: a burst must be 0 or >= max(1, loss/(1-loss)) packets
    page.get_by_text("[1, 10000] packets").first.wait_for(timeout=GUARD_MS)
    assert wait_for(lambda: net.loss_burst.value == before.loss_burst)
    p = demo.runner.snapshot.params
    assert (p.loss, p.loss_burst) == (before.loss, before.loss_burst)
    assert advancing(demo), "the sim stopped after a refused network entry"
    demo.runner.set_params(loss=0.0, jitter_model="none", jitter_s=0.0)  # a plain channel for the next test


def test_analysis_tab_computes_a_map_and_a_felt_impedance_sweep(page, demo, capsys):
    an = demo.ui.analysis
    page.get_by_role("tab", name="Analysis").click()
    t0 = time.perf_counter()
    page.get_by_role("button", name="Compute map").click()
    page.get_by_text("Computing map").first.wait_for(timeout=GUARD_MS)
    assert wait_for(lambda: an.last_map is not None and not an.busy)
    t_map = time.perf_counter() - t0
    assert an.map_image.visible and an.map_image.image.shape[2] == 4 and an.map_image.image.shape[0] > 200
    assert an.last_map["rmse_force"].shape == (12, 12)
    page.get_by_text("12 × 12 map").first.wait_for(timeout=GUARD_MS)
    img = page.locator("img[src^='blob:']").first  # the heatmap in the panel, decoded by the browser
    img.wait_for(timeout=GUARD_MS)
    page.wait_for_function("(el) => el.complete && el.naturalWidth > 0", arg=img.element_handle(), timeout=GUARD_MS)
    assert img.evaluate("el => el.naturalWidth") == an.map_image.image.shape[1]

    sweep = page.get_by_role("button", name="Sweep felt impedance")
    assert an.last_sweep is None
    t0 = time.perf_counter()
    sweep.click()
    assert wait_for(lambda: an.last_sweep is not None and not an.busy)
    t_sweep = time.perf_counter() - t0
    w, mag_m, mag_t, _mag_l = an.mag_plot.data
    assert w.size == 12 and an.mag_plot.visible and an.phase_plot.visible
    assert (mag_m > 0).all() and (mag_t > 0).all()
    page.get_by_text("Swept 12 frequencies").first.wait_for(timeout=GUARD_MS)
    # the line saying where measurement and Eq. 41 part (or that they agree: it depends on the set-up the earlier
    # tests of this module left behind)
    page.get_by_text(re.compile("part from|agree within")).first.wait_for(timeout=GUARD_MS)
    if SHOTS:
        page.screenshot(path=os.path.join(SHOTS, "analysis_tab.png"))
        page.locator(".uplot").last.screenshot(path=os.path.join(SHOTS, "analysis_phase.png"))
        img.screenshot(path=os.path.join(SHOTS, "analysis_map.png"))
    with capsys.disabled():
        print(
            f"\n[analysis] map click -> shown {t_map:.2f} s (compute {an.map_wall_s:.2f} s); "
            f"sweep click -> shown {t_sweep:.2f} s (compute {an.sweep_wall_s:.2f} s)"
        )
    assert advancing(demo)


def test_moving_a_map_parameter_redraws_the_map_without_a_click(page, demo, capsys):
    """The y cells slider moved by two key presses, then the live sim's wave impedance changed (as another tab
    does): both redraw the map, no button pressed."""
    an = demo.ui.analysis
    page.get_by_role("tab", name="Analysis").click()
    if an.last_map is None:
        page.get_by_role("button", name="Compute map").click()
        assert wait_for(lambda: an.last_map is not None and not an.busy)
    ny, nx = an.last_map["rmse_force"].shape
    before_img, done = an.map_image.image, an.jobs.done
    t0 = time.perf_counter()
    thumb = by_id(page, an.y_n).get_by_role("slider")
    thumb.focus()
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowRight")
    assert wait_for(lambda: an.y_n.value == ny + 2)
    assert wait_for(lambda: an.last_map["rmse_force"].shape == (ny + 2, nx) and not an.busy)
    t_live = time.perf_counter() - t0
    assert an.jobs.done > done  # (one job for both presses when they reach the server within the debounce)
    assert an.map_image.image is not before_img and an.map_image.image.shape[2] == 4
    page.get_by_text(f"{nx} × {ny + 2} map").first.wait_for(timeout=GUARD_MS)
    # the live parameters change (another tab): the map follows
    demo.runner.set_params(b=30.0)
    done = an.jobs.done
    assert wait_for(lambda: an._base is not None and an._base.b == 30.0 and an.jobs.done > done and not an.busy)
    demo.runner.set_params(b=40.0)
    assert wait_for(lambda: an._base.b == 40.0 and not an.busy)
    with capsys.disabled():
        print(
            f"\n[analysis] slider moved -> map redrawn {t_live:.2f} s (compute {an.map_wall_s:.2f} s); last job: "
            + ", ".join(f"{k} {v:.2f}" for k, v in an.jobs.timing.items())
        )
    assert advancing(demo)


def test_tune_button_finds_settings_and_applies_them(page, demo):
    an = demo.ui.analysis
    page.get_by_role("tab", name="Analysis").click()
    enter(page, an.tune_duration, "2")
    assert wait_for(lambda: an.tune_duration.value == 2)
    assert an.tune_rule.value == "the paper's accounting" and not by_id(page, an.tune_energy).is_visible()
    page.get_by_role("button", name="Tune regulator").click()
    assert wait_for(lambda: an.last_tune is not None and not an.busy, timeout=60.0)
    t = an.last_tune
    assert t["feasible"] and set(t["best"]) == {"reg_beta", "E0"}
    assert "allowed" in t["lines"][1] and "reservoirs' lowest" in t["lines"][1]  # the paper's accounting, not J
    page.get_by_text("optimum reg_beta").first.wait_for(timeout=GUARD_MS)
    page.get_by_role("button", name="Apply the optimum to the sim").click()
    assert wait_for(lambda: abs(demo.runner.snapshot.params.reg_beta - t["best"]["reg_beta"]) < 1e-12)
    assert demo.runner.snapshot.params.E_m0 == t["best"]["E0"]
    demo.runner.set_params(reg_beta=0.2, E_m0=10.0, E_s0=10.0)
    assert advancing(demo)
    by_id(page, an.tune_rule).click()  # the other rule shows its allowance
    page.get_by_role("option", name="at most the allowance").click()
    by_id(page, an.tune_energy).wait_for(state="visible", timeout=GUARD_MS)
    assert an.tune_energy.value == 1.0


def test_bad_map_range_is_refused_naming_the_field(page, demo):
    an = demo.ui.analysis
    # the recompute the last test's live parameter change asks for, once the panel has seen that change (a wait
    # for "not busy" alone could pass before the panel noticed it, and the recompute then ran during this test)
    caught_up = lambda: an.current is None or not an.live.value or an._base == demo.runner.snapshot.params  # noqa: E731
    assert wait_for(lambda: caught_up() and not an.busy)  # the panel's own test for a recompute (``_watch``)
    page.get_by_role("tab", name="Analysis").click()
    enter(page, an.x_lo, "-1")
    assert wait_for(lambda: an.x_lo.value == -1)
    page.get_by_role("button", name="Compute map").click()
    page.get_by_text("Map refused").first.wait_for(timeout=GUARD_MS)
    assert page.get_by_text("delay_s").first.is_visible()
    assert not an.busy
    enter(page, an.x_lo, "0")
