"""When a run counts as unstable (wvc_sim.stability, docs/passivity.md): energy beyond the reservoirs' allowance and a
growing oscillation stop a run in every path (single, batch, the live runner), and the paper's set-ups never do."""

from __future__ import annotations

import numpy as np
import pytest

from wvc_sim import Params, explain, run, run_batch, stability
from wvc_sim.paper import RUNS, params_for
from wvc_sim.presets import make_params, preset_names
from wvc_sim.realtime import Runner
from wvc_sim.signals import Row
from wvc_sim.simulate import Lane, run_streaming

DEMO = Params(structure="wvc", k_p=0.5, k_f=2.0)
"""The demo's set-up (``wvc_demo.main.DEFAULT``; checked in ``test_the_demo_default_is_the_set_up_tested_here``)."""
ENERGY = "generated more energy than the compensation was allowed"
GROWTH = "the oscillation grows"
LIMIT = "passed the safety limit"


def test_the_demo_default_is_the_set_up_tested_here():
    from wvc_demo.main import DEFAULT

    assert DEFAULT == DEMO


@pytest.mark.parametrize(
    "name,changes,at_most_s",
    [
        ("loop gain k_p k_f = 4.65", dict(k_p=1.0, k_f=4.65), 4.0),
        ("beta = 1, a 4 N push (the hand force slider)", dict(reg_beta=1.0, f_bias=4.0), 10.0),
        ("beta = 1, a 4 N sinusoid", dict(reg_beta=1.0, amplitude=4.0), 15.0),
        ("T = 400 ms", dict(delay_s=0.4), 15.0),
    ],
)
def test_energy_beyond_the_allowance_is_unstable(name, changes, at_most_s):
    """The issue's cases: stable by the force limit (peaks 28-52 N, < 100 N) while the channel generates 36-636 J.
    They stop once the channel has generated more than 1/2 (E'_m(0) + E'_s(0) + C), in every path."""
    p = DEMO.replace(**changes)
    tr = run(p)
    assert tr.diverged is not None and ENERGY in tr.diverged, name
    assert tr.steps * p.dt <= at_most_s
    assert tr.metrics["peak_contact_force"] < p.force_limit  # the force limit alone never stopped it
    e_m, e_s = tr["E_m"], tr["E_s"]
    collected = np.cumsum(np.maximum(np.diff(e_m, prepend=p.E_m0), 0) + np.maximum(np.diff(e_s, prepend=p.E_s0), 0))
    over = -tr["E_ch"] - 0.5 * (p.E_m0 + p.E_s0 + collected)  # generated beyond the allowance, from the trace
    assert over[-1] > stability.E_TOL and np.all(over[:-1] <= stability.E_TOL + 1e-9)  # there, not a step earlier
    res = run_batch([p, DEMO.replace(duration_s=p.duration_s)])
    assert list(res.diverged_step) == [tr.steps - 1, -1]
    m, why = run_streaming(p)
    assert why == tr.diverged and m["steps"] == tr.steps


def test_a_growing_oscillation_is_unstable_before_the_force_limit():
    """WVT with a small b against the PD slave (docs/passivity.md: its port is active near 30 Hz): E_ch stays >= 0,
    so no energy rule can see it; its envelope grows x1.5 per 0.8 s and it stops there, not at 100 N."""
    p = Params(structure="wvt", b=1.0)
    tr = run(p)
    assert tr.diverged is not None and GROWTH in tr.diverged
    assert tr.metrics["peak_contact_force"] < 20.0 and tr.metrics["energy_generated"] == 0.0
    assert run_batch([p]).diverged_step[0] == tr.steps - 1


def every_setup_of_the_paper():
    for name in preset_names():
        yield f"preset {name}", make_params(name)
    for spec in RUNS:
        yield f"paper {spec.key}", params_for(spec)


STOP_AT_THE_LIMIT = {"preset paper_fig12_direct", "preset experiment_wvc_500J", "paper fig12_direct"}
"""The set-ups that diverge by the force limit, as they did before the energy and growth rules."""
GROW_PAST_THEIR_LENGTH = {"preset paper_s53_contact_wvt"}
"""Stable over their own length, unstable in this model beyond it: WVT at the experiment's b = 1.2 with the model's PD
slave (Eq. 44) in contact grows from the start and passes the force limit at t = 43 s (docs/device.md)."""


