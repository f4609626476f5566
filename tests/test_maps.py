"""Stability/transparency maps: the mixed-delay batch equals run_batch, direct feedback's delay boundary, CSV, CLI."""

from __future__ import annotations

import csv
import os

import numpy as np
import pytest

from wvc_sim import Params, run
from wvc_sim.cli import main
from wvc_sim.maps import MAP_METRICS, batch_metrics, compute_map, make_axis, map_keys
from wvc_sim.params import ParamError


@pytest.mark.parametrize("structure", ["wvc", "direct", "wvt", "ye2009_force", "tdpa"])
def test_mixed_delay_batch_equals_single_runs(structure):
    ps = [
        Params(structure=structure, delay_s=d, E_m0=e, E_s0=e, reg_beta=1.0, duration_s=2.0)
        for e in (1.0, 20.0)
        for d in (0.2, 0.005, 0.05)
    ]
    ps.append(Params(structure=structure, delay_s=0.05, delay_back_s=0.12, duration_s=1.0))
    ps.append(Params(structure="wvt", delay_s=0.1, duration_s=1.5))  # structures and durations mix too
    mixed = batch_metrics(ps, workers=2)
    for i, p in enumerate(ps):
        ref = run(p)
        assert mixed["diverged_step"][i] == (ref.steps - 1 if ref.diverged else -1)
        for key, v in ref.metrics.items():
            if key != "diverged":
                want = np.nan if v is None else v
                atol = 1e-9 if key.endswith("_std") else 0.0
                np.testing.assert_allclose(mixed[key][i], want, rtol=1e-9, atol=atol, err_msg=f"{key} lane {i}")


def test_direct_feedback_stable_at_short_delay_diverged_at_long():
    """Direct force feedback, stiff PD slave: stable at short delays, unstable past ~0.15 s (Fig. 12 at 0.2 s)."""
    m = compute_map(
        Params(structure="direct", force_limit=20.0), ("delay_s", 0.01, 0.25, 9), ("k_f", 1.0, 1.2, 2), duration_s=30.0
    )
    div = m["diverged"]  # x = 0.01, 0.04, ..., 0.25 s; measured boundary: 0.16-0.19 s (k_f = 1), 0.07-0.10 s (1.2)
    assert div.shape == (2, 9)
    assert not div[:, :3].any()  # T <= 0.07 s: stable
    assert div[:, -3:].all()  # T >= 0.19 s: diverged (within 30 s, |f_s| > 20 N)
    assert div[1].sum() > div[0].sum()  # more loop gain (k_p k_f = 1.2), shorter stable range
    # monotone: once a row diverges at some delay it stays diverged at every longer delay
    for row in div:
        first = np.argmax(row) if row.any() else row.size
        assert row[first:].all() and not row[:first].any()
    # the boundary is where the peak force takes off
    peak = m["peak_contact_force"]
    assert np.all(peak[:, :3] < 1.5)
    assert np.all(np.isnan(m["diverged_t"][~div])) and np.all(m["diverged_t"][div] > 0)


def test_map_shapes_alias_and_log_axis():
    m = compute_map(
        Params(structure="wvc"), ("E0", 1.0, 100.0, 3), ("reg_beta", 0.1, 1.0, 2), duration_s=1.0, log_x=True
    )
    assert m["x_key"] == "E0" and np.allclose(m["x"], [1.0, 10.0, 100.0])
    for key in MAP_METRICS + ("diverged",):
        assert m[key].shape == (2, 3), key
    assert m["runs"] == 6 and m["lane_steps"] == 6000
    # E0 sets both reservoirs: E_m_final starts from it
    m2 = compute_map(
        Params(structure="wvt"),
        ("E0", 5.0, 7.0, 2),
        ("b", 10.0, 20.0, 2),
        duration_s=0.05,
        metric_keys=("E_m_final", "E_s_final"),
    )
    assert np.allclose(m2["E_m_final"][:, 0], 5.0, atol=0.5) and np.allclose(m2["E_s_final"][:, 1], 7.0, atol=0.5)


