"""wvc_sim: scaled bilateral teleoperation with time delay, after Guo, Liu & Poignet (J. Intell. Robot. Syst. 2019)."""

from __future__ import annotations

from .batch import BatchResult, run_batch
from .params import FIELDS, STRUCTURES, ParamError, Params
from .presets import make_params
from .simulate import Lane, Trace, run

__all__ = [
    "FIELDS",
    "STRUCTURES",
    "BatchResult",
    "Lane",
    "ParamError",
    "Params",
    "Trace",
    "make_params",
    "run",
    "run_batch",
]
__version__ = "0.1.0"
