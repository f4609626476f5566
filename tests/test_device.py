"""The master-device bridge (docs/device.md): the protocol, the runner with a device as its master, robustness against
bad datagrams and a second device, the silence fault, and the energy oracle at the device port.

The runner runs on a fake clock; the stand-in device (examples/devices/standin.py) steps inside the fake sleep, at its
own rate, over real loopback UDP sockets (a datagram sent on loopback is in the receiver's buffer when ``sendto``
returns): every run is deterministic and takes no wall time to speak of.
"""

from __future__ import annotations

import importlib.util
import itertools
import math
import socket
import sys
from pathlib import Path

import numpy as np
import pytest

from wvc_sim import device as proto
from wvc_sim.params import Params
from wvc_sim.presets import make_params
from wvc_sim.realtime import Reset, Resume, Runner
from wvc_sim.realtime.bridge import DevicePort
from wvc_sim.signals import INDEX

_spec = importlib.util.spec_from_file_location(
    "standin", Path(__file__).resolve().parents[1] / "examples" / "devices" / "standin.py"
)
standin = importlib.util.module_from_spec(_spec)
sys.modules["standin"] = standin  # dataclasses look their module up there
_spec.loader.exec_module(standin)


class Lockstep:
    """A fake clock whose sleep lets a stand-in device (``standin.Mass`` + ``standin.Link``) run its own loop at
    ``rate`` Hz: at each of its ticks it takes the answers, steps its mass under the hand and the held force (adding
    F dx to W, ``work``), and sends its new sample. ``silent_after``: the device stops sending from then on."""

    def __init__(self, rate: float = 1000.0, hand=None, silent_after: float = math.inf, token: str | None = None):
        self.t, self.h = 0.0, 1.0 / rate
        self.hand = hand or standin.sinusoid()
        self.mass = standin.Mass()
        self.silent_after, self.token = silent_after, token
        self.link: standin.Link | None = None
        self.k = 0
        self.work: list[float] = [0.0]  # W after each device tick
        self.forces: list[tuple[float, float]] = []  # (time, force rendered) per device tick

    def attach(self, port: int) -> None:
        self.link = standin.Link("127.0.0.1", port, self.token)

    def clock(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        end = self.t + max(s, 1e-6)
        while self.link is not None and self.k * self.h <= end:
            self.t = max(self.t, self.k * self.h)
            self._tick()
        self.t = end

    def _tick(self) -> None:
        F = self.link.receive(self.t)
        if self.k * self.h < self.silent_after:
            self.work.append(self.work[-1] + F * self.mass.step(self.h, self.hand(self.k * self.h), F))
            self.forces.append((self.t, F))
            self.link.send(self.t, self.k * self.h, self.mass.x, self.mass.v)
        else:
            self.forces.append((self.t, F))
        self.k += 1


def device_runner(p: Params, steps: int, dev: Lockstep, **port) -> Runner:
    r = Runner(p, clock=dev.clock, sleep=dev.sleep, cpu_clock=lambda: 0.0, max_steps=steps, device=DevicePort(**port))
    dev.attach(r.bridge.port)
    return r


def rows(r: Runner) -> np.ndarray:
    return r.ring.read(0, r.ring.count)[0]


def test_protocol_round_trip_and_refusals():
    s = proto.Sample(7, 1.5, -0.01, 0.2)
    data = proto.pack_sample(s, "tok")
    assert len(data) == 32 + 3 and proto.unpack_sample(data) == (s, b"tok")
    f = proto.Force(7, 2.0, -1.25)
    assert len(proto.pack_force(f)) == 24 and proto.unpack_force(proto.pack_force(f)) == f
    with pytest.raises(proto.Malformed) as e:
        proto.unpack_sample(b"WVCD" + bytes(200))
    assert e.value.kind == "oversized"
    for bad in (b"", b"WVCX" + bytes(28), proto.SAMPLE.pack(b"WVCD", 1, 0.0, math.nan, 0.0)):
        with pytest.raises(proto.Malformed) as e:
            proto.unpack_sample(bad)
        assert e.value.kind == "malformed"
    assert proto.newer(0, 0xFFFFFFFF) and proto.newer(5, 4) and not proto.newer(4, 5) and not proto.newer(4, 4)


def test_the_device_is_the_master():
    """Every step's x'_m_dot is k_p times the held device velocity, and x_m integrates it from the device's position:
    the rows show the device's motion; the device renders the force of the step after its sample."""
    dev = Lockstep(rate=1000.0)
    r = device_runner(make_params("paper_fig14_wvc"), 3000, dev)
    r.run()
    assert r.snapshot.device.received == dev.link.report.sent > 3000  # every sample taken (through the end's ramp)
    a = rows(r)
    xm, xm_dot = a[:, INDEX["x_m"]], a[:, INDEX["xm_dot"]]
    assert np.abs(xm).max() > 1e-3  # the hand moved it
    # the device's own trajectory: its position at each tick, as the sim saw it one step later
    assert np.allclose(np.diff(xm[1000:]), 1e-3 * xm_dot[1001:], atol=1e-6)
    assert r.snapshot.device.answered == r.snapshot.device.received
    assert max(abs(F) for _, F in dev.forces) > 0.05  # it feels the tissue
    assert r.snapshot.device.malformed == r.snapshot.device.out_of_order == r.snapshot.device.refused == 0
    assert dev.link.report.malformed_answers == 0


smooth = standin.sinusoid()


def shaking(t):
    return 3.0 * math.sin(40.0 * t) + math.sin(t)


@pytest.mark.parametrize("rate", [1000.0, 500.0])
@pytest.mark.parametrize(
    ("preset", "stored", "hands"),
    [
        ("paper_fig13_wvt", 0.0, (smooth, shaking)),
        ("paper_fig14_wvc", None, (smooth, shaking)),
        ("tdpa_baseline", 0.0, (smooth,)),
    ],
)
def test_passive_at_the_device_port(rate, preset, stored, hands):
    """The energy oracle at the device port: W(t) = sum F dx, the work the device did on the sim side through the forces
    it rendered (held between answers, one sample and a round trip late), never falls below what the sim side stored
    at the start: 0 for WVT and TDPA (its master's damping a force when a device imposes the velocity), the reservoirs'
    share for WVC ((E'_m(0) + E'_s(0)) / 2, the paper's convention of twice the physical energy), at 1 kHz and at
    500 Hz, for a smooth hand and a shaking one, each feeling the tissue. (TDPA starts with empty observers: a hand
    that starts fast is held still by its slave's controller, nothing to test; docs/device.md.)"""
    p = make_params(preset)
    allowed = stored if stored is not None else (p.E_m0 + p.E_s0) / 2.0
    for hand in hands:
        dev = Lockstep(rate=rate, hand=hand)
        r = device_runner(p, 6000, dev)
        r.run()
        assert not r.snapshot.diverged
        assert max(abs(F) for _, F in dev.forces) > 0.05
        assert min(dev.work) >= -allowed - 1e-9, (min(dev.work), allowed)
        assert abs(dev.work[-1] - r.snapshot.device.energy) < 1e-6 + 0.02 * abs(dev.work[-1])  # the sim's own count


def test_the_oracle_sees_an_active_port():
    """The same oracle on direct force feedback with the paper's delay, an active structure: the device gets back more
    energy than it put in (W < 0), so the oracle can fail."""
    p = Params(structure="direct", force_limit=1e5)
    dev = Lockstep(rate=1000.0, hand=lambda t: 3.0 * math.sin(40.0 * t) + math.sin(t))
    r = device_runner(p, 6000, dev)
    r.run()
    assert min(dev.work) < -1e-3


def test_ghosts_follow_the_device():
    """Ghost lanes are driven by the same samples at the same steps: each ghost's xm_dot is the main lane's, step for
    step, added before the device connected or while it drives."""
    from wvc_sim.realtime import GHOST_INDEX, GHOST_SLOT, read_with_ghosts, set_ghosts_command

    dev = Lockstep(rate=500.0)
    r = device_runner(make_params("paper_fig14_wvc"), 2000, dev)
    r.submit(set_ghosts_command(["wvt"]))
    advance, added = dev.sleep, []  # the fake clock's: it steps the device, no wall time

    def add_later(s):
        advance(s)
        if dev.t > 0.7 and not added:
            added.append(1)
            r.submit(set_ghosts_command(["wvt", "tdpa"]))

    r._sleep = add_later
    r.run()
    main, ghost, _ = read_with_ghosts(r.ring, r.ghost_ring, 0)
    v = main[:, INDEX["xm_dot"]]
    assert np.abs(v).max() > 1e-3
    for s in ("wvt", "tdpa"):
        g = ghost[:, GHOST_SLOT[s] + GHOST_INDEX["xm_dot"]]
        live = ~np.isnan(g)
        assert live.sum() > (1900 if s == "wvt" else 1000)
        assert np.array_equal(g[live], v[live]), s


def test_silence_ramps_the_force_to_zero_and_pauses():
    """A device that stops sending is lost after 100 ms: the session pauses and says why, the force sent to it ramps to
    0 (answers keep coming, unsolicited); the model master takes over; a device that comes back is the master again."""
    dev = Lockstep(rate=1000.0, hand=lambda t: 2.0, silent_after=1.0)
    r = device_runner(make_params("paper_fig14_wvc"), 3000, dev)
    hooks = []
    advance = dev.sleep  # the fake clock's: it steps the device, no wall time

    def watched(s):
        advance(s)
        hooks.append((dev.t, r._paused, r.lane.device))
        if dev.t > 1.5 and not r._stop:
            r._stop = True

    r._sleep = watched
    r.run()
    snap = r.snapshot
    assert snap.paused and snap.device.address is None
    assert "sent nothing for 100 ms" in snap.device.fault
    lost_at = min(t for t, paused, _ in hooks if paused)
    assert 1.09 <= lost_at <= 1.12
    assert not r.lane.device
    during = [F for t, F in dev.forces if 1.0 <= t < lost_at]
    after = [F for t, F in dev.forces if t >= lost_at + 0.1 + 2e-3]
    assert abs(during[-1]) > 0.05 and after and all(F == 0.0 for F in after)
    ramp = [F for t, F in dev.forces if lost_at <= t < lost_at + 0.1]
    assert all(abs(b) <= abs(a) + 1e-12 for a, b in itertools.pairwise(ramp))


def test_malformed_floods_and_a_second_device():
    """Garbage, oversized and out-of-order datagrams and a second device's samples are counted and dropped; the device
    keeps its session and every one of its samples is answered."""
    dev = Lockstep(rate=1000.0)
    r = device_runner(make_params("paper_fig14_wvc"), 2000, dev)
    other = standin.Link("127.0.0.1", r.bridge.port)
    flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = {"bad": 0, "big": 0, "old": 0, "second": 0}
    advance = dev.sleep  # the fake clock's: it steps the device, no wall time

    def hostile(s):
        advance(s)
        if 0.2 < dev.t < 1.5:
            for junk in (b"", b"WVCD", b"\xff" * 32, proto.SAMPLE.pack(b"WVCD", 9, math.inf, 0.0, 0.0)):
                flood.sendto(junk, ("127.0.0.1", r.bridge.port))
                sent["bad"] += 1
            flood.sendto(b"WVCD" + bytes(4000), ("127.0.0.1", r.bridge.port))
            sent["big"] += 1
            old = proto.pack_sample(proto.Sample(dev.link.seq - 5, 0.0, 1.0, 1.0))
            dev.link.sock.sendto(old, ("127.0.0.1", r.bridge.port))  # from the device's own address: out of order
            sent["old"] += 1
            other.send(dev.t, dev.t, 0.5, 0.5)
            sent["second"] += 1

    r._sleep = hostile
    r.run()
    d = r.snapshot.device
    assert d.malformed == sent["bad"] and d.oversized == sent["big"] and d.out_of_order == sent["old"]
    assert d.refused == sent["second"] > 100
    assert d.address is not None and d.address.endswith(str(dev.link.sock.getsockname()[1]))
    dev.link.receive(dev.t)  # the last answer, sent after the device's last tick
    assert d.answered == d.received == dev.link.report.answered
    assert other.receive(dev.t) == 0.0 and other.report.answered == 0  # the second device got nothing
    assert np.abs(rows(r)[:, INDEX["x_m"]]).max() < 0.1  # its samples never drove the master
    flood.close()


def test_token_beyond_loopback():
    """With a token asked, a first datagram with a wrong one is refused; with it, the device connects."""
    dev = Lockstep(rate=1000.0, token="wrong")
    r = device_runner(make_params("paper_fig14_wvc"), 300, dev, token="s3cret")
    r.run()
    assert r.snapshot.device.received == 0 and r.snapshot.device.refused > 0
    dev = Lockstep(rate=1000.0, token="s3cret")
    r = device_runner(make_params("paper_fig14_wvc"), 300, dev, token="s3cret")
    r.run()
    assert r.snapshot.device.received >= 290 and r.snapshot.device.refused == 0


def test_reset_and_resume_with_a_device():
    """Reset restarts the session with the device still the master; Resume after a loss goes on with the model."""
    dev = Lockstep(rate=1000.0)
    r = device_runner(make_params("paper_fig14_wvc"), 1500, dev)
    advance = dev.sleep  # the fake clock's: it steps the device, no wall time
    done = []

    def reset_once(s):
        advance(s)
        if dev.t > 0.5 and not done:
            done.append(1)
            r.submit(Reset())
            r.submit(Resume())

    r._sleep = reset_once
    r.run()
    assert r.lane.device and r.snapshot.device.address is not None and r.run_number == 2


@pytest.mark.slow
def test_the_demo_serves_a_device(tmp_path):
    """``wvc-demo --headless --device-port 0`` and the stand-in device, for real: a process of its own, its pacing and
    the device's datagrams as they come. Every sample the sim took is answered; the device feels the tissue."""
    import json
    import os
    import signal
    import subprocess

    stats = tmp_path / "stats.json"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "wvc_demo.main", "--headless", "--port", "0", "--device-port", "0"]
    cmd += ["--preset", "paper_fig14_wvc", "--duration", "600", "--stats-json", str(stats)]
    demo = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    try:
        for line in demo.stdout:
            if line.startswith("wvc-demo: master device:"):
                port = int(line.split(" port ")[1].split()[0])
                break
        else:
            pytest.fail(f"no device port printed: {demo.stderr.read()[-2000:]}")
        report = standin.run("127.0.0.1", port, rate=1000.0, duration=2.0)
    finally:
        demo.send_signal(signal.SIGTERM)
        _, err = demo.communicate(timeout=120)
    assert demo.returncode == 0, err[-2000:]
    s = json.loads(stats.read_text())
    assert s["device_received"] == report.sent and s["device_answered"] == s["device_received"]
    assert report.answered == report.sent and report.malformed_answers == 0
    assert s["device_malformed"] == s["device_refused"] == s["device_out_of_order"] == 0
    assert report.max_force_N > 0.05
    assert "device 127.0.0.1:" in err and "connected: it is the master" in err


