"""The live plots (wvc_demo.plots) follow the structure and show the positions: WVC's reservoirs and regulator gains
only where they mean something, the channel energy E_ch always, and k_p·x_m against x_s. A real viser server
(no browser): the handles' state is what every page is sent."""

from __future__ import annotations

import numpy as np
import pytest
import viser

from wvc_demo.plots import GHOST_COLS, MAIN, PLOTS, Plots
from wvc_sim.params import Params


@pytest.fixture
def plots():
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        yield Plots(server.gui)
    finally:
        server.stop()


def _feed(plots: Plots, p: Params, **signals: float) -> None:
    n = 20
    t = np.linspace(0.0, 1.0, n)
    main = np.zeros((n, len(MAIN)))
    for k, v in signals.items():
        main[:, MAIN.index(k)] = v
    plots.update(t, main, np.zeros((n, len(GHOST_COLS))), p, which=tuple(PLOTS))


def _labels(h) -> list[str]:
    return [s["label"] if isinstance(s, dict) else s.label for s in h.series][1:]


@pytest.mark.parametrize(
    ("structure", "energy", "gains"),
    [
        ("wvc", ["E'_m", "E'_s", "E_ch"], True),
        ("tdpa", ["W_M", "W_S", "E_ch"], False),
        ("wvt", ["E_ch"], False),
        ("direct", ["E_ch"], False),
        ("bate2011", ["E_ch"], False),
    ],
)
def test_the_plots_follow_the_structure(plots, structure, energy, gains):
    p = Params(structure=structure)
    plots.set_structure(structure)
    _feed(plots, p, E_m=3.0, E_s=4.0, E_ch=5.0)
    h = plots.handles
    assert _labels(h["energy"]) == energy and h["energy"].title.startswith("Energy")
    assert h["gains"].visible == gains
    assert sum(x.visible for x in h.values()) == len(PLOTS) - (not gains)
    for x in h.values():
        if x.visible:
            assert len(x.data) == len(x.series), f"{x.title}: data and series differ in number"
    assert np.allclose(h["energy"].data[-1], 5.0)  # E_ch is the last series in every layout
    plots.set_structure("wvc")  # and back
    _feed(plots, Params(structure="wvc"), E_m=3.0, E_s=4.0, E_ch=5.0)
    assert _labels(h["energy"]) == ["E'_m", "E'_s", "E_ch"] and h["gains"].visible
    assert [np.asarray(a)[0] for a in h["energy"].data[1:]] == [3.0, 4.0, 5.0]


def test_a_hidden_plot_is_sent_nothing(plots):
    plots.set_structure("wvt")
    _feed(plots, Params(structure="wvt"), k_m=0.5)
    before = plots.handles["gains"].data
    _feed(plots, Params(structure="wvt"), k_m=0.7)
    assert plots.handles["gains"].data is before


def test_the_position_plot_shows_k_p_x_m_against_x_s_in_mm(plots):
    p = Params(structure="wvc", k_p=0.5, k_f=2.0)
    plots.set_structure("wvc")
    _feed(plots, p, x_m=0.01, x_s=0.004)
    h = plots.handles["position"]
    assert _labels(h) == ["k_p·x_m", "x_s"]
    assert np.allclose(h.data[1], 5.0) and np.allclose(h.data[2], 4.0)
