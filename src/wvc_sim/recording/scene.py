"""The recording's 3-D scene: master handle, tool and tissue surface, drawn with rerun at >= ``SCENE_HZ``.

The geometry (display scale, positions, the tissue block and its indentation profile) is the live page's
(``wvc_sim.geometry``); the sim's cm of motion is magnified ``GAIN`` times, tool axis vertical, +x_s is down.
"""

from __future__ import annotations

import numpy as np

from ..geometry import GAIN, N_SURFACE, TISSUE_DEPTH, TISSUE_W, Y_MASTER, Y_SLAVE, Z_HANDLE, dent_profile
from ..signals import INDEX

SCENE_HZ = 30.0
_SURF_Y = np.linspace(-TISSUE_W / 2, TISSUE_W / 2, N_SURFACE)
_SURF_PROFILE = dent_profile(_SURF_Y**2)  # the surface line through the tip: the live dent's middle row


def log_furniture(rr, rec, surface: float) -> None:
    """Scene furniture (static): master base, handle knob, tissue block (its top at the rest ``surface``), tool."""
    rec.log(
        "/scene/master/base",
        rr.Boxes3D(centers=[[0, Y_MASTER, -0.24]], half_sizes=[[0.11, 0.11, 0.02]], colors=[(70, 75, 85)]),
        static=True,
    )
    rec.log(
        "/scene/master/handle/knob",
        rr.Ellipsoids3D(centers=[[0, 0, 0.03]], half_sizes=[[0.045] * 3], colors=[(40, 110, 200)], fill_mode="solid"),
        static=True,
    )
    z0 = -GAIN * surface
    rec.log(
        "/scene/slave/tissue/block",
        rr.Boxes3D(
            centers=[[0, Y_SLAVE, z0 - TISSUE_DEPTH / 2]],
            half_sizes=[[TISSUE_W / 2, TISSUE_W / 2, TISSUE_DEPTH / 2]],
            colors=[(236, 170, 160, 90)],
            fill_mode="solid",
        ),
        static=True,
    )
    rec.log(
        "/scene/slave/tool/shaft",
        rr.Capsules3D(lengths=[0.4], radii=[0.012], colors=[(180, 180, 190)]),
        static=True,
    )
    rec.log("/scene/slave/tool/tip", rr.Points3D([[0, 0, 0]], radii=[0.02], colors=[(220, 90, 40)]), static=True)


def send_scene(rr, rec, idx: list, rows: np.ndarray, surface: float, unilateral: bool) -> None:
    """The scene at the rows' steps (``idx``: their timeline column): handle, tool and the indented surface."""
    m = rows.shape[0]
    x_m, x_s = rows[:, INDEX["x_m"]], rows[:, INDEX["x_s"]]
    hand = np.stack([np.zeros(m), np.full(m, Y_MASTER), Z_HANDLE - GAIN * x_m], axis=1)
    tool = np.stack([np.zeros(m), np.full(m, Y_SLAVE), -GAIN * x_s], axis=1)
    rec.send_columns("/scene/master/handle", indexes=idx, columns=rr.Transform3D.columns(translation=hand), strict=True)
    rec.send_columns("/scene/slave/tool", indexes=idx, columns=rr.Transform3D.columns(translation=tool), strict=True)
    depth = x_s - surface
    if unilateral:
        depth = np.maximum(depth, 0.0)
    z = -GAIN * (surface + depth[:, None] * _SURF_PROFILE[None, :])  # (m, N_SURFACE)
    pts = np.stack([np.zeros_like(z), np.broadcast_to(Y_SLAVE + _SURF_Y, z.shape), z], axis=2).astype(np.float32)
    rec.send_columns(
        "/scene/slave/tissue/surface",
        indexes=idx,
        columns=rr.LineStrips3D.columns(strips=list(pts)).partition(lengths=[1] * m),
        strict=True,
    )
