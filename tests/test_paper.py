"""reproduce() writes every paper figure, the extra TDPA figure and an honest Table 2."""

from __future__ import annotations

import re
import time

import pytest

from wvc_sim.paper import expected_files, reproduce

pytestmark = pytest.mark.slow

PNGS = [
    "fig05_regulation_gain.png",
    "fig12_direct.png",
    "fig13_wvt.png",
    "fig14_wvc.png",
    "fig15_wvc_shifted.png",
    "fig17_bate2011.png",
    "fig18_ye2009.png",
    "fig19_ye2010.png",
    "fig20_scaled_0p5_2.png",
    "fig21_scaled_0p05_20.png",
    "extra_tdpa_not_in_paper.png",
    "felt_impedance.png",
]
ROWS = [
    "direct force feedback",
    "WVT",
    "WVC (this paper)",
    "[35] Kawashima 2009",
    "[36] Bate 2011 (reconstructed)",
    "[37] Ye & Liu 2009 (reconstructed)",
    "[38] Ye & Liu 2010 (reconstructed)",
    "TDPA (not in the paper)",
    "scaled WVC k_p=0.5, k_f=2",
    "scaled WVC k_p=0.05, k_f=20",
]


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    d = tmp_path_factory.mktemp("paper")
    lines: list[str] = []
    t0 = time.perf_counter()
    paths = reproduce(d, log=lines.append)
    return d, paths, time.perf_counter() - t0, lines


def test_every_png_is_written_and_non_trivial(out):
    d, paths, _, _ = out
    names = {p.name for p in paths}
    assert sorted(names) == expected_files()
    for name in PNGS:
        path = d / name
        assert path.is_file(), name
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert path.stat().st_size > 10_000, name
    assert not list(d.glob("fig16*")), "Fig. 16 ([35]) must not get a stand-in figure"


def test_table_rows_units_and_not_implemented(out):
    d, _, _, _ = out
    text = (d / "table2.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| ")]
    first_cells = [r.split("|")[1].strip() for r in rows]
    for name in ROWS:
        assert name in first_cells, name
    kaw = next(r for r in rows if r.split("|")[1].strip() == "[35] Kawashima 2009")
    assert "not implemented: source unavailable" in kaw
    header = rows[0]
    for unit in ("[m/s]", "[m]", "[N]", "[J]"):
        assert unit in header
    assert "(i\u22121)" in text and "typo" in text  # the Eq. 45-47 shift note
    direct = next(r for r in rows if r.split("|")[1].strip() == "direct force feedback")
    assert "yes" in direct.split("|")[-2]  # direct feedback diverges


def test_wvc_reductions_against_wvt(out):
    d, _, _, _ = out
    text = (d / "table2.md").read_text()
    m = re.search(r"velocity by ([\d.]+) %, of position by ([\d.]+) % and of force by ([\d.]+) %", text)
    assert m, "reduction sentence missing"
    v, _x, f = (float(g) for g in m.groups())
    assert v >= 80.0
    assert f >= 80.0


def test_reproduce_reports_its_time(out):
    """How long it takes is a benchmark figure (README, docs/performance.md); the command reports it."""
    _, _, _seconds, lines = out
    assert any("took" in line for line in lines)


def test_runs_agree_with_presets_when_present():
    """paper.RUNS builds Params itself; where the core's preset exists it must describe the same set-up."""
    from wvc_sim.paper import RUNS, params_for
    from wvc_sim.presets import make_params, preset_names

    names = set(preset_names())
    checked = 0
    for spec in RUNS:
        if spec.preset and spec.preset in names:
            assert make_params(spec.preset) == params_for(spec), spec.preset
            checked += 1
    if not checked:
        pytest.skip("no paper_* presets installed")
