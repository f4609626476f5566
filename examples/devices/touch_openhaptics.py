"""A 3D Systems Touch (or Touch X) as the master of ``wvc-demo --device-port``, through pyOpenHaptics (docs/device.md).

UNTESTED: written against pyOpenHaptics' documented API (``HapticDevice(callback=..., scheduler_type="async")``, an
``@hd_callback`` run by the OpenHaptics servo loop at 1 kHz, ``hd.get_transform()`` in mm, ``hd.set_force([fx, fy,
fz])`` in N); no Touch was at hand when it was written. It needs the OpenHaptics SDK and the Touch driver installed,
then ``pip install pyopenhaptics``.

One axis: the stylus's vertical position (the Touch's y, negated so that down is into the tissue, as in the demo) is
x_m; its velocity is a first-order filtered backward difference (OpenHaptics has its own, ``HD_CURRENT_VELOCITY``,
which pyOpenHaptics does not wrap). The answer's F'_md is rendered on the same axis, clamped to ``--max-force``. A
holding spring keeps the other two axes near the start, so the stylus moves along one line as the paper's one-axis
teleoperation does.

    wvc-demo --device-port 9870 --preset paper_s53_contact_wvc &
    python examples/devices/touch_openhaptics.py --port 9870
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass

import pyOpenHaptics.hd as hd
from pyOpenHaptics.hd_callback import hd_callback
from pyOpenHaptics.hd_device import HapticDevice
from standin import Link

SERVO_HZ = 1000.0  # the OpenHaptics servo loop's rate
VELOCITY_CUTOFF_HZ = 50.0
HOLD_K = 0.2  # N/mm, the spring holding the other two axes
MM = 1e-3


@dataclass
class Shared:
    """What the servo callback reads and writes."""

    link: Link
    max_force: float
    start: tuple[float, float, float] | None = None
    x: float = 0.0
    v: float = 0.0
    t0: float = 0.0


state: Shared | None = None


@hd_callback
def servo():
    """One OpenHaptics servo tick: read the stylus, send its sample, render the newest answer."""
    s = state
    tr = hd.get_transform()
    p = (tr[3][0], tr[3][1], tr[3][2])  # mm
    if s.start is None:
        s.start, s.t0 = p, time.perf_counter()
    x = -(p[1] - s.start[1]) * MM  # down = into the tissue
    h = 1.0 / SERVO_HZ
    a = 1.0 - math.exp(-2.0 * math.pi * VELOCITY_CUTOFF_HZ * h)
    s.v += a * ((x - s.x) / h - s.v)
    s.x = x
    now = time.perf_counter()
    F = max(-s.max_force, min(s.max_force, s.link.receive(now)))
    s.link.send(now, now - s.t0, s.x, s.v)
    # F'_md pushes back against the motion into the tissue: up on the screen's y
    hd.set_force([-HOLD_K * (p[0] - s.start[0]), F, -HOLD_K * (p[2] - s.start[2])])


def main() -> int:
    global state
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, required=True, help="the demo's --device-port")
    ap.add_argument("--token", default=None, help="the presenter's token (beyond loopback)")
    ap.add_argument("--max-force", type=float, default=3.0, help="clamp [N] (a Touch renders about 3.3 N at most)")
    ap.add_argument("--duration", type=float, default=600.0, help="seconds to run")
    args = ap.parse_args()
    state = Shared(Link(args.host, args.port, args.token), args.max_force)
    device = HapticDevice(callback=servo, scheduler_type="async")
    try:
        time.sleep(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        device.close()
        print(state.link.close())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
