"""The repair of a recording a full disk cut (``recording.files.salvage``): wherever the file ends (inside a message,
inside the end marker, inside the footer that follows it), the repaired file is read by rerun's own reader and
replays; the recorder says "readable" only after reading the repaired file back (issue 24)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from wvc_sim import Params
from wvc_sim.realtime import Note, SetParams
from wvc_sim.recording import STORED, Recorder, read_recording, replay_recording, salvage
from wvc_sim.recording.files import STREAM_FOOTER

pytest.importorskip("rerun")


@pytest.fixture(scope="module")
def complete(tmp_path_factory):
    """A complete recording (with its footer), written as the live recorder writes one (its session data first,
    then each batch of rows flushed), and where its messages, its end marker and its footer begin."""
    from wvc_sim import run
    from wvc_sim.recording.writer import Writer

    p = Params(duration_s=2.0)
    tr = run(p)  # the rows replay_recording must give again (the log below changes amplitude at step 500)
    log = [(500, SetParams((("amplitude", 2.0),))), (900, Note("note", "half way"))]
    rows = replay_recording_rows(p, log, tr.data.shape[0])
    path = tmp_path_factory.mktemp("salvage") / "whole.rrd"
    w = Writer(path, p, p.dt, 0)
    w.flush()
    for a in range(0, rows.shape[0], 200):
        for at, cmd in log:
            if a <= at < a + 200:
                w.command(at, cmd)
        w.rows(a, rows[a : a + 200])
        w.flush()
    assert w.close()
    data = path.read_bytes()
    starts, off = [], 12
    while True:
        kind, n = int.from_bytes(data[off : off + 8], "little"), int.from_bytes(data[off + 8 : off + 16], "little")
        starts.append(off)
        if kind == 0:
            return path, data, starts, off, n
        off += 16 + n


def replay_recording_rows(p: Params, log, n: int) -> np.ndarray:
    from wvc_sim.realtime import replay

    return replay(p, log, n)


def test_the_file_as_written_ends_with_its_footer(complete):
    path, data, _, end, n = complete
    assert len(data) == end + 16 + n + STREAM_FOOTER and data[-12:-4] == b"RRF2FOOT"
    copy = path.with_name("copy.rrd")
    shutil.copy(path, copy)
    assert salvage(copy) == 0 and copy.read_bytes() == data  # a complete file is left as it is


def cuts(complete):
    """File lengths to cut at: inside the last messages, at their boundaries, inside the end marker's header, its
    payload (the footer) and the stream footer."""
    _, data, starts, end, n = complete
    inside = [s + k for s in starts[-4:-1] for k in (3, 16, 40)]
    return sorted({*inside, *starts[-4:], end + 8, end + 16, end + 16 + n // 2, end + 16 + n, len(data) - 1})


def test_wherever_a_full_disk_cut_it_the_repaired_file_reads_and_replays(complete, tmp_path):
    path, data, _, end, _ = complete
    whole = read_recording(path)
    for cut in cuts(complete):
        f = tmp_path / f"cut{cut}.rrd"
        f.write_bytes(data[:cut])
        removed = salvage(f)
        assert f.stat().st_size == cut - removed <= end  # never past the end marker: the footer is cut away
        rec = read_recording(f)  # rerun's RrdReader: the oracle
        m = rec.steps.size
        assert m > 0 and np.array_equal(rec.signals, whole.signals[:m]), cut
        orig, again, _ = replay_recording(rec)
        assert np.array_equal(orig[:, STORED], again[:, STORED]), cut  # and the session re-runs bit for bit


def test_unrepaired_is_said_not_readable(tmp_path):
    from .test_faults import _Idle

    f = tmp_path / "broken.rrd"
    f.write_bytes(b"RRF2" + bytes(8) + b"\xff" * 64)  # a header, then a message whose length passes the end
    rec = Recorder(_Idle(), f)
    said = rec._salvage()
    assert f.stat().st_size == 12 and "NOT readable" in said, said  # cut to its header: no session in it
    g = tmp_path / "garbage.rrd"
    g.write_bytes(b"not a recording at all" * 10)
    assert "could not be repaired and is NOT readable" in Recorder(_Idle(), g)._salvage()


def test_a_good_repair_says_what_it_keeps(complete, tmp_path):
    from .test_faults import _Idle

    _, data, starts, _, _ = complete
    f = tmp_path / "cut.rrd"
    f.write_bytes(data[: starts[-2] + 40])
    rec = Recorder(_Idle(), f)
    rec.rows_written = 2000
    said = rec._salvage()
    kept = read_recording(f).steps.size
    assert said.endswith("and is readable") and f"keeps {kept * 1e-3:.1f} s of the 2.0 s sent" in said, said
