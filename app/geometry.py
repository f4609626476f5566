"""Scene geometry: the tissue block as a deformable triangle mesh, and the display scale.

Scene units are metres of the *display*: the sim's motion (a few cm) is magnified by ``GAIN`` so it is
visible and stays well above viser's pose-change threshold (~3 µm relative near the origin).
"""

from __future__ import annotations

import numpy as np

GAIN = 10.0
"""Display metres per sim metre along the tool axis (1 cm of motion shows as 10 cm)."""


def tissue_block(n: int = 21, width: float = 0.5, depth: float = 0.22) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A box centred on the z axis, top face at z = 0: an n x n grid on top (it deforms) over a flat bottom.

    Returns (vertices (2 n^2, 3), faces (F, 3) uint32, indentation profile (n^2,) in [0, 1] for the top
    vertices, 1 under the tip, a Gaussian falloff of width/6)."""
    s = np.linspace(-width / 2, width / 2, n)
    gx, gy = np.meshgrid(s, s, indexing="ij")
    top = np.stack([gx.ravel(), gy.ravel(), np.zeros(n * n)], axis=1)
    bottom = top.copy()
    bottom[:, 2] = -depth
    vertices = np.concatenate([top, bottom])
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]  # top, facing +z
    off = n * n
    faces += [np.stack([a + off, c + off, b + off], 1), np.stack([a + off, d + off, c + off], 1)]  # bottom
    # Side walls: walk the perimeter counter-clockwise seen from above, two triangles per edge.
    ring = np.concatenate([idx[:, 0], idx[-1, 1:], idx[-2::-1, -1], idx[0, -2:0:-1]])
    p, q = ring, np.roll(ring, -1)
    faces += [np.stack([p, p + off, q + off], 1), np.stack([p, q + off, q], 1)]
    r2 = gx.ravel() ** 2 + gy.ravel() ** 2
    profile = np.exp(-r2 / (width / 6) ** 2)
    return vertices.astype(np.float32), np.concatenate(faces).astype(np.uint32), profile.astype(np.float32)


def tool_mesh(
    shaft_radius: float = 0.009, shaft_height: float = 0.5, tip_radius: float = 0.016
) -> tuple[np.ndarray, np.ndarray]:
    """A tool as one triangle mesh, tip at the origin: a sphere of tip_radius centred tip_radius above it and a
    shaft of shaft_height rising from the sphere's centre. Returns (vertices (V, 3) float32, faces (F, 3) uint32)."""
    import trimesh  # a dependency of viser

    tip = trimesh.creation.icosphere(subdivisions=2, radius=tip_radius)
    tip.apply_translation((0.0, 0.0, tip_radius))
    shaft = trimesh.creation.cylinder(radius=shaft_radius, height=shaft_height, sections=16)
    shaft.apply_translation((0.0, 0.0, tip_radius + shaft_height / 2))
    tool = trimesh.util.concatenate([tip, shaft])
    return np.asarray(tool.vertices, dtype=np.float32), np.asarray(tool.faces, dtype=np.uint32)
