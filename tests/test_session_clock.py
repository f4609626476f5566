"""One session clock (issue 23 item 4): t and the step count restart at Reset, and a note carries the same session
time on the page, in the recording (rerun's own reader), in ``wvc-sim replay`` and in the viewer's layout."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wvc_sim.cli import main as cli_main
from wvc_sim.params import Params
from wvc_sim.realtime import Note, Reset, SetParams
from wvc_sim.realtime.clock import SessionClock, SessionTime, session_times
from wvc_sim.signals import INDEX

from .browser import wait_for
from .test_realtime import make

P = Params(structure="wvc", k_p=0.5, k_f=2.0)
HOOKS = {  # fake time -> what the teacher does then
    0.1005: lambda r: r.note("note", "before any Reset"),
    0.3005: lambda r: r.submit(Reset()),
    0.4255: lambda r: r.note("bookmark", "bookmark 1"),
    0.6005: lambda r: r.submit(Reset(P.replace(k_f=3.0))),
    0.6505: lambda r: r.set_params(amplitude=2.0),
    0.8005: lambda r: r.note("note", "in run 3"),
}


@pytest.fixture(scope="module")
def session():
    """1000 steps of a runner on a fake clock, with two Resets and three notes on the way."""
    r, _fake, _ = make(1000, hooks=dict(HOOKS))
    r.run()
    rows, first = r.ring.read(0)
    assert first == 0 and rows.shape[0] == 1000
    return r, rows


def test_each_logged_step_is_where_the_lane_own_clock_says(session):
    """The oracle is the lane's own t, in the row of the step a command acts at (pipeline's tick, not the clock)."""
    r, rows = session
    times = session_times(r.log, r.dt)
    assert [type(c) for _, c in r.log] == [Note, Reset, Note, Reset, SetParams, Note]
    for (step, _), when in zip(r.log, times):
        assert when.t == rows[step, INDEX["t"]] and when.k * r.dt == when.t
    assert [w.run for w in times] == [1, 2, 2, 3, 3, 3]
    assert [w.k for w in times] == [101, 0, 125, 0, 50, 200]


def test_the_snapshot_counts_the_run_and_its_steps(session):
    r, rows = session
    s = r.snapshot
    assert s.steps == 1000  # the log's index never goes back
    assert (s.run, s.k) == (3, 1000 - 601) and s.sim_time == s.k * r.dt == rows[-1, INDEX["t"]] + r.dt


def test_a_note_before_a_reset_at_the_same_step_is_in_the_old_run():
    clock = SessionClock(0.001)
    assert clock.at(500, Note("note", "a")) == SessionTime(1, 500, 0.5)
    assert clock.at(500, Reset()) == SessionTime(2, 0, 0.0)
    assert clock.at(500, Note("note", "b")) == SessionTime(2, 0, 0.0)
    assert clock.at(750) == SessionTime(2, 250, 0.25)  # a step alone places, it does not reset
    assert SessionTime(2, 250, 0.25).label() == "t = 0.250 s (run 2)"
    assert SessionTime(1, 25540, 25.54).label(2, "≈") == "t ≈ 25.54 s"


@pytest.fixture(scope="module")
def recorded(session, tmp_path_factory):
    from wvc_sim.recording import write_recording

    r, rows = session
    return write_recording(tmp_path_factory.mktemp("clock") / "s.rrd", P, r.log, rows)


def test_the_recording_puts_each_note_at_its_session_time(session, recorded):
    """Read with rerun's own reader: the notes' entity carries session_time (what the page said) beside the
    monotonic sim_time, and the events name the run; ``read_recording`` gives the same."""
    from rerun.chunk import RrdReader

    from wvc_sim.recording import read_recording
    from wvc_sim.recording.layout import EVENTS, NOTES

    r, _ = session
    expected = [(w.t, s * r.dt) for (s, c), w in zip(r.log, session_times(r.log, r.dt)) if isinstance(c, Note)]
    got, texts = [], []
    for chunk in RrdReader(recorded).stream().to_chunks():
        if str(chunk.entity_path) in (NOTES, EVENTS) and not chunk.is_static:
            b = chunk.to_record_batch()
            ns = {
                t: b.column(t).to_numpy(zero_copy_only=False).astype("timedelta64[ns]").astype(np.int64)
                for t in ("session_time", "sim_time")
            }
            if str(chunk.entity_path) == NOTES:
                got += [(a / 1e9, m / 1e9) for a, m in zip(ns["session_time"], ns["sim_time"])]
            else:
                col = next(n for n in b.schema.names if n.endswith("text"))
                texts += [str(v[0] if isinstance(v, list) else v) for v in b.column(col).to_pylist()]
    assert sorted(got) == sorted(expected) and got
    assert any(t.startswith("t = 0.000 s (run 3): reset with new parameters") for t in texts), texts
    assert any(t == "t = 0.050 s (run 3): set amplitude=2" for t in texts), texts
    notes = read_recording(recorded).notes
    assert [(n.when.t, n.when.run, n.text) for n in notes] == [
        (0.101, 1, "before any Reset"),
        (0.125, 2, "bookmark 1"),
        (0.2, 3, "in run 3"),
    ]


def test_the_viewer_layout_shows_session_time_beside_sim_time():
    import rerun.blueprint as rrb

    from wvc_sim.recording.layout import blueprint

    def views(node):
        yield node
        for child in getattr(node, "contents", None) or []:
            yield from views(child)

    logs = [v for v in views(blueprint().root_container) if isinstance(v, rrb.TextLogView)]
    assert len(logs) == 2
    for view in logs:
        columns = view.properties["TextLogColumns"].timeline_columns.as_arrow_array()
        assert columns.field(1).to_pylist() == ["session_time", "sim_time"] and all(columns.field(0).to_pylist())


def test_replay_prints_each_note_on_the_session_clock(recorded, capsys):
    assert cli_main(["replay", str(recorded), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [(n["run"], n["session_time"], n["sim_time"]) for n in out["notes"]] == [
        (1, 0.101, 0.101),
        (2, 0.125, 0.426),
        (3, 0.2, 0.801),
    ]
    assert cli_main(["replay", str(recorded)]) == 0
    text = capsys.readouterr().out
    assert "t = 0.125 s (run 2)" in text and "bookmark 1" in text and "t = 0.200 s (run 3)" in text


def test_the_page_restarts_t_and_the_step_count_at_reset(demo):
    """The status line counts the run's steps; a note's notification gives the session time it lands at."""
    import re

    from .wsclient import Client as Page

    r = demo.runner
    page = Page(demo.port)  # the status line is drawn for the pages that watch
    try:
        assert wait_for(lambda: r.snapshot.k > 300 and demo.server.get_clients())
        r.submit(Reset())
        assert wait_for(lambda: r.snapshot.run == 2 and r.snapshot.k > 200)
        assert wait_for(lambda: " · run 2" in demo.ui.status.content)
        shown = re.search(r"t = ([\d.]+) s .* · step (\d+) · run 2", demo.ui.status.content)
    finally:
        page.close()
    assert shown and int(shown[2]) < r.snapshot.steps - 300 and abs(float(shown[1]) - int(shown[2]) * 1e-3) < 0.051

    said = []

    class Client:
        def add_notification(self, title, body, **_):
            said.append(body)

    n = len(r.log)
    demo.ui.record._note(Client(), "note", "the clock")
    assert wait_for(lambda: len(r.log) > n)
    when = session_times(r.log, r.dt)[n]
    page = re.search(r"at t ≈ ([\d.]+) s \(run (\d)\)", said[-1])
    assert page and int(page[2]) == when.run == 2 and abs(float(page[1]) - when.t) < 0.05, (said, when)
