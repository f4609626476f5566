"""One way to read a file a user names: a preset, a lesson, an operator trace, a delay trace, a recording.

- Only a regular file: a folder, a FIFO, a device or a socket is refused before it is opened to read (a FIFO
  would block the reader, ``/dev/zero`` never ends). It is opened without blocking and checked again once open, so
  a path swapped for a FIFO in between is refused too.
- Only up to its kind's size cap (``CAPS``), checked on the open file and while reading.
- TOML is bounded before it is parsed (``toml_bounds``): tomllib's memory grows with the square of a dotted key's
  parts (50 000 parts: 14 GB), and deep nesting ends in a RecursionError.

A refusal is one ``ParamError`` line naming the field (or the kind of file), the file, why, and what is allowed.
"""

from __future__ import annotations

import csv
import os
import stat
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from . import resources
from .params import ParamError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

CAPS = {
    "preset": 1 << 20,  # a few lines
    "lesson": 1 << 20,  # a few screens of captions
    "trace_file": 256 << 20,  # an operator trace: ~20 B a row, hours at 1 kHz
    "delay_trace": 16 << 20,  # a delay trace: one row per packet
    "recording": 8 << 30,  # ~10 MB a minute at 1x: 13 hours
}
"""The largest file of each kind that is read [bytes]."""

TOML_MAX_DEPTH = 16
"""Nested arrays and inline tables, at most (a lesson step's ``set = { ... }`` is 2)."""
TOML_MAX_KEY_PARTS = 16
"""Parts of a dotted key or a table header, at most (``[[step]]`` is 1, ``params.k_p`` 2)."""


def _refuse(field: str, path: str | os.PathLike, why: str, allowed: str) -> ParamError:
    return ParamError(f"{field}={str(path)!r} refused: {why}; allowed {allowed}")


def _size(n: int) -> str:
    """A cap in binary units: 1 MiB, 8 GiB."""
    for unit, shift in (("GiB", 30), ("MiB", 20), ("KiB", 10)):
        if n >= 1 << shift:
            return f"{n / (1 << shift):g} {unit}"
    return f"{n} B"


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "it is a folder"
    return "it is not a regular file (a FIFO, a device or a socket)"


