"""The 3-D scene (wvc_demo.scene) shows the physics: the tissue's top follows the indentation both ways with its
faces up (never a negative scale, which turns them away from the camera), the dent and the tool stay inside the
block, and the master handle on its rail; what is drawn clamped is said in the scene. A real viser server (no
browser): the handles' state is what every page is sent."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import viser

from wvc_demo.scene import DENT_MAX, HANDLE_HIGH, HANDLE_LOW, Scene
from wvc_sim.geometry import GAIN, TISSUE_DEPTH, tissue_parts
from wvc_sim.params import Params
from wvc_sim.signals import INDEX, NAMES


@pytest.fixture(scope="module")
def scene():
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        yield Scene(server)
    finally:
        server.stop()


def _draw(scene: Scene, p: Params, hand_x: float | None = None, **signals: float) -> None:
    rows = np.zeros((p.n_fwd + 2, len(NAMES)))
    rows[:, 0] = np.arange(rows.shape[0]) * p.dt
    for k, v in signals.items():
        rows[:, INDEX[k]] = v
    scene.update(SimpleNamespace(params=p), rows, hand_x)


def _top(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """The top sheet shown, in the tissue's frame (its scale applied), and its faces."""
    shown = [m for m in (scene.dent, scene.bulge) if m.visible]
    assert len(shown) == 1, "exactly one top sheet is drawn"
    sheet = shown[0]
    assert np.all(np.asarray(sheet.scale) > 0), f"a scale <= 0 turns the top's faces away: {sheet.scale}"
    return np.asarray(sheet.vertices) * np.asarray(sheet.scale), np.asarray(sheet.faces)


@pytest.mark.parametrize("x_s_mm", [-30.0, -5.0, -0.5, 0.0, 0.5, 5.0, 30.0])
def test_the_tissue_top_follows_the_tip_both_ways_facing_up(scene, x_s_mm):
    """Bonded contact: pressed, the top dips under the tip; pulled up, it rises with it; each face's normal points
    up (+z), so the page, which culls back faces, draws it; past DENT_MAX the dent and the tip stop there."""
    p = Params(structure="wvc", k_p=0.5, k_f=2.0)
    _draw(scene, p, x_s=x_s_mm / 1e3, f_s=x_s_mm / 10)
    v, f = _top(scene)
    normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    assert np.all(normals[:, 2] > 0), "a face of the tissue's top faces down"
    depth = min(GAIN * abs(x_s_mm) / 1e3, DENT_MAX)
    centre = v[np.argmin(np.hypot(v[:, 0], v[:, 1])), 2]
    if abs(x_s_mm) >= 0.5:
        assert np.isclose(centre, -np.sign(x_s_mm) * depth, atol=1e-6), (centre, depth)
    assert -TISSUE_DEPTH < centre < TISSUE_DEPTH  # inside the block: never out through its bottom
    tip = scene.tool.position[2]
    assert np.isclose(tip, centre, atol=2e-4), "the tip is drawn where the surface is (within MIN_DENT)"
    assert scene.slave_clamped.visible == (GAIN * abs(x_s_mm) / 1e3 > DENT_MAX)


def test_a_diverged_slave_is_drawn_at_the_block_edge_and_the_scene_says_so(scene):
    p = Params(structure="direct")
    _draw(scene, p, x_s=0.5, f_s=100.0)  # half a metre: 5 display metres, through the floor
    v, _ = _top(scene)
    assert np.isclose(v[:, 2].min(), -DENT_MAX, atol=1e-6) and DENT_MAX < TISSUE_DEPTH
    assert np.isclose(scene.tool.position[2], -DENT_MAX) and scene.slave_clamped.visible
    _draw(scene, p, x_s=0.001)
    assert not scene.slave_clamped.visible


def test_unilateral_contact_leaves_the_surface_flat_while_the_tip_is_above_it(scene):
    p = Params(structure="wvc", contact="unilateral", surface=0.005)
    _draw(scene, p, x_s=-0.005)
    v, _ = _top(scene)
    assert scene.dent.visible and np.ptp(v[:, 2]) < 1e-3  # flat, at the rest surface
    assert np.isclose(scene.dent.position[2], -GAIN * 0.005) and scene.tool.position[2] > scene.dent.position[2]


@pytest.mark.parametrize(("x_m", "hand_x"), [(0.0, 0.0), (0.01, -0.01), (1.2, 0.0), (-1.2, 0.0), (0.0, 0.05)])
def test_the_master_handle_and_hand_marker_stay_on_the_rail(scene, x_m, hand_x):
    _draw(scene, Params(), hand_x=hand_x, x_m=x_m)
    z, z_hand = scene.handle.position[2], scene.gizmo.position[2]
    assert HANDLE_LOW <= z <= HANDLE_HIGH and HANDLE_LOW <= z_hand <= HANDLE_HIGH
    free = HANDLE_LOW <= scene.hand_z(x_m) <= HANDLE_HIGH and HANDLE_LOW <= scene.hand_z(hand_x) <= HANDLE_HIGH
    assert scene.master_clamped.visible == (not free)
    if free:
        assert np.isclose(z, scene.hand_z(x_m)) and np.isclose(z_hand, scene.hand_z(hand_x))


def test_the_bulge_is_the_dent_mirrored_with_the_same_faces(scene):
    """Pulled up, the top is the dent sheet mirrored in z with the same faces: its normals point up too."""
    _, _, dent, faces = tissue_parts()
    assert np.array_equal(np.asarray(scene.bulge.vertices)[:, 2], -dent[:, 2])
    assert np.array_equal(np.asarray(scene.bulge.faces), faces)
