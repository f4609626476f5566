"""The runner's published state: an immutable ``Snapshot``, rebound as one reference (readers never lock)."""

from __future__ import annotations

from dataclasses import dataclass

from ..params import Params
from .bridge import DeviceState


@dataclass(frozen=True)
class Snapshot:
    """What the UI reads: the runner's state at one step boundary."""

    steps: int  # steps run since start (monotonic, the command log's index)
    params: Params
    paused: bool
    rate: float
    diverged: str | None
    overruns: int
    row: tuple[float, ...] | None
    ring_count: int
    epoch_start: int  # ring index of the first row after the last reset
    n_commands: int
    ghosts: tuple[tuple[str, str | None], ...] = ()  # (structure, why it diverged or None) per ghost lane
    energy: tuple[float, float] | None = None  # (generated, allowed) J since the channel started (stability)
    k: int = 0  # the session clock's step count: steps since the last Reset (``realtime.clock``)
    run: int = 1  # 1 before the first Reset, one more at each (``realtime.clock``)
    loops: str = "compiled"  # what the lanes step with: compiled, or plain Python while "compiling"/"loading"
    device: DeviceState | None = None  # the master-device bridge (``realtime.bridge``), None without one

    @property
    def sim_time(self) -> float:
        """The session clock's t: k * dt since the last Reset (``realtime.clock``)."""
        return self.k * self.params.dt
