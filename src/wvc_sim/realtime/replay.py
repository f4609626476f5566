"""Exact offline replay of a live session: its initial parameters and command log re-simulated step by step; the steps
a master device drove (``DeviceMaster`` in the log) driven again by the motion it gave (``drive``)."""

from __future__ import annotations

import array

import numpy as np

from ..params import Params
from ..signals import INDEX, NAMES
from ..simulate import Lane
from .commands import Command, apply_to_lane
from .ghosts import GHOST_WIDTH, Ghosts
from .ring import SignalRing

_XM, _XMD = INDEX["x_m"], INDEX["xm_dot"]


def replay(initial: Params, log: list[tuple[int, Command]], steps: int, drive: np.ndarray | None = None) -> np.ndarray:
    """Re-simulate a live session offline from its initial parameters and command log: (steps, len(NAMES))."""
    return replay_session(initial, log, steps, drive)[0]


def replay_session(
    initial: Params, log: list[tuple[int, Command]], steps: int, drive: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``replay`` with the ghosts: (main rows (n, len(NAMES)), ghost rows (n, GHOST_WIDTH), NaN where no ghost).

    ``drive``: the session's rows by step (steps, len(NAMES); NaN where none was recorded), needed only for the steps
    a master device drove: each of them is stepped with the master at the recorded row's velocity and at its position
    one step before (``Lane.drive``: the step then ends where the row does). A step a device drove with no recorded
    row is non-finite: the replay stops there (diverged)."""
    lane = Lane(initial)
    ghosts = Ghosts()
    rows = array.array("d")
    gring = SignalRing(max(steps, 1), GHOST_WIDTH)
    n = 0
    for at, cmd in list(log) + [(steps, None)]:
        end = min(at, steps)
        while n < end:
            if lane.device:
                if drive is None:
                    raise ValueError(f"step {n} was driven by a master device: its replay needs the recorded rows")
                v = float(drive[n, _XMD])
                x = float(drive[n, _XM]) - lane.p.dt * v
                for g in (lane, *ghosts.lanes.values()):
                    g.drive(x, v)
            done = lane.advance(1 if lane.device else end - n, rows)
            if not done:
                break
            ghosts.advance(done, gring)
            n += done
        if cmd is not None:
            apply_to_lane(lane, cmd)
            ghosts.apply(lane, cmd)
    return np.frombuffer(rows).reshape(n, len(NAMES)).copy(), gring.buf[:n]
