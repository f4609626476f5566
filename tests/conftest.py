from __future__ import annotations

import os

import numpy as np
import pytest

from wvc_sim import Params, run


@pytest.fixture(scope="session", autouse=True)
def _compiled_loops():
    """Every loop loaded, or on a cold cache compiled into the disk cache (over both cores), once before the first
    test: else each process a test starts meanwhile (the demo's sim, the analysis worker, a CLI run) compiles the
    same loops again on a cold cache."""
    if os.environ.get("WVC_SIM_INSTALLED"):  # CI's smoke test of the installed wheel: a few file checks only
        return
    from wvc_sim import warmup

    warmup.warm()


@pytest.fixture(scope="session")
def paper_runs():
    """The paper's set-up under each structure, 40 s (each run ~0.2 s)."""
    return {s: run(Params(structure=s)) for s in ("direct", "wvt", "wvc")}


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """A live Demo (runner, server, publisher) per module, for the browser tests; stopped after the module."""
    from .browser import running_demo

    with running_demo(str(tmp_path_factory.mktemp("recordings"))) as d:
        yield d


@pytest.fixture(autouse=True)
def _fresh_demo(request):
    """After each test that used a module's shared ``demo``: that demo as it started (``restore_session``)."""
    yield
    if "demo" in request.fixturenames:
        from .browser import restore_session

        restore_session(request.getfixturevalue("demo"))


def shifted(a: np.ndarray, n: int) -> np.ndarray:
    """a(k - n), zero before the start."""
    out = np.zeros_like(a)
    out[n:] = a[:-n]
    return out
