"""Side by side, live (issue 5 item 1): ghost lanes in lockstep with the main lane on the same input.

A ghost is an extra lane of the same runner with its own structure (``realtime.ghost_params``); adding and
removing ghosts is a logged command, so a session with ghosts replays exactly, recording included."""

from __future__ import annotations

import time

import numpy as np
import pytest

from wvc_sim import Params, run
from wvc_sim.params import STRUCTURES, ParamError
from wvc_sim.realtime import (
    GHOST_K,
    GHOST_SIGNALS,
    GHOST_SLOT,
    Reset,
    Runner,
    SetGhosts,
    ghost_params,
    replay,
    replay_session,
    set_ghosts_command,
)
from wvc_sim.realtime.process_runner import ProcessRunner
from wvc_sim.signals import INDEX

P = Params(structure="wvc", k_p=0.5, k_f=2.0)
COLS = [INDEX[n] for n in GHOST_SIGNALS]


def fast_runner(p: Params, steps: int, hooks=None) -> Runner:
    """A Runner on a fake clock (as fast as the CPU allows); ``hooks`` {fake time: fn(runner)}."""
    state = {"t": 0.0}
    hooks = dict(hooks or {})

    def sleep(s):
        state["t"] += max(s, 0.0)
        for at in [a for a in hooks if state["t"] >= a]:
            hooks.pop(at)(r)

    r = Runner(p, clock=lambda: state["t"], sleep=sleep, cpu_clock=lambda: 0.0, max_steps=steps)
    return r


def slot(g: np.ndarray, s: str) -> np.ndarray:
    return g[:, GHOST_SLOT[s] : GHOST_SLOT[s] + GHOST_K]


def test_lockstep_ghosts_equal_separate_single_runs():
    """All seven structures beside the main lane from step 0, no other command: each ghost's signals are
    exactly a single run of its own parameters (bate2011 at the paper's b = 600)."""
    steps = 6000
    r = fast_runner(P, steps)
    r.submit(set_ghosts_command(STRUCTURES))
    r.run()
    assert r.steps == steps and r.ghost_ring.count == steps
    main, _ = r.ring.read(0)
    np.testing.assert_array_equal(main, run(P.replace(duration_s=steps * P.dt)).data)
    g, first = r.ghost_ring.read(0)
    assert first == 0
    assert ghost_params(P, "bate2011").b == 600.0 and ghost_params(P, "wvt").b == P.b
    for s in STRUCTURES:
        ref = run(ghost_params(P, s).replace(duration_s=steps * P.dt))
        n = ref.steps
        np.testing.assert_allclose(slot(g, s)[:n], ref.data[:, COLS], rtol=0, atol=1e-12, err_msg=s)
        if ref.diverged:
            assert np.isnan(slot(g, s)[n:]).all()
    assert [s for s, _ in r.snapshot.ghosts] == list(STRUCTURES)


def test_ghost_add_remove_are_logged_commands_and_replay_exactly():
    hooks = {
        0.5: lambda r: r.set_ghosts(["wvt", "tdpa"]),
        1.2: lambda r: r.set_params(k_p=0.3, amplitude=2.0),
        1.8: lambda r: r.set_ghosts(["tdpa", "direct"]),  # wvt goes, direct comes (a copy of the main lane)
        2.4: lambda r: r.submit(Reset()),
        2.9: lambda r: r.set_params(delay_s=0.1),
        3.3: lambda r: r.set_ghosts([]),
    }
    r = fast_runner(P, 4000, hooks)
    r.run()
    kinds = [type(c).__name__ for _, c in r.log]
    assert kinds.count("SetGhosts") == 3
    assert [c.structures for _, c in r.log if isinstance(c, SetGhosts)] == [("wvt", "tdpa"), ("direct", "tdpa"), ()]
    main, _ = r.ring.read(0)
    g, _ = r.ghost_ring.read(0)
    m2, g2 = replay_session(r.initial_params, r.log, r.steps)
    np.testing.assert_array_equal(main, m2)
    np.testing.assert_array_equal(g, g2)  # NaN where no ghost: equal_nan is the default here
    np.testing.assert_array_equal(main, replay(r.initial_params, r.log, r.steps))
    at = {c.structures: s for s, c in r.log if isinstance(c, SetGhosts)}
    wvt = slot(g, "wvt")
    assert (
        np.isnan(wvt[: at[("wvt", "tdpa")]]).all()
        and np.isfinite(wvt[at[("wvt", "tdpa")] : at[("direct", "tdpa")]]).all()
    )
    assert np.isnan(wvt[at[("direct", "tdpa")] :]).all()
    # A ghost added mid-run starts from the main lane's plant state (a structure switch of a copy).
    k = at[("direct", "tdpa")]
    assert slot(g, "direct")[k, GHOST_SIGNALS.index("x_s")] == pytest.approx(main[k - 1, INDEX["x_s"]], abs=1e-4)
    assert np.isnan(g[at[()] :]).all()


