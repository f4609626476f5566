"""Every bad input of issue 12 is one line naming the field or file and what is allowed, exit status 2, no
traceback, nothing written, and it is refused before a run starts; runs and maps that cannot fit in memory are
refused with their estimate (--max-memory); a streamed run holds constant memory."""

from __future__ import annotations

import os
import subprocess
import sys
import tracemalloc

import numpy as np
import pytest

from wvc_sim import Params, memory, run, run_batch
from wvc_sim.params import ParamError
from wvc_sim.simulate import divergence_reason, run_streaming

HANG = 120  # s: a hang guard, >= 10x the ~2 s a refusal takes (interpreter and imports)


def _cli(*args: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "wvc_sim.cli", *args], capture_output=True, text=True, timeout=HANG, cwd=cwd
    )


def _refused(r: subprocess.CompletedProcess, *needles: str) -> None:
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert r.stdout == ""
    for n in needles:
        assert n in lines[0], lines[0]


@pytest.fixture
def files(tmp_path):
    (tmp_path / "some.csv").write_text("a,b\n1,2\n")
    (tmp_path / "huge_delay.csv").write_text("t,fwd,back\n0,1e9,1e9\n1,1e9,1e9\n")
    (tmp_path / "long_delay.csv").write_text("t,rtt\n0,0.1\n1000,0.1\n")  # a 2e6-step table at 1 ms (16 MB)
    (tmp_path / "ramp.csv").write_text("0,0\n1,1\n")
    (tmp_path / "work").mkdir()
    return tmp_path


CASES = [
    (["run", "--set", "trace_file=missing.csv"], ("trace_file", "no such file", "allowed")),
    (["run", "--set", "trace_file=work"], ("trace_file", "folder", "allowed")),
    (["run", "--set", "duration_s=3600", "--out", "/nonexistent/x.csv"], ("--out", "does not exist", "allowed")),
    (["run", "--out", "work"], ("--out", "folder")),
    (["paper", "/proc/cannot/create"], ("OUT_DIR", "cannot create", "allowed")),
    (["map", "--x", "b:1:50:3", "--y", "E0:1:5:3", "--out", "/proc/nope"], ("--out", "cannot create")),
    (["replay", "some.csv"], ("some.csv", "allowed a .rrd")),
    (["replay", "work"], ("work", "allowed a .rrd")),
    (["bench", "--lanes", "-1"], ("--lanes", "allowed a whole number >= 1")),
    (["bench", "--workers", "0"], ("--workers", "allowed a whole number >= 1")),
    (["bench", "--batch-seconds", "0"], ("--batch-seconds", "allowed")),
    (["run", "--set", "delay_trace=huge_delay.csv"], ("delay_trace", "1e+09 s", "allowed [0, 5] s")),
    (["run", "--set", "delay_trace=work"], ("delay_trace", "folder")),
    (["run", "--set", "kb_alpha1=5"], ("kb_alpha1", "kb_alpha1 >= kb_beta1*kb_gamma1 = 6.0258")),
    (["compare", "--set", "kb_beta1=600"], ("kb_alpha1", "realisable")),
    (["run", "--max-memory", "lots"], ("--max-memory", "allowed a size")),
    (
        ["map", "--x", "b:1:50:1000", "--y", "E0:1:50:1000", "--duration", "1", "--max-memory", "1G"],
        ("map refused", "2 GB", "1000000 cells", "--max-memory"),
    ),
    (
        ["run", "--json", "--set", "dt=2e-5", "duration_s=3600", "trace_file=ramp.csv", "--max-memory", "2G"],
        ("run refused", "2.88 GB", "180000000 operator-trace samples"),
    ),
    (
        ["run", "--json", "--set", "delay_trace=long_delay.csv", "--max-memory", "10M"],
        ("run refused", "17.5 MB", "delay-trace table of 2000000 steps", "10 MB"),
    ),
    (["bench", "--lanes", "100000000"], ("bench refused", "--max-memory")),
]


def _in_process(args: list[str], cwd, capsys, monkeypatch) -> subprocess.CompletedProcess:
    """``wvc-sim ARGS`` run by its own ``main`` in this process (as the command runs it, without the interpreter's
    start): its exit status and what it printed."""
    from wvc_sim.cli import main

    monkeypatch.chdir(cwd)
    capsys.readouterr()
    try:
        code = main(args)
    except SystemExit as e:  # argparse's refusals
        code = e.code
    out = capsys.readouterr()
    return subprocess.CompletedProcess(["wvc-sim", *args], code, out.out, out.err)


