"""Benchmarks of the live demo with a real browser connected (not tests: figures for the notes and README).

    python -m tests.benchmarks.measure tab [--duration S]
        pacing stats with one headless Chromium tab connected
    python -m tests.benchmarks.measure latency [--presses N]
        k_p key press -> server -> frame -> updated text in the page
    python -m tests.benchmarks.measure ghosts [--phase S] [--pairs N]
        CPU of the live demo: one lane against every structure as a ghost
    python -m tests.benchmarks.measure page [--phase S] [--pairs N] [--presses N] [--software-render-scale S]
        the page while the sim runs and paused (fps, long tasks, websocket kB/s), and k_p key press -> indicator
        latency against a bare viser page (one slider, one markdown) in the same run, and the machine's
        ceiling for a moving scene: a bare viser page whose one box moves at the demo's frame rate, at full
        resolution and at the render scale the demo's page picks for software WebGL (``app/page.py``)
    python -m tests.benchmarks.measure classroom [--viewers 1,10,30] [--phase S] [--soak-min M] [--slow-kbps K]
        ``wvc-demo`` in a subprocess with N raw websocket viewers (read and discard, in another process) and one
        real tab: sim pacing against no viewer at all, server CPU and RSS, kB/s per viewer, the tab's fps
        running / paused, a viewer on a slow link; the largest N held for M minutes with RSS sampled
    python -m tests.benchmarks.measure lab [--sessions 1,10,30] [--phase S]
        ``wvc-demo --lab`` in a subprocess with N sessions: N - 1 raw students (another process; each sets its k_p
        every 3 s) and one real page: the 1 kHz loop's lateness and overruns against the plain ``wvc-demo`` with no
        page (the floor), server CPU and RSS (UI and sim process), kB/s per student, the page's fps running / paused
    python -m tests.benchmarks.measure churn [--cycles N]
        ``wvc-demo`` in a subprocess; a raw websocket client connects (its camera, the page's state) and disconnects,
        N times one after the other: the UI's RSS at the start, after a few warm-up cycles, every 100 cycles and at
        the end (what the server keeps of a client that went away), private (``RssAnon``) and whole

    python -m tests.benchmarks.measure start [--runs N]
        launch to a live page (its step count advancing in a real tab): ``wvc-demo`` on a first-ever start (an
        empty numba cache: ``NUMBA_CACHE_DIR``) and on a later one, against a bare viser page whose count
        advances, started and opened the same way (the floor), in the same run; and how long the compile took
    python -m tests.benchmarks.measure device [--rate HZ] [--duration S]
        ``wvc-demo --headless --device-port 0 --preset paper_fig14_wvc`` in a subprocess and the stand-in device
        (examples/devices/standin.py) in another, at ``--rate`` for ``--duration`` s: the share of its datagrams
        answered, the round trip p50/p99, the largest force it felt, malformed answers, its port energy, and the
        sim's pacing (overruns, lateness) and its device counters

``tab``, ``latency``, ``page``, ``classroom``, ``lab`` and ``start`` use Debian's Chromium through Playwright, as the
browser tests do.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import statistics
import sys
import threading
import time

from tests.browser import CHROMIUM, browser_page, by_id, connect, wait_for
from wvc_demo.guard import Guard
from wvc_demo.main import DEFAULT, FRAME_HZ, Demo
from wvc_demo.page import SOFTWARE_RENDER_SCALE
from wvc_sim.params import STRUCTURES

LOAD_MS = 60000
"""How long the demo's page may take to connect before it is reloaded (twice): the benchmarks load a busy machine."""


def _session(
    max_steps: int | None = None, render_scale: float = SOFTWARE_RENDER_SCALE
) -> tuple[Demo, threading.Event, threading.Thread]:
    demo = Demo(port=0, max_steps=max_steps, guard=Guard("127.0.0.1", software_render_scale=render_scale))
    demo.start()
    stop = threading.Event()
    th = threading.Thread(target=demo.publish, args=(stop.is_set,), daemon=True)
    th.start()
    return demo, stop, th


def tab(duration_s: float) -> dict:
    """The runner's stats over ``duration_s`` of sim time with one tab connected (1400 x 850)."""
    demo, stop, th = _session(max_steps=round(duration_s / DEFAULT.dt))
    try:
        with browser_page(demo, 1400, 850):
            demo.runner.finished.wait(duration_s * 3 + 30)
    finally:
        stop.set()
        th.join(5)
        demo.close()
    return demo.runner.stats()


def latency(presses: int) -> list[dict]:
    """Per key press: when the server got the command, when a frame carried it, when the page showed it [ms]."""
    demo, stop, th = _session()
    out = []
    seen: dict[str, float] = {}
    submit, frame = demo.runner.submit, demo.frame

    def timed_submit(cmd):
        seen.setdefault("server", time.perf_counter())
        submit(cmd)

    def timed_frame():
        frame()
        if "server" in seen and "frame" not in seen and abs(demo.runner.snapshot.params.k_p - target[0]) < 1e-9:
            seen["frame"] = time.perf_counter()

    demo.runner.submit, demo.frame = timed_submit, timed_frame
    target = [0.5]
    try:
        with browser_page(demo, 1400, 850) as page:
            page.get_by_role("tab", name="Method").click()
            thumb = by_id(page, demo.ui.k_p).get_by_role("slider")
            for i in range(presses):
                key, target[0] = ("ArrowLeft", 0.49) if i % 2 == 0 else ("ArrowRight", 0.5)
                thumb.focus()
                time.sleep(0.5)
                seen.clear()
                t0 = time.perf_counter()
                page.keyboard.press(key)
                page.wait_for_function(f"() => document.body.textContent.includes('k_p = {target[0]:g}')", polling=10)
                t1 = time.perf_counter()
                out.append({k: round(1e3 * (v - t0), 1) for k, v in {**seen, "page": t1}.items()})
    finally:
        stop.set()
        th.join(5)
        demo.close()
    return out


