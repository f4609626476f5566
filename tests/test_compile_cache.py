"""The compiled loops' disk cache cannot go stale (issue 25): their names carry a hash of every module they are built
from, found from the code's own imports (``compiler.sources``), so a loop compiled from other code is never looked up.
Checked on a copy of the package whose ``metrics.Sums`` layout (the batch's running sums) is reordered."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from wvc_sim import compiler, kernel
from wvc_sim.structures import REGISTRY

PACKAGE = Path(kernel.__file__).parent.resolve()
PRINT_TAG = "from wvc_sim import compiler as c; print(c.SOURCE, c.loops('direct').advance.py_func.__name__)"


def test_the_hashed_sources_are_what_the_loops_import():
    names = {f.relative_to(PACKAGE).as_posix() for f in compiler.sources()}
    # the audit's gap (the batch's Sums layout) and every structure law are in; the CLI, the UI-side modules are out
    assert {
        "compiler.py",
        "kernel.py",
        "pipeline.py",
        "metrics.py",
        "params.py",
        "vecmath.py",
        "channel.py",
        "stability.py",
    } <= names
    laws = {f"structures/{law.__name__.rsplit('.', 1)[1]}.py" for law in REGISTRY.values()}  # wvc_predict: wvc's
    assert laws | {"structures/outputs.py"} <= names
    assert not names & {"cli.py", "simulate.py", "batch.py", "warmup.py", "recording/writer.py", "maps.py", "tune.py"}
    assert compiler.loops("direct").advance.py_func.__name__ == f"advance_direct_{compiler.SOURCE}"


def _tag(copy: Path) -> tuple[str, str]:
    env = {**os.environ, "PYTHONPATH": str(copy), "NUMBA_CACHE_DIR": str(copy / "cache")}
    out = subprocess.run(
        [sys.executable, "-c", PRINT_TAG], env=env, cwd=copy, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-2000:]
    tag, name = out.stdout.split()
    return tag, name


def test_a_reordered_sums_layout_gives_other_loop_names(tmp_path):
    copy = tmp_path / "pkg"
    shutil.copytree(PACKAGE, copy / "wvc_sim", ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    before, name = _tag(copy)
    assert (before, name) == (compiler.SOURCE, f"advance_direct_{compiler.SOURCE}")  # the copy is the same code
    cli = copy / "wvc_sim" / "cli.py"
    cli.write_text(cli.read_text() + "\n# a change the loops do not see\n")
    assert _tag(copy)[0] == before
    metrics = copy / "wvc_sim" / "metrics.py"
    text = metrics.read_text()
    assert '    "n_v",\n    "n_f",\n' in text
    metrics.write_text(text.replace('    "n_v",\n    "n_f",\n', '    "n_f",\n    "n_v",\n'))  # two sums swapped
    after, name = _tag(copy)
    assert after != before and name == f"advance_direct_{after}"  # other names: the old cache is not looked up


@pytest.mark.slow
def test_map_says_it_compiles_on_a_first_run_only(tmp_path):
    """A first map on this machine says, before the pause, that its batch loop compiles; the next one, whose loop
    is on disk, says nothing of it (the loops a map does not use, the one-lane ones, are not on disk either)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    argv = ["map", "--x", "b:10:20:2", "--y", "delay_s:0.05:0.1:2", "--duration", "0.05", "--out", str(tmp_path)]
    code = f"import sys; from wvc_sim.cli import main; sys.exit(main({argv!r}))"
    said = []
    for _ in range(2):
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=900)
        assert out.returncode == 0, out.stderr[-2000:]
        said.append("compiling the batch loops of wvc" in out.stderr)
    assert said == [True, False]
