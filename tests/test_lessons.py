"""Lessons: the shipped files load, malformed ones are refused naming file, step and problem, the plan steps a
session through them, and each shipped lesson shows what its captions claim (offline, every step held exactly)."""

from __future__ import annotations

import functools
import re
from pathlib import Path

import numpy as np
import pytest

from wvc_sim.lessons import LessonRun, Played, lesson_names, load_lesson, play
from wvc_sim.params import ParamError, Params
from wvc_sim.realtime import GHOST_INDEX, GHOST_SLOT, Note, Pause, Reset, Resume, SetGhosts, SetParams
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


def test_the_plan_sends_the_caption_at_t_0_of_its_run_then_changes_and_advances_on_sim_time(tmp_path):
    L = load_lesson(write(tmp_path, GOOD))
    run, log = LessonRun(L), []
    cmds = run.start(Snap(Params()), 0)
    assert cmds[0] == Reset(L.params_at(0)) and cmds[1] == Note("caption", L.steps[0].text)  # the Reset opens the run
    assert cmds[2] == SetGhosts(("wvt",))
    applied(cmds, log, 100)
    assert run.tick(Snap(L.params_at(0), 100 + 1999, len(log)), log) == []  # 2 s = 2000 steps not yet run
    assert run.began == 100
    nxt = run.tick(Snap(L.params_at(0), 100 + 2000, len(log)), log)
    assert nxt[0] == Note("caption", L.steps[1].text)
    assert nxt[1] == SetParams((("reg_beta", 1.0),))  # mid-run: only the step's own changes
    applied(nxt, log, 2100)
    assert run.tick(Snap(L.params_at(1), 10**6, len(log)), log) == []  # a Next step waits for the presenter
    third = run.next(Snap(L.params_at(1), 10**6, len(log)), len(log))
    assert third[:2] == [Reset(L.params_at(2)), Note("caption", L.steps[2].text)] and isinstance(third[-1], Pause)
    applied(third, log, 10**6)
    assert run.tick(Snap(L.params_at(2), 10**6, len(log) - 1), log) == [] and run.began == 10**6
    assert run._log_pos == len(log)  # the step's last command: a snapshot that has it is fresh (not one past it)
    assert run.next(Snap(L.params_at(2)), 0) == [] and run.done


def test_back_restarts_the_previous_step_and_resume_follows_a_pause(tmp_path):
    L = load_lesson(write(tmp_path, GOOD))
    run = LessonRun(L)
    run.start(Snap(Params()), 0)
    run.next(Snap(L.params_at(0)), 0)
    back = run.back(Snap(L.params_at(1), paused=True), 0)
    assert run.index == 0
    assert back == [Reset(L.params_at(0)), Note("caption", L.steps[0].text), SetGhosts(("wvt",))]
    resumed = run.next(Snap(L.params_at(0), paused=True), 0)
    assert isinstance(resumed[-1], Resume)


def test_prepare_holds_step_one_paused_until_start_next_or_resume(tmp_path):
    L = load_lesson(write(tmp_path, GOOD))
    run, log = LessonRun(L), [(0, SetParams((("b", 30.0),)))]
    held = run.prepare(len(log))
    assert held == [Reset(L.params_at(0)), SetGhosts(("wvt",)), Pause()]  # no caption: the lesson has not begun
    assert run.waiting and run.index == -1 and run.step is None
    applied(held, log, 5)
    assert run.tick(Snap(L.params_at(0), 10**6, len(log), paused=True), log) == []  # waits, however long
    assert run.back(Snap(L.params_at(0), paused=True), len(log)) == [] and run.waiting
    log.append((5, Resume()))  # the Session folder's Resume: that is Start
    started = run.tick(Snap(L.params_at(0), 5, len(log)), log)
    assert started[:3] == [Reset(L.params_at(0)), Note("caption", L.steps[0].text), SetGhosts(("wvt",))]
    assert not run.waiting and run.index == 0
    again = LessonRun(L)
    applied(again.prepare(0), log := [], 0)
    assert again.next(Snap(L.params_at(0), paused=True), len(log))[1] == Note("caption", L.steps[0].text)  # Start
    assert not again.waiting and again.index == 0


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


HOLD_S = 8.0
"""A Next step's hold in these checks (``--next-after``'s default)."""


@functools.cache
def played(name: str, next_after: float = HOLD_S) -> tuple[Played, ...]:
    """The lesson played offline, as ``wvc-demo --headless --lesson`` plays it (``lessons.play``)."""
    return tuple(play(load_lesson(name), next_after))