def ghosts(phase_s: float, pairs: int) -> dict:
    """CPU (% of one core, sim process + UI process) of the live demo with no client, alternating phases of
    the main lane alone and with every structure as a ghost, ``pairs`` times, in the same two processes
    (a run-to-run spread of about +-2 points on this VM would otherwise swamp the difference). Each phase is
    measured after 1 s of settling; a ghost re-added in a later phase starts anew (direct never diverges)."""
    import psutil

    demo = Demo(port=0)
    demo.start()
    stop = threading.Event()
    th = threading.Thread(target=demo.publish, args=(stop.is_set,), daemon=True)
    th.start()
    procs = [psutil.Process(), psutil.Process(demo.runner._proc.pid)]

    def cpu() -> list[float]:
        return [sum(p.cpu_times()[:2]) for p in procs]

    phases: dict[str, list[list[float]]] = {"one lane": [], "all ghosts": []}
    try:
        for _ in range(pairs):
            for label, chosen in (("one lane", ()), ("all ghosts", STRUCTURES)):
                demo.runner.set_ghosts(chosen)
                time.sleep(1.0)
                c0, t0 = cpu(), time.perf_counter()
                time.sleep(phase_s)
                c1, t1 = cpu(), time.perf_counter()
                phases[label].append([100.0 * (b - a) / (t1 - t0) for a, b in zip(c0, c1)])
        stats = demo.runner.stats()
    finally:
        stop.set()
        th.join(5)
        demo.close()
    total = {k: [sum(v) for v in vs] for k, vs in phases.items()}
    inc = [100.0 * (g - o) / o for o, g in zip(total["one lane"], total["all ghosts"])]
    return {
        "phase_s": phase_s,
        "pairs": pairs,
        "cpu_percent": {k: [round(x, 2) for x in v] for k, v in total.items()},
        "ui_cpu_percent": {k: [round(x[0], 2) for x in v] for k, v in phases.items()},
        "sim_cpu_percent": {k: [round(x[1], 2) for x in v] for k, v in phases.items()},
        "increase_percent_per_pair": [round(x, 1) for x in inc],
        "increase_percent_median": statistics.median(inc),
        "increase_percent_of_means": 100.0
        * (statistics.mean(total["all ghosts"]) / statistics.mean(total["one lane"]) - 1),
        "lateness_p99_ms": stats["lateness_p99_ms"],
        "overruns": stats["overruns"],
    }


PAGE_COUNTERS = """() => {
  const b = (window.__bench = {frames: 0, long: 0});
  const tick = () => { b.frames++; requestAnimationFrame(tick); };
  requestAnimationFrame(tick);
  new PerformanceObserver((l) => l.getEntries().forEach((e) => (b.long += e.duration))).observe({type: "longtask"});
}"""


class PageMeter:
    """requestAnimationFrame callbacks, main-thread long tasks and websocket bytes received, read over a phase
    (waiting with page.wait_for_timeout: Playwright delivers the websocket events only inside its own calls)."""

    def __init__(self, page):
        """Before the page loads (to see its websocket); ``start`` once it is connected."""
        self.page, self.ws_bytes = page, 0
        page.on("websocket", lambda ws: ws.on("framereceived", self._count))

    def _count(self, payload) -> None:
        self.ws_bytes += len(payload)

    def start(self) -> None:
        self.page.evaluate(PAGE_COUNTERS)

    def phase(self, seconds: float) -> dict:
        b0, w0, t0 = self.page.evaluate("() => ({...window.__bench})"), self.ws_bytes, time.perf_counter()
        self.page.wait_for_timeout(1e3 * seconds)
        b1, w1, t1 = self.page.evaluate("() => ({...window.__bench})"), self.ws_bytes, time.perf_counter()
        dt = t1 - t0
        return {
            "fps": round((b1["frames"] - b0["frames"]) / dt, 1),
            "long_task_ms_per_s": round((b1["long"] - b0["long"]) / dt, 1),
            "ws_kB_per_s": round((w1 - w0) / dt / 1e3, 1),
        }


def _press_latency(page, thumb, presses: int, text: str, values=(0.49, 0.5)) -> list[float]:
    """Key presses on a focused slider thumb (left, right, ...) -> ms until the page's text shows the value."""
    out = []
    for i in range(presses):
        key, value = ("ArrowLeft", values[0]) if i % 2 == 0 else ("ArrowRight", values[1])
        thumb.focus()
        page.wait_for_timeout(400)
        t0 = time.perf_counter()
        page.keyboard.press(key)
        page.wait_for_function(f"() => document.body.textContent.includes('{text}{value:g}')", polling=10)
        out.append(round(1e3 * (time.perf_counter() - t0), 1))
    return out


