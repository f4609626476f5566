"""The tiny math namespace every kernel uses, so one equation serves both backends.

``SCALAR`` maps to ``math`` and builtins (plain floats: the single-lane and 1 kHz path); ``BATCH`` maps
to numpy (arrays over lanes). Kernels branch on signals only through ``where``.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np


def _where(cond, a, b):
    return a if cond else b


SCALAR = SimpleNamespace(
    exp=math.exp, sqrt=math.sqrt, sin=math.sin, maximum=max, minimum=min, where=_where, abs=abs, copysign=math.copysign
)
BATCH = SimpleNamespace(
    exp=np.exp,
    sqrt=np.sqrt,
    sin=np.sin,
    maximum=np.maximum,
    minimum=np.minimum,
    where=np.where,
    abs=np.abs,
    copysign=np.copysign,
)
