"""``wvc-demo`` run as the command it is, on 127.0.0.1 and a free port, for the tests and benchmarks that need the
real process (its flags, its printed addresses, its memory): ``served(*flags)``."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import psutil

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
START_S = 120.0
"""How long the demo may take to print its address: a hang guard (~3 s usually, >= 10x that on a loaded machine)."""


@dataclass
class Served:
    """A running ``wvc-demo``: its process, port, presenter path (``/<token>`` or ``/``), what it printed."""

    proc: subprocess.Popen
    port: int
    presenter_path: str
    stdout: list[str] = field(default_factory=list)
    stderr: Path | None = None

    def rss(self) -> int:
        """The UI process's resident memory (bytes; the sim child is a process of its own)."""
        return psutil.Process(self.proc.pid).memory_info().rss

    def log(self) -> str:
        return self.stderr.read_text(errors="replace") if self.stderr else ""


@contextmanager
def served(*flags: str, cwd: Path) -> Iterator[Served]:
    """``wvc-demo --port 0 *flags`` on 127.0.0.1 (stderr to ``cwd/stderr.log``, read whole at any time), stopped
    with SIGTERM on exit."""
    err = cwd / "stderr.log"
    with open(err, "w") as fh:
        proc = subprocess.Popen(
            [sys.executable, "-m", "wvc_demo.main", "--host", "127.0.0.1", "--port", "0", *flags],
            env=ENV,
            cwd=cwd,
            stdout=subprocess.PIPE,
            stderr=fh,
            text=True,
        )
    lines: list[str] = []
    ready = threading.Event()

    def read() -> None:
        for line in proc.stdout:
            lines.append(line.rstrip("\n"))
            if line.startswith("wvc-demo: serving "):  # the last line of the addresses
                ready.set()
        ready.set()

    threading.Thread(target=read, daemon=True).start()
    try:
        assert ready.wait(START_S) and proc.poll() is None, f"wvc-demo never served: {lines} {err.read_text()[-2000:]}"
        url = re.search(r"http://127\.0\.0\.1:(\d+)(/\S*)", lines[0])
        assert url, lines
        yield Served(proc, int(url.group(1)), url.group(2).rstrip("/") or "/", lines, err)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)
