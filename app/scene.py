"""The 3-D scene: master handle (left), the delayed channel with its signals in flight, slave tool in tissue (right).

The tool axis is vertical; a positive position (x_m, x_s) points down, into the tissue. Every update is one
``server.atomic()`` frame built from a snapshot and the ring buffer; nothing here touches the simulation.
"""

from __future__ import annotations

import numpy as np
import viser

from wvc_sim.geometry import GAIN, TISSUE_DEPTH, Y_MASTER, Y_SLAVE, Z_HANDLE, tissue_parts, tool_mesh
from wvc_sim.signals import INDEX

from .viser_compat import set_position

Z_FWD, Z_BACK = 0.52, 0.36  # the two channel lanes
N_DOTS = 24  # samples per lane: the wave in flight is a line through them
WAVE_PX = 4.0  # its thickness on screen
MIN_DENT = 1e-4  # display m: the dent's z scale never reaches 0 (a singular scale has no normals)
DENT_MAX = 0.9 * TISSUE_DEPTH
"""The deepest indentation drawn, either way (display m): a dent never pokes out through the block's bottom, and
the tool's tip is drawn at most this far from the rest surface (past it, the scene says so)."""
SURFACE_MAX = 0.2
"""The furthest the rest surface is drawn from z = 0 (display m; the Plant tab's surface slider spans it)."""
BASE_TOP = -0.22
"""The master base's top face (display m)."""
HANDLE_LOW, HANDLE_HIGH = BASE_TOP + 0.06, 0.40
"""The master handle's travel along its rail (display m): its grip rests on the base at the low end, its knob at
the rail's top at the high end. x_m beyond it is drawn at the end it passed (and the scene says so)."""
RAIL_TOP = HANDLE_HIGH + 0.05
CLAMP_LABEL_Z = -0.4  # where the scene says a position is drawn clamped: under the master's and the slave's names
GHOST_DY = (-0.2, -0.14, -0.08, 0.09, 0.15, 0.21, -0.26)  # ghost tools across the tissue (main tool at 0)
PEAK_DECAY = 0.997  # per frame of sim: the waves' height scale forgets an old peak in a few seconds
ARROW_PER_N = 0.12  # display metres per newton, clamped at ARROW_MAX
ARROW_MAX = 0.4
FLOOR, FLOOR_CELL, FLOOR_Z = (2.4, 1.2), 0.1, -0.26  # display m
FLOOR_COLOR, FLOOR_CENTRE = (215, 215, 215), (150, 150, 150)
FLOOR_PX = 2.0  # screen px: 1 px at the software render scale (0.5), no gaps
_I = {k: INDEX[k] for k in ("x_m", "x_s", "xm_dot", "f_s", "fp_md")}
_TISSUE = np.array([236.0, 170.0, 160.0])
_PRESS = np.array([200.0, 30.0, 45.0])
_PULL = np.array([110.0, 90.0, 210.0])
_POS, _NEG, _MID = np.array([240.0, 120.0, 20.0]), np.array([30.0, 120.0, 240.0]), np.array([200.0, 200.0, 200.0])


def floor_lines(
    width: float = FLOOR[0], height: float = FLOOR[1], cell: float = FLOOR_CELL, z: float = FLOOR_Z
) -> tuple[np.ndarray, np.ndarray]:
    """The floor grid as line segments ((n, 2, 3) float32 and their (n, 2, 3) uint8 colours; lines through the
    centre darker), one draw of thin lines. viser's ``add_grid`` is a shader over the plane's whole area, lit
    and shadow-receiving: in software WebGL, where a render costs per pixel, that is dear (docs/live-page.md)."""
    xs = np.linspace(-width / 2, width / 2, round(width / cell) + 1)
    ys = np.linspace(-height / 2, height / 2, round(height / cell) + 1)
    segments = [[[x, -height / 2, z], [x, height / 2, z]] for x in xs]
    segments += [[[-width / 2, y, z], [width / 2, y, z]] for y in ys]
    centre = np.abs(np.concatenate([xs, ys])) < cell / 2
    rgb = np.where(centre[:, None], FLOOR_CENTRE, FLOOR_COLOR).astype(np.uint8)
    return np.array(segments, np.float32), np.repeat(rgb[:, None, :], 2, axis=1)


