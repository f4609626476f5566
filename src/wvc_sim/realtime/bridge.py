"""The sim's side of a master device (``wvc_sim.device``, docs/device.md): a UDP socket polled by the 1 kHz loop.

At each wake the runner drains the socket (``Bridge.poll``: non-blocking, no thread, no allocation beyond the
datagram's own), steps with the newest sample as the master's state, then answers every sample it took with the
force of that step (``Bridge.answer``): the force a device renders until its next sample is the one computed from
that sample. One device at a time: the first valid sample connects it (beyond loopback only with the presenter's
token), datagrams from any other address are refused with a line in the log. Malformed, oversized and
out-of-order datagrams are counted and dropped.

A connected device silent for ``DevicePort.silence_s`` is lost (``Polled.event`` ``LOST``): the runner pauses the
session and says why, and the force sent to the device ramps to 0 over ``DevicePort.ramp_s`` (sent unsolicited,
in case only the device's uplink failed). While the session is paused or stopped for any reason, the answers ramp to
0 the same way: a paused sim never holds a force on the operator's hand.

The port's energy, as the device's own samples count it (``DeviceState.energy``): W = sum_k F_{k-1} (x_k - x_{k-1}),
F_{k-1} the force answered to sample k - 1 (rendered until sample k), the work the device did on the sim side: a
passive sim side keeps W >= -(the energy it stored at the start) (docs/device.md, "Passive at the device port").
"""

from __future__ import annotations

import contextlib
import hmac
import math
import socket
from dataclasses import dataclass
from typing import NamedTuple

from .. import device as proto

CONNECTED, LOST = "connected", "lost"
COUNTS = ("received", "answered", "malformed", "oversized", "out_of_order", "refused")
"""The bridge's counters (``DeviceState``'s fields of the same names)."""
_MAX_NOTED = 256
"""Addresses whose refusal is logged (once each); past this many, refusals are only counted."""


@dataclass(frozen=True)
class DevicePort:
    """Where the sim listens for a master device and what it asks of one."""

    host: str = "127.0.0.1"
    port: int = 0  # 0: any free port (``Bridge.port`` says which)
    token: str | None = None  # asked in a device's first datagram (beyond loopback: the presenter's token)
    silence_s: float = 0.1  # a connected device silent this long is lost
    ramp_s: float = 0.1  # the force's ramp to 0 when the sim stops or the device is lost


@dataclass(frozen=True)
class DeviceState:
    """The bridge as the UI and ``--stats-json`` see it."""

    port: int
    address: str | None  # the connected device's "host:port", None: none connected
    fault: str | None  # why the last device was let go (silence), until the next one connects
    received: int  # samples taken (in order, from the connected device)
    answered: int
    malformed: int
    oversized: int
    out_of_order: int
    refused: int  # datagrams from an address that is not the connected device's, or without the token
    energy: float  # W, the port's energy since the device connected [J] (module doc)

    def counters(self) -> dict[str, float | int]:
        """The figures of ``Runner.stats`` (keys ``device_*``)."""
        return {f"device_{k}": getattr(self, k) for k in (*COUNTS, "energy")}


class Polled(NamedTuple):
    """What a poll found: the newest new sample (None: none), and CONNECTED, LOST or None."""

    sample: proto.Sample | None
    event: str | None


def _address(addr) -> str:
    host, port = addr[0], addr[1]
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


