"""Benchmarks of the live demo with a real browser connected (not tests: figures for the notes and README).

    python -m tests.benchmarks.measure tab [--duration S]
        pacing stats with one headless Chromium tab connected
    python -m tests.benchmarks.measure latency [--presses N]
        k_p key press -> server -> frame -> updated text in the page
    python -m tests.benchmarks.measure ghosts [--phase S] [--pairs N]
        CPU of the live demo: one lane against all seven ghosts on

``tab`` and ``latency`` use Debian's Chromium through Playwright, as the browser tests do.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import threading
import time

from tests.browser import CHROMIUM, browser_page, by_id
from wvc_demo.main import DEFAULT, Demo
from wvc_sim.params import STRUCTURES


def _session(max_steps: int | None = None) -> tuple[Demo, threading.Event, threading.Thread]:
    demo = Demo(port=0, max_steps=max_steps)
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
    the main lane alone and with all seven structures as ghosts, ``pairs`` times, in the same two processes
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.benchmarks.measure", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    sub.add_parser("tab").add_argument("--duration", type=float, default=30.0)
    sub.add_parser("latency").add_argument("--presses", type=int, default=6)
    g = sub.add_parser("ghosts")
    g.add_argument("--phase", type=float, default=10.0, help="seconds measured per phase")
    g.add_argument("--pairs", type=int, default=6, help="phases of each kind, alternated")
    args = ap.parse_args(argv)
    if args.what == "ghosts":
        print(json.dumps(ghosts(args.phase, args.pairs), indent=1))
        return 0
    if CHROMIUM is None:
        print("tests.benchmarks.measure: needs Debian chromium (apt-get install chromium)", file=sys.stderr)
        return 2
    result = tab(args.duration) if args.what == "tab" else latency(args.presses)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