def col(seg: Played, name: str) -> np.ndarray:
    return seg.rows[:, INDEX[name]]


def ghost(seg: Played, structure: str, name: str) -> np.ndarray:
    return seg.ghosts[:, GHOST_SLOT[structure] + GHOST_INDEX[name]]


def peak(x: np.ndarray) -> float:
    return float(np.abs(x).max())


def shifted_errors(xm_dot, xsd_dot, f_s, f_md, p: Params) -> tuple[float, float]:
    """RMS of the velocity error ẋ_sd(t) − k_p·ẋ_m(t − T) and the force error f_md(t) − f_s(t − T)."""
    ev = xsd_dot[p.n_fwd :] - p.k_p * xm_dot[: -p.n_fwd]
    ef = f_md[p.n_back :] - f_s[: -p.n_back]
    return float(np.sqrt(np.mean(ev**2))), float(np.sqrt(np.mean(ef**2)))


def errors(seg: Played, structure: str | None = None) -> tuple[float, float]:
    """The step's shifted errors (velocity, force), of the main lane or of a ghost."""
    get = (lambda n: col(seg, n)) if structure is None else (lambda n: ghost(seg, structure, n))
    return shifted_errors(get("xm_dot"), get("xsd_dot"), get("f_s"), get("f_md"), seg.params)


def says(seg: Played, *texts: str) -> None:
    """The step's caption states each text (so a check below is of what the class reads)."""
    flat = " ".join(seg.step.caption.split())
    for t in texts:
        assert t in flat, f"step {seg.step.title!r} no longer says {t!r}"


def test_play_runs_each_step_its_time_from_the_lessons_commands():
    L = load_lesson("b_wvc_reservoirs")
    s = played(L.name)
    assert [p.step for p in s] == list(L.steps)
    ran = [p.rows.shape[0] for p in s]
    assert [n for p, n in zip(s, ran) if not p.diverged] == [
        round((p.step.advance or HOLD_S) * 1000) for p in s if not p.diverged
    ]
    assert [n < round((p.step.advance or HOLD_S) * 1000) for p, n in zip(s, ran) if p.diverged] == [True]
    assert [p.params for p in s] == [L.params_at(i) for i in range(len(L.steps))]
    assert [p.start_s for p in s[:3]] == [0.0, 15.0, 23.0] and s[3].start_s == 0.0  # step 4 resets


@pytest.mark.parametrize("name", lesson_names())
def test_a_step_whose_run_stops_says_so_and_waits_for_next(name):
    """A step in which the run diverges (the demo stops it: the force limit, the energy or the growth rule) says
    that the demo stops it, and is a Next step: a timed step would wait anyway, its time never up."""
    for p in played(name, 30.0):
        if p.diverged and p.rows.shape[0]:  # stopped during this step
            says(p, "Press **Next**")
            text = " ".join(p.step.caption.split())
            assert "stops the run" in text or "stops itself" in text, f"{p.step.title!r} does not say the run stops"
            assert p.step.advance is None, f"{p.step.title!r} stops its run but is timed"


def test_the_captions_name_plots_and_tabs_that_exist():
    """Every **bold** name a caption calls a plot starts the title of a plot the panel shows for that step's
    structure (``plots.layout``), every one it calls a tab is one of the panel's tabs."""
    from wvc_demo.plots import PLOTS, layout

    ui = (Path(__file__).parents[1] / "app" / "ui.py").read_text()
    tabs = re.findall(r'add_tab\("([^"]+)"', ui)
    assert "Plots" in tabs
    named = {"plot": 0, "tab": 0}
    for n in lesson_names():
        L = load_lesson(n)
        for i, st in enumerate(L.steps):
            structure = L.params_at(i).structure
            titles = [p.title for p in (layout(name, structure) for name in PLOTS) if p is not None]
            text = " ".join(st.caption.split())
            for names, kind in re.findall(r"((?:\*\*[^*]+\*\*(?:, | and | or )?)+) (plot|tab)s?\b", text):
                for name in re.findall(r"\*\*([^*]+)\*\*", names):
                    named[kind] += 1
                    ok = any(t.startswith(name) for t in titles) if kind == "plot" else name in tabs
                    assert ok, f"{n}: step {st.title!r} names a {kind} {name!r} the panel does not have"
    assert named["plot"] >= 6 and named["tab"] >= 4  # the check saw the captions' names


