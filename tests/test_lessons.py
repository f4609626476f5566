"""Lessons: the shipped files load, malformed ones are refused naming file, step and problem, the plan steps a
session through them, and each shipped lesson shows what its captions claim (offline, every step held exactly)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from wvc_sim.lessons import LessonRun, lesson_names, load_lesson, plan_log
from wvc_sim.params import ParamError, Params
from wvc_sim.realtime import Note, Pause, Reset, Resume, SetGhosts, SetParams, replay_session
from wvc_sim.signals import INDEX

GOOD = """
title = "t"
preset = "paper_fig14_wvc"
[params]
delay_s = 0.1
[[step]]
title = "one"
caption = "first"
ghosts = ["wvt"]
advance = 2
[[step]]
title = "two"
caption = "second"
set = { reg_beta = 1 }
advance = "next"
[[step]]
title = "three"
caption = "third"
reset = true
set = { k_p = 0.5, k_f = 2.0 }
pause = true
advance = "next"
"""


def write(tmp_path, text: str, name: str = "mine.toml"):
    f = tmp_path / name
    f.write_text(text)
    return str(f)


def test_shipped_lessons_load():
    names = lesson_names()
    assert len(names) >= 3
    for n in names:
        L = load_lesson(n)
        assert L.title and len(L.steps) >= 3
        assert all(s.caption and s.title for s in L.steps)


def test_a_file_lesson_parses_with_cumulative_parameters(tmp_path):
    L = load_lesson(write(tmp_path, GOOD))
    assert L.name == "mine" and [s.title for s in L.steps] == ["one", "two", "three"]
    assert L.params.structure == "wvc" and L.params.delay_s == 0.1
    assert L.steps[0].advance == 2.0 and L.steps[1].advance is None
    assert L.params_at(1).reg_beta == 1.0 and L.params_at(0).reg_beta == 0.2
    assert L.params_at(2).k_p == 0.5 and L.params_at(2).reg_beta == 1.0
    assert L.ghosts_at(2) == ("wvt",)
    assert L.sim_seconds(5.0) == 12.0


@pytest.mark.parametrize(
    ("change", "problem"),
    [
        (("advance = 2", "advance = -1"), "step 1: advance=-1 refused"),
        (("advance = 2", 'advance = "later"'), "step 1: advance='later' refused"),
        (('caption = "second"\n', ""), "step 2: 'caption' must be a non-empty string"),
        (("reg_beta = 1 }", "reg_beta = 5000 }"), "step 2: set: reg_beta=5000.0 refused: allowed [0, 1000]"),
        (("reg_beta = 1 }", "nope = 1 }"), "step 2: set: unknown field 'nope'"),
        (('ghosts = ["wvt"]', 'ghosts = ["kawashima2009"]'), "step 1: ghost structure 'kawashima2009' refused"),
        (('pause = true\nadvance = "next"', "pause = true\nadvance = 3"), "step 3: pause with advance=3 s never"),
        (("reset = true", "reset = 1"), "step 3: reset=1 refused: allowed true|false"),
        (('title = "two"', 'title = "two"\ncolour = "red"'), "step 2: unknown key 'colour'"),
        (("delay_s = 0.1", "delay_s = 9"), "delay_s=9.0 refused: allowed [0, 5] s"),
        (('preset = "paper_fig14_wvc"', 'preset = "nothing_like_it"'), "unknown preset 'nothing_like_it'"),
        (('title = "t"', 'title = "t"\nauthor = "me"'), "unknown top-level key 'author'"),
        (('caption = "first"', 'caption = "first'), "TOML syntax error"),
    ],
)
def test_malformed_lessons_are_refused_naming_file_step_and_problem(tmp_path, change, problem):
    path = write(tmp_path, GOOD.replace(*change, 1))
    with pytest.raises(ParamError) as e:
        load_lesson(path)
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith(f"lesson file {path!r}: "), msg
    assert problem in msg, msg


def test_no_steps_missing_file_and_unknown_name_are_refused(tmp_path):
    with pytest.raises(ParamError, match="no steps"):
        load_lesson(write(tmp_path, 'title = "t"\n'))
    with pytest.raises(ParamError, match="no such file"):
        load_lesson(str(tmp_path / "gone.toml"))
    with pytest.raises(ParamError, match="unknown lesson 'gone'"):
        load_lesson("gone")


class Snap:
    def __init__(self, params, steps=0, n_commands=0, paused=False, diverged=None):
        self.params, self.steps, self.n_commands, self.paused, self.diverged = (
            params,
            steps,
            n_commands,
            paused,
            diverged,
        )


def applied(run_cmds, log, at):
    """Append the commands as the runner logs them (at step ``at``)."""
    log.extend((at, c) for c in run_cmds)


def test_the_plan_sends_caption_first_then_changes_and_advances_on_sim_time(tmp_path):
    L = load_lesson(write(tmp_path, GOOD))
    run, log = LessonRun(L), []
    cmds = run.start(Snap(Params()), 0)
    assert cmds[0] == Note("caption", L.steps[0].text)
    assert cmds[1] == Reset(L.params_at(0)) and cmds[2] == SetGhosts(("wvt",))
    applied(cmds, log, 100)
    assert run.tick(Snap(L.params_at(0), 100 + 1999, len(log)), log) == []  # 2 s = 2000 steps not yet run
    assert run.began == 100
    nxt = run.tick(Snap(L.params_at(0), 100 + 2000, len(log)), log)
    assert nxt[0] == Note("caption", L.steps[1].text)
    assert nxt[1] == SetParams((("reg_beta", 1.0),))  # mid-run: only the step's own changes
    applied(nxt, log, 2100)
    assert run.tick(Snap(L.params_at(1), 10**6, len(log)), log) == []  # a Next step waits for the presenter
    third = run.next(Snap(L.params_at(1), 10**6, len(log)), len(log))
    assert third[1] == Reset(L.params_at(2)) and isinstance(third[-1], Pause)
    assert run.next(Snap(L.params_at(2)), 0) == [] and run.done


def test_back_restarts_the_previous_step_and_resume_follows_a_pause(tmp_path):
    L = load_lesson(write(tmp_path, GOOD))
    run = LessonRun(L)
    run.start(Snap(Params()), 0)
    run.next(Snap(L.params_at(0)), 0)
    back = run.back(Snap(L.params_at(1), paused=True), 0)
    assert run.index == 0
    assert back == [Note("caption", L.steps[0].text), Reset(L.params_at(0)), SetGhosts(("wvt",))]
    resumed = run.next(Snap(L.params_at(0), paused=True), 0)
    assert isinstance(resumed[-1], Resume)


def test_with_next_after_a_headless_run_holds_next_steps_and_skips_a_stopped_sim(tmp_path):
    L = load_lesson(write(tmp_path, GOOD))
    run, log = LessonRun(L, next_after=3.0), []
    applied(run.start(Snap(Params()), 0), log, 0)
    applied(run.tick(Snap(L.params_at(0), 2000, len(log)), log), log, 2000)
    assert run.index == 1
    assert run.tick(Snap(L.params_at(1), 4999, len(log)), log) == []
    stale = Snap(L.params_at(1), 2000, len(log) - 1, diverged="boom")  # older than the step's commands
    assert run.tick(stale, log) == []
    applied(run.tick(Snap(L.params_at(1), 5000, len(log)), log), log, 5000)
    assert run.index == 2
    run.tick(Snap(L.params_at(2), 5000, len(log), paused=True), log)  # the pause step: nobody resumes it
    assert run.done


def outcome(name: str) -> list[np.ndarray]:
    """Each step's rows of the lesson run offline (Next steps held 8 s)."""
    p, log, steps = plan_log(load_lesson(name), 8.0)
    rows = replay_session(p, log, steps)[0]
    cuts = [at for at, c in log if isinstance(c, Note)] + [steps]
    return [rows[a:b] for a, b in itertools.pairwise(cuts)]


