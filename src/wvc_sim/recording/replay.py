"""Exact replay of a recording: its initial parameters and command log re-simulated (``realtime.replay_session``),
optionally under overrides that stick, and compared row by row with what was recorded."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..params import ParamError, Params
from ..realtime import GHOST_K, GHOST_SLOT, Command, DeviceMaster, Reset, SetParams, replay_session
from .reader import Recording, read_recording


def override_log(log: Sequence[tuple[int, Command]], overrides: dict[str, Any]) -> list[tuple[int, Command]]:
    """The same command log under overrides that stick: a SetParams no longer touches an overridden key,
    and a Reset's full parameter set takes the overrides too."""
    out: list[tuple[int, Command]] = []
    for at, cmd in log:
        if isinstance(cmd, SetParams):
            kept = tuple((k, v) for k, v in cmd.changes if k not in overrides)
            if not kept and not cmd.restart_channel:
                continue
            cmd = SetParams(kept, cmd.restart_channel)
        elif isinstance(cmd, Reset) and cmd.params is not None:
            cmd = Reset(cmd.params.replace(**overrides))
        out.append((at, cmd))
    return out


def replay_log(rec: Recording, overrides: dict[str, Any] | None = None) -> tuple[Params, list[tuple[int, Command]]]:
    if not overrides:
        return rec.initial_params, list(rec.commands)
    try:
        p = rec.initial_params.replace(**overrides)
    except TypeError as e:
        raise ParamError(str(e)) from None
    return p, override_log(rec.commands, overrides)


def replay_recording(
    path: str | os.PathLike | Recording,
    overrides: dict[str, Any] | None = None,
    *,
    ghosts: bool = False,
    ghost_rows: bool = False,
):
    """Re-simulate a recording from its initial parameters and command log.

    Returns (original_signals, replayed_signals, params): both (n, 20) over the recorded steps (rows the
    re-run did not reach, because it diverged, are NaN), and the initial parameters of the re-run. With
    ``overrides=None`` the two agree to rounding (exactly, in practice). With ``ghosts=True`` a fourth item:
    {structure: (recorded, replayed)} for each recorded ghost, both (n, GHOST_K) over its recorded steps.
    With ``ghost_rows=True`` (instead) a fourth item: the re-run's ghost-ring rows (n, GHOST_WIDTH) over the
    recorded steps (NaN where no ghost ran), as ``write_recording`` takes them."""
    rec = path if isinstance(path, Recording) else read_recording(path)
    p, log = replay_log(rec, overrides)
    drive = None
    if any(isinstance(cmd, DeviceMaster) for _, cmd in log):  # the device's steps, driven by their recorded motion
        drive = np.full((rec.end_step, rec.signals.shape[1]), np.nan)
        drive[rec.steps] = rec.signals
    full, gfull = replay_session(p, log, rec.end_step, drive)
    replayed = np.full_like(rec.signals, np.nan)
    ok = rec.steps < full.shape[0]
    replayed[ok] = full[rec.steps[ok]]
    if ghost_rows:
        grows = np.full((rec.steps.size, gfull.shape[1]), np.nan)
        grows[ok] = gfull[rec.steps[ok]]
        return rec.signals, replayed, p, grows
    if not ghosts:
        return rec.signals, replayed, p
    out = {}
    for s, (st, va) in (rec.ghosts or {}).items():
        again = np.full_like(va, np.nan)
        ok = st < gfull.shape[0]
        again[ok] = gfull[st[ok], GHOST_SLOT[s] : GHOST_SLOT[s] + GHOST_K]
        out[s] = (va, again)
    return rec.signals, replayed, p, out