def test_lesson_a_direct_makes_energy_the_wave_channel_stays_passive():
    s = played("a_delay_and_wave_variables")
    assert peak(col(s[0], "f_s")[-3000:]) > 1.5 * peak(col(s[0], "f_s")[:3000])  # "not settling, it is growing"
    assert col(s[1], "E_ch").min() < -10.0  # the channel generated energy
    assert peak(col(s[1], "f_s")) > 10 * peak(col(s[0], "f_s")[:2000])  # and it grows
    assert col(s[2], "E_ch").min() >= 0.0 and col(s[3], "E_ch").min() >= 0.0
    assert peak(col(s[2], "f_s")) < 2.0
    says(s[0], "`f_h = sin t`")
    assert (s[0].params.amplitude, s[0].params.omega, s[0].params.delay_s) == (1.0, 1.0, 0.2)
    says(s[2], "b = 40 N·s/m", "`E_ch(t) = ½ ∫_{t−T}^{t} (u_m² + v_s²) dτ ≥ 0` (Eq. 11)")
    p, dt = s[2].params, s[2].params.dt
    u2, v2 = (np.concatenate([[0.0], np.cumsum(col(s[2], n) ** 2)]) for n in ("u_m", "v_s"))
    for j in (5000, 10000, s[2].rows.shape[0] - 1):  # the channel holds exactly the waves in flight
        in_flight = 0.5 * dt * ((u2[j + 1] - u2[j + 1 - p.n_fwd]) + (v2[j + 1] - v2[j + 1 - p.n_back]))
        assert abs(col(s[2], "E_ch")[j] - in_flight) < 1e-12
    v, f = errors(s[3])  # "both carry a bias term"
    assert v > 0.1 * np.sqrt(np.mean(col(s[3], "xm_dot") ** 2)) * s[3].params.k_p
    assert f > 0.1 * np.sqrt(np.mean(col(s[3], "f_s") ** 2))
    says(s[4], "velocity about half", "force nearly 3×")
    v5, f5 = errors(s[4])
    assert 0.4 < v5 / v < 0.65 and 2.4 < f5 / f < 3.0


def test_lesson_a_direct_feedback_stops_at_the_force_limit_when_the_class_waits():
    s = played("a_delay_and_wave_variables", 30.0)  # the presenter waits on step 2
    says(s[1], "100 N safety limit (about t = 23 s)")
    assert s[1].diverged is not None and "safety limit 100 N" in s[1].diverged
    assert 22.0 < col(s[1], "t")[-1] < 24.0


def test_lesson_b_the_slave_reservoir_drains_and_the_gain_chokes_off():
    s = played("b_wvc_reservoirs")
    k = 1 - np.exp(-2.0)  # beta E' = 2
    says(s[0], "k = 0.865, ρ = 0.072, 14× less than WVT", "about 6× smaller in velocity and 13× in force")
    says(s[0], "α = 1, β = 0.2, E'_m(0) = E'_s(0) = 10 J")
    p = s[0].params
    assert (p.reg_alpha, p.reg_beta, p.E_m0, p.E_s0) == (1.0, 0.2, 10.0, 10.0)
    assert abs(col(s[0], "k_s")[-1] - k) < 0.01
    assert abs((1 - k) / (1 + k) - 0.072) < 0.001 and abs((1 + k) / (1 - k) - 14) < 0.5
    (v, f), (gv, gf) = errors(s[0]), errors(s[0], "wvt")
    assert 5.0 < gv / v < 7.5 and 11.0 < gf / f < 16.0
    says(s[2], "k ≈ 0.26", "ρ ≈ 0.59")
    assert col(s[2], "k_s").max() <= 0.3 + 1e-12  # alpha caps the gain
    assert abs(col(s[2], "k_s")[-1] - 0.26) < 0.01
    (v, f), (gv, gf) = errors(s[2]), errors(s[2], "wvt")
    assert v / gv > 0.5 and f / gf > 0.5  # toward the WVT ghost
    says(s[3], "`k ≈ 0.99995`")
    assert abs(col(s[3], "k_s")[0] - 0.99995) < 1e-5 and col(s[3], "k_m")[0] > 0.9999
    assert col(s[3], "E_s")[-1] < col(s[3], "E_s")[0] - 0.5  # "watch E'_s fall"
    assert peak(col(s[3], "f_s")[-3000:]) > 2 * peak(col(s[3], "f_s")[:3000])  # "grows again"