def regular_file(path: str | os.PathLike, field: str, allowed: str, cap: int) -> int:
    """Check that ``path`` is a regular file of at most ``cap`` bytes, without opening it; its size."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise _refuse(field, path, "no such file", allowed) from None
    except OSError as e:
        raise _refuse(field, path, f"cannot read it ({e.strerror or e})", allowed) from None
    if not stat.S_ISREG(st.st_mode):
        raise _refuse(field, path, _kind(st.st_mode), allowed)
    if st.st_size > cap:
        raise _refuse(field, path, f"{st.st_size} bytes, larger than {_size(cap)}", allowed)
    return st.st_size


def read_head(path: str | os.PathLike, n: int, field: str, allowed: str, cap: int) -> bytes:
    """The first ``n`` bytes of the regular file ``path`` of at most ``cap`` bytes (as ``read_bytes`` reads)."""
    return read_bytes(path, field, allowed, cap, limit=n)


def read_bytes(path: str | os.PathLike, field: str, allowed: str, cap: int, limit: int | None = None) -> bytes:
    """The bytes of the regular file ``path`` (``regular_file``), read through one non-blocking descriptor that is
    checked again once open, and never more than ``cap`` bytes (the first ``limit`` bytes only, if given)."""
    regular_file(path, field, allowed, cap)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        raise _refuse(field, path, f"cannot read it ({e.strerror or e})", allowed) from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):  # swapped since the check
            raise _refuse(field, path, _kind(st.st_mode), allowed)
        chunks, n, want = [], 0, cap + 1 if limit is None else limit
        while n < want:
            chunk = os.read(fd, min(1 << 20, want - n))
            if not chunk:
                break
            chunks.append(chunk)
            n += len(chunk)
            if n > cap:  # grew while read
                raise _refuse(field, path, f"larger than {_size(cap)}", allowed)
        return b"".join(chunks)
    except OSError as e:
        raise _refuse(field, path, f"cannot read it ({e.strerror or e})", allowed) from None
    finally:
        os.close(fd)


def read_text(path: str | os.PathLike, field: str, allowed: str, cap: int) -> str:
    """``read_bytes`` decoded as UTF-8 (refused if it is not)."""
    raw = read_bytes(path, field, allowed, cap)
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        raise _refuse(field, path, "not a text file (not UTF-8)", allowed) from None


def csv_rows(text: str, label: str) -> Iterator[tuple[int, list[str]]]:
    """(line number, fields) of each CSV row of ``text``; a row csv refuses (a field over its 128 KiB limit, a stray
    quote) is one ``ParamError`` naming the line, never its content."""
    line = 0
    try:
        for line, rec in enumerate(csv.reader(text.splitlines()), 1):
            yield line, rec
    except csv.Error as e:
        raise ParamError(f"{label}: line {line + 1} is not a CSV row ({e})") from None


def toml_bounds(text: str, label: str) -> None:
    """Refuse TOML nested deeper than ``TOML_MAX_DEPTH`` or with a key of more than ``TOML_MAX_KEY_PARTS`` parts,
    before tomllib sees it. One pass over the text, strings and comments skipped: each open bracket or brace is
    a level; dots count parts where a key stands (a line's start, a table header, an inline table's keys)."""
    opened: list[str] = []  # the brackets and braces open here, innermost last
    in_key, parts, line, i, n = True, 1, 1, 0, len(text)
    while i < n:
        c = text[i]
        if c in "\"'":
            quote = c * 3 if text.startswith(c * 3, i) else c
            end = text.find(quote, i + len(quote))
            while c == '"' and end > 0 and _escaped(text, end):
                end = text.find(quote, end + 1)
            if end < 0:
                return  # unterminated: tomllib says where
            line += text.count("\n", i, end)
            i = end + len(quote)
            continue
        if c == "#":
            end = text.find("\n", i)
            i = n if end < 0 else end
            continue
        if c == "\n":
            line, parts = line + 1, 1
            in_key = not opened
        elif c in "[{":
            opened.append(c)
            if len(opened) > TOML_MAX_DEPTH:
                raise ParamError(f"{label}: line {line}: nested deeper than {TOML_MAX_DEPTH}; allowed at most that")
            in_key = c == "{" or (in_key and len(opened) <= 2)  # an inline table's keys, or a [table] header
            parts = 1
        elif c in "]}":
            if opened:
                opened.pop()
            in_key = False
        elif c in "=,":
            in_key, parts = c == "," and bool(opened) and opened[-1] == "{", 1
        elif c == "." and in_key:
            parts += 1
            if parts > TOML_MAX_KEY_PARTS:
                raise ParamError(
                    f"{label}: line {line}: a key of more than {TOML_MAX_KEY_PARTS} dotted parts; allowed at most that"
                )
        i += 1


def _escaped(text: str, at: int) -> bool:
    """Is the quote at ``at`` escaped (an odd run of backslashes before it)?"""
    k = at
    while k > 0 and text[k - 1] == "\\":
        k -= 1
    return (at - k) % 2 == 1


def read_toml(kind: str, name: str) -> tuple[str, str, dict[str, Any]]:
    """(name, label for messages, parsed TOML) of a shipped ``kind`` ("presets" or "lessons") by name, or a path to a
    TOML file (read with ``read_text`` under the kind's cap, bounded by ``toml_bounds``)."""
    what = kind[:-1]  # "preset", "lesson"
    shipped = resources.find(kind, name)
    if shipped is not None:
        stem = Path(name).stem
        label, text = f"{what} {stem}", shipped.read_bytes().decode("utf-8")
    else:
        path = Path(name)
        if path.suffix != ".toml" and not path.exists():
            shipped_names = ", ".join(resources.names(kind))
            raise ParamError(f"unknown {what} {name!r}: allowed a TOML file or one of {shipped_names}")
        stem, label = path.stem, f"{what} file {str(path)!r}"
        text = read_text(path, what, f"a TOML {what} file of at most {_size(CAPS[what])}", CAPS[what])
    toml_bounds(text, label)
    try:
        return stem, label, tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ParamError(f"{label}: TOML syntax error: {e}") from None
    except RecursionError:  # a bound toml_bounds missed: still one line
        raise ParamError(f"{label}: nested too deep; allowed at most {TOML_MAX_DEPTH}") from None