@pytest.mark.parametrize("args,needles", CASES, ids=[" ".join(a)[:60] for a, _ in CASES])
def test_bad_input_is_one_line_exit_2_nothing_written(files, args, needles, capsys, monkeypatch):
    before = sorted(os.listdir(files))
    _refused(_in_process(args, files, capsys, monkeypatch), *needles)
    assert sorted(os.listdir(files)) == before and os.listdir(files / "work") == []


@pytest.mark.parametrize("k", [0, 8, 16])  # a file, an argparse type, a memory estimate
def test_the_command_itself_refuses_in_one_line(files, k):
    """The same refusals from the installed command's process: no traceback from the interpreter's side either."""
    args, needles = CASES[k]
    before = sorted(os.listdir(files))
    _refused(_cli(*args, cwd=files), *needles)
    assert sorted(os.listdir(files)) == before


def test_non_realisable_tissue_refused_in_the_library_too():
    """f + g1 f' = b1 d + a1 d' is F/V = (a1 s + b1)/(s (g1 s + 1)), Re = (a1 - b1 g1)/(1 + g1^2 w^2): passive
    only for a1 >= b1 g1 (equality: a plain spring b1, accepted)."""
    with pytest.raises(ParamError, match="kb_alpha1"):
        Params(kb_alpha1=6.0)
    Params(kb_alpha1=100.43 * 0.06)  # the lossless boundary
    tr = run(Params(contact="unilateral", duration_s=8.0))
    out = tr["x_s"] <= 0.0
    assert out.any() and np.all(tr["f_s"][out] == 0.0)  # no force once the tool has left the tissue


def test_delay_below_one_step_names_the_one_step_minimum(files):
    r = _cli("run", "--set", "delay_s=0", "duration_s=0.1", "--json", cwd=files)
    assert r.returncode == 0
    assert "below the one-step minimum" in r.stderr and "1 step = 0.001 s" in r.stderr
    assert "not a whole number" not in r.stderr


@pytest.mark.slow
def test_memory_estimates_are_close_to_what_a_run_holds():
    """The per-step figure of a kept run, the constant of a streamed one and the per-lane figure of a batch
    (its Params built inside, as a map builds its cells), against tracemalloc's peak."""
    p = Params(duration_s=4.0)
    lanes = 4000
    cases = (
        (memory.run_estimate(p, True), lambda: run(p)),
        (memory.run_estimate(p, False), lambda: run_streaming(p)),
        (memory.batch_estimate([p], lanes=lanes), lambda: run_batch([p.replace(b=1.0 + i) for i in range(lanes)])),
    )
    run_batch([p])  # compiled or loaded before measuring
    for est, fn in cases:
        tracemalloc.start()
        fn()
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert 0.5 * est.bytes < peak < 1.5 * est.bytes, (est, peak)


def test_parse_size():
    assert memory.parse_size("512M") == 512 * 10**6 and memory.parse_size("1.5GB") == 1.5e9
    assert memory.parse_size("2e9") == 2 * 10**9
    for bad in ("", "-1G", "0", "1X", "nan"):
        with pytest.raises(ParamError, match="--max-memory"):
            memory.parse_size(bad)


def _peak(duration_s: float) -> int:
    p = Params(duration_s=duration_s)
    tracemalloc.start()
    run_streaming(p, chunk=256)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak


@pytest.mark.slow
def test_streamed_run_allocates_nothing_per_step():
    """An hour at 1 kHz in constant memory (chunks of 256 steps): the peak of a 200 s run is that of a 2 s one,
    less than 1 byte a step more (3.6 MB over the hour), and all of it stays well under a MB. The long run makes
    the bound 198 kB: CPython's free lists (floats, small tuples), which tracemalloc counts as held, leave up
    to ~20 kB of jitter between two peaks whatever their lengths (a CI run of 2 s against 8 s once read 1.17 B
    a step from it). The warm-up loads the compiled loop and, in 2500 chunks, fills those free lists."""
    run_streaming(Params(duration_s=40.0), chunk=16)
    short, long = _peak(2.0), _peak(200.0)
    per_step = (long - short) / 198_000
    assert per_step < 1.0, per_step
    assert long < 1e6


def test_small_slips():
    """|f_s| in a bounded format; energy generated never -0.0; no numpy warning from a blown-up run's figures."""
    why = divergence_reason(1e300, 0.0, 100.0)
    assert "1e+300 N" in why and len(why) < 80
    m = run(Params(structure="wvt", duration_s=1.0)).metrics
    assert m["energy_generated"] == 0.0 and not np.signbit(m["energy_generated"])
    with np.errstate(all="raise"):  # a warning would raise here
        run(Params(structure="direct", force_limit=1e6, duration_s=60.0))
