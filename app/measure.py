"""Benchmarks of the live demo with a real browser connected (not tests: figures for the notes and README).

    python -m app.measure tab [--duration S]     pacing stats with one headless Chromium tab connected
    python -m app.measure latency [--presses N]  k_p key press -> server -> frame -> updated text in the page
    python -m app.measure ghosts [--duration S] [--repeats R]
                                                 CPU of the headless demo: one lane against all seven ghosts on

``tab`` and ``latency`` use Debian's Chromium through Playwright, as the browser tests do.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time

from .browser import CHROMIUM, browser_page, by_id
from .main import DEFAULT, Demo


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


def ghosts(duration_s: float, repeats: int) -> dict:
    """CPU (% of one core, sim + UI process) of ``wvc-demo --headless``, the main lane alone and with every
    structure as a ghost, runs alternated ``repeats`` times each; medians and the relative increase."""
    runs: dict[str, list[dict]] = {"one lane": [], "all ghosts": []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):
            for label, extra in (("one lane", []), ("all ghosts", ["--ghosts", "all"])):
                out = os.path.join(tmp, f"{i}-{len(extra)}.json")
                cmd = [sys.executable, "-m", "app.main", "--headless", "--duration", str(duration_s), "--port", "0",
                       "--stats-json", out, *extra]  # fmt: skip
                subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                with open(out) as fh:
                    runs[label].append(json.load(fh))
    keys = ("cpu_percent", "sim_cpu_percent", "ui_cpu_percent", "lateness_p99_ms", "overruns")
    med = {label: {k: statistics.median(r[k] for r in rs) for k in keys} for label, rs in runs.items()}
    one, all_ = med["one lane"]["cpu_percent"], med["all ghosts"]["cpu_percent"]
    return {"duration_s": duration_s, "repeats": repeats, "median": med,
            "cpu_runs": {label: [round(r["cpu_percent"], 2) for r in rs] for label, rs in runs.items()},
            "increase_percent": 100.0 * (all_ - one) / one}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m app.measure", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    sub.add_parser("tab").add_argument("--duration", type=float, default=30.0)
    sub.add_parser("latency").add_argument("--presses", type=int, default=6)
    g = sub.add_parser("ghosts")
    g.add_argument("--duration", type=float, default=30.0)
    g.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    if args.what == "ghosts":
        print(json.dumps(ghosts(args.duration, args.repeats), indent=1))
        return 0
    if CHROMIUM is None:
        print("app.measure: needs Debian chromium (apt-get install chromium)", file=sys.stderr)
        return 2
    result = tab(args.duration) if args.what == "tab" else latency(args.presses)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
