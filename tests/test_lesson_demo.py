"""A lesson in the live demo, against a raw websocket client (no browser): ``wvc-demo --lesson`` waits at step 1,
paused, for the presenter's Start; a divergence's lasting notification is taken down at the next step; the
presenter's URL is printed first and marked; the Record panel names recordings without the server's paths."""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import threading
import time

import pytest

from wvc_demo.lesson import NEXT, START, WAITING
from wvc_sim.lessons import load_lesson

from .browser import running_demo, wait_for
from .test_demo_headless import ENV
from .wsclient import Client

pytestmark = pytest.mark.slow

DIVERGES = """
title = "Diverges, then calm"
preset = "paper_fig12_direct"
[params]
force_limit = 1.0
[[step]]
title = "Direct feedback, a 1 N limit"
caption = "Goes unstable within seconds."
rate = 5.0
advance = "next"
[[step]]
title = "The wave channel"
caption = "Passive."
reset = true
set = { structure = "wvt" }
advance = "next"
"""


def markdowns(client: Client) -> list[str]:
    """Every markdown text the client was sent (as made, and each update)."""
    out = []
    for m in list(client.messages):
        for d in (m.get("props", {}), m.get("updates", {})):
            if isinstance(d, dict) and isinstance(d.get("_markdown"), str):
                out.append(d["_markdown"])
    return out


def lines_of(proc) -> queue.Queue:
    q: queue.Queue = queue.Queue()

    def pump():
        for line in proc.stdout:
            q.put(line)
        q.put(None)

    threading.Thread(target=pump, daemon=True).start()
    return q


