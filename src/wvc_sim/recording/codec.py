"""Commands to and from JSON (what a recording stores per command), one line for people, and the parameters a
command log leaves in force at a step."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from ..params import FIELDS, ParamError, Params, check_value
from ..realtime import commands as rt


def encode_command(cmd: rt.Command) -> dict[str, Any]:
    """A JSON-able dict for one of the five command types (floats round-trip exactly through ``json``)."""
    if isinstance(cmd, rt.SetParams):
        return {
            "type": "SetParams",
            "changes": [[k, v] for k, v in cmd.changes],
            "restart_channel": cmd.restart_channel,
        }
    if isinstance(cmd, rt.Reset):
        return {"type": "Reset", "params": None if cmd.params is None else cmd.params.to_dict()}
    if isinstance(cmd, rt.Pause):
        return {"type": "Pause"}
    if isinstance(cmd, rt.Resume):
        return {"type": "Resume"}
    if isinstance(cmd, rt.SetRate):
        return {"type": "SetRate", "factor": cmd.factor}
    if isinstance(cmd, rt.SetGhosts):
        return {"type": "SetGhosts", "structures": list(cmd.structures)}
    if isinstance(cmd, rt.Note):
        return {"type": "Note", "kind": cmd.kind, "text": cmd.text}
    if isinstance(cmd, rt.DeviceMaster):
        return {"type": "DeviceMaster", "on": cmd.on}
    raise TypeError(f"not a command: {cmd!r}")


def decode_command(d: Any) -> rt.Command:
    """A command from its JSON, validated as the live session validates it (a recording is a file from anywhere):
    ``ValueError`` (a ``ParamError`` for a value) naming what is wrong."""
    if not isinstance(d, dict):
        raise ValueError(f"a command is a JSON object, not {type(d).__name__}")
    kind = d.get("type")
    if kind == "SetParams":
        changes = d.get("changes")
        if not isinstance(changes, list) or not all(isinstance(c, list) and len(c) == 2 for c in changes):
            raise ValueError("SetParams: changes must be a list of [field, value] pairs")
        for k, v in changes:
            if k not in FIELDS:
                raise ParamError(f"SetParams: unknown field {str(k)[:40]!r}")
            check_value(k, v)
        return rt.SetParams(tuple((k, v) for k, v in changes), bool(d.get("restart_channel", False)))
    if kind == "Reset":
        return rt.Reset(None if d.get("params") is None else params_from_dict(d["params"]))
    if kind == "Pause":
        return rt.Pause()
    if kind == "Resume":
        return rt.Resume()
    if kind == "SetRate":
        return rt.set_rate_command(d.get("factor"))
    if kind == "SetGhosts":
        structures = d.get("structures")
        if not isinstance(structures, list):
            raise ValueError("SetGhosts: structures must be a list of names")
        return rt.set_ghosts_command(structures)
    if kind == "Note":
        return rt.note_command(d.get("kind"), d.get("text"))
    if kind == "DeviceMaster":
        if not isinstance(d.get("on"), bool):
            raise ValueError("DeviceMaster: on must be true or false")
        return rt.DeviceMaster(d["on"])
    raise ValueError(f"unknown command type {str(kind)[:40]!r}")


def params_from_dict(d: Any) -> Params:
    """``Params`` from a recording's JSON: known fields only, each checked (``Params`` checks values and relations),
    ints taken as floats where the field is a float (as a preset's are)."""
    if not isinstance(d, dict):
        raise ValueError("parameters must be a JSON object of field: value")
    unknown = sorted(str(k)[:40] for k in d if k not in FIELDS)
    if unknown:
        raise ParamError(f"unknown parameter {unknown[0]!r}")
    return Params(**{k: _as_field(k, v) for k, v in d.items()})


def _as_field(name: str, v: Any) -> Any:
    return float(v) if FIELDS[name].kind is float and isinstance(v, int) and not isinstance(v, bool) else v


def describe_command(cmd: rt.Command) -> str:
    """One line for the viewer's log."""
    if isinstance(cmd, rt.SetParams):
        s = "set " + ", ".join(f"{k}={v!r}" if isinstance(v, str) else f"{k}={v:g}" for k, v in cmd.changes)
        return s + (" (channel restarted)" if cmd.restart_channel else "")
    if isinstance(cmd, rt.Reset):
        return "reset" + ("" if cmd.params is None else f" with new parameters (structure={cmd.params.structure})")
    if isinstance(cmd, rt.SetRate):
        return f"real-time factor {cmd.factor:g}"
    if isinstance(cmd, rt.SetGhosts):
        return "ghosts: " + (", ".join(cmd.structures) or "none")
    if isinstance(cmd, rt.Note):
        return f"{cmd.kind}: {cmd.text}"
    if isinstance(cmd, rt.DeviceMaster):
        return "a master device drives the master" if cmd.on else "the master device let go: the model drives"
    return type(cmd).__name__.lower()


def params_after(initial: Params, log: Iterable[tuple[int, rt.Command]], step: int | None = None) -> Params:
    """The parameters in effect after applying every command with index <= step (all if None)."""
    p = initial
    for at, cmd in log:
        if step is not None and at > step:
            break
        if isinstance(cmd, rt.SetParams):
            p = p.replace(**dict(cmd.changes))
        elif isinstance(cmd, rt.Reset) and cmd.params is not None:
            p = cmd.params
    return p
