"""Presets: a TOML table of parameter overrides (``[params]``) plus an optional ``title`` and ``figure``.

A preset is named by a shipped file (``wvc_sim.resources``, folder ``presets``) or given as a path to a TOML file.
A malformed file is refused with one ``ParamError`` line naming the file and the problem.
"""

from __future__ import annotations

from typing import Any

from . import resources
from .inputs import check_files
from .params import ParamError, Params, field_table
from .userfiles import read_toml


def preset_names() -> list[str]:
    """The shipped presets, by name."""
    return resources.names("presets")


def _read(preset: str) -> tuple[str, dict[str, Any]]:
    """(label for messages, parsed TOML) of a shipped name or a path (``userfiles.read_toml``)."""
    _, label, data = read_toml("presets", preset)
    return label, data


def load_preset(preset: str) -> dict[str, Any]:
    """The checked field overrides of ``preset`` (a shipped name or a path to a TOML file)."""
    label, data = _read(preset)
    unknown = set(data) - {"params", "title", "figure"}
    if unknown:
        raise ParamError(f"{label}: unknown top-level key {sorted(unknown)[0]!r}: allowed params, title, figure")
    return field_table(f"{label}: params", data.get("params", {}))


def preset_meta(preset: str) -> dict[str, Any]:
    """The preset's ``title`` and ``figure`` (whatever is not a parameter)."""
    return {k: v for k, v in _read(preset)[1].items() if k != "params"}


def make_params(preset: str | None = None, overrides: dict[str, Any] | None = None) -> Params:
    """``Params`` from a preset (name or path) with ``overrides`` on top, the files it names read and checked
    (``inputs.check_files``)."""
    values: dict[str, Any] = {}
    if preset:
        values.update(load_preset(preset))
    values.update(overrides or {})
    return check_files(Params(**values))
