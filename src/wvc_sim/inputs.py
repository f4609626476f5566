"""The files a set-up names (``trace_file``: the operator's force; ``delay_trace``: recorded delays), read and
checked as one explicit step before anything runs: constructing ``Params`` reads no file.

A missing, unreadable or malformed file is refused with one line naming the field (``ParamError``). The loaders
cache what they read, so the run that follows does not read the files again.
"""

from __future__ import annotations

from .channel import load_delay_trace
from .params import Params
from .simulate import load_trace


def check_files(p: Params) -> Params:
    """Read every file p names now (``ParamError`` naming the field if one cannot be used); returns p."""
    if p.delay_trace:
        load_delay_trace(p.delay_trace)
    if p.trace_file:
        load_trace(p.trace_file)
    return p
