"""A keyboard stand-in for a master device: runs in any terminal, no hardware (docs/device.md).

The handle is the stand-in's mass (``standin.Mass``: the paper's master, 0.7 kg, 29.4 N s/m) held by a hand spring
(200 N/m) to a target that the keys move: j / down arrow 1 mm into the tissue, k / up arrow 1 mm out, space back to 0,
q quits. The force the sim sends back is rendered on the mass and drawn as a bar, so you see the tissue push back, the
delay, and what WVC does to it:

    wvc-demo --device-port 9870 --preset paper_s53_contact_wvc &
    python examples/devices/keyboard.py --port 9870
"""

from __future__ import annotations

import argparse
import curses
import time

from standin import Link, Mass

HAND_K = 200.0  # N/m, the demo's own hand impedance (app/ui.py)
STEP_M = 1e-3


def _loop(screen, link: Link, rate: float) -> None:
    curses.curs_set(0)
    screen.nodelay(True)
    mass, target, h = Mass(), 0.0, 1.0 / rate
    t0, k, F = time.perf_counter(), 0, 0.0
    while True:
        key = screen.getch()
        if key in (ord("q"), 27):
            return
        if key in (ord("j"), curses.KEY_DOWN):
            target += STEP_M
        elif key in (ord("k"), curses.KEY_UP):
            target -= STEP_M
        elif key == ord(" "):
            target = 0.0
        for _ in range(10):  # ten device ticks per screen refresh (100 Hz refresh at 1 kHz)
            deadline = t0 + k * h
            while (now := time.perf_counter()) < deadline:
                time.sleep(max(0.0, deadline - now - 2e-4))
            F = link.receive(now)
            mass.step(h, HAND_K * (target - mass.x), F)
            k += 1
            link.send(time.perf_counter(), k * h, mass.x, mass.v)
        bar = "#" * min(60, int(abs(F) * 20))
        screen.erase()
        screen.addstr(0, 0, "j/down: push in   k/up: pull out   space: back to 0   q: quit")
        screen.addstr(2, 0, f"target {1e3 * target:+7.1f} mm   handle {1e3 * mass.x:+7.2f} mm")
        screen.addstr(3, 0, f"force  {F:+7.3f} N  {bar}")
        r = link.report
        screen.addstr(5, 0, f"sent {r.sent}  answered {r.answered}  malformed answers {r.malformed_answers}")
        screen.refresh()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, required=True, help="the demo's --device-port")
    ap.add_argument("--rate", type=float, default=1000.0, help="the device loop's rate [Hz]")
    ap.add_argument("--token", default=None, help="the presenter's token (beyond loopback)")
    args = ap.parse_args()
    link = Link(args.host, args.port, args.token)
    try:
        curses.wrapper(_loop, link, args.rate)
    finally:
        link.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
