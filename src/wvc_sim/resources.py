"""The data that ships with the package (``wvc_sim.assets``): presets, delay traces, lessons.

In the repository the top-level ``assets/`` folder is the source of truth; the wheel carries it as the package
``wvc_sim.assets`` (``pyproject.toml``), so an installed copy finds its data through ``importlib.resources``
wherever it is installed and whatever the working directory.
"""

from __future__ import annotations

from importlib import resources
from importlib.resources.abc import Traversable

KINDS = {"presets": ".toml", "delay_traces": ".csv", "lessons": ".toml"}
"""Each shipped folder and the suffix of its files."""


def folder(kind: str) -> Traversable:
    """The shipped folder ``kind`` (one of ``KINDS``)."""
    if kind not in KINDS:
        raise KeyError(f"unknown asset kind {kind!r}: allowed {', '.join(KINDS)}")
    return resources.files("wvc_sim.assets").joinpath(kind)


def names(kind: str) -> list[str]:
    """The shipped files of ``kind``, by stem, sorted."""
    suffix, where = KINDS[kind], folder(kind)
    if not where.is_dir():
        return []
    return sorted(f.name[: -len(suffix)] for f in where.iterdir() if f.name.endswith(suffix) and f.is_file())


def find(kind: str, name: str) -> Traversable | None:
    """The shipped file of ``kind`` called ``name`` (with or without its suffix), else None."""
    suffix = KINDS[kind]
    stem = name[: -len(suffix)] if name.endswith(suffix) else name
    if not stem or "/" in stem or "\\" in stem or stem.startswith("."):
        return None
    f = folder(kind).joinpath(stem + suffix)
    return f if f.is_file() else None
