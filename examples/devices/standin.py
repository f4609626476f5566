"""A stand-in master device: a mass pushed by a hand force, rendering the force the sim sends back (docs/device.md).

    M xddot + B xdot = f_h(t) - F'_md

stepped at its own rate (1 kHz by default) by backward Euler, as the sim's own master (``wvc_sim.pipeline``), with
the newest answer's F'_md held between answers. It is what the tests drive ``wvc-demo --device-port`` with, and what a
lab without a haptic device can run to see the bridge work:

    wvc-demo --device-port 9870 --preset paper_fig14_wvc &
    python examples/devices/standin.py --port 9870 --duration 20

It prints its figures as JSON: datagrams sent and answered, round trip p50/p99, the largest force it rendered, the
answers that were not well-formed, and W = sum F (x_k - x_{k-1}), the work it did on the sim side through the forces
it rendered (the energy oracle at the device port: a passive sim side keeps W >= -(what it stored at the start)).
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

from wvc_sim.device import Malformed, Sample, pack_sample, unpack_force
from wvc_sim.params import Params

_P = Params()


@dataclass
class Mass:
    """The device's handle: position x [m], velocity v [m/s], mass M [kg], damping B [N s/m] (the paper's master)."""

    M: float = _P.Mm
    B: float = _P.Bm
    x: float = 0.0
    v: float = 0.0

    def step(self, h: float, f_h: float, F: float) -> float:
        """Over h seconds under the hand force f_h and the rendered force F (backward Euler); returns dx."""
        self.v = (self.M * self.v + h * (f_h - F)) / (self.M + h * self.B)
        dx = h * self.v
        self.x += dx
        return dx


def sinusoid(amplitude: float = _P.amplitude, omega: float = _P.omega) -> Callable[[float], float]:
    """The paper's operator (section 5.2): f_h = A sin(omega t)."""
    return lambda t: amplitude * math.sin(omega * t)


@dataclass
class Report:
    """What a run of the stand-in measured."""

    sent: int = 0
    answered: int = 0
    answered_fraction: float = 0.0
    rtt_p50_ms: float = 0.0
    rtt_p99_ms: float = 0.0
    max_force_N: float = 0.0
    malformed_answers: int = 0
    energy_J: float = 0.0


class Link:
    """The device's end of the bridge: sends samples, takes answers (their round trips, the newest force)."""

    def __init__(self, host: str, port: int, token: str | None = None):
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.sock.bind((host if host in ("127.0.0.1", "::1") else "", 0))
        self.sock.setblocking(False)
        self.peer, self.token = (host, port), token
        self.seq = 0
        self.force = 0.0  # the newest answer's F'_md: what the device renders
        self._newest = -1
        self._sent_at: dict[int, float] = {}
        self.rtts: list[float] = []
        self.report = Report()

    def send(self, now: float, t: float, x: float, v: float) -> None:
        """One sample (the token on the first, if there is one)."""
        self.seq += 1
        data = pack_sample(Sample(self.seq, t, x, v), self.token if self.seq == 1 else None)
        self._sent_at[self.seq] = now
        self.sock.sendto(data, self.peer)
        self.report.sent += 1

    def receive(self, now: float) -> float:
        """Take every answer waiting; the force to render (the newest answer's, in sequence order)."""
        while True:
            try:
                data = self.sock.recv(2048)
            except (BlockingIOError, InterruptedError):
                break
            try:
                f = unpack_force(data)
            except Malformed:
                self.report.malformed_answers += 1
                continue
            sent = self._sent_at.pop(f.seq, None)
            if sent is not None:
                self.report.answered += 1
                self.rtts.append(now - sent)
            if f.seq >= self._newest:
                self._newest, self.force = f.seq, f.fp_md
        return self.force

    def pending(self) -> int:
        """Samples sent and not answered yet."""
        return len(self._sent_at)

    def close(self) -> Report:
        self.sock.close()
        r = self.report
        r.answered_fraction = r.answered / r.sent if r.sent else 0.0
        if self.rtts:
            ms = sorted(1e3 * x for x in self.rtts)
            r.rtt_p50_ms, r.rtt_p99_ms = ms[len(ms) // 2], ms[min(len(ms) - 1, int(0.99 * len(ms)))]
        return r


def run(
    host: str,
    port: int,
    rate: float = 1000.0,
    duration: float = 20.0,
    hand: Callable[[float], float] | None = None,
    token: str | None = None,
    mass: Mass | None = None,
    stop=None,
) -> Report:
    """The device's own loop at ``rate`` Hz for ``duration`` s, on absolute deadlines: take the answers, step the
    mass under the hand and the newest force, send the new sample (``stop``: an event that ends it sooner). Then it
    waits for the last answers (2 s at most)."""
    hand, mass = hand or sinusoid(), mass or Mass()
    link, h = Link(host, port, token), 1.0 / rate
    t0 = time.perf_counter()
    k = 0
    while k * h < duration and not (stop is not None and stop.is_set()):
        deadline = t0 + k * h
        while (now := time.perf_counter()) < deadline:
            time.sleep(min(deadline - now, 2e-4) if deadline - now > 3e-4 else 0)
        F = link.receive(now)
        link.report.max_force_N = max(link.report.max_force_N, abs(F))
        link.report.energy_J += F * mass.step(h, hand(k * h), F)
        k += 1
        link.send(time.perf_counter(), k * h, mass.x, mass.v)
    end = time.perf_counter() + 2.0  # the last answers: one sim step away, unless the sim has stopped
    while link.pending() and time.perf_counter() < end:
        link.receive(time.perf_counter())
        time.sleep(1e-3)
    return link.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--host", default="127.0.0.1", help="the demo's address (default loopback)")
    ap.add_argument("--port", type=int, required=True, help="the demo's --device-port")
    ap.add_argument("--rate", type=float, default=1000.0, help="the device's loop rate [Hz] (default 1000)")
    ap.add_argument("--duration", type=float, default=20.0, help="seconds to run (default 20)")
    ap.add_argument("--amplitude", type=float, default=_P.amplitude, help="hand force amplitude A [N]")
    ap.add_argument("--omega", type=float, default=_P.omega, help="hand force frequency [rad/s]")
    ap.add_argument("--token", default=None, help="the presenter's token (beyond loopback)")
    args = ap.parse_args(argv)
    if not (0 < args.rate <= 10000 and 0 < args.duration <= 3600):
        ap.error("--rate allowed (0, 10000] Hz, --duration (0, 3600] s")
    report = run(args.host, args.port, args.rate, args.duration, sinusoid(args.amplitude, args.omega), args.token)
    json.dump(asdict(report), sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
