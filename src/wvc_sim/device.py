"""The master-device protocol (docs/device.md): UDP datagrams between a haptic device and ``wvc-demo --device-port``.

Little-endian, one sample per datagram, each answered by one force:

- device -> sim, ``SAMPLE`` (32 bytes): ``b"WVCD"``, u32 sequence, f64 device time [s], f64 x_m [m], f64 xm_dot [m/s];
  beyond loopback the first datagram of a device carries the presenter's token after them (32 + its length bytes,
  ASCII), later ones may;
- sim -> device, ``FORCE`` (24 bytes): ``b"WVCF"``, u32 sequence (the sample's, echoed), f64 sim time [s], f64 F'_md
  [N], the force to render (after k_f, Eq. 28), within +-``MAX_FORCE``.

The sequence counts up by one per sample and wraps at 2**32; a sample whose sequence is not after the newest one
received (``newer``) is out of order. Shared by the sim's side (``wvc_sim.realtime.bridge``) and the device adapters
(``examples/devices``).
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

SAMPLE_MAGIC = b"WVCD"
FORCE_MAGIC = b"WVCF"
SAMPLE = struct.Struct("<4sIddd")
FORCE = struct.Struct("<4sIdd")
MAX_TOKEN = 64
"""Bytes of a token a sample may carry (the demo's tokens are 22)."""
MAX_DATAGRAM = SAMPLE.size + MAX_TOKEN
MAX_FORCE = 10.0
"""|F'_md| the sim answers at most [N] (an adapter clamps to its own device's rating too)."""


class Sample(NamedTuple):
    """One device sample: its sequence number, the device's clock, the master's position and velocity."""

    seq: int
    t: float
    x_m: float
    xm_dot: float


class Force(NamedTuple):
    """One answer: the sample's sequence echoed, the sim's time, the force to render."""

    seq: int
    t: float
    fp_md: float


class Malformed(ValueError):
    """A datagram that is not a sample: ``kind`` is "oversized" or "malformed"."""

    def __init__(self, kind: str, why: str):
        super().__init__(why)
        self.kind = kind


def pack_sample(s: Sample, token: str | None = None) -> bytes:
    """A sample datagram, with ``token`` appended if given."""
    return SAMPLE.pack(SAMPLE_MAGIC, s.seq & 0xFFFFFFFF, s.t, s.x_m, s.xm_dot) + (token.encode() if token else b"")


def unpack_sample(data: bytes | memoryview) -> tuple[Sample, bytes]:
    """(the sample, the token bytes after it: b"" for none) of a datagram; ``Malformed`` if it is not one."""
    n = len(data)
    if n > MAX_DATAGRAM:
        raise Malformed("oversized", f"over {MAX_DATAGRAM} bytes")
    if n < SAMPLE.size:
        raise Malformed("malformed", f"{n} bytes < {SAMPLE.size}")
    magic, seq, t, x, v = SAMPLE.unpack_from(data)
    if magic != SAMPLE_MAGIC:
        raise Malformed("malformed", f"magic {bytes(magic)!r} is not {SAMPLE_MAGIC!r}")
    if not (math.isfinite(t) and math.isfinite(x) and math.isfinite(v)):
        raise Malformed("malformed", "a value is not finite")
    return Sample(seq, t, x, v), bytes(data[SAMPLE.size :])


def pack_force(f: Force) -> bytes:
    """A force datagram."""
    return FORCE.pack(FORCE_MAGIC, f.seq & 0xFFFFFFFF, f.t, f.fp_md)


def unpack_force(data: bytes | memoryview) -> Force:
    """The answer in a datagram; ``Malformed`` if it is not one (what a device checks)."""
    if len(data) != FORCE.size:
        raise Malformed("malformed", f"{len(data)} bytes, not {FORCE.size}")
    magic, seq, t, f = FORCE.unpack(data)
    if magic != FORCE_MAGIC or not (math.isfinite(t) and math.isfinite(f)):
        raise Malformed("malformed", "not a force answer")
    return Force(seq, t, f)


def newer(seq: int, than: int) -> bool:
    """Sequence ``seq`` comes after ``than``, modulo 2**32 (serial-number arithmetic, RFC 1982)."""
    return 0 < (seq - than) & 0xFFFFFFFF < 0x80000000
