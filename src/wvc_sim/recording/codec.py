"""Commands to and from JSON (what a recording stores per command), one line for people, and the parameters a
command log leaves in force at a step."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from ..params import Params
from ..realtime import Command, Note, Pause, Reset, Resume, SetGhosts, SetParams, SetRate


def encode_command(cmd: Command) -> dict[str, Any]:
    """A JSON-able dict for one of the five command types (floats round-trip exactly through ``json``)."""
    if isinstance(cmd, SetParams):
        return {
            "type": "SetParams",
            "changes": [[k, v] for k, v in cmd.changes],
            "restart_channel": cmd.restart_channel,
        }
    if isinstance(cmd, Reset):
        return {"type": "Reset", "params": None if cmd.params is None else cmd.params.to_dict()}
    if isinstance(cmd, Pause):
        return {"type": "Pause"}
    if isinstance(cmd, Resume):
        return {"type": "Resume"}
    if isinstance(cmd, SetRate):
        return {"type": "SetRate", "factor": cmd.factor}
    if isinstance(cmd, SetGhosts):
        return {"type": "SetGhosts", "structures": list(cmd.structures)}
    if isinstance(cmd, Note):
        return {"type": "Note", "kind": cmd.kind, "text": cmd.text}
    raise TypeError(f"not a command: {cmd!r}")


def decode_command(d: dict[str, Any]) -> Command:
    kind = d.get("type")
    if kind == "SetParams":
        return SetParams(tuple((str(k), v) for k, v in d["changes"]), bool(d.get("restart_channel", False)))
    if kind == "Reset":
        return Reset(None if d.get("params") is None else Params(**d["params"]))
    if kind == "Pause":
        return Pause()
    if kind == "Resume":
        return Resume()
    if kind == "SetRate":
        return SetRate(float(d["factor"]))
    if kind == "SetGhosts":
        return SetGhosts(tuple(str(x) for x in d["structures"]))
    if kind == "Note":
        return Note(str(d["kind"]), str(d["text"]))
    raise ValueError(f"unknown command type {kind!r}")


def describe_command(cmd: Command) -> str:
    """One line for the viewer's log."""
    if isinstance(cmd, SetParams):
        s = "set " + ", ".join(f"{k}={v!r}" if isinstance(v, str) else f"{k}={v:g}" for k, v in cmd.changes)
        return s + (" (channel restarted)" if cmd.restart_channel else "")
    if isinstance(cmd, Reset):
        return "reset" + ("" if cmd.params is None else f" with new parameters (structure={cmd.params.structure})")
    if isinstance(cmd, SetRate):
        return f"real-time factor {cmd.factor:g}"
    if isinstance(cmd, SetGhosts):
        return "ghosts: " + (", ".join(cmd.structures) or "none")
    if isinstance(cmd, Note):
        return f"{cmd.kind}: {cmd.text}"
    return type(cmd).__name__.lower()


def params_after(initial: Params, log: Iterable[tuple[int, Command]], step: int | None = None) -> Params:
    """The parameters in effect after applying every command with index <= step (all if None)."""
    p = initial
    for at, cmd in log:
        if step is not None and at > step:
            break
        if isinstance(cmd, SetParams):
            p = p.replace(**dict(cmd.changes))
        elif isinstance(cmd, Reset) and cmd.params is not None:
            p = cmd.params
    return p
