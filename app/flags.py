"""wvc-demo's flags, checked right after parsing and before anything starts (no sim process, no server, no
banner, no file): a bad one is refused with one line naming the flag and what is allowed, as ``wvc-sim`` refuses
its own (``--lanes=0 refused: allowed a whole number >= 1``; a path: ``--out 'x' refused: ...``).

The address is tried the same way, by binding it once (a bind only, no traffic): a port in use, a port the
process may not bind (below 1024 without the privilege) and an address that is not this machine's each get a
message of their own.
"""

from __future__ import annotations

import argparse
import errno
import math
import os
import socket
from pathlib import Path
from typing import NoReturn

from wvc_sim.realtime import RATE_RANGE
from wvc_sim.structures import LABELS

from .page import SCALE_RANGE

PORT_RANGE = (0, 65535)
MAX_CLIENTS_RANGE = (1, 1000)
NEXT_AFTER_MAX_S = 3600.0
GRACE_MAX_S = 3600.0
LAB_ONLY = {
    "--device-port": "a master device drives one session (run wvc-demo without --lab for it)",
    "--record": "each student records their own session from its page (the Record folder)",
    "--lesson": "the teacher pushes a lesson step to every session from the Class tab",
    "--headless": "a lab is its students' pages (tests.benchmarks.measure lab drives one headless)",
    "--in-process": "the lab's sessions step in one sim process of their own",
}
"""Why a flag of the shared session is refused with ``--lab`` (docs/teaching.md)."""
STRUCTURE_NAMES = tuple(LABELS)


class FlagError(ValueError):
    """A flag's value refused; the message names the flag and what is allowed."""


class PortBusy(OSError):
    """The requested address cannot be bound now: the port is taken (viser would silently serve on the next one),
    not ours to bind (a privileged port), or the host is not this machine's."""


def _shown(text) -> str:
    return text if isinstance(text, str) else f"{text:g}" if isinstance(text, float) else str(text)


def whole(flag: str, text, lo: int, hi: int, note: str = "") -> int:
    """``text`` as a whole number in [lo, hi], else FlagError naming ``flag`` and the range."""
    allowed = f"allowed a whole number in [{lo}, {hi}]{note}"
    try:
        value = int(text)
    except (TypeError, ValueError):
        raise FlagError(f"{flag}={_shown(text)} refused: {allowed}") from None
    if not lo <= value <= hi:
        raise FlagError(f"{flag}={_shown(text)} refused: {allowed}")
    return value


def number(flag: str, text, allowed: str, ok) -> float:
    """``text`` as a finite number for which ``ok(value)`` holds, else FlagError naming ``flag`` and ``allowed``."""
    try:
        value = float(text)
    except (TypeError, ValueError):
        value = math.nan
    if not math.isfinite(value) or not ok(value):
        raise FlagError(f"{flag}={_shown(text)} refused: allowed {allowed}")
    return value


def ghost_names(text: str) -> list[str]:
    """``--ghosts S1,S2|all`` as structure names (empty: none)."""
    if text.strip() == "all":
        return list(STRUCTURE_NAMES)
    names = [g.strip() for g in text.split(",") if g.strip()]
    bad = [g for g in names if g not in STRUCTURE_NAMES]
    if bad:
        raise FlagError(
            f"--ghosts={text} refused: {bad[0]!r} is not a structure; "
            f"allowed a comma-separated list of {', '.join(STRUCTURE_NAMES)}, or all"
        )
    return names


