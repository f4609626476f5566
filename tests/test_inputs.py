"""Constructing Params reads no file; the files a set-up names are read by ``inputs.check_files`` (the CLI, the
demo, presets, a live change) or where they are first used (a run), and a bad one is refused naming its field.
The "channel restarts" rule is the library's (``params.restarts_channel``), in the lane and in the UI's notice."""

from __future__ import annotations

import ast
import inspect

import pytest

from wvc_sim import Params, channel, inputs, params, run
from wvc_sim.inputs import check_files
from wvc_sim.params import ParamError, restarts_channel
from wvc_sim.realtime import set_params_command
from wvc_sim.simulate import Lane


def test_constructing_params_reads_no_file(monkeypatch):
    def no_io(*a, **k):
        raise AssertionError("a file was read")

    monkeypatch.setattr(channel, "load_delay_trace", no_io)
    monkeypatch.setattr(inputs, "load_trace", no_io)
    monkeypatch.setattr("builtins.open", no_io)
    p = Params(delay_trace="nowhere/delays.csv", trace_file="nowhere/force.csv", delay_s=0.07)
    q = p.replace(k_p=0.5)
    assert (q.delay_trace, q.trace_file) == ("nowhere/delays.csv", "nowhere/force.csv")


def test_params_imports_neither_channel_nor_simulate():
    tree = ast.parse(inspect.getsource(params))
    names = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    names |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not {m for m in names if m and ("channel" in m or "simulate" in m)}, names


@pytest.mark.parametrize(
    "field,value,why",
    [("delay_trace", "no_such_trace.csv", "no such file"), ("trace_file", "no_such_force.csv", "no such file")],
)
def test_a_missing_file_is_refused_before_anything_runs(field, value, why, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    p = Params(**{field: value}, duration_s=0.05)
    for refuse in (
        lambda: check_files(p),
        lambda: run(p),  # read where it is first used: building the lane, before the first step
        lambda: set_params_command(Params(), **{field: value}),  # a live change, in the caller's thread
    ):
        with pytest.raises(ParamError) as e:
            refuse()
        msg = str(e.value)
        assert msg.startswith(f"{field}=") and why in msg and "\n" not in msg


def test_check_files_reads_a_good_trace(tmp_path):
    f = tmp_path / "force.csv"
    f.write_text("0,0\n1,2\n")
    p = Params(trace_file=str(f), delay_trace="zigbee_rtt135.csv", delay_s=0.0675)
    assert check_files(p) is p


@pytest.mark.parametrize(
    "change,restarts",
    [
        (dict(delay_back_s=0.3), True),  # the backward delay alone (the UI used to miss it)
        (dict(delay_s=0.25), True),  # the forward delay (and, with delay_back_s < 0, the backward one)
        (dict(structure="wvt"), True),
        (dict(delay_s=0.2002), False),  # the same whole number of steps
        (dict(k_p=0.5), False),
        (dict(loss=0.1), False),  # the network changes live
    ],
)
def test_channel_restart_rule_is_the_lanes_and_the_uis(change, restarts):
    from wvc_demo.ui import restart_note

    before = Params(structure="wvc", duration_s=1.0)
    after = before.replace(**change)
    assert restarts_channel(before, after) is restarts
    lane = Lane(before)
    lane.advance(500)
    assert lane.x.E_m != before.E_m0  # the reservoir moved: a restart refills it
    lane.set_params(after)
    assert (lane.x.E_m == after.E_m0) is restarts  # what the lane does
    note = restart_note(before, after, change)  # what the UI says
    assert (note is not None) is restarts
    if restarts:
        assert next(iter(change)) in note and "delay lines were emptied" in note