def test_lesson_b_unit_gain_wvc_makes_more_energy_than_allowed_and_is_stopped():
    s = played("b_wvc_reservoirs")
    seg = s[4]
    says(seg, "fallen to about 8 J", "`k_m` stays 1", "About 2 s into this step", "generated 11.1 J")
    says(seg, 'their "20 J" are 10 J', "The demo stops the run there")
    assert seg.diverged is not None and "more energy than the compensation was allowed: 11.1 J" in seg.diverged
    assert 1.5 < col(seg, "t")[-1] - seg.start_s < 2.5
    assert abs(col(seg, "E_s")[-1] - 8.0) < 0.3 and col(seg, "E_m")[-1] > col(seg, "E_m")[0] + 1.0  # pays, fills
    assert col(seg, "k_m").min() > 0.999
    since = np.vstack([s[3].rows, seg.rows])  # since the channel started (step 4's reset)
    held = since[0, INDEX["E_m"]] + since[0, INDEX["E_s"]]
    collected = sum(np.clip(np.diff(since[:, INDEX[k]]), 0, None).sum() for k in ("E_m", "E_s"))
    generated = since[0, INDEX["E_ch"]] - since[-1, INDEX["E_ch"]]
    assert held == 20.0 and abs(generated - 11.1) < 0.05
    assert generated > 0.5 * (held + collected)  # past the allowance: half the reservoirs' "J"
    assert 0.5 * (held + collected) > generated - 0.01  # only just: the step before the stop was within it


def test_lesson_b_a_large_allowance_is_direct_feedback_until_the_force_limit():
    seg = played("b_wvc_reservoirs", 30.0)[5]  # the presenter waits on the 500 J step
    says(seg, "at about t = 23 s as in lesson (a), with about 400 J still in `E'_s`")
    assert seg.diverged is not None and "safety limit 100 N" in seg.diverged
    assert 22.0 < col(seg, "t")[-1] < 24.0 and 380.0 < col(seg, "E_s")[-1] < 420.0


def test_lesson_b_empty_reservoirs_start_as_wvt_and_the_reservoirs_count_twice_the_energy():
    s = played("b_wvc_reservoirs")
    says(s[1], 'its "10 J" is 5 J')
    seg = s[6]
    assert col(seg, "k_s")[0] == 0.0 and col(seg, "E_ch").min() >= 0.0  # empty: WVT
    assert peak(col(seg, "x_s") - ghost(seg, "wvt", "x_s")) < 0.01 * peak(col(seg, "x_s"))  # follows the ghost
    absorbed = float(np.sum(col(seg, "f_s") * col(seg, "xsd_dot")) * seg.params.dt)  # the slave side's energy [J]
    gained = col(seg, "E_s")[-1] - col(seg, "E_s")[0]
    assert absorbed > 0 and abs(gained / absorbed - 2.0) < 0.03  # dE'_s/dt = 2 f_s ẋ_sd: twice the energy
    p, dt = seg.params, seg.params.dt
    u, v, n = col(seg, "u_m"), col(seg, "v_s"), p.n_fwd
    waves = float(np.sum(u[:-n] ** 2 - v[n:] ** 2) * dt)  # Eq. 23's integral, no ½
    assert abs(col(seg, "E_s")[-1] - col(seg, "E_s")[n] - waves) < 1e-9
    assert col(seg, "E_m").min() < 0.0 and col(seg, "k_m").max() == 0.0  # E'_m in debt, its gain stays 0


