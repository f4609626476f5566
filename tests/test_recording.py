"""Recording to rerun .rrd and exact replay (issue 4): read back with rerun's own RrdReader."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")
from rerun.chunk import RrdReader

from wvc_sim import Params
from wvc_sim import recording as recmod
from wvc_sim.cli import main as cli_main
from wvc_sim.params import ParamError
from wvc_sim.realtime import Pause, Reset, Resume, Runner, SetParams, SetRate
from wvc_sim.recording import Recorder, RecordingError, read_recording, replay_recording
from wvc_sim.signals import NAMES

STEPS = 10_000


def _wait_steps(r: Runner, n: int, timeout: float = 120.0) -> None:
    t_end = time.monotonic() + timeout
    while r.steps < n and not r.finished.is_set():
        assert time.monotonic() < t_end, "runner too slow"
        time.sleep(0.002)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """10 s of sim time from a real Runner at 20x real time, with every command type on the way."""
    path = tmp_path_factory.mktemp("rec") / "session.rrd"
    r = Runner(Params(), rate=20.0, max_steps=STEPS)
    rec = Recorder(r, path)
    rec.start()
    r.start()
    _wait_steps(r, 1500)
    r.set_params(amplitude=2.0, omega=3.0)
    _wait_steps(r, 3000)
    r.set_params(hand_k=200.0, hand_b=5.0, hand_x=0.01)
    r.submit(Pause())
    t_end = time.monotonic() + 60
    while not r.snapshot.paused:  # applied between two steps
        assert time.monotonic() < t_end, "the pause was never applied"
        time.sleep(0.002)
    r.submit(Resume())
    _wait_steps(r, 5000)
    r.set_params(f_bias=0.5)
    r.submit(SetRate(15.0))
    _wait_steps(r, 6500)
    r.submit(Reset())
    _wait_steps(r, 8000)
    r.submit(Reset(Params(amplitude=1.5, k_p=2.0, k_f=2.0)))
    assert r.finished.wait(10)
    r.stop()
    size_live = rec.bytes_written()
    rec.stop()
    assert rec.error is None and not rec.gaps
    return r, rec, path, size_live


def _chunks(path, entity):
    return [c for c in RrdReader(path).stream().to_chunks() if str(c.entity_path) == entity and not c.is_static]


def test_every_row_every_signal_exact_timeline(session):
    r, rec, path, size_live = session
    assert size_live > 0 and rec.path == path
    assert {type(c) for _, c in r.log} == {SetParams, Pause, Resume, SetRate, Reset}
    for ent, names in recmod.GROUPS.items():
        chunks = _chunks(path, ent)
        batches = [c.to_record_batch() for c in chunks]
        ns = np.sort(np.concatenate([b.column("sim_time").to_numpy().astype(np.int64) for b in batches]))
        steps = ns // 1_000_000  # one timeline: the step is sim_time / dt (no "step" sequence since FORMAT 2)
        assert all("step" not in b.schema.names for b in batches)
        assert abs(ns.size - STEPS) <= 1, ent
        assert np.all(np.diff(ns) == 1_000_000), ent  # strictly increasing by exactly 1 ms, across both Resets
        assert np.array_equal(steps, np.arange(ns.size))
        width = {len(v) for b in batches for v in b.column("Scalars:scalars").to_pylist()}
        assert width == {len(names)}
    got = read_recording(path)
    assert got.signals.shape == (STEPS, len(NAMES)) and not got.gaps and got.has_footer
    assert np.array_equal(got.steps, np.arange(STEPS))
    ring = r.ring.read(0)[0]
    assert np.array_equal(got.signals[:, recmod.STORED], ring[:, recmod.STORED])  # bit-exact, the 14 stored
    exact = [NAMES.index(n) for n in ("t", "fp_md", "u_s", "v_s")]  # rebuilt from the params in force: exactly
    assert np.array_equal(got.signals[:, exact], ring[:, exact])
    assert np.max(np.abs(got.signals - ring)) <= 1e-9  # u_m, v_m through k_p xm_dot: to rounding
    # the scene is decimated to >= 30 Hz of sim time
    tool = np.sort(
        np.concatenate(
            [
                c.to_record_batch().column("sim_time").to_numpy().astype(np.int64) // 1_000_000
                for c in _chunks(path, "/scene/slave/tool")
            ]
        )
    )
    assert np.diff(tool).max() * r.dt <= 1 / 30


def test_parameter_events_and_initial_params(session):
    r, _, path, _ = session
    got = read_recording(path)
    assert got.initial_params == r.initial_params
    assert got.commands == r.log  # every command, with its step, decoded to equal dataclasses
    texts = [t for c in _chunks(path, "/events") for t in c.to_record_batch().column("TextLog:text").to_pylist()]
    texts = [t[0] if isinstance(t, list) else t for t in texts]
    assert len(texts) == len(r.log) and any("amplitude=2" in t for t in texts) and any("reset" in t for t in texts)


def test_blueprint_present(session):
    _, _, path, _ = session
    reader = RrdReader(path)
    (bp,) = reader.blueprints()
    ents = {str(c.entity_path) for c in reader.stream(store=bp).to_chunks()}
    assert "/viewport" in ents
    assert sum(e.startswith("/view/") and e.endswith("/ViewContents") for e in ents) == 8  # 5 plots, ghosts, 3-D, log
    assert read_recording(path).has_blueprint


def test_footer_and_verify(session):
    _, _, path, _ = session
    RrdReader(path).store()  # needs the footer
    exe = Path(sys.executable).with_name("rerun")
    if exe.exists():
        out = subprocess.run([str(exe), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr[-2000:]


def test_replay_reproduces_exactly(session):
    _, _, path, _ = session
    orig, new, p = replay_recording(path)
    assert orig.shape == new.shape == (STEPS, len(NAMES))
    assert np.max(np.abs(orig - new)) <= 1e-9
    assert p == Params()


def test_replay_with_wvt_differs_where_it_should(session, tmp_path, capsys):
    _, _, path, _ = session
    orig, new, p = replay_recording(path, {"structure": "wvt"})
    assert p.structure == "wvt"
    rec = read_recording(path)
    # the same operator input: identical t, and f_h too until the hand spring (which feels x_m) is switched on
    assert np.array_equal(orig[:, 0], new[:, 0])
    k_hand = next(at for at, c in rec.commands if isinstance(c, SetParams) and dict(c.changes).get("hand_k"))
    assert np.array_equal(orig[:k_hand, 1], new[:k_hand, 1]) and not np.array_equal(orig[:, 2], new[:, 2])
    a = recmod.session_figures(rec.initial_params, rec.commands, rec.steps, orig)
    b = recmod.session_figures(p, recmod.override_log(rec.commands, {"structure": "wvt"}), rec.steps, new)
    assert a["epochs"] == b["epochs"] == 3 and a["structure"] == "wvc" and b["structure"] == "wvt"
    # first epoch (up to the first Reset, the paper's k_p = k_f = 1): WVT's wave reflections spoil force tracking
    r1 = next(at for at, c in rec.commands if isinstance(c, Reset))
    a1 = recmod.session_figures(rec.initial_params, rec.commands, rec.steps[:r1], orig[:r1])
    b1 = recmod.session_figures(p, recmod.override_log(rec.commands, {"structure": "wvt"}), rec.steps[:r1], new[:r1])
    assert b1["rmse_force"] > 2 * a1["rmse_force"] and b1["rmse_velocity"] > 1.5 * a1["rmse_velocity"]
    assert b["channel_energy_min"] >= -1e-12 > a["channel_energy_min"]  # WVT is passive; WVC borrows from E'
    # the CLI, side by side and writing the re-run as a new recording with the same layout
    out = tmp_path / "wvt.rrd"
    assert cli_main(["replay", str(path), "--set", "structure=wvt", "--json", "--out", str(out)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["replayed"]["rmse_force"] == pytest.approx(b["rmse_force"])
    again = read_recording(out)
    assert again.initial_params.structure == "wvt" and again.signals.shape == orig.shape
    assert np.array_equal(again.signals[:, recmod.STORED], new[:, recmod.STORED])
    assert np.max(np.abs(again.signals - new)) <= 1e-9  # the derived waves to rounding
    assert cli_main(["replay", str(out)]) == 0  # the re-run replays exactly too
    assert "reproduces" in capsys.readouterr().out


def test_cli_replay_errors(session, tmp_path, capsys):
    _, _, path, _ = session
    assert cli_main(["replay", str(path), "--set", "structure=nope"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "structure" in err
    assert cli_main(["replay", str(tmp_path / "missing.rrd")]) == 2


# --- names, folders, disk ---------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", ["../x", "a/b", "a\\b", "..", "", ".hidden", "x/../../etc"])
def test_bad_names_refused(bad, tmp_path):
    with pytest.raises(ParamError, match="recording name"):
        recmod.check_name(bad)
    with pytest.raises(ParamError, match="recording name"):
        Recorder(Runner(Params()), name=bad, folder=tmp_path)


def test_default_name_and_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rec = Recorder(Runner(Params()))
    assert rec.path.parent == Path("recordings") and rec.path.name.startswith("session-") and rec.path.suffix == ".rrd"
    assert Recorder(Runner(Params()), name="lesson1", folder=tmp_path / "f").path == tmp_path / "f" / "lesson1.rrd"


def test_unwritable_folder_refused_runner_keeps_running(tmp_path):
    blocker = tmp_path / "afile"
    blocker.write_text("not a folder")
    r = Runner(Params(), rate=20.0, max_steps=3000)
    r.start()
    with pytest.raises(RecordingError, match="cannot create the recording folder"):
        Recorder(r, name="x", folder=blocker / "sub").start()
    with pytest.raises(RecordingError, match="not enough free disk space"):
        Recorder(r, tmp_path / "y.rrd", min_free_bytes=1 << 62).start()
    assert r.finished.wait(5) and r.steps == 3000


def test_disk_full_mid_recording_stops_cleanly(tmp_path, monkeypatch):
    r = Runner(Params(), rate=20.0, max_steps=6000)
    errors = []
    rec = Recorder(r, tmp_path / "full.rrd", on_error=errors.append, period_s=0.05)  # sends before the disk fills
    rec.free_check_s = 0.0
    rec.start()
    r.start()
    _wait_steps(r, 2000)
    monkeypatch.setattr(recmod.recorder, "free_bytes", lambda folder: 1000)  # what the recorder thread calls
    t_end = time.monotonic() + 5
    while rec.error is None and time.monotonic() < t_end:
        time.sleep(0.01)
    assert rec.error and "disk nearly full" in rec.error and errors == [rec.error]
    assert r.finished.wait(5) and r.steps == 6000  # the runner did not notice
    rec.stop()
    got = read_recording(rec.path)
    assert got.has_footer and 0 < got.steps.size < 6000 and not got.gaps


def test_lapped_ring_is_a_counted_gap(tmp_path, monkeypatch):
    r = Runner(Params(), rate=20.0, max_steps=4000, ring_capacity=256)
    rec = Recorder(r, tmp_path / "gap.rrd")
    monkeypatch.setattr(rec, "_wait_s", lambda: 0.05)  # far too slow for a 256-row ring at 20 kHz
    rec.start()
    r.start()
    assert r.finished.wait(5)
    r.stop()
    rec.stop()
    assert rec.gaps and rec.lost_rows() > 0
    got = read_recording(rec.path)
    assert sum(n for _, n in got.gaps) == rec.lost_rows() and got.steps.size + rec.lost_rows() == 4000
    orig, new, _ = replay_recording(got)
    assert np.max(np.abs(orig - new)) <= 1e-9  # the rows that are there still replay exactly


def test_commands_roundtrip():
    cmds = [
        SetParams((("amplitude", 0.1 + 0.2), ("structure", "wvt"), ("ideal_slave", True)), True),
        Pause(),
        Resume(),
        SetRate(0.3),
        Reset(),
        Reset(Params(k_p=2.0, k_f=2.0, delay_s=0.1 + 0.2)),
    ]
    for c in cmds:
        assert recmod.decode_command(json.loads(json.dumps(recmod.encode_command(c)))) == c


# --- signals --------------------------------------------------------------------------------------------

SCRIPT = textwrap.dedent(
    """
    import signal, sys, time
    from wvc_sim import Params
    from wvc_sim.realtime import Runner
    from wvc_sim.recording import Recorder
    signal.signal(signal.SIGTERM, lambda *a: sys.exit(143))   # SIGTERM -> SystemExit, as the app does
    signal.signal(signal.SIGINT, signal.default_int_handler)  # Ctrl-C as in a terminal: a job started in the
    # background by a non-interactive shell (`cmd &`) inherits SIGINT ignored, and the child then never stopped
    r = Runner(Params())
    rec = Recorder(r, sys.argv[1])
    rec.start(); r.start()
    try:
        while True:
            time.sleep(0.02)
            print("steps", r.steps, rec.on_disk, flush=True)
    finally:
        r.stop(); rec.stop()
        print("final", r.steps, rec.error, flush=True)
    """
)


def _spawn(tmp_path, tag):
    script = tmp_path / "rec_until_signal.py"
    script.write_text(SCRIPT)
    path = tmp_path / f"{tag}.rrd"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.Popen(
        [sys.executable, str(script), str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    return p, path


def _read_until(p, rows):
    """Read the child's lines until its recorder has ``rows`` rows on disk; that count (flushed before the signal)."""
    for line in p.stdout:
        if line.startswith("steps"):
            on_disk = int(line.split()[2])
            if on_disk >= rows:
                return on_disk
    raise AssertionError(p.stderr.read())


