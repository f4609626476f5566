"""A recording made with rerun-sdk 0.41 (``fixtures/recording_rerun_0_41.rrd``, by ``Recorder``; how: the script
beside it) is still read, replayed and viewed with the rerun-sdk installed now.

What the file holds was read under 0.41 when it was made: the rows, the commands at their steps, the ghost, and a
SHA-256 of the stored signals; the installed reader must give the same, bit for bit."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import urllib.parse
import urllib.request
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")

from tests.browser import printed_url, wait_for
from wvc_sim.cli import main as cli_main
from wvc_sim.realtime import Note, Reset, SetGhosts, SetParams
from wvc_sim.recording import STORED, read_recording, replay_recording
from wvc_sim.signals import NAMES
from wvc_sim.viewer import rerun_binary

FIXTURE = Path(__file__).parent / "fixtures" / "recording_rerun_0_41.rrd"
ROWS = 1500
COMMANDS = [
    (303, SetParams((("amplitude", 2.0),))),
    (714, Note("note", "a note at about 0.5 s")),
    (714, SetGhosts(("wvt",))),
    (904, Note("bookmark", "bookmark 1")),
    (1102, Reset()),
]
# read with rerun-sdk 0.41.0 when the file was made: sha256 of signals[:, STORED] and of the wvt ghost's values
STORED_SHA256 = "d16d1c5b089f72415f967b26af00eb376be4518efefa10707aa174269e78fc0a"
GHOST_SHA256 = "2b4375fdcc819d19b03b400b58c16164012dec8f47209ec38d689436fef38082"


def sha256(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a, dtype=np.float64).tobytes()).hexdigest()


@pytest.fixture(scope="module")
def old():
    return read_recording(FIXTURE)


def test_the_fixture_was_written_by_rerun_0_41():
    head = FIXTURE.read_bytes()[:8]
    assert head[:4] == b"RRF2" and tuple(head[4:7]) == (0, 41, 0), head  # the file header's writer version
    assert FIXTURE.stat().st_size < 1_000_000


def test_a_0_41_recording_reads_as_it_did_under_0_41(old):
    assert old.steps.size == ROWS and np.array_equal(old.steps, np.arange(ROWS)) and not old.gaps
    assert old.first_step == 0 and old.end_step == ROWS and old.info["format"] == 2 and old.dt == 0.001
    assert old.has_footer and old.has_blueprint
    assert old.commands == COMMANDS
    assert [(n.step, n.when.t, n.kind, n.text) for n in old.notes] == [
        (714, 0.714, "note", "a note at about 0.5 s"),
        (904, 0.904, "bookmark", "bookmark 1"),
    ]
    assert old.signals.shape == (ROWS, len(NAMES)) and np.isfinite(old.signals).all()
    assert sha256(old.signals[:, STORED]) == STORED_SHA256
    (steps, values), *others = old.ghosts.values()
    assert list(old.ghosts) == ["wvt"] and not others
    assert np.array_equal(steps, np.arange(714, ROWS)) and sha256(values) == GHOST_SHA256


def test_a_0_41_recording_replays_exactly(old):
    orig, again, p, ghosts = replay_recording(old, ghosts=True)
    assert p == old.initial_params
    assert np.array_equal(orig[:, STORED], again[:, STORED])  # the 14 stored signals re-simulated bit for bit
    assert np.max(np.abs(orig - again)) <= 1e-12  # the rebuilt master waves to rounding
    (a, b), *_ = ghosts.values()
    assert np.array_equal(a, b)
    _, wvt, p_wvt = replay_recording(old, {"structure": "wvt"})  # a re-run with another structure still runs
    assert p_wvt.structure == "wvt" and np.isfinite(wvt).all() and not np.array_equal(wvt[:, STORED], orig[:, STORED])


def test_wvc_sim_replay_of_a_0_41_recording_and_its_rerun_in_todays_format(old, tmp_path, capsys):
    out = tmp_path / "again.rrd"
    assert cli_main(["replay", str(FIXTURE), "--json", "--out", str(out)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["reproduces"] and doc["rows"] == ROWS and doc["footer"] and doc["blueprint"]
    assert [(n["step"], n["kind"]) for n in doc["notes"]] == [(714, "note"), (904, "bookmark")]
    import rerun

    head = out.read_bytes()[:8]
    assert tuple(head[4:6]) == tuple(int(x) for x in rerun.__version__.split(".")[:2])  # written by today's rerun
    new = read_recording(out)
    assert new.commands == old.commands and np.array_equal(new.steps, old.steps)
    assert np.array_equal(new.signals[:, STORED], old.signals[:, STORED])
    assert np.array_equal(new.ghosts["wvt"][1], old.ghosts["wvt"][1])


def test_the_installed_rerun_verifies_a_0_41_recording():
    cmd = [str(rerun_binary()), "rrd", "verify", str(FIXTURE)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]


def test_wvc_sim_view_serves_a_0_41_recording(old, tmp_path):
    """``wvc-sim view`` (no browser): the page and the viewer's wasm are served on loopback, and what its gRPC relay
    streams to a viewer, saved by ``rerun download``, is the whole recording, blueprint included."""
    view = subprocess.Popen(
        [sys.executable, "-m", "wvc_sim.cli", "view", str(FIXTURE), "--no-open"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    download = None
    try:
        url = printed_url(view)
        assert url is not None and url.startswith("http://127.0.0.1:"), "wvc-sim view printed no loopback URL"
        page = urllib.parse.urlsplit(url)
        with urllib.request.urlopen(f"{page.scheme}://{page.netloc}/", timeout=30) as r:
            assert r.status == 200 and b"Rerun" in r.read()
        with urllib.request.urlopen(f"{page.scheme}://{page.netloc}/re_viewer_bg.wasm", timeout=30) as r:
            assert r.status == 200 and r.read(4) == b"\0asm"  # the viewer itself, from the installed wheel
        (relay,) = urllib.parse.parse_qs(page.query)["url"]
        assert relay.startswith("rerun+http://")
        download = subprocess.Popen(
            [str(rerun_binary()), "download", relay, "-o", str(tmp_path)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        got: list = []

        def complete() -> bool:  # the relay streams until stopped; the file grows until it holds everything
            files = list(tmp_path.glob("*.rrd"))
            if not files:
                return False
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # no footer yet: the download is still open
                    rec = read_recording(files[0])
            except (OSError, ValueError, RuntimeError):  # nothing of ours in it yet
                return False
            got[:] = [rec]
            return rec.steps.size == ROWS and len(rec.commands) == len(COMMANDS) and rec.has_blueprint

        assert wait_for(complete, 120), f"the relay did not serve the whole recording: {got and got[0].steps.size} rows"
        (served,) = got
        assert served.commands == old.commands and np.array_equal(served.signals, old.signals)
    finally:
        if download is not None:
            download.kill()
            download.wait(30)
        view.terminate()
        try:
            code = view.wait(30)
        except subprocess.TimeoutExpired:
            view.kill()
            code = view.wait(30)
    assert code == 0  # SIGTERM stops the viewer and the command cleanly
