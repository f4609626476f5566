"""Hostile files and flags to the CLI (issue 24): each is refused in one line naming what is wrong, exit 2, before
anything compiles (each runs with an empty numba cache, as on a fresh machine), in a process that stays small
(rerun, numba and numpy loaded: ~100-250 MB). Run as real processes, so a hang is caught by a guard and the memory
is the process's own peak (``os.wait4``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading

import numpy as np
import pytest

from wvc_sim import Params
from wvc_sim.realtime import Note, SetRate
from wvc_sim.signals import NAMES

from .test_demo_headless import ENV

pytestmark = pytest.mark.slow

GUARD_S = 120  # a hang guard: each refusal takes ~0.5-2 s
MAX_RSS_KB = 1 << 20  # 1 GB


@pytest.fixture(scope="module")
def hostile(tmp_path_factory):
    """The hostile files, in one folder."""
    d = tmp_path_factory.mktemp("hostile")
    (d / "dotted.toml").write_text("[params]\n" + ".".join(["a"] * 20_000) + " = 1\n")
    (d / "deep.toml").write_text("[params]\nx = " + "[" * 200_000 + "]" * 200_000 + "\n")
    (d / "deep_table.toml").write_text("[params]\nx = " + "{a = " * 50_000 + "1" + "}" * 50_000 + "\n")
    (d / "span.csv").write_text("t,fwd,back\n0,0.1,0.1\n1e7,0.1,0.1\n")
    (d / "field.csv").write_text("t,fwd,back\n0,0.1,0.1\n1,0.1,0.1\n2," + "1" * 200_000 + ",0.1\n")
    (d / "force_field.csv").write_text("t,f\n0,1\n1," + "1" * 200_000 + "\n")
    os.mkfifo(d / "fifo")
    os.mkfifo(d / "fifo.rrd")
    os.mkfifo(d / "fifo.toml")
    (d / "exists.rrd").write_bytes(b"")
    _recordings(d)
    return d


def _recordings(d) -> None:
    """Crafted recordings: rows at step 1e9, refused initial parameters, a refused command."""
    import rerun as rr

    from wvc_sim.recording import write_recording
    from wvc_sim.recording.writer import Writer

    p = Params(duration_s=0.01)
    rows = np.zeros((10, len(NAMES)))
    write_recording(d / "late.rrd", p, [(10**9, Note("note", "far"))], rows, first_step=10**9)
    w = Writer(d / "bad_params.rrd", p, p.dt, 0)
    w.rec.log("/session/initial_params", rr.AnyValues(json=json.dumps({"k_p": -5.0})), static=True)
    w.rows(0, rows)
    w.close()
    w = Writer(d / "bad_command.rrd", p, p.dt, 0)
    w.command(5, SetRate(0.0))
    w.rows(0, rows)
    w.close()


CASES = {
    "a 20 000-part dotted key": (["run", "--preset", "dotted.toml"], "dotted parts"),
    "arrays nested 200 000 deep": (["run", "--preset", "deep.toml"], "nested deeper than"),
    "inline tables nested 50 000 deep": (["run", "--preset", "deep_table.toml"], "nested deeper than"),
    "a FIFO preset": (["run", "--preset", "fifo.toml"], "not a regular file"),
    "trace_file=/dev/zero": (["run", "--set", "trace_file=/dev/zero"], "trace_file='/dev/zero' refused"),
    "trace_file=FIFO": (["run", "--set", "trace_file=fifo"], "not a regular file"),
    "a delay trace spanning 1e7 s": (["run", "--set", "delay_trace=span.csv"], "allowed at most 3600 s"),
    "a delay trace with a 200 kB field": (["run", "--set", "delay_trace=field.csv"], "line 4 is not a CSV row"),
    "an operator trace with a 200 kB field": (["run", "--set", "trace_file=force_field.csv"], "line 3"),
    "tune --seed -1": (["tune", "--seed", "-1"], "seed=-1 refused"),
    "a tune for days": (["tune", "--popsize", "1000", "--duration", "3600"], "--max-lane-steps"),
    "a 1000 x 1000 map of 3600 s": (
        ["map", "--x", "k_p:0.1:2:1000", "--y", "k_f:0.1:2:1000", "--duration", "3600", "--out", "m"],
        "--max-lane-steps",
    ),
    "replay --tol nan": (["replay", "late.rrd", "--tol", "nan"], "--tol='nan' refused"),
    "replay --tol -1": (["replay", "late.rrd", "--tol", "-1"], "--tol='-1' refused"),
    "replay --out /proc/x.rrd": (["replay", "bad_command.rrd", "--out", "/proc/x.rrd"], "--out '/proc/x.rrd' refused"),
    "replay --out an existing file": (["replay", "bad_command.rrd", "--out", "exists.rrd"], "already exists"),
    "replay a FIFO": (["replay", "fifo"], "not a regular file"),
    "view a FIFO": (["view", "fifo.rrd", "--no-open"], "not a regular file"),
    "replay rows at step 1e9": (["replay", "late.rrd"], "replay refused: it would hold about"),
    "replay refused initial parameters": (["replay", "bad_params.rrd"], "its initial parameters: k_p=-5"),
    "replay a refused command": (["replay", "bad_command.rrd"], "its command at step 5: real-time factor=0"),
}


def run_cli(args: list[str], cwd) -> tuple[int, str, int]:
    """(exit code, stderr, peak RSS in kB) of ``wvc-sim ARGS``; killed past ``GUARD_S``."""
    err_path = cwd / "stderr.txt"
    with open(err_path, "w") as err:
        p = subprocess.Popen(
            [sys.executable, "-m", "wvc_sim.cli", *args],
            cwd=cwd,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=err,
            env={**ENV, "NUMBA_CACHE_DIR": str(cwd / "empty-cache")},  # as on a fresh machine: refused before compiling
        )
        guard = threading.Timer(GUARD_S, p.kill)
        guard.start()
        try:
            _, status, usage = os.wait4(p.pid, 0)
        finally:
            guard.cancel()
        p.returncode = os.waitstatus_to_exitcode(status)
    return p.returncode, err_path.read_text(), usage.ru_maxrss


@pytest.mark.parametrize("case", list(CASES))
def test_a_hostile_file_or_flag_is_refused_in_one_line(case, hostile):
    args, needle = CASES[case]
    rc, err, rss_kb = run_cli(args, hostile)
    assert rc == 2, (rc, err[-2000:])
    assert len(err.strip().splitlines()) == 1 and needle in err, err[-2000:]
    assert rss_kb < MAX_RSS_KB, rss_kb
    assert not (hostile / "m").exists() and (hostile / "exists.rrd").stat().st_size == 0  # nothing written


def test_a_trace_that_cannot_run_is_refused_before_the_live_session_applies_it(hostile):
    """The live path (a UI change or a lesson's) checks a trace as the CLI does, before the command exists: the sim
    never gets a 1e7 s delay trace (it took the demo down 4 s after it was "Applied")."""
    from wvc_sim.params import ParamError
    from wvc_sim.realtime import set_params_command

    for field, name, needle in [
        ("delay_trace", "span.csv", "allowed at most 3600 s"),
        ("delay_trace", "field.csv", "line 4"),
        ("trace_file", "fifo", "not a regular file"),
    ]:
        with pytest.raises(ParamError, match=needle):
            set_params_command(Params(), **{field: str(hostile / name)})