@pytest.mark.slow
def test_signals_leave_complete_or_readable_files(tmp_path):
    procs = {sig: _spawn(tmp_path, sig.name) for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL)}
    last = {}
    for sig, (p, _) in procs.items():
        last[sig] = _read_until(p, 1200)  # ~1.2 s of real time recorded and flushed
        p.send_signal(sig)
    for sig, (p, path) in procs.items():
        try:
            out, err = p.communicate(timeout=120)  # a hang guard: a stop takes ~1-3 s
        except subprocess.TimeoutExpired:
            for q, _ in procs.values():
                q.kill()
                q.wait(timeout=10)
            raise AssertionError(f"the child sent {sig.name} did not exit within 120 s") from None
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            got = read_recording(path)
        no_footer = [w for w in caught if "no footer" in str(w.message)]
        assert bool(no_footer) == (sig == signal.SIGKILL), (sig, [str(w.message) for w in caught])
        assert got.steps.size > 1000 and not got.gaps, sig
        assert np.array_equal(got.steps, np.arange(got.steps[0], got.end_step))
        orig, new, _ = replay_recording(got)
        assert np.max(np.abs(orig - new)) <= 1e-9
        if sig == signal.SIGKILL:
            assert p.returncode == -signal.SIGKILL
            assert got.end_step >= last[sig], (got.end_step, last[sig])  # what was flushed before the kill is kept
        else:
            final = [ln for ln in out.splitlines() if ln.startswith("final")]
            assert final and final[0].split()[2] == "None", (out, err)
            assert got.end_step == int(final[0].split()[1])  # every step up to the stop
            assert got.has_footer, sig
            RrdReader(path).store()


