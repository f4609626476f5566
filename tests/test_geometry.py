"""The shared 3-D geometry (``wvc_sim.geometry``): the tool mesh is closed where it should be and faces outward."""

from __future__ import annotations

import numpy as np

from wvc_sim.geometry import _cylinder, _sphere, tool_mesh


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    """Divergence theorem: positive when every face is counter-clockwise seen from outside."""
    return float(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6)


def _edges_paired(f: np.ndarray) -> bool:
    """Every directed edge once, and its reverse too: a closed, consistently oriented surface."""
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    edges = set(map(tuple, e))
    return len(edges) == len(e) and all((b, a) in edges for a, b in edges)


def test_the_sphere_is_closed_and_faces_outward():
    v, f = _sphere(0.5, 8, 16)
    assert _edges_paired(f)
    assert 0.9 * (4 / 3) * np.pi * 0.5**3 < _signed_volume(v, f) < (4 / 3) * np.pi * 0.5**3
    assert np.allclose(np.linalg.norm(v, axis=1), 0.5)


def test_the_tool_is_a_sphere_and_a_shaft_of_the_given_sizes_facing_outward():
    r_shaft, h, r_tip = 0.009, 0.5, 0.016
    v, f = tool_mesh(r_shaft, h, r_tip)
    assert v.dtype == np.float32 and f.dtype == np.uint32 and f.max() < len(v)
    assert np.isclose(v[:, 2].min(), 0.0) and np.isclose(v[:, 2].max(), r_tip + h)
    sphere, cylinder = (4 / 3) * np.pi * r_tip**3, np.pi * r_shaft**2 * h
    assert 0.9 * (sphere + cylinder) < _signed_volume(v.astype(float), f.astype(int)) < sphere + cylinder
    cv, cf = _cylinder(r_shaft, h, 16)
    assert _signed_volume(cv, cf) > 0.9 * cylinder