def test_a_diverging_ghost_freezes_and_the_main_lane_goes_on():
    """Direct feedback at T = 200 ms diverges (force limit 5 N here) while WVC, the main lane, stays stable."""
    p = P.replace(force_limit=5.0)
    r = fast_runner(p, 40000)
    r.submit(set_ghosts_command(["direct", "wvt"]))
    r.run()
    assert r.steps == 40000 and not r.snapshot.paused and r.snapshot.diverged is None
    state = dict(r.snapshot.ghosts)
    assert state["direct"] is not None and state["wvt"] is None
    g, _ = r.ghost_ring.read(0)
    d = slot(g, "direct")
    ok = np.isfinite(d).all(axis=1)
    last = int(np.nonzero(ok)[0][-1])
    assert 1000 < last < 39000 and not ok[last + 1 :].any()  # frozen: nothing after the diverging step
    assert np.isfinite(slot(g, "wvt")).all()
    ref = run(ghost_params(p, "direct").replace(duration_s=40.0))
    assert ref.diverged and ref.steps == last + 1
    # Reset revives it.
    r.ghosts.apply(r.lane, Reset())
    assert dict(r.ghosts.state())["direct"] is None and r.ghosts.lanes["direct"].k == 0


def test_bad_ghost_names_are_refused():
    with pytest.raises(ParamError, match="ghost structure 'kawashima' refused"):
        set_ghosts_command(["wvt", "kawashima"])
    assert set_ghosts_command(["tdpa", "wvt", "wvt"]).structures == ("wvt", "tdpa")


def test_process_runner_shares_the_ghost_ring():
    r = ProcessRunner(P, rate=10.0, max_steps=3000)
    try:
        r.set_ghosts(["wvt", "bate2011"])
        r.start()
        assert r.finished.wait(30)
        r.stop()
        main, _ = r.ring.read(0)
        g, _ = r.ghost_ring.read(0)
        m2, g2 = replay_session(r.initial_params, r.log, 3000)
        np.testing.assert_array_equal(main, m2)
        np.testing.assert_array_equal(g, g2)
        at = next(k for k, c in r.log if isinstance(c, SetGhosts))  # the first wake or so
        assert (
            at < 100
            and np.isfinite(slot(g, "bate2011")[at:]).all()
            and [s for s, _ in r.snapshot.ghosts] == ["wvt", "bate2011"]
        )
        assert "sim_cpu_percent" in r.stats()
    finally:
        r.close()


def test_recording_carries_the_ghosts_and_replays_them(tmp_path):
    pytest.importorskip("rerun")
    from wvc_sim.recording import Recorder, read_recording, replay_recording

    r = Runner(P, rate=20.0, max_steps=6000)
    rec = Recorder(r, tmp_path / "ghosts.rrd", period_s=0.05)
    rec.start()
    r.set_ghosts(["wvt", "ye2009_force"])
    r.start()
    t_end = time.monotonic() + 20
    while r.steps < 2500 and time.monotonic() < t_end:
        time.sleep(0.005)
    r.set_ghosts(["ye2009_force", "tdpa"])
    r.set_params(k_f=3.0)
    assert r.finished.wait(20)
    r.stop()
    rec.stop()
    back = read_recording(rec.path)
    assert set(back.ghosts) == {"wvt", "ye2009_force", "tdpa"}
    assert back.ghosts["ye2009_force"][0].size == 6000
    orig, again, _, ghosts = replay_recording(back, ghosts=True)
    np.testing.assert_allclose(again, orig, rtol=0, atol=1e-9)
    for s, (a, b) in ghosts.items():
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-9, err_msg=s)
    assert any(type(c).__name__ == "SetGhosts" for _, c in back.commands)
    # ``wvc-sim replay --out`` writes the re-run's ghosts too: read back, they are the recorded ones.
    from wvc_sim.cli import main as cli_main

    out = tmp_path / "again.rrd"
    assert cli_main(["replay", str(rec.path), "--json", "--out", str(out)]) == 0
    copy = read_recording(out)
    assert set(copy.ghosts) == set(back.ghosts)
    for s, (st, va) in back.ghosts.items():
        np.testing.assert_array_equal(copy.ghosts[s][0], st, err_msg=s)
        np.testing.assert_allclose(copy.ghosts[s][1], va, rtol=0, atol=1e-9, err_msg=s)
