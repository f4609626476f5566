"""What a map or a tune will cost in lane-steps, refused before it starts when it would run for hours.

A lane-step is one step of one simulated lane: the unit the compiled batch's speed is measured in
(docs/performance.md: about 50 M lane-steps/s on both cores of the 2-core test machine). ``DEFAULT_MAX_LANE_STEPS``
is about half an hour there; ``--max-lane-steps`` raises it for a long job that is meant.
"""

from __future__ import annotations

from .params import ParamError

DEFAULT_MAX_LANE_STEPS = 10**11
"""The largest job run without being asked for (``--max-lane-steps``): ~30 min at 50 M lane-steps/s."""
PACE = 5e7
"""Lane-steps per second the message's time is estimated at (both cores of the 2-core test machine)."""


def check(lane_steps: float, limit: int, what: str, hint: str) -> None:
    """Refuse (``ParamError``, one line) a job of more than ``limit`` lane-steps, with its estimated time."""
    if lane_steps > limit:
        hours = lane_steps / PACE / 3600
        raise ParamError(
            f"{what} refused: {lane_steps:.3g} lane-steps (about {hours:.3g} h at {PACE / 1e6:g} M lane-steps/s), over "
            f"--max-lane-steps {limit:.3g}; {hint}, or raise --max-lane-steps"
        )