def col(seg, name):
    return seg[:, INDEX[name]]


def test_lesson_a_direct_makes_energy_the_wave_channel_stays_passive():
    s = outcome("a_delay_and_wave_variables")
    assert col(s[1], "E_ch").min() < -10.0  # the channel generated energy
    assert np.abs(col(s[1], "f_s")).max() > 10 * np.abs(col(s[0], "f_s")[:2000]).max()  # and it grows
    assert col(s[2], "E_ch").min() >= 0.0 and col(s[3], "E_ch").min() >= 0.0
    assert np.abs(col(s[2], "f_s")).max() < 2.0


def test_lesson_b_the_slave_reservoir_drains_and_the_gain_chokes_off():
    s = outcome("b_wvc_reservoirs")
    assert abs(col(s[0], "k_s")[-1] - (1 - np.exp(-2.0))) < 0.01  # beta E' = 2
    assert col(s[2], "k_s").max() <= 0.3 + 1e-12  # alpha caps the gain
    assert col(s[3], "k_s")[0] > 0.9999
    assert col(s[4], "E_s")[-1] < 1.0 and col(s[4], "k_s")[-1] < 0.5  # drained, choked off
    assert col(s[6], "k_s")[0] == 0.0 and col(s[6], "E_ch").min() >= 0.0  # empty: WVT


def test_lesson_c_only_the_product_sets_the_loop():
    s = outcome("c_scaling_microsurgery")
    xm = [np.abs(col(seg, "x_m")).max() for seg in s]
    assert abs(xm[1] / xm[0] - 1) < 0.01 and abs(xm[4] / xm[0] - 1) < 0.01  # k_p k_f = 1 three ways
    assert xm[2] > 10 * xm[0]  # k_p k_f = 4 (k_f >= k_p holds) swings far
    assert abs(np.abs(col(s[4], "x_s")).max() / np.abs(col(s[0], "x_s")).max() - 4.0) < 0.05


def test_wvc_demo_refuses_a_malformed_lesson_before_starting(tmp_path, capsys):
    from wvc_demo.main import main

    bad = write(tmp_path, GOOD.replace("advance = 2", "advance = 0", 1))
    assert main(["--headless", "--port", "0", "--lesson", bad]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("wvc-demo: --lesson refused: lesson file") and "step 1: advance=0 refused" in err


def test_wvc_sim_view_refuses_what_is_not_a_recording(tmp_path, capsys):
    from wvc_sim.cli import main as cli

    assert cli(["view", str(tmp_path / "missing.rrd"), "--no-open"]) == 2
    assert cli(["view", write(tmp_path, GOOD), "--no-open"]) == 2
    assert capsys.readouterr().err.count("not an existing .rrd file") == 2
