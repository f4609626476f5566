"""wvc-demo end to end in a subprocess of the installed package, started from an unrelated folder: headless run with
stats JSON, and a clean stop on SIGTERM. Every child is waited for with a timeout and its output reported."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading

import numpy as np
import pytest

from .wsclient import Client

pytestmark = pytest.mark.slow

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
ENV.pop("PYTHONPATH", None)
KEYS = {
    "steps",
    "sim_time_s",
    "wall_time_s",
    "lateness_p50_ms",
    "lateness_p99_ms",
    "lateness_max_ms",
    "overruns",
    "cpu_percent",
    "compiled_loops",
    "sim_cpu_percent",
    "ui_cpu_percent",
}


def _steps_in(message: dict) -> int:
    """The step count of the status line ("... · step N") in a server message, else -1."""
    found = re.search(r"· step (\d+)", str(message.get("updates", {}).get("_markdown", "")))
    return int(found.group(1)) if found else -1


def demo(*args: str) -> list[str]:
    return [sys.executable, "-m", "wvc_demo.main", "--port", "0", *args]


def test_headless_run_writes_stats(tmp_path):
    out = tmp_path / "stats.json"
    proc = subprocess.run(
        demo("--headless", "--duration", "2", "--stats-json", str(out)),
        env=ENV,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    stats = json.loads(out.read_text())
    assert set(stats) == KEYS
    assert abs(stats["steps"] - 2000) <= 1
    assert abs(stats["sim_time_s"] - 2.0) <= 1e-3
    assert stats["wall_time_s"] > 1.5  # paced to the wall clock, not run as fast as possible


def test_bad_override_is_refused(tmp_path):
    proc = subprocess.run(
        demo("--headless", "--duration", "1", "--set", "k_p=0"),
        env=ENV,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "k_p" in proc.stderr and "(0, 1000]" in proc.stderr


def test_sigterm_stops_cleanly(tmp_path):
    out = tmp_path / "stats.json"
    proc = subprocess.Popen(
        demo("--stats-json", str(out)), env=ENV, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        serving = threading.Event()

        port: list[int] = []

        def watch() -> None:
            for line in proc.stdout:
                if "serving http://" in line:
                    port.extend(int(p) for p in re.findall(r"127\.0\.0\.1:(\d+)", line)[:1])
                    serving.set()

        threading.Thread(target=watch, daemon=True).start()
        assert serving.wait(120), "wvc-demo never printed its URL"  # a hang guard, >= 10x the usual ~2 s
        assert port, "no port in the URL"
        # a page (its camera sent, so viser counts it and the demo draws for it): its status line says the step
        page = Client(port[0])
        try:
            assert page.wait_message(lambda m: _steps_in(m) > 300, 60), "the sim never passed step 300"
        finally:
            page.close()
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=60)
        assert code == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert json.loads(out.read_text())["steps"] > 300


def test_record_flag_writes_a_complete_replayable_file(tmp_path):
    from wvc_sim.recording import read_recording, replay_recording

    f = tmp_path / "s.rrd"
    proc = subprocess.run(
        demo("--headless", "--duration", "3", "--rate", "4", "--record", str(f)),
        env=ENV,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    rec = read_recording(f)
    assert rec.has_footer and rec.has_blueprint
    assert rec.signals.shape[0] == 3000 and np.all(np.diff(rec.steps) == 1)
    original, replayed, _ = replay_recording(rec)
    assert np.max(np.abs(original - replayed)) <= 1e-9


def test_record_flag_refuses_an_unwritable_place(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    proc = subprocess.run(
        demo("--headless", "--duration", "1", "--record", str(blocker / "x.rrd")),
        env=ENV,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "--record " in proc.stderr and "refused" in proc.stderr
    assert str(blocker) in proc.stderr and len(proc.stderr.splitlines()) == 1