def _bare_server():
    """The baseline: a bare viser page, one slider whose callback writes one markdown."""
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    slider = server.gui.add_slider("k_p", min=0.01, max=1.0, step=0.01, initial_value=0.5)
    md = server.gui.add_markdown("bare k_p = 0.5")
    slider.on_update(lambda e: setattr(md, "content", f"bare k_p = {slider.value:g}"))
    return server, slider


def _bare_box_fps(browser, phase_s: float, pairs: int, query: str = "") -> dict:
    """The machine's ceiling for a moving 3-D scene: a bare viser page whose one box moves at the demo's
    frame rate (``FRAME_HZ``), fps running (box moving) and paused (box still), phases alternated as for the
    demo's page; ``query``: the page address's parameters (e.g. the demo's render scale)."""
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    box = server.scene.add_box("/box", dimensions=(0.1, 0.1, 0.1), color=(200, 60, 60))
    moving, stop = threading.Event(), threading.Event()

    def move() -> None:
        k = 0
        while not stop.wait(1.0 / FRAME_HZ):
            if moving.is_set():
                box.position = (0.1 * math.sin(k / FRAME_HZ), 0.0, 0.0)
                k += 1

    th = threading.Thread(target=move, daemon=True)
    th.start()
    page = browser.new_page(viewport={"width": 1400, "height": 850})
    try:
        meter = PageMeter(page)
        page.goto(f"http://127.0.0.1:{server.get_port()}/{query}")
        page.wait_for_function("() => document.querySelector('canvas') !== null", timeout=60000)
        meter.start()
        page.wait_for_timeout(3000)
        phases: dict[str, list[dict]] = {"running": [], "paused": []}
        for _ in range(pairs):
            for label in phases:
                (moving.set if label == "running" else moving.clear)()
                page.wait_for_timeout(1000)
                phases[label].append(meter.phase(phase_s))
    finally:
        stop.set()
        th.join(5)
        page.close()
        server.stop()
    fps = {label: round(statistics.mean(x["fps"] for x in phases[label]), 1) for label in phases}
    return fps | {"running_over_paused": round(fps["running"] / max(fps["paused"], 1e-9), 3)}


def _bare_latency(browser, server, slider, presses: int) -> list[float]:
    slider.value = 0.5  # where the presses start (an odd count left it at 0.49 the last time)
    page = browser.new_page(viewport={"width": 1400, "height": 850})
    page.goto(f"http://127.0.0.1:{server.get_port()}/")
    page.get_by_text("bare k_p").wait_for(timeout=60000)
    thumb = by_id(page, slider).get_by_role("slider")
    try:
        return _press_latency(page, thumb, presses, "bare k_p = ")
    finally:
        page.close()


def _summary(xs: list[float]) -> dict:
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs), "all": xs}


def page_bench(phase_s: float, pairs: int, presses: int, render_scale: float = SOFTWARE_RENDER_SCALE) -> dict:
    """One Chromium, the demo's page and a bare viser page in the same run (see the module docstring)."""
    import psutil
    from playwright.sync_api import sync_playwright

    from tests.browser import ARGS
    from wvc_sim.realtime import Pause, Resume

    load0 = psutil.getloadavg()
    demo, stop, th = _session(render_scale=render_scale)
    bare, bare_slider = _bare_server()
    out: dict = {"viewport": [1400, 850], "phase_s": phase_s}
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            bare_ms = _bare_latency(browser, bare, bare_slider, presses)
            out["bare_box_page"] = _bare_box_fps(browser, phase_s, pairs)
            scale = f"?fixedDpr={render_scale:g}"  # what app/page.py sets in this (software) browser
            out["bare_box_page_at_the_software_render_scale"] = _bare_box_fps(browser, phase_s, pairs, scale)
            page = browser.new_page(viewport={"width": 1400, "height": 850})
            meter = PageMeter(page)
            connect(page, f"http://127.0.0.1:{demo.port}/", timeout_ms=LOAD_MS)
            url = page.url
            meter.start()
            page.wait_for_timeout(3000)  # settle
            phases: dict[str, list[dict]] = {"running": [], "paused": []}
            for _ in range(pairs):
                for label in ("running", "paused"):
                    demo.runner.submit(Pause() if label == "paused" else Resume())
                    page.wait_for_timeout(1000)
                    phases[label].append(meter.phase(phase_s))
            demo.runner.submit(Resume())
            page.get_by_role("tab", name="Method").click()
            thumb = by_id(page, demo.ui.k_p).get_by_role("slider")
            demo_ms = _press_latency(page, thumb, presses, "k_p = ")
            stream = demo.stream.summary()  # while the page is still connected
            page.close()
            bare_ms += _bare_latency(browser, bare, bare_slider, presses)
            browser.close()
    finally:
        stop.set()
        th.join(5)
        demo.close()
        bare.stop()

    def mean(label, key):
        return round(statistics.mean(x[key] for x in phases[label]), 1)

    for label in phases:
        out[label] = {k: mean(label, k) for k in phases[label][0]} | {"phases": phases[label]}
    out["fps_running_over_paused"] = round(out["running"]["fps"] / max(out["paused"]["fps"], 1e-9), 3)
    out["fps_ratio_over_bare_box_ratio"] = round(
        out["fps_running_over_paused"] / max(out["bare_box_page"]["running_over_paused"], 1e-9), 3
    )
    out["fps_ratio_over_bare_box_ratio_at_the_same_scale"] = round(
        out["fps_running_over_paused"]
        / max(out["bare_box_page_at_the_software_render_scale"]["running_over_paused"], 1e-9),
        3,
    )
    out["page_url"] = url
    out["latency_ms"] = {"demo": _summary(demo_ms), "bare_viser_page": _summary(bare_ms)}
    out["latency_over_bare_ms"] = round(statistics.median(demo_ms) - statistics.median(bare_ms), 1)
    out["stream_per_client"] = stream
    out["load_average_1_5_15"] = [round(x, 2) for x in load0]
    return out