def test_the_recorded_scene_and_the_live_page_share_one_geometry():
    """The recording's tissue surface line is the live page's dent sheet through the tip (``wvc_sim.geometry``)."""
    from wvc_sim import geometry
    from wvc_sim.recording import scene

    n = geometry.N_SURFACE
    _, _, dent, _ = geometry.tissue_parts()
    line = dent.reshape(n, n, 3)[n // 2]  # x = 0, across y: under the tip
    assert np.allclose(line[:, 1], scene._SURF_Y) and np.allclose(-line[:, 2], scene._SURF_PROFILE, atol=1e-6)
    assert scene._SURF_PROFILE[n // 2] == 1.0 and scene._SURF_PROFILE[0] == 0.0  # full depth under the tip, 0 at edges


def test_stopped_is_set_only_once_the_file_is_closed(tmp_path):
    """``stopped`` says the file is complete: while ``stop`` is still closing it (another thread), the recorder
    no longer records, yet ``stopped`` stays False. (It was set before the last send, and a page test under load
    read the file without its footer.)"""
    import threading

    r = Runner(Params(), rate=20.0, max_steps=2000)
    rec = Recorder(r, tmp_path / "closing.rrd")
    rec.start()
    r.start()
    assert r.finished.wait(10)
    closing, release = threading.Event(), threading.Event()
    close = rec._writer.close

    def slow_close():
        closing.set()
        release.wait(10)
        return close()

    rec._writer.close = slow_close
    stopper = threading.Thread(target=rec.stop)
    stopper.start()
    assert closing.wait(10)
    assert not rec.recording and not rec.stopped
    release.set()
    stopper.join(10)
    assert rec.stopped and rec.error is None and read_recording(rec.path).has_footer
    r.stop()
