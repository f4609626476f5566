"""Faults are told and survived: the sim child killed (-9), a recording cut by a full disk, a refused recording
start, a busy port, recording names that are not one printable line."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap

import pytest

from wvc_demo.main import RESTARTS, Demo, SimDied
from wvc_sim.params import ParamError
from wvc_sim.recording import Recorder, RecordingError, check_name, read_recording

from .browser import wait_for
from .test_demo_headless import ENV
from .test_guard import live
from .wsclient import Client

pytestmark = pytest.mark.slow


def test_kill_9_of_the_sim_child_is_announced_and_recovered(tmp_path):
    with live(recordings_dir=str(tmp_path)) as d:
        c = Client(d.port)
        try:
            assert wait_for(lambda: len(d.server.get_clients()) == 1)
            c.value(d.ui.k_p, 0.7)
            assert wait_for(lambda: d.runner.snapshot.params.k_p == 0.7)
            rec = d.ui.record.start(name="before-kill")
            assert wait_for(lambda: rec.rows_written > 500)
            os.kill(d.runner._proc.pid, signal.SIGKILL)
            note = c.wait_note("Simulation process died", 15)
            assert note is not None and "killed by signal 9" in note
            assert "before-kill.rrd was closed and is complete" in note
            assert c.wait_note("Simulation restarted", 60) is not None
            s0 = d.runner.snapshot.steps
            assert wait_for(lambda: d.runner.snapshot.steps > s0 + 200, 20)  # stepping again
            assert d.runner.snapshot.params.k_p == 0.7  # from its last parameters
            # the panel follows the sim at the publisher's next frames (``Ui.sync``), not at this instant
            assert wait_for(lambda: d.ui.k_p.value == 0.7), d.ui.k_p.value
            assert not rec.recording
            r = read_recording(rec.path)
            assert r.has_footer and r.signals.shape[0] >= 500
        finally:
            c.close()


def test_an_exception_in_the_sim_is_told_with_its_cause_and_restarts_on_the_last_parameters_that_ran(tmp_path):
    """A command no check caught (here a real-time factor of 0, sent past ``set_rate``'s check, as a bug would)
    raises in the sim thread: every page is told why, and the sim restarts with what last ran."""
    from wvc_sim.realtime import SetRate

    with live(recordings_dir=str(tmp_path)) as d:
        c = Client(d.port)
        try:
            assert wait_for(lambda: len(d.server.get_clients()) == 1)
            c.value(d.ui.k_p, 0.7)
            assert wait_for(lambda: d.runner.snapshot.params.k_p == 0.7 and d.runner.snapshot.k > 100)
            d.runner.submit(SetRate(0.0))
            note = c.wait_note("Simulation process died", 15)
            assert note is not None and "stopped on an error" in note and "ZeroDivisionError" in note, note
            assert c.wait_note("Simulation restarted", 60) is not None
            assert d.runner.error is None and d.runner.snapshot.params.k_p == 0.7
            s0 = d.runner.snapshot.steps
            assert wait_for(lambda: d.runner.snapshot.steps > s0 + 200, 20)  # stepping again
            assert d.runner.snapshot.rate == 1.0
        finally:
            c.close()


def test_the_demo_gives_up_with_the_reason_after_repeated_deaths(tmp_path):
    d = Demo(port=0, recordings_dir=str(tmp_path))
    try:
        d.start()
        d.restarts = RESTARTS
        os.kill(d.runner._proc.pid, signal.SIGKILL)
        assert wait_for(lambda: d.runner.died is not None, 10)
        with pytest.raises(SimDied, match="killed by signal 9"):
            d.publish(until=lambda: False)
    finally:
        d.close()


FULL_DISK = textwrap.dedent(
    """
    import faulthandler, resource, signal, sys, time
    faulthandler.dump_traceback_later(200)  # a hang is reported with every thread's stack
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # past the limit a write fails (EFBIG), as on a full disk
    from wvc_sim.params import Params
    from wvc_sim.realtime import Runner
    from wvc_sim.recording import Recorder
    r = Runner(Params(structure="wvc", k_p=0.5, k_f=2.0), rate=4.0)
    r.start()
    # every path runs once before the limit, so nothing (a compiled kernel's disk cache) is written under it
    warm = Recorder(r, sys.argv[1] + ".warm.rrd", min_free_bytes=0, period_s=0.05).start()
    while r.steps < 1000:
        time.sleep(0.05)
    warm.stop()
    resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[2]), resource.RLIM_INFINITY))
    rec = Recorder(r, sys.argv[1], min_free_bytes=0, period_s=0.05).start()
    end = time.monotonic() + 120
    while rec.error is None and time.monotonic() < end:
        time.sleep(0.05)
    r.stop()
    rec.stop()
    print(rec.error)
    """
)


def test_a_recording_cut_by_a_full_disk_is_readable_and_says_what_it_keeps(tmp_path):
    from wvc_sim import warmup

    warmup.warm()  # every compiled loop on disk first: the child must write nothing but the recording under its limit
    f = tmp_path / "full.rrd"
    proc = subprocess.run(
        [sys.executable, "-c", FULL_DISK, str(f), str(2 << 20)],
        env=ENV,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    error = proc.stdout.strip().splitlines()[-1]
    assert "stopped" in error and "is readable" in error and "keeps" in error
    rec = read_recording(f)
    kept = float(error.split("keeps ")[1].split(" s")[0])
    assert rec.signals.shape[0] > 0 and abs(rec.signals.shape[0] * 1e-3 - kept) < 0.06
    replay = subprocess.run(
        [sys.executable, "-m", "wvc_sim.cli", "replay", str(f)],
        env=ENV,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert replay.returncode == 0, replay.stderr[-2000:]


class _Idle:
    """Enough of a runner for Recorder.start (nothing steps)."""

    def __init__(self):
        from types import SimpleNamespace

        from wvc_sim.params import Params
        from wvc_sim.realtime import SignalRing

        self.ring, self.initial_params, self.dt, self.log = SignalRing(1024), Params(), 1e-3, []
        self.snapshot = SimpleNamespace(rate=1.0, params=self.initial_params)


def test_a_refused_start_leaves_no_file(tmp_path):
    f = tmp_path / "x.rrd"
    with pytest.raises(RecordingError, match="free disk space"):
        Recorder(_Idle(), f, min_free_bytes=1 << 62).start()
    assert not f.exists()
    rec = Recorder(_Idle(), f).start()  # the retry is not blocked by "already exists"
    rec.stop()
    assert f.exists()


def test_a_busy_port_is_an_error_naming_it(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        proc = subprocess.run(
            [sys.executable, "-m", "wvc_demo.main", "--port", str(port), "--headless", "--duration", "1"],
            env=ENV,
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert proc.returncode == 2 and f"port {port} on 127.0.0.1 is busy" in proc.stderr


@pytest.mark.parametrize("name", ["a\nb", "evil\u202eppa.rrd", "tab\there", "x" * 200])
def test_recording_names_are_printable_single_line(name):
    with pytest.raises(ParamError, match="printable single-line"):
        check_name(name)


def test_a_plain_name_is_kept():
    assert check_name("lesson 3 (wvc)") == "lesson 3 (wvc).rrd"


def test_wvc_demo_survives_kill_9_of_its_sim_child(tmp_path):
    import psutil

    proc = subprocess.Popen(
        [sys.executable, "-m", "wvc_demo.main", "--port", "0"],
        env=ENV,
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        port = None
        for line in proc.stdout:
            if "serving http://127.0.0.1:" in line:
                port = int(line.rsplit(":", 1)[1].strip("/\n"))
                break
        assert port, "wvc-demo never served"
        c = Client(port)
        assert c.wait_registered(port), "the server never counted the client as connected"  # notes reach it
        children = psutil.Process(proc.pid).children()
        sim = next(ch for ch in children if "child_main" in " ".join(ch.cmdline()))  # not the resource tracker
        sim.kill()
        note = c.wait_note("Simulation process died", 20)
        assert note is not None and "killed by signal 9" in note
        assert c.wait_note("Simulation restarted", 60) is not None
        assert proc.poll() is None  # still serving
        c.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
        assert "killed by signal 9" in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