class DemoProcess:
    """``wvc-demo`` at its defaults (and ``flags``) in a subprocess (``--port 0``), stopped with SIGTERM (its stats
    JSON written)."""

    def __init__(self, stats_path: str, *flags: str):
        import re
        import subprocess

        self.stats_path = stats_path
        self.err_path = stats_path + ".stderr"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "wvc_demo.main", "--port", "0", "--stats-json", stats_path, *flags],
            stdout=subprocess.PIPE,
            stderr=open(self.err_path, "w"),  # noqa: SIM115 - the child owns it
            text=True,
        )
        for line in self.proc.stdout:  # "serving http://127.0.0.1:PORT/", or with a token "serving on HOST port PORT"
            m = re.match(r"wvc-demo: serving (?:http://[^:]+:(\d+)/|on \S+ port (\d+))", line)
            if m:
                self.port = int(m[1] or m[2])
                break
        else:
            raise RuntimeError("wvc-demo did not start")
        threading.Thread(target=lambda: self.proc.stdout.read(), daemon=True).start()  # drain

    def cpu(self) -> tuple[float, float]:
        """CPU seconds so far: (UI process, sim child: the one started with ``child_main``, not the analysis worker
        nor a compiling helper)."""
        import psutil

        ui = psutil.Process(self.proc.pid)
        sims = [k for k in ui.children() if any("child_main" in a for a in k.cmdline())]
        return sum(ui.cpu_times()[:2]), sum(sum(k.cpu_times()[:2]) for k in sims)

    def rss_mb(self) -> float:
        import psutil

        return round(psutil.Process(self.proc.pid).memory_info().rss / 2**20, 1)

    def live_stats(self) -> dict:
        """Its stats file as it is now (``wvc-demo --lab`` rewrites it every second)."""
        with open(self.stats_path) as fh:
            return json.load(fh)

    def sim_rss_mb(self) -> float:
        """The sim child's RSS (the rings' shared pages it wrote included)."""
        import psutil

        kids = psutil.Process(self.proc.pid).children()
        sims = [k for k in kids if any("child_main" in a for a in k.cmdline())]
        return round(sum(k.memory_info().rss for k in sims) / 2**20, 1)

    def private_mb(self) -> float:
        """Its own memory: resident anonymous pages (``RssAnon``), without the shared signal ring, whose pages
        count in its RSS as the sim fills the ring (~0.5 MB/s, up to the ring's fixed size)."""
        with open(f"/proc/{self.proc.pid}/status") as fh:
            kb = next(int(line.split()[1]) for line in fh if line.startswith("RssAnon:"))
        return round(kb / 2**10, 1)

    def stop(self) -> dict:
        """Its stats; ``exited_early`` (with the tail of its stderr) if it had ended before this."""
        import signal

        early = self.proc.poll() is not None
        if not early:
            self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(30)
        with open(self.stats_path) as fh:
            stats = json.load(fh)
        if early:
            with open(self.err_path) as fh:
                stats["exited_early"] = {"returncode": self.proc.returncode, "stderr_tail": fh.read()[-2000:]}
        return stats


def _cpu_s(pid: int):
    """A reader of the process ``pid``'s CPU seconds so far (user + system)."""
    import psutil

    proc = psutil.Process(pid)
    return lambda: sum(proc.cpu_times()[:2])


def _paused_phase(page, meter: PageMeter, paused_s: float, running_fps: float, name: str) -> dict:
    """The page's Pause pressed, its figures over ``paused_s``, Resume pressed: ``{name}_paused`` and
    ``{name}_fps_running_over_paused``, or ``{name}_paused_error`` (the other phases still run). The buttons' own
    click events: an overlay (a toast) must not stop the benchmark."""
    try:
        page.get_by_role("button", name="Pause", exact=True).dispatch_event("click")
        page.get_by_role("button", name="Resume", exact=True).wait_for(timeout=120000)
        page.wait_for_timeout(1000)
        paused = meter.phase(paused_s)
        page.get_by_role("button", name="Resume", exact=True).dispatch_event("click")
    except Exception as e:
        return {f"{name}_paused_error": f"{type(e).__name__}: {str(e).splitlines()[0]}"}
    ratio = round(running_fps / max(paused["fps"], 1e-9), 3)
    return {f"{name}_paused": paused, f"{name}_fps_running_over_paused": ratio}


def _spread(values: list[float]) -> dict:
    return {"min": min(values), "median": statistics.median(values), "max": max(values)}


def _end(page, clients) -> None:
    """Close the benchmark's page and stop its raw clients' process (each may be None)."""
    if page is not None:
        page.close()
    if clients is not None and clients.poll() is None:
        clients.kill()
        clients.wait(10)