@pytest.mark.parametrize(
    "spec,needle",
    [
        (("nope", 0, 1, 2), "unknown or non-numeric key 'nope'"),
        (("structure", 0, 1, 2), "non-numeric"),
        (("b", -1, 2, 3), "b=-1.0 refused: allowed (0, 100000]"),
        (("delay_s", 0, 9, 3), "delay_s=9.0 refused: allowed [0, 5] s"),
        (("b", 2, 1, 3), "lo=2 > hi=1"),
        (("b", 1, 2, 0), "N=0 refused"),
        (("b", 1, 2, 2.5), "N=2.5 refused"),
        (("E0", -1, 2, 2), "E_m0=-1.0 refused"),
        ("b:1:2", "expected KEY:LO:HI:N"),
    ],
)
def test_axis_refusals_name_the_field_and_range(spec, needle):
    with pytest.raises(ParamError) as e:
        make_axis(spec)
    assert needle in str(e.value)


def test_keys_are_the_numeric_fields_and_e0():
    keys = map_keys()
    assert "E0" in keys and "delay_s" in keys and "k_p" in keys
    assert "structure" not in keys and "ideal_slave" not in keys


@pytest.mark.parametrize("cores", [2, 1])  # the figure drawn by a forked process, or (one core) in this one
def test_cli_map_writes_csv_and_png(tmp_path, capsys, monkeypatch, cores):
    monkeypatch.setattr(os, "cpu_count", lambda: cores)
    rc = main(
        [
            "map",
            "--x",
            "delay_s:0.01:0.05:3",
            "--y",
            "E0:1:10:2",
            "--duration",
            "0.5",
            "--out",
            str(tmp_path),
            "--set",
            "structure=wvc",
            "--json",
        ]
    )
    assert rc == 0
    csv_path = tmp_path / "map_wvc_delay_s_E0.csv"
    png_path = tmp_path / "map_wvc_delay_s_E0.png"
    assert png_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.reader(csv_path.open()))
    assert rows[0] == ["ix", "iy", "delay_s", "E0", "diverged", "diverged_t", *MAP_METRICS]
    assert len(rows) == 1 + 3 * 2
    body = np.array(rows[1:], dtype=float)
    assert sorted(set(body[:, 2])) == pytest.approx([0.01, 0.03, 0.05])
    assert sorted(set(body[:, 3])) == pytest.approx([1.0, 10.0])
    assert set(body[:, 4]) == {0.0}


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["--x", "bogus:0:1:2", "--y", "b:1:2:2"], "bogus"),
        (["--x", "b:0:1:2", "--y", "k_p:1:2:2"], "b=0.0 refused: allowed (0, 100000]"),
        (["--x", "b:1:2:2", "--y", "k_p:1:2:-3"], "N=-3 refused"),
        (["--x", "E0:0:5:2", "--y", "b:1:2:2", "--log-x"], "log axis needs lo > 0"),
        (["--x", "b:1:2:2", "--y", "k_p:1:2:2", "--set", "Mm=0"], "Mm=0.0 refused"),
        (["--x", "b:1:2:2", "--y", "k_p:1:2:2", "--duration", "-1"], "duration_s=-1.0 refused"),
        (["--x", "b:1:2:2", "--y", "k_p:1:2:2", "--metric", "nonsense"], "--metric 'nonsense' refused"),
        (["--x", "E0:1:2:2", "--y", "E_s0:1:2:2"], "different fields"),
    ],
)
def test_cli_map_refusals_exit_2_and_write_nothing(tmp_path, capsys, argv, needle):
    out = tmp_path / "out"
    assert main(["map", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert not out.exists()


def test_the_drawing_process_draws_what_this_process_would(tmp_path, monkeypatch):
    pngs = []
    for cores in (2, 1):
        monkeypatch.setattr(os, "cpu_count", lambda n=cores: n)
        out = tmp_path / str(cores)
        args = ["map", "--x", "delay_s:0.01:0.05:3", "--y", "b:10:40:2", "--duration", "0.3", "--out", str(out)]
        assert main(args) == 0
        pngs.append((out / "map_wvc_delay_s_b.png").read_bytes())
    assert pngs[0] == pngs[1]
