"""A lesson run headless with --record, read back with rerun's reader: captions at the steps they were shown, each
timed step held its sim time, the lesson's parameter changes replayed exactly; notes and bookmarks at the sim time
they were made; ``wvc-sim replay --json`` lists them all with their times."""

from __future__ import annotations

import json
import subprocess
import sys
import threading

import numpy as np
import pytest

from tests.browser import wait_for
from tests.test_demo_headless import ENV
from wvc_sim.cli import main as cli
from wvc_sim.lessons import load_lesson
from wvc_sim.realtime import Note, Reset, SetGhosts, SetParams
from wvc_sim.recording import NOTES, STORED, deviation_by_group, read_recording, replay_recording

pytestmark = pytest.mark.slow

LESSON = """
title = "Short lesson"
preset = "paper_fig13_wvt"
[[step]]
title = "WVT"
caption = "The wave channel, `E_ch ≥ 0` (Eq. 11)."
ghosts = ["wvc"]
advance = 1.5
[[step]]
title = "Press Next"
caption = "Headless: held --next-after seconds."
set = { b = 80.0 }
advance = "next"
[[step]]
title = "WVC"
caption = "Compensated."
set = { structure = "wvc", reg_beta = 0.5 }
advance = 1.0
"""


def test_headless_lesson_recording_has_captions_in_place_and_replays_exactly(tmp_path, capsys):
    lesson_file = tmp_path / "short.toml"
    lesson_file.write_text(LESSON)
    out = tmp_path / "lesson.rrd"
    cmd = [sys.executable, "-m", "wvc_demo.main", "--port", "0", "--headless", "--rate", "2"]
    cmd += ["--lesson", str(lesson_file), "--next-after", "1.2", "--record", str(out)]
    proc = subprocess.run(cmd, env=ENV, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    L = load_lesson(str(lesson_file))
    rec = read_recording(out)
    dt = rec.dt
    captions = [(n.step, n.text) for n in rec.notes if n.kind == "caption"]
    assert next(n.when.t for n in rec.notes if n.kind == "caption") == 0.0  # step 1 opens its run at t = 0
    assert [t for _, t in captions] == [s.text for s in L.steps]
    holds = [1.5, 1.2, 1.0]
    for (a, _), (b, _), hold in zip(captions, captions[1:], holds):
        assert b - a >= round(hold / dt)  # each step shown at least its sim time
    assert rec.end_step - captions[-1][0] >= round(holds[-1] / dt)  # and the last one too, before the stop
    # Each step's own commands follow its caption (after the Reset that opens its run), before the next caption.
    log = rec.commands
    idx = [i for i, (_, c) in enumerate(log) if isinstance(c, Note)]
    after = [[c for _, c in log[i + 1 : j]] for i, j in zip(idx, idx[1:] + [len(log)])]
    assert log[idx[0] - 1] == (captions[0][0], Reset(L.params_at(0)))
    assert after[0] == [SetGhosts(("wvc",))]
    assert after[1] == [SetParams((("b", 80.0),))]
    assert after[2] == [SetParams((("structure", "wvc"), ("reg_beta", 0.5)))]
    assert rec.params_at_end() == L.params_at(2)
    orig, again, _ = replay_recording(rec)
    assert np.array_equal(orig[:, STORED], again[:, STORED])  # the lesson's changes re-run bit for bit
    assert max(deviation_by_group(orig, again).values()) <= 1e-12  # (the rebuilt master waves to rounding)
    # replay --json lists the captions with their sim times.
    assert cli(["replay", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [(n["step"], n["kind"]) for n in doc["notes"]] == [(a, "caption") for a, _ in captions]
    assert all(n["sim_time"] == n["step"] * dt for n in doc["notes"])


def test_notes_and_bookmarks_land_at_the_sim_time_they_were_made(tmp_path):
    from wvc_demo.main import Demo

    demo = Demo(port=0, recordings_dir=str(tmp_path), in_process=True)
    stop = threading.Event()
    th = threading.Thread(target=demo.publish, args=(stop.is_set,), daemon=True)
    panel = demo.ui.record
    try:
        rec = panel.start(name="notes")
        demo.start()
        th.start()
        made = []
        for i in range(3):
            demo.runner.finished.wait(0.4)
            before, n_log = demo.runner.steps, len(demo.runner.log)
            if i == 1:
                panel._note(None, "bookmark", None)
            else:
                panel.note.value = f"note {i}"
                panel._note(None, "note", panel.note.value)
            assert wait_for(lambda n=n_log: len(demo.runner.log) > n)
            made.append((before, demo.runner.steps))  # the note was applied between these two steps
        demo.runner.finished.wait(0.3)
    finally:
        stop.set()
        th.join(5)
        demo.close()
    r = read_recording(rec.path)
    assert [(n.kind, n.text) for n in r.notes] == [("note", "note 0"), ("bookmark", "bookmark 1"), ("note", "note 2")]
    for n, (before, seen) in zip(r.notes, made):
        assert before <= n.step <= seen
    assert r.steps[0] <= r.notes[0].step and r.notes[-1].step < r.end_step  # within the recorded steps
    dt_ns = round(r.dt * 1e9)
    assert timeline_notes(rec.path) == [(n.step * dt_ns, n.text) for n in r.notes]  # and as text on the timeline


def timeline_notes(path) -> list[tuple[float, str]]:
    """(sim_time [ns], text) of the TextLog rows on /events/notes, read with rerun's RrdReader."""
    from rerun.chunk import RrdReader

    out = []
    for chunk in RrdReader(path).stream().to_chunks():
        if str(chunk.entity_path) != NOTES:
            continue
        b = chunk.to_record_batch()
        ns = b.column("sim_time").to_numpy(zero_copy_only=False).astype("timedelta64[ns]").astype(np.int64)
        col = next(n for n in b.schema.names if n.endswith("text"))
        texts = [v[0] if isinstance(v, list) else v for v in b.column(col).to_pylist()]
        out += [(int(t), x) for t, x in zip(ns, texts)]
    return sorted(out)