def test_wvc_demo_lesson_waits_paused_at_step_one_for_start(tmp_path):
    """Served with --lesson and a 1 s --duration, nobody presses Start: the page is told to press Start, the status
    line says paused at step 0, and the demo exits (its wall-clock guard) having run no step at all."""
    stats = tmp_path / "stats.json"
    cmd = [sys.executable, "-m", "wvc_demo.main", "--port", "0", "--lesson", "b_wvc_reservoirs"]
    cmd += ["--duration", "1", "--stats-json", str(stats)]
    proc = subprocess.Popen(cmd, env=ENV, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, port = lines_of(proc), None
        end = time.monotonic() + 120
        while port is None and time.monotonic() < end:
            try:
                line = out.get(timeout=1.0)
            except queue.Empty:
                continue
            if line is None:
                break
            if "serving http://127.0.0.1:" in line:
                port = int(line.rsplit(":", 1)[1].strip("/\n"))
        assert port, f"wvc-demo never served: {proc.stderr.read() if proc.poll() is not None else ''}"
        page = Client(port)
        try:
            first = load_lesson("b_wvc_reservoirs").steps[0]
            assert wait_for(lambda: any(WAITING in t and first.title in t for t in markdowns(page)), 60)
            assert wait_for(lambda: any("paused · step 0" in t for t in markdowns(page)), 60)
        finally:
            page.close()
        assert proc.wait(timeout=60) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert json.loads(stats.read_text())["steps"] == 0  # nothing ran before Start (it would have run its 1000 steps)


def test_start_runs_the_lesson_and_each_step_takes_down_the_unstable_notice(tmp_path):
    lesson_file = tmp_path / "diverges.toml"
    lesson_file.write_text(DIVERGES)
    with running_demo(str(tmp_path / "rec")) as d:
        panel = d.ui.lesson
        page = Client(d.port)
        try:
            assert wait_for(lambda: len(d.server.get_clients()) == 1)
            panel.prepare(str(lesson_file))
            assert wait_for(lambda: d.runner.snapshot.paused and d.runner.snapshot.n_commands >= 4)
            held, f0 = d.runner.snapshot.steps, d._frame
            assert panel.waiting and panel.run.index == -1
            assert wait_for(lambda: any(WAITING in t for t in markdowns(page)))
            assert wait_for(lambda: d._frame > f0 + 10)  # the publisher ran on, ticking the lesson
            snap = d.runner.snapshot  # held at t = 0 (mid-session the Reset and the Pause may be a step or two apart)
            assert snap.steps == held and snap.sim_time < 0.01 and snap.params.structure == "direct"
            assert panel.waiting
            page.value(panel.steer, START)  # the presenter's Start
            assert wait_for(lambda: panel.run.index == 0 and not panel.waiting)
            assert wait_for(lambda: d.runner.snapshot.diverged is not None), "the direct step never diverged"

            def shown() -> list[str]:  # uuids of the Unstable notifications the page was shown
                return [
                    m["uuid"]
                    for m in list(page.messages)
                    if m.get("type") == "NotificationShowMessage" and "Unstable" in m["props"]["title"]
                ]

            assert wait_for(lambda: len(shown()) == 1), "no Unstable notification"
            assert d.notices.count() == 1
            page.value(panel.steer, NEXT)
            assert wait_for(lambda: panel.run.index == 1)

            def removed() -> set[str]:
                return {m["uuid"] for m in list(page.messages) if m.get("type") == "RemoveNotificationMessage"}

            assert wait_for(lambda: set(shown()) <= removed()), "the Unstable notification stayed up"
            assert d.notices.count() == 0
            assert wait_for(lambda: d.runner.snapshot.steps > 100 and d.runner.snapshot.diverged is None)
            assert len(shown()) == 1  # the wave channel runs on: nothing new to take down
        finally:
            page.close()


def test_a_reset_takes_down_the_unstable_notice(tmp_path):
    with running_demo(str(tmp_path / "rec")) as d:
        page = Client(d.port)
        try:
            assert wait_for(lambda: len(d.server.get_clients()) == 1)
            d.runner.set_rate(5.0)
            d.runner.set_params(structure="direct", force_limit=1.0)
            assert wait_for(lambda: d.runner.snapshot.diverged is not None)
            assert wait_for(lambda: d.notices.count() == 1)
            page.value(d.ui.reset, True)
            assert wait_for(lambda: d.runner.snapshot.diverged is None)
            assert wait_for(lambda: d.notices.count() == 0)

            def unstable() -> set[str]:
                return {
                    m["uuid"]
                    for m in list(page.messages)
                    if m.get("type") == "NotificationShowMessage" and "Unstable" in m["props"]["title"]
                }

            def gone() -> set[str]:
                return {m["uuid"] for m in list(page.messages) if m.get("type") == "RemoveNotificationMessage"}

            assert unstable(), "no Unstable notification"
            assert wait_for(lambda: unstable() <= gone()), "the Unstable notification stayed up after the Reset"
        finally:
            page.close()


def test_the_presenter_url_is_printed_first_and_marked(tmp_path):
    """With a presenter token (``--require-token`` on 127.0.0.1, as served beyond loopback): the first URL printed
    is the presenter's (with its token), marked; the viewers' follows; viser's own banner (its plain URL: a viewer's)
    is not printed."""
    cmd = [sys.executable, "-m", "wvc_demo.main", "--require-token", "--port", "0", "--headless", "--duration", "0.2"]
    proc = subprocess.run(cmd, env=ENV, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    urls = [line for line in proc.stdout.splitlines() if "http://" in line or "ws://" in line]
    assert len(urls) == 2, proc.stdout
    assert urls[0].startswith("wvc-demo: presenter (controls): http://"), proc.stdout
    assert urls[1].startswith("wvc-demo: viewers (watch only): http://"), proc.stdout
    presenter, viewer = urls[0].split(": ", 2)[2], urls[1].split(": ", 2)[2]
    assert presenter.startswith(viewer) and len(presenter) > len(viewer) + 16  # the viewer URL plus the token
    assert "viser" not in proc.stdout.split("wvc-demo: presenter")[0]  # nothing of viser's banner before it


def test_the_record_panel_names_recordings_without_server_paths(tmp_path):
    folder = tmp_path / "recordings"
    elsewhere = tmp_path / "private" / "place"
    elsewhere.mkdir(parents=True)
    with running_demo(str(folder)) as d:
        panel = d.ui.record
        rec = panel.start(name="lecture")
        assert wait_for(lambda: rec.rows_written > 0)
        panel.refresh([])
        assert "`lecture.rrd`" in panel.status.content
        assert str(tmp_path) not in panel.status.content
        panel.stop()
        rec2 = panel.start(path=elsewhere / "mine.rrd")  # as wvc-demo --record /somewhere/mine.rrd
        assert wait_for(lambda: rec2.rows_written > 0)
        panel._recent_at = 0.0
        panel.refresh([])
        text = panel.status.content
        assert "`mine.rrd`" in text and "`lecture.rrd`" in text  # recording, and the recent list
        assert str(tmp_path) not in text and "private" not in text
        panel.stop()
        rec2.error = f"cannot record to {str(rec2.path)!r}: disk full in {str(elsewhere)!r}"  # as the recorder says
        panel.refresh([])
        text = panel.status.content
        assert "'mine.rrd'" in text and str(tmp_path) not in text and "private" not in text


def test_a_viewer_is_sent_no_server_path(tmp_path):
    """What a viewer's page is sent, while a recording runs: no message names the recordings folder."""
    folder = tmp_path / "recordings"
    with running_demo(str(folder)) as d:
        page = Client(d.port)
        try:
            d.ui.record.start(name="lecture")
            assert wait_for(lambda: any("● recording `lecture.rrd`" in t for t in markdowns(page)))
            d.ui.record.stop()
            assert wait_for(lambda: any("Recent" in t and "`lecture.rrd`" in t for t in markdowns(page)))
            assert not any(str(tmp_path) in str(m) for m in list(page.messages))
        finally:
            page.close()