@pytest.mark.slow
def test_the_page_says_device(tmp_path):
    """In a real Chromium page: the Operator tab names the device while it drives the master; once it goes silent, the
    status line says the device was lost and the session paused."""
    import threading

    from .browser import browser_page, require_browser, running_demo, wait_for

    require_browser()
    with running_demo(str(tmp_path), params=make_params("paper_fig14_wvc"), device_port=0) as d:
        port = d.runner.snapshot.device.port
        with browser_page(d, 1280, 720) as pg:
            pg.get_by_role("tab", name="Operator").click()
            pg.get_by_text("no master device: waiting on UDP port").wait_for()
            go = threading.Event()
            dev = threading.Thread(target=lambda: standin.run("127.0.0.1", port, 1000.0, 60.0, stop=go))
            dev.start()
            try:
                pg.get_by_text("is the master: the operator below is set aside").wait_for()
                assert wait_for(lambda: d.runner.snapshot.device.received > 500)
            finally:
                go.set()
                dev.join()
            pg.get_by_text("device lost").first.wait_for()
            assert d.runner.snapshot.paused


def test_a_device_session_replays_from_its_log_and_rows(tmp_path):
    """The runner logs when a device connects and is lost (``DeviceMaster``); the replay drives those steps with the
    recorded motion, and reproduces the session: every signal, the ghosts too, through a recording file read back
    with rerun's reader. Without the rows, a replay of the device's steps is refused."""
    from wvc_sim.realtime import DeviceMaster, replay_session, set_ghosts_command
    from wvc_sim.recording import read_recording, replay_recording, write_recording
    from wvc_sim.recording.figures import deviation_by_group

    dev = Lockstep(rate=500.0, hand=shaking, silent_after=1.2)
    p = make_params("paper_fig14_wvc")
    r = device_runner(p, 2500, dev)
    r.submit(set_ghosts_command(["wvt"]))
    advance = dev.sleep  # the fake clock's: it steps the device, no wall time

    def resume_after_loss(s):
        advance(s)
        if r._paused and dev.t > 1.4 and not r._queue:
            r.submit(Resume())

    r._sleep = resume_after_loss
    r.run()
    ons = [cmd.on for _, cmd in r.log if isinstance(cmd, DeviceMaster)]
    assert ons == [True, False]  # connected, then lost: the model drove the rest
    a = rows(r)
    again, ghosts = replay_session(p, r.log, a.shape[0], a)
    assert again.shape == a.shape
    np.testing.assert_allclose(again, a, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="master device"):
        replay_session(p, r.log, a.shape[0])
    path = write_recording(tmp_path / "device.rrd", p, r.log, a, ghosts=ghosts)
    rec = read_recording(path)
    assert [c.on for _, c in rec.commands if isinstance(c, DeviceMaster)] == [True, False]
    orig, new, _ = replay_recording(rec)
    assert max(deviation_by_group(orig, new).values()) <= 1e-12