@pytest.mark.parametrize("duration_s", [None, 400.0])
def test_no_paper_setup_false_alarms(duration_s):
    """Every preset and every run of the paper's study, at its own length and over 400 s: stable, or (direct
    feedback, the 500 J experiment) stopped by the force limit at the same step as before."""
    for name, p in every_setup_of_the_paper():
        if duration_s is not None:
            p = p.replace(duration_s=duration_s)
        m, why = run_streaming(p)
        if name in STOP_AT_THE_LIMIT:
            assert why is not None and LIMIT in why, name
            assert m["steps"] == 22828, name  # t = 22.83 s, as before
        elif name in GROW_PAST_THEIR_LENGTH and duration_s is not None:
            assert why is not None and LIMIT in why and 40.0 < m["steps"] * p.dt < 50.0, (name, why)
        else:
            assert why is None, (name, why)


@pytest.mark.parametrize("structure", ["wvt", "wvc", "tdpa", "bate2011"])
def test_the_operators_own_ramps_are_not_growth(structure):
    """A slow sinusoid from rest (a linear ramp over many windows), a step push and a hand pulling the master: the
    force rises, by (k+1)/k a window at most, and the growth rule never fires."""
    for changes in (
        dict(amplitude=50.0, omega=0.1),
        dict(amplitude=10.0, omega=0.05),
        dict(amplitude=0.0, f_bias=5.0),
        dict(amplitude=0.0, hand_k=200.0, hand_b=5.0, hand_x=0.05),
    ):
        p = Params(structure=structure, duration_s=40.0, **changes)
        assert run(p).diverged is None, changes


def rows(fs, e_ch=0.0, e_m=10.0, e_s=10.0):
    return [Row(*([0.0] * 10), f, *([0.0] * 4), e_m, e_s, 0.0, 0.0, e_ch) for f in fs]


def test_the_plain_rule_counts_growth_over_successive_windows():
    """``stability.step`` alone: an envelope growing x1.5 a window stops at the end of the 4th growing window; one
    growing x1.3, a linear ramp and growth below the floor never do."""
    limit, n = 100.0, 10

    def first_stop(envelope):
        w = stability.start(0.0, 0.0, 0.0, np.inf, float(n))
        for k, r in enumerate(rows(np.repeat(envelope, n) * np.tile(np.sin(np.arange(n) + 0.5), len(envelope)))):
            w, code = stability.step(w, r, limit)
            if code:
                return code, k
        return None

    assert first_stop(1.0 * 1.5 ** np.arange(8)) == (stability.GROWN, 5 * n - 1)
    assert first_stop(1.0 * 1.3 ** np.arange(12)) is None
    assert first_stop(0.5 * np.arange(1, 30)) is None  # (k+1)/k
    assert first_stop(1e-4 * 2.0 ** np.arange(9)) is None  # below GROWTH_FLOOR x limit = 0.1 N throughout


def test_the_plain_rule_holds_the_channel_to_what_the_reservoirs_held_and_collected():
    w = stability.start(0.0, 10.0, 10.0, stability.allowance("wvc", 10.0, 10.0), 500.0)
    w, code = stability.step(w, rows([1.0], e_ch=-10.0, e_m=9.0, e_s=12.0)[0], 100.0)  # collected 2 J: allowed 11 J
    assert code == stability.OK and stability.allowed(w) == 11.0
    w, code = stability.step(w, rows([1.0], e_ch=-11.0005, e_m=9.0, e_s=12.0)[0], 100.0)
    assert code == stability.OK  # within the tolerance
    w, code = stability.step(w, rows([1.0], e_ch=-11.002, e_m=9.0, e_s=12.0)[0], 100.0)
    assert code == stability.ENERGY and stability.generated(w, -11.002) == 11.002
    assert ENERGY in stability.reason(code, w, 1.0, 0.0, -11.002, 100.0, 1e-3)
    no = stability.start(0.0, 10.0, 10.0, stability.allowance("direct", 10.0, 10.0), 500.0)  # no reservoirs
    assert stability.step(no, rows([1.0], e_ch=-1e6)[0], 100.0)[1] == stability.OK


