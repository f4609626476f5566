"""The live lane's compiled loops, made ready without holding the session back (issue 25).

On a first start the one-lane loops take a minute to compile. The live lane does not wait: it starts on the same
loops as plain Python (``compiler.plain_loops``: the same code, the same doubles, 40x the 1 kHz it needs) and switches
to the compiled ones between two steps once they are loaded. A ``Compiling`` waits for the process that compiles
them into the disk cache (``warmup.start_compiling``; None when the cache has them), then loads them in this
process (``warmup.warm``, from the disk cache) in a thread of its own, and sets ``ready``; the runner looks at
``ready`` between steps (``Runner``).

Neither the compile nor the load starts before ``LOAD_AFTER_S``: the compile (a first start) takes both cores for
a minute, the load (a later one) half a second of a core (numba's own set-up, mostly), and at the start those cores
are what the browser needs to build the page; the plain loops keep the 1 kHz meanwhile, with the same doubles.

A load holds the interpreter lock in numba's and LLVM's C code for up to ~50 ms at a time (measured here), and the
1 kHz loop waits behind it. A plot does not show that; a master device's hand feels it (a force held 50 ms). With a
device (``realtime.bridge``) the sim process therefore loads the loops before its first step when they are on disk,
and otherwise stays on the plain loops for the whole session (``load=False``): the compile still fills the disk
cache, for the next start (state "cached").
"""

from __future__ import annotations

import contextlib
import gc
import os
import signal
import subprocess
import threading

from .. import warmup

LOAD_AFTER_S = 5.0
"""How long a start runs on the plain loops before the compiled ones are compiled (a first start) or loaded from
the disk cache: past the browser's first page build (2-3 s here), which they would slow (measured: ``measure
start``)."""

STATES = ("compiling", "loading", "compiled", "failed", "cached")
"""What ``Compiling.state`` says: a process compiles them; this one loads them; loaded; loading failed; compiled
into the disk cache for the next start, not loaded in this session (``load=False``)."""


class Compiling:
    """The one-lane loops of every structure, compiled (by ``helper``, if not on disk) and loaded in a thread."""

    def __init__(self, helper: subprocess.Popen | None, load_after_s: float = LOAD_AFTER_S, load: bool = True):
        self.helper = helper
        self.load_after_s, self.load = load_after_s, load
        self._closed = threading.Event()
        self.ready = threading.Event()
        self.state = "compiling" if helper is not None else "loading"
        self.error: str | None = None
        self._thread = threading.Thread(target=self._run, args=(helper,), name="wvc-loops", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the compiling process (and the one it spread to) if it still runs: a session that ends before its
        loops are compiled leaves no process behind; the next start compiles what is not on disk yet."""
        self._closed.set()
        if self.helper is not None and self.helper.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.helper.pid, signal.SIGTERM)
            self.helper.wait(timeout=10)

    def _run(self, helper: subprocess.Popen | None) -> None:
        try:
            if helper is not None:
                try:
                    helper.wait(timeout=warmup.HELPER_TIMEOUT_S)
                except subprocess.TimeoutExpired:
                    helper.kill()
                    helper.wait()
            else:  # on disk: loaded once the page is built
                self._closed.wait(self.load_after_s)
            if self._closed.is_set():
                return
            if not self.load:
                self.state = "cached"
                return
            self.state = "loading"
            warmup.warm(batch=False, spread=False)  # from the disk cache (compiled here if the helper failed)
            gc.freeze()  # the loaded loops are permanent: a later full collection never walks them (~40 ms of GIL)
            self.state = "compiled"
            self.ready.set()
        except Exception as e:  # the live lane stays on the plain loops: slower, the same doubles
            self.error, self.state = f"{type(e).__name__}: {e}"[:300], "failed"
