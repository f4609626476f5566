"""Ghost lanes (side by side, live): extra lanes run in lockstep with the main one.

``SetGhosts`` runs one ghost per chosen structure, on the same parameters (``ghost_params``: only ``structure``
differs, and ``b`` where the paper uses its own, bate2011 at b = 600) and the same commands. A ghost added mid-run
starts as a copy of the main lane switched to its structure (plant state kept, channel restarted: what a structure
switch does to the main lane); a ghost added at step 0 is exactly ``run(ghost_params(p, s))``. Each step writes
``GHOST_SIGNALS`` of every structure's slot into ``ghost_ring`` (row r belongs to main ring row r; NaN where a
structure is not a ghost or has diverged). Ghosts step in chunks of ``GHOST_CHUNK`` steps, and both rings are
published together then (``Runner._publish``). A diverged ghost freezes; the main lane goes on. Reset resets
(and revives) the ghosts too.
"""

from __future__ import annotations

import array

import numpy as np

from ..params import STRUCTURES, Params
from ..simulate import Lane
from .commands import Command, DeviceMaster, Reset, SetGhosts, SetParams
from .ring import SignalRing

PAPER_B = {"bate2011": 600.0}
"""Wave impedance the paper uses for a structure, where it differs from the main set-up (Fig. 17: [36] at b = 600)."""
GHOST_SIGNALS = ("x_s", "xm_dot", "xsd_dot", "f_s", "f_md", "fp_md", "E_ch")
"""What each ghost writes per step: the tool pose, the shifted-RMSE partners, peak force, channel energy."""
GHOST_K = len(GHOST_SIGNALS)
GHOST_WIDTH = GHOST_K * len(STRUCTURES)  # one slot of GHOST_K columns per structure, in STRUCTURES order
GHOST_SLOT = {s: i * GHOST_K for i, s in enumerate(STRUCTURES)}
GHOST_INDEX = {name: i for i, name in enumerate(GHOST_SIGNALS)}
GHOST_CHUNK = 20
"""With ghosts on, the runner steps them (and publishes both rings) every this many steps: 20 ms at 1x
(a frame is 33 ms); a call per ghost per 1 ms wake would cost more than the ghosts' physics."""


def ghost_params(p: Params, structure: str) -> Params:
    """The parameters of a ghost lane: the main lane's, with its own structure (and the paper's b for it)."""
    b = PAPER_B.get(structure)
    return p.replace(structure=structure) if b is None else p.replace(structure=structure, b=b)


class Ghosts:
    """The ghost lanes of a session, stepped after the main lane by the same number of steps."""

    def __init__(self) -> None:
        self.lanes: dict[str, Lane] = {}
        self._slots: list[tuple[int, Lane]] = []

    def set(self, main: Lane, structures: tuple[str, ...]) -> None:
        """Keep the ghosts still chosen, spawn new ones from the main lane, drop the rest."""
        lanes = {}
        for s in STRUCTURES:
            if s in structures:
                g = self.lanes.get(s)
                lanes[s] = g if g is not None else main.fork(ghost_params(main.p, s), GHOST_SIGNALS)
        self.lanes = lanes
        self._slots = [(GHOST_SLOT[s], g) for s, g in lanes.items()]

    def apply(self, main: Lane, cmd: Command) -> None:
        """What a command does to the ghosts, after ``apply_to_lane`` did it to the main lane."""
        if isinstance(cmd, SetGhosts):
            self.set(main, cmd.structures)
        elif isinstance(cmd, SetParams):
            for s, g in self.lanes.items():
                g.set_params(ghost_params(main.p, s), restart_channel=cmd.restart_channel)
        elif isinstance(cmd, DeviceMaster):
            for g in self.lanes.values():
                g.set_device(cmd.on)
        elif isinstance(cmd, Reset):
            for s, g in self.lanes.items():
                if cmd.params is not None:
                    g.set_params(ghost_params(main.p, s))
                g.reset()

    def advance(self, n: int, ring: SignalRing) -> None:
        """Step every live ghost n steps and write the n rows into ``ring`` (NaN outside live ghosts' slots,
        and in a ghost's slot from the step it diverged; all NaN with no ghosts)."""
        if not self._slots:
            ring.fill(n)
            return
        parts = []
        for o, g in self._slots:
            buf = array.array("d")
            g.advance(n, buf)
            parts.append((o, np.frombuffer(buf).reshape(-1, GHOST_K)))
        ring.write_slots(n, parts)

    def state(self) -> tuple[tuple[str, str | None], ...]:
        return tuple((s, g.diverged) for s, g in self.lanes.items())