def _classroom_phase(browser, n: int, run_s: float, paused_s: float, slow_bps: float | None, tmp: str) -> dict:
    """One demo process; n raw viewers (another process) and one tab (n > 0); the figures of that phase."""
    import subprocess

    from tests.viewers import StalledViewer

    demo = DemoProcess(f"{tmp}/stats_{n}.json")
    out: dict = {"viewers": n}
    viewers = page = slow = None
    settle = 5.0
    try:
        if n:
            viewers = subprocess.Popen(
                [sys.executable, "-m", "tests.viewers", str(demo.port), str(n), str(settle), str(run_s)],
                stdout=subprocess.PIPE,
                text=True,
            )
            page = browser.new_page(viewport={"width": 1400, "height": 850})
            meter = PageMeter(page)
            connect(page, f"http://127.0.0.1:{demo.port}/", timeout_ms=LOAD_MS)
            meter.start()
            if slow_bps:
                slow = StalledViewer(demo.port)
                slow.read_slowly(slow_bps)
            page.wait_for_timeout(1e3 * settle)
        else:
            time.sleep(settle)
        viewer_cpu = _cpu_s(viewers.pid) if viewers is not None else None
        c0, t0, v0 = demo.cpu(), time.perf_counter(), viewer_cpu() if viewer_cpu is not None else 0.0
        rss = [demo.rss_mb()]
        b0 = slow.bytes if slow else 0
        n_lags = len(slow.lags) if slow else 0
        chunks, running = max(1, round(run_s / 30.0)), []
        for _ in range(chunks):  # RSS sampled every ~30 s
            if page is not None:
                running.append(meter.phase(run_s / chunks))
            else:
                time.sleep(run_s / chunks)
            rss.append(demo.rss_mb())
        c1, t1 = demo.cpu(), time.perf_counter()
        out["ui_cpu_percent"] = round(100 * (c1[0] - c0[0]) / (t1 - t0), 1)
        out["sim_cpu_percent"] = round(100 * (c1[1] - c0[1]) / (t1 - t0), 1)
        if viewer_cpu is not None:  # the benchmark's own raw viewers: a share of the same 2 cores
            out["raw_viewers_cpu_percent"] = round(100 * (viewer_cpu() - v0) / (t1 - t0), 1)
        out["ui_rss_mb"] = rss
        if slow:
            lags = sorted(slow.lags[n_lags:])
            out["slow_viewer"] = {
                "link_kB_per_s": slow_bps / 1e3,
                "received_kB_per_s": round((slow.bytes - b0) / (t1 - t0) / 1e3, 1),
                "frames_per_s": round(len(lags) / (t1 - t0), 1),
                "lag_ms_p50": round(1e3 * lags[len(lags) // 2], 1) if lags else None,
                "lag_ms_max": round(1e3 * lags[-1], 1) if lags else None,
            }
        if page is not None:
            out["tab_running"] = {k: round(statistics.mean(x[k] for x in running), 1) for k in running[0]}
            out |= _paused_phase(page, meter, paused_s, out["tab_running"]["fps"], "tab")
        if viewers is not None:
            got = json.loads(viewers.communicate(timeout=run_s + 120)[0])
            kb = got["kB_per_s"]
            out["raw_viewer_kB_per_s"] = _spread(kb)
            out["raw_viewer_frames_per_s_median"] = statistics.median(got["frames_per_s"])
    finally:
        if slow is not None:
            slow.close()
        _end(page, viewers)
        stats = demo.stop()
    if "exited_early" in stats:
        out["demo_exited_early"] = stats["exited_early"]
    out["lateness_p99_ms"] = stats["lateness_p99_ms"]
    out["lateness_max_ms"] = stats["lateness_max_ms"]
    out["overruns"] = stats["overruns"]
    return out


def classroom(counts: list[int], phase_s: float, soak_min: float, slow_kbps: float) -> dict:
    """The floor (no viewer at all), then each N of ``counts``; the largest runs ``soak_min`` minutes and gets a
    viewer on a ``slow_kbps`` link too."""
    import tempfile

    import psutil
    from playwright.sync_api import sync_playwright

    from tests.browser import ARGS

    out: dict = {"load_average_1_5_15_at_start": [round(x, 2) for x in psutil.getloadavg()], "phases": []}
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            out["phases"].append(_classroom_phase(browser, 0, phase_s, 0, None, tmp))
            for n in counts:
                big = n == max(counts)
                run_s = max(phase_s, 60 * soak_min) if big else phase_s
                out["phases"].append(
                    _classroom_phase(browser, n, run_s, phase_s / 2, 1e3 * slow_kbps if big else None, tmp)
                )
        finally:
            browser.close()
    by_n = {ph["viewers"]: ph for ph in out["phases"]}
    floor, one, most = by_n[0], by_n[min(counts)], by_n[max(counts)]
    out["p99_over_floor_ms"] = {n: round(ph["lateness_p99_ms"] - floor["lateness_p99_ms"], 3) for n, ph in by_n.items()}
    out["ui_cpu_most_over_one"] = round(most["ui_cpu_percent"] / max(one["ui_cpu_percent"], 1e-9), 3)
    out["load_average_1_5_15_at_end"] = [round(x, 2) for x in psutil.getloadavg()]
    return out


SETTLE_S = 8.0
"""Sim seconds every lab session runs before a phase's window opens (past its start)."""


def _steal_s() -> float:
    """CPU seconds the host took from this virtual machine so far, over its CPUs (``/proc/stat``'s steal; 0 on bare
    metal): while the host runs something else, nothing in the machine runs, whatever its priority."""
    with open("/proc/stat") as fh:
        fields = fh.readline().split()
    return int(fields[8]) / os.sysconf("SC_CLK_TCK") if len(fields) > 8 else 0.0


def _lab_floor(n: int, run_s: float) -> dict:
    """The lab's sim process with n sessions and no page, server or client at all: the loop's own pacing and CPU on
    this machine (the floor a lab of n sessions is measured against)."""
    import psutil

    from wvc_sim.realtime.lab_process import LabProcess

    sim = LabProcess()
    try:
        sim.start()
        sessions = [sim.add(DEFAULT) for _ in range(n)]
        for s in sessions:
            s.start()
        settled = round(SETTLE_S / DEFAULT.dt)  # every session past its start (steps, not wall time)
        if not wait_for(lambda: all(s.snapshot.steps >= settled for s in sessions), 120.0):
            raise RuntimeError("the lab's sessions did not start stepping")
        proc = psutil.Process(sim._proc.pid)
        c0, t0, s0 = sum(proc.cpu_times()[:2]), time.perf_counter(), _steal_s()
        time.sleep(run_s)  # the measured window itself
        cpu = 100 * (sum(proc.cpu_times()[:2]) - c0) / (time.perf_counter() - t0)
        steal = 100 * (_steal_s() - s0) / (time.perf_counter() - t0)
        rss = round(proc.memory_info().rss / 2**20, 1)
        through = sum(s.snapshot.steps for s in sessions)  # the figures wanted cover every step of the window
        if not wait_for(lambda: sim.stats().get("steps", 0) >= through, 30.0):
            raise RuntimeError("the lab's figures did not arrive")
        stats = sim.stats()
    finally:
        sim.close()
    out = {"sessions": n, "sim_cpu_percent": round(cpu, 1), "sim_rss_mb": rss, "vm_steal_percent": round(steal, 1)}
    return out | {k: stats[k] for k in ("lateness_p50_ms", "lateness_p99_ms", "lateness_max_ms", "overruns")}


def _lab_phase(browser, n: int, run_s: float, paused_s: float, tmp: str) -> dict:
    """``wvc-demo --lab`` with n raw students (another process: ``tests.benchmarks.lab_students``) and one real page
    among them (its own session, named): the phase's figures."""
    import subprocess

    demo = DemoProcess(f"{tmp}/stats_{n}.json", "--lab", "--require-token", "--max-per-address", "64")
    out: dict = {"sessions": n}
    students = page = None
    settle = 8.0
    try:
        if n > 1:
            args = (str(demo.port), str(n - 1), str(settle), str(run_s))
            students = subprocess.Popen(
                [sys.executable, "-m", "tests.benchmarks.lab_students", *args],
                stdout=subprocess.PIPE,
                text=True,
            )
        page = browser.new_page(viewport={"width": 1280, "height": 720})
        meter = PageMeter(page)
        connect(page, f"http://127.0.0.1:{demo.port}/", timeout_ms=LOAD_MS)
        page.get_by_role("dialog").locator("input").fill("benchmark page")
        page.get_by_role("button", name="Join").click()
        meter.start()
        page.wait_for_timeout(1e3 * settle)
        c0, t0, s0, st0 = demo.cpu(), time.perf_counter(), _steal_s(), demo.live_stats()
        running = meter.phase(run_s)
        c1, t1, s1, st1 = demo.cpu(), time.perf_counter(), _steal_s(), demo.live_stats()
        out["window"] = {  # the measured seconds alone (the stats below run from the start: the joins, the page load)
            "overruns": st1["overruns"] - st0["overruns"],
            "steps": st1["steps"] - st0["steps"],
            "vm_steal_percent": round(100 * (s1 - s0) / (t1 - t0), 1),
        }
        out["ui_cpu_percent"] = round(100 * (c1[0] - c0[0]) / (t1 - t0), 1)
        out["sim_cpu_percent"] = round(100 * (c1[1] - c0[1]) / (t1 - t0), 1)
        out["ui_rss_mb"], out["sim_rss_mb"] = demo.rss_mb(), demo.sim_rss_mb()
        out["page_running"] = running
        out |= _paused_phase(page, meter, paused_s, running["fps"], "page")  # its own session paused
        if students is not None:
            got = json.loads(students.communicate(timeout=run_s + 180)[0])
            kb = got["kB_per_s"]
            out["student_kB_per_s"] = _spread(kb)
            out["student_frames_per_s_median"] = statistics.median(got["frames_per_s"])
            out["student_changes"] = sum(got["changes"])
            out["students_with_a_k_p"], out["students_closed"] = got["found_k_p"], got["closed"]
    finally:
        _end(page, students)
        stats = demo.stop()
    if "exited_early" in stats:
        out["demo_exited_early"] = stats["exited_early"]
    for k in ("lateness_p50_ms", "lateness_p99_ms", "lateness_max_ms", "overruns", "refused"):
        out[k] = stats[k]
    return out


def lab(counts: list[int], phase_s: float) -> dict:
    """For each N of ``counts``: the floor (the lab's sim process with N sessions and no page), then ``wvc-demo --lab``
    with N sessions: N - 1 raw students and one real page."""
    import tempfile

    import psutil
    from playwright.sync_api import sync_playwright

    from tests.browser import ARGS

    out: dict = {"load_average_1_5_15_at_start": [round(x, 2) for x in psutil.getloadavg()]}
    out["floors"] = [_lab_floor(n, phase_s) for n in counts]
    out["phases"] = []
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            for n in counts:
                out["phases"].append(_lab_phase(browser, n, phase_s, phase_s / 2, tmp))
        finally:
            browser.close()
    out["p99_over_floor_ms"] = {
        ph["sessions"]: round(ph["lateness_p99_ms"] - floor["lateness_p99_ms"], 3)
        for ph, floor in zip(out["phases"], out["floors"])
    }
    out["load_average_1_5_15_at_end"] = [round(x, 2) for x in psutil.getloadavg()]
    return out


BARE_COUNTER = """
import time, viser
server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
md = server.gui.add_markdown("· step 0")
print(f"serving http://127.0.0.1:{server.get_port()}/", flush=True)
n = 0
while True:
    time.sleep(0.1)
    n += 100
    md.content = f"· step {n}"
"""
ADVANCING = """() => {
  const m = document.body.innerText.match(/· step (\\d+)/);
  if (!m) return false;
  if (window.__first === undefined) { window.__first = +m[1]; return false; }
  return +m[1] > window.__first;
}"""


def _launch_to_live(browser, cmd: list[str], env: dict, wait_compiled: bool = False) -> dict:
    """Seconds from launching ``cmd`` to its printed page showing a step count that advances (``ADVANCING``); with
    ``wait_compiled``, also until the page no longer says the sim runs as plain Python (``app/ui.py`` LOOPS)."""
    import re
    import subprocess

    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    try:
        url = None
        for line in proc.stdout:
            found = re.search(r"(http://127\.0\.0\.1:\d+/\S*)", line)
            if found:
                url = found[1]
                break
        if url is None:
            raise RuntimeError(f"{cmd} printed no URL")
        served = time.perf_counter() - t0
        pg = browser.new_page(viewport={"width": 1280, "height": 720})
        connect(pg, url, timeout_ms=LOAD_MS)
        pg.wait_for_function(ADVANCING, polling=50, timeout=600_000)
        out = {"served_s": round(served, 2), "live_s": round(time.perf_counter() - t0, 2)}
        out["waiting_said"] = "plain Python" in pg.inner_text("body")
        if wait_compiled:
            gone = "() => !document.body.innerText.includes('plain Python')"
            pg.wait_for_function(gone, polling=200, timeout=900_000)
            out["compiled_s"] = round(time.perf_counter() - t0, 2)
        pg.close()
        return out
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def start(runs: int) -> dict:
    """``wvc-demo``'s launch to a live page, first-ever (empty cache) and later, against the bare floor."""
    import os
    import tempfile

    from playwright.sync_api import sync_playwright

    from tests.browser import ARGS

    demo = [sys.executable, "-m", "wvc_demo.main", "--port", "0"]
    out: dict = {"floor": [], "first": [], "later": []}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        for _ in range(runs):
            with tempfile.TemporaryDirectory() as cache:
                env = {**os.environ, "NUMBA_CACHE_DIR": cache}
                out["floor"].append(_launch_to_live(browser, [sys.executable, "-c", BARE_COUNTER], env))
                out["first"].append(_launch_to_live(browser, demo, env, wait_compiled=True))
                out["later"].append(_launch_to_live(browser, demo, env, wait_compiled=True))
        browser.close()
    for k in ("first", "later"):
        out[f"{k}_over_floor_s"] = [round(a["live_s"] - f["live_s"], 2) for a, f in zip(out[k], out["floor"])]
    return out


CHURN_WARMUP = 10
"""Cycles before the baseline of ``churn``: the first connections fill caches kept once (the page's encoding)."""
CHURN_SETTLE_S = 5.0
"""After the last cycle, RSS is sampled for this long (the server's last disconnects, the allocator's return of
freed memory); the last sample is the end figure."""


def churn(cycles: int) -> dict:
    """The UI's RSS over ``cycles`` connect/disconnect cycles of one raw client at a time."""
    import tempfile

    from tests.wsclient import Client

    def cycle() -> None:
        c = Client(demo.port)
        try:
            if not c.wait_message(lambda m: m.get("type") == "GuiSliderMessage", 60):
                raise RuntimeError("a client never got the page's state")
        finally:
            c.close()

    with tempfile.TemporaryDirectory() as tmp:
        demo = DemoProcess(f"{tmp}/stats.json")
        private, rss = {"start": demo.private_mb()}, {"start": demo.rss_mb()}
        out: dict = {"cycles": cycles, "private_mb": private, "rss_mb": rss}
        try:
            for _ in range(CHURN_WARMUP):
                cycle()
            private["after_warmup"], rss["after_warmup"] = demo.private_mb(), demo.rss_mb()
            t0 = time.perf_counter()
            for k in range(1, cycles + 1):
                cycle()
                if k % 100 == 0:
                    private[f"after_{k}"], rss[f"after_{k}"] = demo.private_mb(), demo.rss_mb()
            out["cycles_per_s"] = round(cycles / (time.perf_counter() - t0), 1)
            end = time.monotonic() + CHURN_SETTLE_S
            while time.monotonic() < end:
                time.sleep(0.5)
                private["end"], rss["end"] = demo.private_mb(), demo.rss_mb()
        finally:
            demo.stop()
    grown = private["end"] - private["after_warmup"]
    out["private_end_over_warmup_mb"] = round(grown, 1)
    out["private_kB_per_cycle"] = round(grown * 2**20 / 1e3 / cycles, 2)
    return out


def device(rate: float, duration_s: float) -> dict:
    """The stand-in device against ``wvc-demo --headless --device-port`` (both subprocesses; module doc)."""
    import os
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        stats_path = os.path.join(tmp, "stats.json")
        cmd = [sys.executable, "-m", "wvc_demo.main", "--headless", "--port", "0", "--device-port", "0"]
        cmd += ["--preset", "paper_fig14_wvc", "--duration", str(duration_s + 6.0), "--stats-json", stats_path]
        demo = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for line in demo.stdout:
            if line.startswith("wvc-demo: master device:"):
                port = int(line.split(" port ")[1].split()[0])
                break
        else:
            raise RuntimeError(f"wvc-demo did not start: {demo.stderr.read()[-2000:]}")
        threading.Thread(target=lambda: demo.stdout.read(), daemon=True).start()  # drain
        standin = os.path.join(os.path.dirname(__file__), "..", "..", "examples", "devices", "standin.py")
        dev = subprocess.run(
            [sys.executable, standin, "--port", str(port), "--rate", str(rate), "--duration", str(duration_s)],
            capture_output=True,
            text=True,
            check=True,
        )
        demo.wait(duration_s + 60.0)
        with open(stats_path) as fh:
            stats = json.load(fh)
    keys = ("overruns", "lateness_p50_ms", "lateness_p99_ms", "sim_cpu_percent", "ui_cpu_percent")
    return {
        "device": json.loads(dev.stdout),
        "sim": {k: stats[k] for k in keys} | {k: v for k, v in stats.items() if k.startswith("device_")},
        "rate_hz": rate,
        "duration_s": duration_s,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.benchmarks.measure", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    sub.add_parser("tab").add_argument("--duration", type=float, default=30.0)
    sub.add_parser("latency").add_argument("--presses", type=int, default=6)
    g = sub.add_parser("ghosts")
    g.add_argument("--phase", type=float, default=10.0, help="seconds measured per phase")
    g.add_argument("--pairs", type=int, default=6, help="phases of each kind, alternated")
    pg = sub.add_parser("page")
    pg.add_argument("--phase", type=float, default=6.0, help="seconds per running / paused phase")
    pg.add_argument("--pairs", type=int, default=2, help="running + paused phases")
    pg.add_argument("--presses", type=int, default=6, help="key presses per page (bare page: twice, before and after)")
    pg.add_argument(
        "--software-render-scale",
        type=float,
        default=SOFTWARE_RENDER_SCALE,
        help="the demo's render scale in this software-WebGL browser (app/page.py)",
    )
    cl = sub.add_parser("classroom")
    cl.add_argument("--viewers", default="1,10,30", help="raw viewer counts, one phase each")
    cl.add_argument("--phase", type=float, default=20.0, help="seconds measured per phase")
    cl.add_argument("--soak-min", type=float, default=5.0, help="minutes the largest phase runs (RSS sampled)")
    cl.add_argument("--slow-kbps", type=float, default=100.0, help="link of one more viewer in the largest phase")
    sub.add_parser("start").add_argument("--runs", type=int, default=1, help="first-ever + later starts, each")
    sub.add_parser("churn").add_argument("--cycles", type=int, default=1000, help="connect/disconnect cycles")
    lb = sub.add_parser("lab")
    lb.add_argument("--sessions", default="1,10,30", help="session counts, one phase each")
    lb.add_argument("--phase", type=float, default=30.0, help="seconds measured per phase")
    dv = sub.add_parser("device")
    dv.add_argument("--rate", type=float, default=1000.0, help="the stand-in device's loop rate [Hz]")
    dv.add_argument("--duration", type=float, default=20.0, help="seconds the device runs")
    args = ap.parse_args(argv)
    if args.what not in ("ghosts", "churn", "device") and CHROMIUM is None:
        print("tests.benchmarks.measure: needs Debian chromium (apt-get install chromium)", file=sys.stderr)
        return 2
    with contextlib.redirect_stdout(sys.stderr):  # viser prints its address banner to stdout; the JSON goes there alone
        result = _measure(args)
    print(json.dumps(result, indent=1))
    return 0


def _measure(args) -> dict:
    if args.what == "ghosts":
        return ghosts(args.phase, args.pairs)
    if args.what == "page":
        return page_bench(args.phase, args.pairs, args.presses, args.software_render_scale)
    if args.what == "start":
        return start(args.runs)
    if args.what == "churn":
        return churn(args.cycles)
    if args.what == "device":
        return device(args.rate, args.duration)
    if args.what == "lab":
        return lab([int(x) for x in args.sessions.split(",")], args.phase)
    if args.what == "classroom":
        return classroom([int(x) for x in args.viewers.split(",")], args.phase, args.soak_min, args.slow_kbps)
    return tab(args.duration) if args.what == "tab" else latency(args.presses)


if __name__ == "__main__":
    sys.exit(main())