def test_lesson_c_only_the_product_sets_the_loop():
    from wvc_sim import run
    from wvc_sim.params import condition_notes

    L = load_lesson("c_scaling_microsurgery")
    s = played(L.name)
    xm = [peak(col(seg, "x_m")) if seg.rows.shape[0] else 0.0 for seg in s]
    says(s[0], "about half as far", "about twice the contact force")
    assert 0.4 < peak(col(s[0], "x_s")) / xm[0] < 0.55 and 1.8 < peak(col(s[0], "fp_md")) / peak(col(s[0], "f_s")) < 2.1
    says(s[1], "about 20× less than the hand", "about 20× the contact force", "exactly as with (0.5, 2)")
    assert (
        1 / 25 < peak(col(s[1], "x_s")) / xm[1] < 1 / 18 and 18 < peak(col(s[1], "fp_md")) / peak(col(s[1], "f_s")) < 21
    )
    assert abs(xm[1] / xm[0] - 1) < 0.01 and abs(xm[4] / xm[0] - 1) < 0.01  # k_p k_f = 1 three ways
    says(s[2], "more than 50× as far", "from 10 J to about 3 J", "at about t = 3.3 s", "the demo stops the run")
    assert xm[2] > 50 * xm[0]  # k_p k_f = 4 (k_f >= k_p holds) swings far
    assert abs(col(s[2], "E_m")[-1] - 3.0) < 0.3 and s[2].params.k_f >= s[2].params.k_p
    assert s[2].diverged is not None and "more energy than the compensation was allowed" in s[2].diverged
    assert abs(col(s[2], "t")[-1] - 3.3) < 0.2
    says(s[3], "the last step met it and still went unstable")
    assert s[3].rows.shape[0] == 0 and s[3].diverged  # step 4 changes nothing: the run stays stopped
    assert [seg.diverged for k, seg in enumerate(s) if k != 2 and k != 3] == [None] * 4
    says(s[4], "to a few µm", "exactly in WVT", "the panel warns: Eq. 33 fails")
    assert peak(col(s[4], "x_m") - col(s[0], "x_m")) < 5e-6
    wvt = [run(L.params_at(i).replace(structure="wvt", duration_s=12.0)) for i in (0, 4)]
    assert np.array_equal(wvt[0]["x_m"], wvt[1]["x_m"])
    assert any(n.startswith("warning") and "(Eq. 33) fails" in n for n in condition_notes(s[4].params))
    assert abs(peak(col(s[4], "x_s")) / peak(col(s[0], "x_s")) - 4.0) < 0.05


def test_lesson_c_the_felt_impedance_under_wvc_is_measured_off_eq_41():
    from wvc_sim.impedance import SWEEP_DEFAULT, agreement, check_sweep, felt_impedance

    L = load_lesson("c_scaling_microsurgery")
    says(played(L.name)[1], "Eq. 41) is the relation for direct feedback with an ideal slave", "up to 34 % and 24°")
    w, settle = check_sweep(**SWEEP_DEFAULT)  # the Analysis tab's sweep
    z = [felt_impedance(L.params_at(i), w, settle_s=settle, min_periods=2) for i in (0, 1)]
    for r in z:
        a = agreement(r["Z_measured"], r["Z_theory"])
        assert r["params"].structure == "wvc" and not r["params"].ideal_slave
        assert 0.32 < a["max_abs_mag_err"] < 0.36 and 22.0 < a["max_abs_phase_deg"] < 26.0
    assert np.max(np.abs(z[1]["Z_measured"] / z[0]["Z_measured"] - 1)) < 0.01  # the same for both pairs


def test_lesson_c_the_hand_feels_about_kp_kf_times_the_tissue():
    from wvc_sim import run

    seg = played("c_scaling_microsurgery")[5]
    says(seg, "about 91 N/m against the tissue's 100 N/m", "half as stiff", "k_f = 8 does not feel 4× stiffer")

    def felt(p) -> tuple[float, float, float]:  # settled f'_md/x_m, tissue f_s/x_s, largest |x_m|
        r = run(p.replace(duration_s=12.0))
        return r["fp_md"][-1] / r["x_m"][-1], r["f_s"][-1] / r["x_s"][-1], float(np.abs(r["x_m"]).max())

    says(seg, "about `k_p` times the hand's travel")
    assert 0.4 < col(seg, "x_s")[-1] / col(seg, "x_m")[-1] < 0.5
    felt2, tissue, _ = felt(seg.params)
    assert abs(felt2 - 91.0) < 1.5 and abs(tissue - 100.0) < 1.0
    assert abs(col(seg, "fp_md")[-1] / col(seg, "x_m")[-1] - felt2) < 0.5  # the lesson's own step settles there
    assert abs(felt(seg.params.replace(k_f=1.0))[0] / felt2 - 0.5) < 0.02
    says(seg, "until the demo stops the run")
    assert felt(seg.params.replace(k_f=8.0))[2] > 10 * seg.params.hand_x  # swings, far past the hand's target
    assert run(seg.params.replace(k_f=8.0, duration_s=12.0)).diverged is not None  # and is stopped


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
    err = capsys.readouterr().err.splitlines()
    assert "no such file" in err[0] and "not an .rrd file" in err[1]
    assert len(err) == 2 and all("allowed an existing .rrd recording" in line for line in err)
