"""Scene geometry shared by the live page (``wvc_demo.scene``) and the recording's 3-D scene (``recording.scene``):
the display scale, where master and slave stand, the tissue block and its indentation profile, the tool mesh.

Scene units are metres of the *display*: the sim's motion (a few cm) is magnified by ``GAIN`` so it is
visible and stays well above viser's pose-change threshold (~3 µm relative near the origin). The tool axis is
vertical; a positive position (x_m, x_s) points down, into the tissue.
"""

from __future__ import annotations

import numpy as np

GAIN = 10.0
"""Display metres per sim metre along the tool axis (1 cm of motion shows as 10 cm)."""
Y_MASTER, Y_SLAVE = -0.55, 0.55
"""Where the master console (left) and the slave tool over the tissue (right) stand."""
Z_HANDLE = 0.12
"""Master handle height at x_m = 0."""
TISSUE_W = 0.5
"""Width of the square tissue block (display m)."""
TISSUE_DEPTH = 0.22
"""Height of the tissue block below its rest surface (display m)."""
N_SURFACE = 21
"""Points across the tissue surface, each way."""


def dent_profile(r2: np.ndarray, width: float = TISSUE_W) -> np.ndarray:
    """The indentation profile at unit depth at squared distance r2 from under the tip: 1 under the tip, a Gaussian
    falloff of width/6, lowered to 0 at the block's edge (width/2) and clipped to [0, 1] beyond."""
    edge = np.exp(-((width / 2) ** 2) / (width / 6) ** 2)
    return np.clip((np.exp(-r2 / (width / 6) ** 2) - edge) / (1 - edge), 0, 1)


def tissue_parts(n: int = N_SURFACE, width: float = TISSUE_W) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The tissue block as two fixed meshes that a pose and a per-axis scale deform (no vertices re-sent):

    - the body, an open-top box of unit depth (top edge z = 0, bottom z = -1): scaled in z to the block's height;
    - the dent, an n x n sheet over the top, z = -profile, the indentation profile of unit depth (1 under the
      tip, a Gaussian falloff of width/6, lowered to 0 at the edges so the sheet meets the body's top edge):
      scaled in z by the indentation depth (negative: bonded tissue pulled up).

    Returns (body vertices (8 (n-1), 3), body faces, dent vertices (n^2, 3), dent faces), float32 / uint32."""
    s = np.linspace(-width / 2, width / 2, n)
    gx, gy = np.meshgrid(s, s, indexing="ij")
    profile = dent_profile(gx.ravel() ** 2 + gy.ravel() ** 2, width)
    dent = np.stack([gx.ravel(), gy.ravel(), -profile], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    dent_faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])  # facing +z
    # Body: the sheet's perimeter, counter-clockwise seen from above, at z = 0 and z = -1; walls and a bottom.
    ring = np.concatenate([idx[:, 0], idx[-1, 1:], idx[-2::-1, -1], idx[0, -2:0:-1]])
    m = ring.size
    top = dent[ring].copy()
    top[:, 2] = 0.0
    bottom = top.copy()
    bottom[:, 2] = -1.0
    body = np.concatenate([top, bottom])
    p, q = np.arange(m), np.roll(np.arange(m), -1)
    walls = [np.stack([p, p + m, q + m], 1), np.stack([p, q + m, q], 1)]
    c0, c1, c2, c3 = m + np.arange(4) * (n - 1)  # the bottom's corners, counter-clockwise from above
    bottom_faces = np.array([[c0, c2, c1], [c0, c3, c2]])  # facing -z
    body_faces = np.concatenate([*walls, bottom_faces])
    return body.astype(np.float32), body_faces.astype(np.uint32), dent.astype(np.float32), dent_faces.astype(np.uint32)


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