def test_a_restart_starts_the_accounting_anew_and_a_live_change_does_not():
    """A new structure empties the channel and refills the reservoirs: the rule counts from there. A scale change
    keeps the channel, and the energy it then generates counts against the same allowance."""
    lane = Lane(DEMO.replace(structure="wvt"))
    lane.advance(3000)
    assert lane.x.E_ch > 0.0
    lane.set_params(DEMO)  # wvt -> wvc: a restart
    assert lane.energy() == (0.0, 10.0)
    lane.advance(5000)
    assert lane.diverged is None and lane.energy()[0] < 0.1
    lane.set_params(DEMO.replace(k_p=1.0, k_f=4.65))  # live: no restart
    lane.advance(20000)
    assert lane.diverged is not None and ENERGY in lane.diverged and lane.k < 13000
    g, a = lane.energy()
    assert g > a > 10.0


def fake_runner(p: Params, steps: int) -> Runner:
    """The runner on a fake clock (sleep advances it), stopped once it has paused itself (it would wait for a
    Reset) or after ``steps``."""
    t, runner = [0.0], []

    def sleep(s: float) -> None:
        t[0] += max(s, 0.0)
        if runner and runner[0].snapshot.paused:
            runner[0].stop()

    runner.append(Runner(p, clock=lambda: t[0], sleep=sleep, cpu_clock=lambda: 0.0, max_steps=steps))
    return runner[0]


def test_the_live_runner_pauses_and_says_why():
    """k_p k_f = 4.65 in the 1 kHz runner: it pauses itself at the step the rule fires, the snapshot saying what
    was measured; the demo's set-up runs on."""
    r = fake_runner(DEMO.replace(k_p=1.0, k_f=4.65), 6000)
    r.run()
    s = r.snapshot
    assert s.paused and s.diverged is not None and ENERGY in s.diverged
    assert s.steps == run(DEMO.replace(k_p=1.0, k_f=4.65)).steps < 6000
    g, a = s.energy
    assert g > a > 10.0 and f"{g:.3g} J" in s.diverged
    ok = fake_runner(DEMO, 6000)
    ok.run()
    assert not ok.snapshot.paused and ok.snapshot.diverged is None and ok.snapshot.steps == 6000
    g, a = ok.snapshot.energy
    assert g < 0.01 and a == pytest.approx(10.0, abs=0.01)


# --- what is said: the marks, the demo's message, compare, Table 2, maps --------------------------------------


def stopped(p: Params):
    """(the live runner's snapshot, the newest row) of a run of p stepped until it paused itself."""
    r = fake_runner(p, p.steps)
    r.run()
    return r.snapshot, r.snapshot.row


def test_the_eq33_mark_says_what_was_measured():
    """k_f >= k_p holds, so Eq. 33's mark was a ✅ beside a run that generated hundreds of J; now it is a ⚠️ saying
    what the run generated and that the loop gain, not Eq. 33, sets stability. The words are the library's."""
    from wvc_demo.ui import indicators

    p = DEMO.replace(k_p=1.0, k_f=4.65)
    snap, row = stopped(p)
    text = indicators(p, row, -1.0, snap.diverged, snap.energy)
    eq33 = next(line for line in text.split("  \n") if "(Eq. 33)" in line)
    assert eq33.startswith("⚠️") and "Eq. 33 holds (k_f = 4.65 ≥ k_p = 1), yet this run generated" in eq33
    assert f"generated {snap.energy[0]:.3g} J, more than its reservoirs allowed" in eq33
    assert "the loop gain k_p·k_f = 4.65, the delay and the regulator are what set stability" in eq33
    assert explain.passivity_note(p, snap.diverged, snap.energy) in eq33
    ok = indicators(DEMO, row, -1.0, None, (1e-4, 10.0))
    assert next(line for line in ok.split("  \n") if "(Eq. 33)" in line).startswith("✅")  # a stable run: as before


def test_the_demos_message_comes_from_the_library():
    from wvc_demo.main import divergence_message

    p = DEMO.replace(k_p=1.0, k_f=4.65)
    snap, row = stopped(p)
    text = divergence_message(snap, row)
    assert text.startswith(explain.explain(p, snap.diverged, row[-1], snap.energy))
    assert snap.diverged in text and "Eq. 33 holds" in text and text.endswith("press Reset to recover.")


def test_cli_run_says_what_eq33_did_not(capsys):
    from wvc_sim.cli import main

    assert main(["run", "--set", "k_p=1", "k_f=4.65", "--json"]) == 0
    out = capsys.readouterr()
    assert "Eq. 33 holds (k_f = 4.65 ≥ k_p = 1), yet this run generated more energy" in out.err
    s = __import__("json").loads(out.out)
    assert s["diverged"] and ENERGY in s["diverged_reason"] and s["rmse_force"] is None  # void once diverged
    assert s["peak_contact_force"] > 0 and s["energy_generated"] > 10.0


