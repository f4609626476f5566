"""The `wvc-sim` contract: JSON keys, tables, presets, and every bad input refused with exit status 2."""

from __future__ import annotations

import json

import pytest

from wvc_sim.cli import main
from wvc_sim.params import Params
from wvc_sim.presets import make_params, preset_names

JSON_KEYS = {
    "structure",
    "steps",
    "diverged",
    "rmse_velocity",
    "rmse_position",
    "rmse_force",
    "peak_contact_force",
    "E_m_final",
    "E_s_final",
    "channel_energy_min",
    "achieved_k_p_mean",
    "achieved_k_f_mean",
    "rmse_position_now",
    "rmse_force_now",
}


def test_run_json_has_the_contract_keys(capsys):
    assert main(["run", "--set", "duration_s=2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= JSON_KEYS
    assert out["structure"] == "wvc" and out["steps"] == 2000 and out["diverged"] is False


def test_run_writes_csv(tmp_path, capsys):
    f = tmp_path / "t.csv"
    assert main(["run", "--preset", "paper_fig13_wvt", "--set", "duration_s=1", "--out", str(f)]) == 0
    lines = f.read_text().splitlines()
    assert lines[0].startswith("t,f_h,x_m,xm_dot") and len(lines) == 1001


def test_run_reports_divergence_and_reconstruction(capsys):
    assert main(["run", "--preset", "paper_fig12_direct", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["diverged"] is True and "safety limit" in out["diverged_reason"]
    assert main(["run", "--set", "structure=ye2009_force", "duration_s=1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["reconstructed"] is True


@pytest.mark.parametrize(
    "pair,needle",
    [
        ("foo=1", "unknown key 'foo'"),
        ("b=abc", "b='abc' refused: not a number"),
        ("b=nan", "b=nan refused"),
        ("k_f=inf", "k_f=inf refused"),
        ("Mm=0", "Mm=0.0 refused: allowed (0, 1000] kg"),
        ("b=-1", "b=-1.0 refused: allowed (0, 100000] N s/m"),
        ("k_p=0", "k_p=0.0 refused: allowed (0, 1000]"),
        ("k_f=-2", "k_f=-2.0 refused"),
        ("delay_s=-0.1", "delay_s=-0.1 refused: allowed [0, 5] s"),
        ("duration_s=0", "duration_s=0.0 refused: allowed (0, 3600] s"),
        ("reg_alpha=0", "reg_alpha=0.0 refused: allowed (0, 1]"),
        ("reg_alpha=1.01", "reg_alpha=1.01 refused: allowed (0, 1]"),
        ("structure=kawashima", "structure='kawashima' refused: allowed one of direct|wvt|wvc"),
        ("contact=glued", "contact='glued' refused"),
        ("b", "expected KEY=VALUE"),
    ],
)
def test_bad_input_refused_with_field_and_range(pair, needle, tmp_path, capsys):
    out = tmp_path / "x.csv"
    assert main(["run", "--set", pair, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert not out.exists()


def test_rounding_and_condition_notes(capsys):
    assert main(["run", "--set", "delay_s=0.2004", "k_p=2", "k_f=1", "duration_s=0.5", "--json"]) == 0
    err = capsys.readouterr().err
    assert "rounded to 200 steps" in err
    assert "k_f >= k_p (Eq. 33) fails" in err
    assert "(Eq. 42)" in err


def test_unknown_preset_and_command_exit_2(capsys):
    assert main(["run", "--preset", "nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown preset 'nope'" in err[0] and "paper_fig14_wvc" in err[0]
    with pytest.raises(SystemExit) as e:
        main(["fly"])
    assert e.value.code == 2


def test_preset_from_a_path(tmp_path, capsys):
    f = tmp_path / "mine.toml"
    f.write_text('title = "mine"\n[params]\nstructure = "wvt"\nduration_s = 0.5\nb = 20\n')
    assert main(["run", "--preset", str(f), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["structure"] == "wvt" and out["steps"] == 500


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (b"[params]\nstructure = wvt\n", "TOML syntax error"),
        (b'[params]\nb = "forty"\n', "b='forty' refused"),
        (b"[params]\nk_p = -1\n", "k_p=-1.0 refused"),
        (b"[params]\nbogus = 1\n", "unknown field 'bogus'"),
        (b"params = 3\n", "params: must be a table"),
        (b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe", "not a text file"),
    ],
)
def test_malformed_preset_refused_in_one_line(tmp_path, capsys, content, problem):
    f = tmp_path / "bad.toml"
    f.write_bytes(content)
    assert main(["run", "--preset", str(f), "--json"]) == 2
    cap = capsys.readouterr()
    assert cap.out == ""
    err = cap.err.strip().splitlines()
    assert len(err) == 1, err
    assert str(f) in err[0] and problem in err[0], err[0]
    assert "Traceback" not in cap.err


def test_missing_preset_file_refused(tmp_path, capsys):
    assert main(["run", "--preset", str(tmp_path / "none.toml")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_compare_lists_every_structure_and_the_missing_one(capsys):
    assert main(["compare", "--set", "duration_s=3", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    names = [r["structure"] for r in rows]
    assert names[:7] == ["direct", "wvt", "wvc", "bate2011", "ye2009_force", "ye2010_trajectory", "tdpa"]
    missing = [r for r in rows if r.get("not_implemented")]
    assert missing and "not implemented: source unavailable" in missing[0]["label"]
    assert next(r for r in rows if r["structure"] == "bate2011")["b"] == 600.0  # the paper's b for [36]


def test_every_preset_loads():
    names = preset_names()
    assert {"paper_fig12_direct", "paper_fig14_wvc", "paper_fig20_scaled_0p5_2", "paper_fig21_scaled_0p05_20"} <= set(
        names
    )
    for n in names:
        assert isinstance(make_params(n), Params)


def test_bench_json(capsys):
    assert main(["bench", "--json", "--lanes", "200", "--batch-seconds", "0.2"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert {"single_lane_steps_per_s", "batch_lane_steps_per_s", "batch_lanes"} <= set(r)
    assert r["batch_lanes"] == 200 and r["single_lane_steps_per_s"] > 0