def new_file(flag: str, path: str, suffix: str | None = None, exists_ok: bool = True) -> None:
    """``path`` can be written as a file now, in a folder that exists (nothing is created here)."""
    kind = ("" if exists_ok else "new ") + (f"{suffix} " if suffix else "")
    allowed = f"allowed a {kind}file in an existing, writable folder"
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if suffix is not None and p.suffix != suffix:
        raise FlagError(f"{flag} {path!r} refused: it does not end in {suffix}; {allowed}")
    if p.is_dir():
        raise FlagError(f"{flag} {path!r} refused: it is a folder; {allowed}")
    if not exists_ok and p.exists():
        raise FlagError(f"{flag} {path!r} refused: it exists already; {allowed}")
    if not parent.is_dir():
        why = "is not a folder" if parent.exists() else "does not exist"
        raise FlagError(f"{flag} {path!r} refused: folder {str(parent)!r} {why}; {allowed}")
    if not os.access(parent, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise FlagError(f"{flag} {path!r} refused: not writable; {allowed}")


def folder(flag: str, path: str) -> None:
    """``path`` is an existing folder."""
    if not Path(path).is_dir():
        why = "is not a folder" if Path(path).exists() else "does not exist"
        raise FlagError(f"{flag} {path!r} refused: it {why}; allowed an existing folder")


def check(args) -> None:
    """Convert and check the parsed flags in place (FlagError on the first bad one)."""
    lo, hi = PORT_RANGE
    args.port = whole("--port", args.port, lo, hi, " (0: any free port)")
    if args.device_port is not None:
        args.device_port = whole("--device-port", args.device_port, lo, hi, " (0: any free port)")
    lo, hi = RATE_RANGE
    args.rate = number("--rate", args.rate, f"a real-time factor in [{lo:g}, {hi:g}]", lambda v: lo <= v <= hi)
    if args.duration is not None:
        args.duration = number("--duration", args.duration, "a number of sim seconds > 0", lambda v: v > 0)
    lo, hi = MAX_CLIENTS_RANGE
    args.max_clients = whole("--max-clients", args.max_clients, lo, hi)
    args.max_per_address = whole("--max-per-address", args.max_per_address, lo, hi)
    args.max_sessions = whole("--max-sessions", args.max_sessions, lo, hi)
    args.session_grace = number(
        "--session-grace", args.session_grace, f"[0, {GRACE_MAX_S:g}] s", lambda v: 0 <= v <= GRACE_MAX_S
    )
    if args.lab:
        for flag, given in (
            ("--device-port", args.device_port is not None),
            ("--record", bool(args.record)),
            ("--lesson", bool(args.lesson)),
            ("--headless", args.headless),
            ("--in-process", args.in_process),
        ):
            if given:
                raise FlagError(f"{flag} refused with --lab: {LAB_ONLY.get(flag, 'one session')}")
    args.next_after = number(
        "--next-after", args.next_after, f"(0, {NEXT_AFTER_MAX_S:g}] s", lambda v: 0 < v <= NEXT_AFTER_MAX_S
    )
    lo, hi = SCALE_RANGE
    args.software_render_scale = number(
        "--software-render-scale", args.software_render_scale, f"[{lo:g}, {hi:g}]", lambda v: lo <= v <= hi
    )
    args.ghost_names = ghost_names(args.ghosts)
    if args.record:
        new_file("--record", args.record, ".rrd", exists_ok=False)
    if args.stats_json:
        new_file("--stats-json", args.stats_json)
    if args.traces_dir:
        folder("--traces-dir", args.traces_dir)


def check_port(host: str, port: int) -> None:
    """Raise ``PortBusy`` (naming the flag and why) if ``host:port`` cannot be bound now. Port 0 (any free port)
    binds one to try the host."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as asyncio's server does
        try:
            s.bind((host, port))
        except socket.gaierror as e:
            raise PortBusy(
                f"--host={host} refused: not a name or address this machine can resolve ({e.strerror}); "
                "allowed an address of this machine (127.0.0.1; 0.0.0.0 for every interface)"
            ) from e
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                raise PortBusy(
                    f"--port={port} refused: port {port} on {host} is busy ({e.strerror}): stop the other server, "
                    "or --port 0 (any free port)"
                ) from e
            if e.errno in (errno.EACCES, errno.EPERM):
                raise PortBusy(
                    f"--port={port} refused: permission denied binding {host}:{port} ({e.strerror}; ports below "
                    "1024 need privileges); allowed a port in [1024, 65535], or 0 (any free port)"
                ) from e
            if e.errno == errno.EADDRNOTAVAIL:
                raise PortBusy(
                    f"--host={host} refused: not an address of this machine ({e.strerror}); allowed an address of "
                    "this machine (127.0.0.1; 0.0.0.0 for every interface)"
                ) from e
            raise PortBusy(f"--host={host} --port={port} refused: cannot bind it ({e.strerror or e})") from e


def check_udp_port(host: str, port: int) -> None:
    """Raise ``PortBusy`` naming ``--device-port`` if UDP ``host:port`` cannot be bound now (the sim binds it)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_DGRAM) as s:
        try:
            s.bind((host, port))
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                why = "is busy: stop the other program, or --device-port 0 (any free port)"
            elif e.errno in (errno.EACCES, errno.EPERM):
                why = "is not ours to bind (ports below 1024 need privileges); allowed a port in [1024, 65535], or 0"
            else:
                why = f"cannot be bound ({e.strerror or e})"
            raise PortBusy(f"--device-port={port} refused: UDP port {port} on {host} {why}") from e


class Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # argparse's own errors: exit 2 with one line, as ours
        self.exit(2, f"{self.prog}: error: {message}\n")
