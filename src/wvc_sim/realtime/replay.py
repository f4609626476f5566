"""Exact offline replay of a live session: its initial parameters and command log re-simulated step by step."""

from __future__ import annotations

import array

import numpy as np

from ..params import Params
from ..signals import NAMES
from ..simulate import Lane
from .commands import Command, apply_to_lane
from .ghosts import GHOST_WIDTH, Ghosts
from .ring import SignalRing


def replay(initial: Params, log: list[tuple[int, Command]], steps: int) -> np.ndarray:
    """Re-simulate a live session offline from its initial parameters and command log: (steps, len(NAMES))."""
    return replay_session(initial, log, steps)[0]


def replay_session(initial: Params, log: list[tuple[int, Command]], steps: int) -> tuple[np.ndarray, np.ndarray]:
    """``replay`` with the ghosts: (main rows (n, len(NAMES)), ghost rows (n, GHOST_WIDTH), NaN where no ghost)."""
    lane = Lane(initial)
    ghosts = Ghosts()
    rows = array.array("d")
    gring = SignalRing(max(steps, 1), GHOST_WIDTH)
    n = 0
    for at, cmd in list(log) + [(steps, None)]:
        end = min(at, steps)
        while n < end:
            done = lane.advance(end - n, rows)
            if not done:
                break
            ghosts.advance(done, gring)
            n += done
        if cmd is not None:
            apply_to_lane(lane, cmd)
            ghosts.apply(lane, cmd)
    return np.frombuffer(rows).reshape(n, len(NAMES)).copy(), gring.buf[:n]