def test_tiny_energies_are_plain_text_and_the_allowance_sets_what_is_bold():
    """The demo's set-up generates 7e-05 J in its first seconds: plain text. Bold once the channel has generated
    more than 1 mJ and, with reservoirs, more than half of what they allow."""
    from wvc_demo.ui import indicators

    row = run(DEMO.replace(duration_s=3.0)).data[-1]
    line = indicators(DEMO, row, 0.0, None, (7.22e-05, 10.0)).split("  \n")[-1]
    assert "the channel has generated 7.22e-05 J of the 10 J its reservoirs allow" in line and "**" not in line
    assert "**" not in indicators(DEMO, row, 0.0, None, (4.9, 10.0)).split("  \n")[-1]
    assert indicators(DEMO, row, 0.0, None, (5.1, 10.0)).split("  \n")[-1].startswith("**")
    wvt = Params(structure="wvt")
    assert "passive so far" in indicators(wvt, run(wvt.replace(duration_s=1.0)).data[-1], 0.0, None, (-0.1, np.inf))
    assert stability.energy_line("wvt", -0.5, (0.5, np.inf)) == (
        "channel energy E_ch = -0.5 J: the channel has generated 0.5 J",
        True,
    )
    assert not stability.energy_line("direct", -5e-4, (5e-4, np.inf))[1]
    assert stability.energy_line("wvc", -3.0, (-0.2, 10.0)) == (  # E_ch < 0 from before a restart
        "channel energy E_ch = -3 J: nothing generated since the channel restarted",
        False,
    )


def test_compare_voids_a_diverged_runs_tracking_and_says_who_generated_energy(capsys):
    """At T = 400 ms WVC generated 36 J and ranked worst with nothing said; direct feedback had RMSE 0. Now both
    stopped, their tracking is —, and the lines under the table say why and who else generated energy."""
    from wvc_sim.cli import main

    assert main(["compare", "--set", "delay_s=0.4", "duration_s=20"]) == 0
    out = capsys.readouterr().out
    rows = {line[:46].strip(): line[46:].split() for line in out.splitlines()[1:8]}
    assert rows["direct force feedback"][1:5] == ["yes", "—", "—", "—"]
    assert rows["WVC (this paper)"][1:5] == ["yes", "—", "—", "—"]
    assert rows["WVT (wave variables)"][1] == "no" and float(rows["WVT (wave variables)"][2]) > 0
    assert "unstable: WVC (this paper): " + stability.SAYS_ENERGY in out
    assert "unstable: direct force feedback: contact force" in out
    assert "generated energy: [37] Ye & Liu 2009, force (reconstructed): " in out
    assert "generated energy: WVT" not in out and "generated energy: TDPA" not in out
    assert main(["compare", "--set", "delay_s=0.4", "duration_s=20", "--json"]) == 0
    js = {r["structure"]: r for r in __import__("json").loads(capsys.readouterr().out)}
    assert js["wvc"]["diverged"] and js["wvc"]["rmse_velocity"] is None and js["wvc"]["energy_generated"] > 10
    assert js["wvt"]["rmse_velocity"] > 0


def test_table2_and_maps_void_a_diverged_runs_tracking():
    from wvc_sim import paper
    from wvc_sim.maps import compute_map

    traces = {spec.key: run(params_for(spec)) for spec in RUNS}
    table = paper._table(traces)
    direct = next(r for r in table.splitlines() if r.startswith("| direct force feedback |"))
    cells = [c.strip() for c in direct.split("|")[1:-1]]
    assert cells[4:7] == ["—", "—", "—"] and cells[7] != "—" and cells[-1].startswith("yes")
    wvt = next(r for r in table.splitlines() if r.startswith("| WVT |"))
    assert "—" not in wvt.split("|")[5]
    m = compute_map(DEMO, ("k_f", 2.0, 9.3, 2), ("k_p", 0.5, 0.5, 1), duration_s=10.0)  # k_p k_f = 1, 4.65
    assert m["diverged"].tolist() == [[False, True]]
    assert np.isnan(m["rmse_force"][0, 1]) and np.isfinite(m["rmse_force"][0, 0])
    assert np.isfinite(m["peak_contact_force"]).all() and m["energy_generated"][0, 1] > 10.0
