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
    shaft_radius: float = 0.009, shaft_height: float = 0.5, tip_radius: float = 0.016, sections: int = 16
) -> tuple[np.ndarray, np.ndarray]:
    """A tool as one triangle mesh, tip at the origin: a sphere of tip_radius centred tip_radius above it and a
    shaft of shaft_height rising from the sphere's centre. Returns (vertices (V, 3) float32, faces (F, 3) uint32),
    every face counter-clockwise seen from outside."""
    tip, tip_faces = _sphere(tip_radius, sections // 2, sections)
    tip[:, 2] += tip_radius
    shaft, shaft_faces = _cylinder(shaft_radius, shaft_height, sections)
    shaft[:, 2] += tip_radius
    vertices = np.concatenate([tip, shaft])
    faces = np.concatenate([tip_faces, shaft_faces + len(tip)])
    return vertices.astype(np.float32), faces.astype(np.uint32)


def _ring(radius: float, z: float, sections: int) -> np.ndarray:
    phi = 2 * np.pi * np.arange(sections) / sections
    return np.stack([radius * np.cos(phi), radius * np.sin(phi), np.full(sections, z)], axis=1)


def _fan(center: int, ring: np.ndarray, up: bool) -> np.ndarray:
    """Triangles from a centre vertex to a ring of vertex indices (counter-clockwise from +z), facing +z if up."""
    a, b = ring, np.roll(ring, -1)
    c = np.full_like(ring, center)
    return np.stack([c, a, b] if up else [c, b, a], axis=1)


def _band(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The quads between two rings of vertex indices (lower below upper), as outward-facing triangles."""
    a, b = lower, np.roll(lower, -1)
    c, d = np.roll(upper, -1), upper
    return np.concatenate([np.stack([a, b, c], axis=1), np.stack([a, c, d], axis=1)])


def _sphere(radius: float, rings: int, sections: int) -> tuple[np.ndarray, np.ndarray]:
    """A latitude-longitude sphere centred at the origin: poles and rings - 1 rings of ``sections`` vertices."""
    theta = np.pi * np.arange(1, rings) / rings  # from the north pole
    body = np.concatenate([_ring(radius * np.sin(t), radius * np.cos(t), sections) for t in theta])
    vertices = np.concatenate([[(0.0, 0.0, radius)], body, [(0.0, 0.0, -radius)]])
    idx = 1 + np.arange((rings - 1) * sections).reshape(rings - 1, sections)
    south = len(vertices) - 1
    faces = [_fan(0, idx[0], up=True)]
    faces += [_band(idx[k + 1], idx[k]) for k in range(rings - 2)]
    faces.append(_fan(south, idx[-1], up=False))
    return vertices, np.concatenate(faces)


def _cylinder(radius: float, height: float, sections: int) -> tuple[np.ndarray, np.ndarray]:
    """A closed cylinder on the z axis from z = 0 to z = height; the caps have vertices of their own (sharp rims)."""
    side = np.concatenate([_ring(radius, 0.0, sections), _ring(radius, height, sections)])
    caps = np.concatenate([side, [(0.0, 0.0, 0.0), (0.0, 0.0, height)]])
    vertices = np.concatenate([side, caps])
    n = 2 * sections
    low, high = np.arange(sections), sections + np.arange(sections)
    faces = [_band(low, high), _fan(2 * n, n + low, up=False), _fan(2 * n + 1, n + high, up=True)]
    return vertices, np.concatenate(faces)