class Bridge:
    """One UDP socket, one device at a time (module doc). ``say``: a line for the log."""

    def __init__(self, port: DevicePort, say):
        family = socket.AF_INET6 if ":" in port.host else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        self._sock.bind((port.host, port.port))
        self._sock.setblocking(False)
        self.port = self._sock.getsockname()[1]
        self._cfg, self._say = port, say
        self.ramp_s = port.ramp_s
        self._token = port.token.encode() if port.token else None
        self._buf = bytearray(proto.MAX_DATAGRAM + 1)  # one byte more: a longer datagram is seen as oversized
        self._view = memoryview(self._buf)
        self._peer = None  # the connected device's address
        self._seq = 0  # its newest sequence
        self._x = 0.0  # its newest position
        self._last_rx = 0.0
        self._todo: list[int] = []  # sequences taken since the last answer
        self._f = 0.0  # the force answered last
        self._f_run = 0.0  # ... and the last one computed while the sim ran (what a ramp starts from)
        self._stopped_at: float | None = None  # when the sim stopped stepping (ramp origin), None while it runs
        self._lost_to = None  # (address, seq) a lost device's ramp is sent to
        self._noted: set = set()
        self.fault: str | None = None
        self.received = self.answered = self.malformed = self.oversized = self.out_of_order = self.refused = 0
        self.energy = 0.0

    @property
    def connected(self) -> bool:
        return self._peer is not None

    def poll(self, now: float) -> Polled:
        """Drain the socket: take every in-order sample of the connected device (or connect the first valid one),
        count and drop the rest; LOST when the connected device has been silent too long."""
        newest, event = None, None
        while True:
            try:
                n, addr = self._sock.recvfrom_into(self._buf)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # an ICMP error from an earlier send: nothing to read
                continue
            try:
                sample, tail = proto.unpack_sample(self._view[:n])
            except proto.Malformed as e:
                self._drop(e.kind, addr, str(e))
                continue
            if self._peer is None:
                if not self._admit(addr, tail):
                    continue
                self._peer, self._seq, self._x, self.fault, self.energy = addr, sample.seq, sample.x_m, None, 0.0
                self._lost_to, self._f, event = None, 0.0, CONNECTED
                self._say(f"device {_address(addr)} connected: it is the master")
            elif addr != self._peer:
                self._refuse(addr, f"a device at {_address(self._peer)} is connected")
                continue
            elif not proto.newer(sample.seq, self._seq):
                self.out_of_order += 1
                continue
            else:
                self.energy += self._f * (sample.x_m - self._x)  # W: the force it rendered over its last step
                self._seq, self._x = sample.seq, sample.x_m
            self.received += 1
            self._last_rx = now
            self._todo.append(sample.seq)
            newest = sample
        if self._peer is not None and newest is None and now - self._last_rx > self._cfg.silence_s:
            ms = 1e3 * self._cfg.silence_s
            self.fault = f"the master device {_address(self._peer)} sent nothing for {ms:.0f} ms"
            self._say(f"{self.fault}: force ramped to 0, session paused")
            self._lost_to, self._peer, self._todo = (self._peer, self._seq), None, []
            self._stopped_at = now if self._stopped_at is None else self._stopped_at
            event = LOST
        return Polled(newest, event)

    def answer(self, now: float, t: float, fp_md: float, running: bool) -> None:
        """Answer every sample taken since the last call with the force ``fp_md`` at sim time t, clamped to
        +-MAX_FORCE, or (not ``running``) ramped to 0 from the last running force; a lost device gets the ramp
        unsolicited until it reaches 0."""
        if running:
            self._stopped_at = None
            f = self._f_run = min(max(fp_md, -proto.MAX_FORCE), proto.MAX_FORCE) if math.isfinite(fp_md) else 0.0
        else:
            if self._stopped_at is None:
                self._stopped_at = now
            left = 1.0 - (now - self._stopped_at) / self._cfg.ramp_s
            f = self._f_run * left if left > 0.0 else 0.0
        if self._todo:
            for seq in self._todo:
                self._send(self._peer, proto.pack_force(proto.Force(seq, t, f)))
                self.answered += 1
            self._todo.clear()
            self._f = f
        elif self._lost_to is not None:
            addr, seq = self._lost_to
            self._send(addr, proto.pack_force(proto.Force(seq, t, f)))
            if f == 0.0:
                self._lost_to = None

    def _send(self, addr, data: bytes) -> None:
        with contextlib.suppress(OSError):  # a full buffer or a device gone: the next answer tries again
            self._sock.sendto(data, addr)

    def _admit(self, addr, tail: bytes) -> bool:
        """A first datagram connects its device if the token, when one is asked, is what follows the sample."""
        if self._token is None or hmac.compare_digest(tail, self._token):
            return True
        self._refuse(addr, "its first datagram lacks the presenter's token (docs/device.md)")
        return False

    def _refuse(self, addr, why: str) -> None:
        self.refused += 1
        self._note(addr, f"device: refused datagrams from {_address(addr)}: {why}")

    def _drop(self, kind: str, addr, why: str) -> None:
        if kind == "oversized":
            self.oversized += 1
        else:
            self.malformed += 1
        self._note((kind, addr), f"device: dropped {kind} datagrams from {_address(addr)} ({why})")

    def _note(self, key, line: str) -> None:
        """Log ``line`` the first time ``key`` (an address, or a kind and an address) is seen."""
        if key not in self._noted and len(self._noted) < _MAX_NOTED:
            self._noted.add(key)
            self._say(line)

    def state(self) -> DeviceState:
        address = None if self._peer is None else _address(self._peer)
        counts = {k: getattr(self, k) for k in COUNTS}
        return DeviceState(port=self.port, address=address, fault=self.fault, energy=self.energy, **counts)

    def close(self) -> None:
        self._sock.close()
