"""The shipped data is package data: every preset, delay trace and lesson is found through importlib.resources.

CI also runs this module against the installed wheel from an unrelated folder, with WVC_SIM_INSTALLED=1: then
``wvc_sim`` must come from site-packages, not from this checkout.
"""

from __future__ import annotations

import os
from importlib import resources as ir
from pathlib import Path

import pytest

import wvc_sim
from wvc_sim import Params, resources
from wvc_sim.channel import load_delay_trace
from wvc_sim.presets import load_preset, make_params, preset_meta, preset_names

REPO_ASSETS = Path(__file__).resolve().parents[1] / "assets"


def test_imported_from_where_expected():
    here = Path(wvc_sim.__file__).resolve()
    if os.environ.get("WVC_SIM_INSTALLED"):
        assert "site-packages" in here.parts, here
        assert REPO_ASSETS.parent not in here.parents, here


@pytest.mark.parametrize("kind", sorted(resources.KINDS))
def test_every_shipped_file_is_found(kind):
    found = resources.names(kind)
    if kind != "lessons":
        assert found, kind
    in_repo = sorted(p.stem for p in (REPO_ASSETS / kind).glob("*" + resources.KINDS[kind]))
    if REPO_ASSETS.is_dir():  # the checkout beside the installed copy: the wheel carries all of it
        assert found == in_repo
    for name in found:
        f = resources.find(kind, name)
        assert f is not None and f.is_file()
        assert f.read_bytes()
        assert ir.files("wvc_sim.assets").joinpath(kind, name + resources.KINDS[kind]).is_file()


def test_every_preset_makes_params_and_has_a_title():
    for name in preset_names():
        assert isinstance(make_params(name), Params), name
        assert load_preset(name) is not None
        assert preset_meta(name).get("title"), name


def test_shipped_trace_by_name_whatever_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for name in resources.names("delay_traces"):
        load_delay_trace.cache_clear()
        t, fwd, back = load_delay_trace(name + ".csv")
        assert t.size > 10 and fwd.min() >= 0 and back.min() >= 0
    assert Params(delay_trace="zigbee_rtt135.csv", delay_s=0.0675).network


@pytest.mark.parametrize("bad", ["../presets/paper_fig14_wvc", "/etc/passwd", ".hidden", ""])
def test_find_takes_names_only(bad):
    assert resources.find("presets", bad) is None