def _diverging(values: np.ndarray, scale: float) -> np.ndarray:
    """Orange for positive, blue for negative, grey near zero: (n, 3) uint8."""
    s = np.clip(values / scale, -1.0, 1.0)[:, None]
    rgb = np.where(s >= 0, _MID + s * (_POS - _MID), _MID - s * (_NEG - _MID))
    return rgb.astype(np.uint8)


def _clamp_label(sc, root: str, y: float, text: str) -> viser.LabelHandle:
    """The hidden warning above a part that a frame shows while the part is drawn clamped at its end."""
    return sc.add_label(f"{root}/clamped", text, position=(0, y, CLAMP_LABEL_Z), anchor="top-center", visible=False)


def _arrow(start: np.ndarray, force: float) -> np.ndarray:
    length = max(-ARROW_MAX, min(ARROW_MAX, ARROW_PER_N * force))
    if abs(length) < 1e-3:
        length = 1e-3  # a zero-length arrow has no direction
    end = start + np.array([0.0, 0.0, length])
    return np.array([[start, end]], dtype=np.float32)


class Scene:
    """Builds the scene once, then ``update`` moves it (>= 30 Hz from the publisher thread)."""

    def __init__(self, server: viser.ViserServer, api=None):
        """On ``api``'s scene (the server's, every page's, by default; a client's for one page)."""
        self.server = server
        self.api = server if api is None else api
        sc = self.api.scene
        server.initial_camera.position = (1.3, -0.25, 0.55)
        server.initial_camera.look_at = (0.0, 0.02, 0.1)
        server.initial_camera.up = (0.0, 0.0, 1.0)
        sc.set_up_direction("+z")
        # The page renders every frame that moves something, in software on a machine without a GPU driver:
        # no shadow maps (one more pass each) and no environment map (image lighting at every pixel, dear in
        # software): docs/live-page.md.
        sc.configure_default_lights(enabled=True, cast_shadow=False)
        sc.configure_environment_map(None)
        sc.add_light_ambient("/ambient", intensity=1.5)  # what the environment map lit: the sides in shade
        floor, floor_colors = floor_lines()
        sc.add_line_segments("/floor", floor, colors=floor_colors, thickness=FLOOR_PX, thickness_units="screen")
        self._add_master(sc)
        self._add_slave(sc)
        self._add_channel(sc)
        self._add_forces(sc)
        self._label_key: tuple | None = None
        self._peak = [1e-6, 1e-6]
        self._peak_t = None  # sim time of the row the waves last showed (paused: nothing moves, nothing decays)
        self.ghost_labels: dict[str, viser.LabelHandle] = {}
        self._ghost_shown: dict[str, bool] = {}

    def _add_master(self, sc) -> None:
        """The master console: base, rail, the handle (x_m) and the draggable hand target (hand_x)."""
        # Master console: base, rail, the handle (actual x_m) and a draggable hand target (hand_x).
        base = (0, Y_MASTER, BASE_TOP - 0.02)
        sc.add_box("/master/base", color=(70, 75, 85), dimensions=(0.22, 0.22, 0.04), position=base)
        rail = (0, Y_MASTER, (BASE_TOP + RAIL_TOP) / 2)
        sc.add_cylinder("/master/rail", radius=0.008, height=RAIL_TOP - BASE_TOP, color=(150, 150, 160), position=rail)
        self.handle = sc.add_frame("/master/handle", show_axes=False, position=(0, Y_MASTER, Z_HANDLE))
        sc.add_icosphere("/master/handle/knob", radius=0.045, color=(40, 110, 200), position=(0, 0, 0.03))
        sc.add_cylinder("/master/handle/grip", radius=0.02, height=0.08, color=(30, 60, 110), position=(0, 0, -0.02))
        self.gizmo = sc.add_transform_controls(
            "/master/hand",
            scale=0.22,
            active_axes=(False, False, True),
            disable_rotations=True,
            disable_sliders=True,
            translation_limits=((-1, 1), (-1, 1), (HANDLE_LOW, HANDLE_HIGH)),  # the hand target stays on the rail
            position=(0.0, Y_MASTER - 0.13, Z_HANDLE),
        )
        sc.add_icosphere("/master/hand/marker", radius=0.018, color=(250, 200, 60), opacity=0.8)
        sc.add_label("/master/label", "master (operator)", position=(0, Y_MASTER, -0.32), anchor="top-center")
        lo, hi = (Z_HANDLE - HANDLE_HIGH) / GAIN * 1e3, (Z_HANDLE - HANDLE_LOW) / GAIN * 1e3
        self.master_clamped = _clamp_label(
            sc, "/master", Y_MASTER, f"⚠ x_m or the hand target past the rail ({lo:.0f}..{hi:.0f} mm): drawn at its end"
        )

    def _add_slave(self, sc) -> None:
        """The slave tool over the tissue block: the body, the dent and bulge sheets of its top, the clamp label."""
        # Slave: tool (shaft + tip) above the tissue block.
        self.tool = sc.add_frame("/slave/tool", show_axes=False, position=(0, Y_SLAVE, 0.0))
        sc.add_cylinder("/slave/tool/shaft", radius=0.012, height=0.55, color=(190, 195, 205), position=(0, 0, 0.305))
        sc.add_icosphere("/slave/tool/tip", radius=0.02, color=(120, 125, 135), position=(0, 0, 0.02))
        # Tissue: a body scaled to the block's height and a top sheet scaled by the indentation (geometry sent
        # once; a frame sends their poses and scales). Pressed, the top is the dent sheet (z = -profile); pulled up
        # (bonded contact), the bulge sheet (z = +profile), each scaled by a positive depth: a negative scale would
        # turn the sheet's faces away from the camera, and the page culls back faces (the top would vanish).
        body, body_faces, dent, dent_faces = tissue_parts()
        bulge = dent * np.array([1.0, 1.0, -1.0], np.float32)
        rest = tuple(int(c) for c in _TISSUE)
        self.tissue = sc.add_mesh_simple(
            "/slave/tissue", body, body_faces, color=rest, scale=(1.0, 1.0, TISSUE_DEPTH), position=(0, Y_SLAVE, 0.0)
        )
        self.dent = sc.add_mesh_simple(
            "/slave/tissue_top", dent, dent_faces, color=rest, scale=(1.0, 1.0, MIN_DENT), position=(0, Y_SLAVE, 0.0)
        )
        self.bulge = sc.add_mesh_simple(
            "/slave/tissue_bulge",
            bulge,
            dent_faces,
            color=rest,
            scale=(1.0, 1.0, MIN_DENT),
            position=(0, Y_SLAVE, 0.0),
            visible=False,
        )
        self.slave_clamped = _clamp_label(
            sc,
            "/slave",
            Y_SLAVE,
            f"⚠ x_s past ±{DENT_MAX / GAIN * 1e3:.0f} mm of the surface: drawn at the block's edge",
        )
        self._tip_range = (-DENT_MAX, DENT_MAX)  # display z the tool's tip is drawn within (follows the surface)
        sc.add_label("/slave/label", "slave tool + tissue", position=(0, Y_SLAVE, -0.32), anchor="top-center")

    def _add_channel(self, sc) -> None:
        """The channel: two lanes, each a line through its samples in flight, and their labels."""
        # Channel: two lanes; a sample's place along its lane is how long ago its value was sent.
        line = np.array([[[0, Y_MASTER + 0.1, z], [0, Y_SLAVE - 0.1, z]] for z in (Z_FWD, Z_BACK)], dtype=np.float32)
        sc.add_line_segments("/channel/lines", line, colors=(120, 120, 130), thickness=1.5, thickness_units="screen")
        self._frac = (np.arange(N_DOTS) + 0.5) / N_DOTS
        ys = Y_MASTER + 0.1 + self._frac * (Y_SLAVE - Y_MASTER - 0.2)
        fwd = np.stack([np.zeros(N_DOTS), ys, np.full(N_DOTS, Z_FWD)], 1)
        back = np.stack([np.zeros(N_DOTS), ys[::-1], np.full(N_DOTS, Z_BACK)], 1)
        # Each lane's signals in flight: one line through its N_DOTS samples, raised by the value and coloured by
        # it, per vertex (one draw for both lanes; instances of a mesh cost the page a render pass of their own,
        # docs/live-page.md).
        self._sample_pts = np.concatenate([fwd, back]).astype(np.float32)
        self._seg = np.concatenate([np.arange(N_DOTS - 1) + i * N_DOTS for i in (0, 1)])
        self.waves = sc.add_line_segments(
            "/channel/waves",
            self._segments(self._sample_pts),
            colors=np.full((self._seg.size, 2, 3), 200, np.uint8),
            thickness=WAVE_PX,
            thickness_units="screen",
        )
        self.fwd_label = sc.add_label("/channel/fwd_label", "", position=(0, 0, Z_FWD + 0.09), anchor="bottom-center")
        self.back_label = sc.add_label("/channel/back_label", "", position=(0, 0, Z_BACK - 0.09), anchor="top-center")

    def _add_forces(self, sc) -> None:
        """The force arrows: f_s on the tool tip, f'_md on the master handle."""
        # Force arrows: f_s on the tool tip, f'_md on the master handle (up = pushing back at the operator).
        arrow = {"shaft_radius": 0.008, "head_radius": 0.02, "head_length": 0.04}
        self.arrow_s = sc.add_arrows("/forces/f_s", _arrow(np.zeros(3), 0.0), colors=(220, 40, 60), **arrow)
        self.arrow_m = sc.add_arrows("/forces/fp_md", _arrow(np.zeros(3), 0.0), colors=(230, 150, 20), **arrow)

    def add_ghosts(self, structures, colors: dict[str, str], names: dict[str, str]) -> None:
        """One translucent tool per structure over the same tissue, hidden until that ghost runs; they stand in
        a row across the tissue (GHOST_DY apart) so they do not hide each other or the main tool. All of them
        are instances of one batched mesh: a frame moves every ghost with one message."""
        sc = self.api.scene
        self._ghost_order = tuple(structures)
        self._ghost_base = np.array(
            [(0.0, Y_SLAVE + GHOST_DY[i % len(GHOST_DY)], 0.0) for i in range(len(structures))], dtype=np.float32
        )
        vertices, faces = tool_mesh()
        n = len(structures)
        self.ghost_mesh = sc.add_batched_meshes_simple(
            "/slave/ghosts",
            vertices,
            faces,
            batched_wxyzs=np.tile(np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32), (n, 1)),
            batched_positions=self._ghost_base.copy(),
            batched_scales=np.zeros(n, dtype=np.float32),  # scale 0: not running, not shown
            batched_colors=np.array([[int(colors[s][j : j + 2], 16) for j in (1, 3, 5)] for s in structures], np.uint8),
            opacity=0.4,
            cast_shadow=False,
            receive_shadow=False,
            visible=False,  # drawn only while a ghost runs: every mesh in view costs each render
        )
        for i, s in enumerate(structures):
            label = sc.add_label(
                f"/slave/ghost_labels/{s}",
                names[s],
                position=tuple(self._ghost_base[i] + (0, 0, 0.6)),
                anchor="bottom-center",
                visible=False,
            )
            self.ghost_labels[s] = label
            self._ghost_shown[s] = False

    def update_ghosts(self, x_s: dict[str, float]) -> None:
        """x_s: the newest finite slave position of each running ghost (a frozen one keeps its last)."""
        if not self.ghost_labels:
            return
        shown = tuple(s in x_s for s in self._ghost_order)
        if any(shown):
            pos = self._ghost_base.copy()
            lo, hi = self._tip_range
            for i, s in enumerate(self._ghost_order):
                if shown[i]:
                    pos[i, 2] = min(max(-GAIN * x_s[s], lo), hi)  # as the main tool's tip is clamped
            self.ghost_mesh.batched_positions = pos
        if shown != tuple(self._ghost_shown[s] for s in self._ghost_order):
            self.ghost_mesh.batched_scales = np.array(shown, dtype=np.float32)
            self.ghost_mesh.visible = any(shown)
            for s, on in zip(self._ghost_order, shown):
                if on != self._ghost_shown[s]:
                    self.ghost_labels[s].visible = on
                    self._ghost_shown[s] = on

    def hand_z(self, hand_x: float) -> float:
        """The hand marker's height for hand target ``hand_x`` (unclamped)."""
        return Z_HANDLE - GAIN * hand_x

    def hand_x_from_z(self, z: float) -> float:
        return (Z_HANDLE - z) / GAIN

    def update(self, snap, history: np.ndarray, show_gizmo_at: float | None) -> None:
        """One frame. ``history``: the newest ring rows (finite, oldest first), at least one delay long if
        available; ``show_gizmo_at``: hand_x to move the hand marker to, or None while someone drags it."""
        p = snap.params
        row = history[-1]
        x_m, x_s, f_s, fp_md = (float(row[_I[k]]) for k in ("x_m", "x_s", "f_s", "fp_md"))
        # The master: the handle (and the hand marker) drawn within the rail's travel.
        z_m = Z_HANDLE - GAIN * x_m
        clamped = not HANDLE_LOW <= z_m <= HANDLE_HIGH
        z_m = min(max(z_m, HANDLE_LOW), HANDLE_HIGH)
        set_position(self.handle, (0.0, Y_MASTER, z_m))
        if show_gizmo_at is not None:
            z_hand = self.hand_z(show_gizmo_at)
            clamped |= not HANDLE_LOW <= z_hand <= HANDLE_HIGH
            set_position(self.gizmo, (0.0, Y_MASTER - 0.13, min(max(z_hand, HANDLE_LOW), HANDLE_HIGH)))
        self.master_clamped.visible = clamped
        # Tissue: rest surface at -GAIN*surface; the tip indents it (bonded contact also pulls it up). The tip is
        # drawn within DENT_MAX of the surface, and the surface within the block's travel.
        surface = p.surface if p.contact == "unilateral" else 0.0
        top = min(max(-GAIN * surface, -SURFACE_MAX), SURFACE_MAX)
        self._tip_range = lo, hi = top - DENT_MAX, top + DENT_MAX
        z_tip = -GAIN * x_s
        self.slave_clamped.visible = not lo <= z_tip <= hi or abs(GAIN * surface) > SURFACE_MAX
        z_tip = min(max(z_tip, lo), hi)
        set_position(self.tool, (0.0, Y_SLAVE, z_tip))
        dent = top - z_tip if p.contact == "bonded" else max(0.0, top - z_tip)  # > 0 pressed, < 0 pulled up
        for part in (self.tissue, self.dent, self.bulge):
            set_position(part, (0.0, Y_SLAVE, top))
        self.tissue.scale = (1.0, 1.0, top - (min(top, 0.0) - TISSUE_DEPTH))
        pulled = dent < -MIN_DENT
        self.dent.visible, self.bulge.visible = not pulled, pulled
        sheet = self.bulge if pulled else self.dent  # only the sheet shown is sent its scale and colour
        sheet.scale = (1.0, 1.0, max(abs(dent), MIN_DENT))
        s = min(abs(f_s) / 3.0, 1.0)
        self.tissue.color = sheet.color = tuple(
            int(c) for c in _TISSUE + s * ((_PRESS if f_s >= 0 else _PULL) - _TISSUE)
        )
        self.arrow_s.points = _arrow(np.array([0.0, Y_SLAVE + 0.05, z_tip]), f_s)
        self.arrow_m.points = _arrow(np.array([0.0, Y_MASTER + 0.06, z_m + 0.03]), fp_md)
        self._update_channel(p, history)

    def _segments(self, per_sample: np.ndarray) -> np.ndarray:
        """Per-sample values (2 N_DOTS, c) -> per segment end (2 (N_DOTS - 1), 2, c): sample i to i + 1 of a lane."""
        return np.stack([per_sample[self._seg], per_sample[self._seg + 1]], axis=1)

    def _update_channel(self, p, history: np.ndarray) -> None:
        """Sample i of a lane shows the value sent frac_i * delay ago: forward k_p*xm_dot, backward f_s."""
        n = history.shape[0]
        t = float(history[-1, 0])
        decay = PEAK_DECAY if t != self._peak_t else 1.0
        self._peak_t = t
        pts = self._sample_pts.copy()
        colors = np.empty((2 * N_DOTS, 3), np.uint8)
        for i, (z0, col, gain, n_delay) in enumerate(
            ((Z_FWD, _I["xm_dot"], p.k_p, p.n_fwd), (Z_BACK, _I["f_s"], 1.0, p.n_back))
        ):
            lag = np.minimum((self._frac * n_delay).astype(int), n - 1)
            values = gain * history[n - 1 - lag, col]
            self._peak[i] = scale = max(float(np.abs(values).max()), self._peak[i] * decay, 1e-6)
            lane = slice(i * N_DOTS, (i + 1) * N_DOTS)
            pts[lane, 2] = z0 + 0.06 * values / scale
            colors[lane] = _diverging(values, scale)
        self.waves.points = self._segments(pts)
        self.waves.colors = self._segments(colors)
        key = (p.n_fwd, p.n_back, p.dt)  # text re-layout is costly in the browser: only on a new delay
        if key != self._label_key:
            self.fwd_label.text = f"velocity k_p·ẋm in flight →  (T = {p.n_fwd * p.dt * 1e3:.0f} ms)"
            self.back_label.text = f"← force f_s coming back  (T = {p.n_back * p.dt * 1e3:.0f} ms)"
            self._label_key = key
