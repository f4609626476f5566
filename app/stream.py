"""The stream to each viewer: per-client lag measured with websocket pings, frames skipped for a client that lags.

viser sends every client the shared state from one persistent broadcast buffer, which keeps only the newest
message per entity and property (older ones are dropped as they are replaced). Each connection walks that buffer
with its own cursor and sends what it finds in windows; a send waits only on the kernel's socket buffers, which
on a slow link hold many seconds of frames. Here each connection's walk is *gated*: after its websocket frames
the server sends a ping (every ``PING_EVERY_BYTES`` or ``PING_EVERY_S``), and the next broadcast window is only
taken from the buffer while the unanswered bytes stay under ``MAX_IN_FLIGHT`` and the oldest unanswered ping is
younger than ``MAX_LAG_S``. While a client is held, the publisher's frames replace each other in the buffer, so
when its pongs come back it gets the newest state in one window: fewer frames, never a backlog. Its lag stays
near ``MAX_IN_FLIGHT`` / link rate, and what the server holds for it is at most that plus one window. Other
clients and the sim do not wait on it.

The hook: ``install()`` wraps viser's per-connection producer (``viser_compat.wrap_producer``; viser calls it once
for the client's own buffer and once for the broadcast buffer) and hands it a websocket whose ``send`` counts bytes
and pings, and a broadcast buffer whose windows wait at the gate (``viser_compat.windows``). It wraps whatever
producer is installed, so another wrapper (e.g. a server guard) can chain with it in either order. A client that
stops reading altogether stays held (dropping it is the server guard's job).

A lab (``app/lab.py``) draws each page through that client's own buffer (its own scene and panel), not the
broadcast one: with ``Stream(gate_clients=True)`` a client's own buffer is walked through the same gate, so a lagging
page's own messages replace each other as well while it is held.

Each broadcast window is encoded once for every client that is sent it (``SharedEncoder``): viser encodes a
window per client (each message to a dict, msgpack, zstd), so N viewers would cost N encodings of the same frame;
clients at the same cursor get the same window, the same message objects, and so the same bytes. The per-client
buffer still goes through viser's producer.

viser's buffers get a ``viser_compat.LoopOnlyEvent``: ``push()`` sets their asyncio event from the publisher's
thread, which races the event loop's list of waiters (asyncio is not thread-safe).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import threading
import time
import weakref
from collections.abc import Iterator

import numpy as np
import viser

from . import viser_compat

MAX_IN_FLIGHT = 48_000
"""Bytes sent to a client and not yet acknowledged by a pong, beyond which its next window waits."""
MAX_LAG_S = 0.25
"""Age of the oldest unanswered ping beyond which a client's next window waits."""
PING_EVERY_BYTES = 16_000
PING_EVERY_S = 0.1
"""A ping follows the window that brings the bytes sent since the last ping to ``PING_EVERY_BYTES``, or the first
window ``PING_EVERY_S`` after it: ~10 pings a second per viewer instead of one per window (~30), each a frame
out and a pong in for the server's event loop; the unanswered bytes still count the windows not yet pinged."""
WAIT_POLL_S = 0.1
"""A held window rechecks the connection's end this often."""
CACHE_WINDOWS = 8
"""Encoded broadcast windows kept for the clients still to be sent them."""


@dataclasses.dataclass
class ClientStream:
    """What one connection was sent and how far behind it is (updated on viser's event loop thread)."""

    client_id: int
    windows: int = 0
    bytes_sent: int = 0
    max_window: int = 0  # bytes of the largest websocket frame sent
    held: int = 0  # broadcast windows that had to wait at the gate
    frames_skipped: int = 0  # publisher frames that replaced each other in the buffer while the client was held
    held_since: int | None = None  # the publisher's frame count when the current hold began
    lag_s: float = 0.0  # the newest pong's round trip: send of a frame -> its pong
    lag_max_s: float = 0.0
    pings: int = 0
    sent_through: int = -1  # the newest broadcast message id whose window has gone out (its bytes counted)
    _pending: collections.deque = dataclasses.field(default_factory=collections.deque)  # (bytes, pong, sent at)
    _unpinged: int = 0  # bytes sent after the last ping
    _last_ping: float = 0.0

    def in_flight(self) -> tuple[int, float]:
        """(unacknowledged bytes, age of the oldest unanswered ping in s), dropping answered pings."""
        now = time.monotonic()
        while self._pending and self._pending[0][1].done():
            fut = self._pending.popleft()[1]
            if not fut.cancelled() and fut.exception() is None:
                self.lag_s = fut.result()  # websockets: ping sent -> pong received, s
                self.lag_max_s = max(self.lag_max_s, self.lag_s)
        if not self._pending:
            return self._unpinged, 0.0
        return self._unpinged + sum(n for n, _, _ in self._pending), now - self._pending[0][2]

    def open(self) -> bool:
        n, age = self.in_flight()
        return n == 0 or (n < MAX_IN_FLIGHT and age < MAX_LAG_S)

    @property
    def queued(self) -> int:
        """Bytes the server has sent this client that it has not acknowledged yet (safe from any thread)."""
        return self._unpinged + sum(n for n, fut, _ in list(self._pending) if not fut.done())


class _CountingSocket:
    """The connection as the producer sees it: each ``send`` is counted, and followed by a ping when due
    (``PING_EVERY_BYTES``, ``PING_EVERY_S``)."""

    def __init__(self, ws, stats: ClientStream):
        self._ws, self._stats = ws, stats

    @property
    def stats(self) -> ClientStream:
        return self._stats

    async def send(self, data) -> None:
        await self._ws.send(data)
        s = self._stats
        s.windows += 1
        s.bytes_sent += len(data)
        s.max_window = max(s.max_window, len(data))
        s._unpinged += len(data)
        now = time.monotonic()
        if s._unpinged >= PING_EVERY_BYTES or now - s._last_ping >= PING_EVERY_S:
            pong = await self._ws.ping()
            s._pending.append((s._unpinged, pong, now))
            s._unpinged, s._last_ping = 0, now
            s.pings += 1

    def __getattr__(self, name):
        return getattr(self._ws, name)


class _GatedBuffer:
    """The broadcast buffer as the producer sees it: its windows are taken only while the client keeps up (the
    gate of ``viser_compat.windows``: ``open``, ``hold``)."""

    def __init__(self, buffer, stats: ClientStream, stream: Stream, own: bool = False):
        self._buffer, self._stats, self._stream = buffer, stats, stream
        self.own = own  # the client's own buffer (a lab's page), not the broadcast one

    @property
    def done(self) -> bool:
        return viser_compat.buffer_done(self._buffer)

    def cursor(self, client_id) -> int:
        """The newest message id this client's walk has taken into a window (-1: none yet)."""
        return viser_compat.window_cursor(self._buffer, client_id)

    def window_generator(self, client_id, backlog_done_message=None):
        """viser's ``window_generator`` with the gate before each window."""
        return viser_compat.windows(self._buffer, client_id, backlog_done_message, self)

    def open(self) -> bool:
        return self._stats.open()

    async def hold(self) -> None:
        """Wait while the client is behind (``ClientStream.open``), counting the frames it skips meanwhile."""
        s = self._stats
        s.held += 1
        s.held_since = self._stream.frames
        while not s.open() and not self.done:
            if s._pending:
                await asyncio.wait([s._pending[0][1]], timeout=WAIT_POLL_S)
            else:  # (only unpinged bytes: a window above PING_EVERY_BYTES is always pinged)
                await asyncio.sleep(WAIT_POLL_S)
        s.frames_skipped += self._stream.skipped_since(s.held_since)
        s.held_since = None


class SharedEncoder:
    """A broadcast window's wire bytes, encoded once for every client sent the same window (the same message
    objects in the same order); the newest ``CACHE_WINDOWS`` windows are kept. Used on the event loop only."""

    def __init__(self):
        self._cache: collections.OrderedDict[tuple[int, ...], tuple[tuple, bytes]] = collections.OrderedDict()
        self._wire = viser_compat.WindowEncoder()
        self.encoded = 0
        self.shared = 0

    def encode(self, outgoing) -> bytes:
        key = tuple(map(id, outgoing))
        hit = self._cache.get(key)
        if hit is not None and all(a is b for a, b in zip(hit[0], outgoing)):
            self.shared += 1
            return hit[1]
        data = self._wire.encode(outgoing)
        self.encoded += 1
        self._cache[key] = (tuple(outgoing), data)  # the messages held: their ids are not reused meanwhile
        while len(self._cache) > CACHE_WINDOWS:
            self._cache.popitem(last=False)
        return data


async def _broadcast_producer(
    websocket, buffer: _GatedBuffer, client_id, backlog_done_message, encoder: SharedEncoder, stats: ClientStream
) -> None:
    """viser's producer loop for the broadcast buffer, each window's bytes from the shared encoder."""
    windows = buffer.window_generator(client_id, backlog_done_message=backlog_done_message)
    try:
        while not buffer.done:
            try:
                outgoing = await windows.__anext__()
            except StopAsyncIteration:
                break
            through = buffer.cursor(client_id)  # the window's last id (set before the window is yielded)
            await websocket.send(encoder.encode(outgoing))
            stats.sent_through = through
    finally:
        await windows.aclose()


class Stream:
    """Per-client gates and counters for one viser server; ``frame()`` wraps one publisher frame."""

    def __init__(self, server: viser.ViserServer, gate_clients: bool = False):
        """``gate_clients``: each client's own buffer is gated too (a lab, whose pages are drawn through them)."""
        self.server, self.gate_clients = server, gate_clients
        self.clients: dict[int, ClientStream] = {}
        self.frames = 0
        self.encoder = SharedEncoder()
        install()
        buffer = viser_compat.broadcast_buffer(server)  # no client yet: nobody waits on its event
        viser_compat.loop_only(buffer, viser_compat.loop_thread(server))
        _STREAMS[id(server)] = self

    @contextlib.contextmanager
    def frame(self, api=None) -> Iterator[None]:
        """One publisher frame: its updates land together (``atomic()`` of the server, or of the one client ``api``
        it is for), and it is counted."""
        with (self.server if api is None else api).atomic():
            yield
        self.frames += 1

    def delivered(self, client_id: int) -> bool:
        """Has every broadcast message pushed so far gone out to ``client_id`` in a window whose bytes are counted
        in its ``bytes_sent`` (not merely been taken into a window still being sent)?"""
        s = self.clients.get(client_id)
        newest = viser_compat.newest_id(viser_compat.broadcast_buffer(self.server))
        return s is not None and s.sent_through >= newest

    def skipped_since(self, frame: int) -> int:
        """Frames a client held since ``frame`` did not get (the newest one it gets when released)."""
        return max(0, self.frames - frame - 1)

    def skipped(self, client_id: int) -> int:
        """Frames skipped for a client so far, its current hold included."""
        s = self.clients[client_id]
        return s.frames_skipped + (0 if s.held_since is None else self.skipped_since(s.held_since))

    def _producer_args(self, websocket, buffer, client_id):
        stats = self.clients.get(client_id)
        if stats is None:
            stats = self.clients[client_id] = ClientStream(client_id)
        sock = _CountingSocket(websocket, stats)
        if buffer is viser_compat.broadcast_buffer(self.server):
            buffer = _GatedBuffer(buffer, stats, self)
        else:  # the client's own buffer, new with the connection: this runs on the loop's thread
            viser_compat.loop_only(buffer, threading.get_ident())
            if self.gate_clients:
                buffer = _GatedBuffer(buffer, stats, self, own=True)
        return sock, buffer

    def summary(self) -> dict[int, dict]:
        return {
            cid: {
                "windows": s.windows,
                "pings": s.pings,
                "bytes_sent": s.bytes_sent,
                "held": s.held,
                "frames_skipped": self.skipped(cid),
                "queued_bytes": s.queued,
                "lag_ms": round(1e3 * s.lag_s, 1),
                "lag_max_ms": round(1e3 * s.lag_max_s, 1),
            }
            for cid, s in list(self.clients.items())
        }


_STREAMS: weakref.WeakValueDictionary[int, Stream] = weakref.WeakValueDictionary()
_INSTALLED = False


def install() -> None:
    """Wrap viser's per-connection producer once per process (servers without a Stream pass through; a Stream's
    broadcast windows go through ``_broadcast_producer``, its client buffer through the wrapped producer)."""
    global _INSTALLED
    if _INSTALLED:
        return
    viser_compat.wrap_producer(_wrap)
    _INSTALLED = True


def _wrap(inner: viser_compat.Producer) -> viser_compat.Producer:
    """viser's producer ``inner``, for a Stream's server: its broadcast windows gated, counted and shared."""

    async def producer(websocket, buffer, client_id, backlog_done_message=None):
        stream = next((s for s in list(_STREAMS.values()) if _serves(s, buffer, client_id)), None)
        if stream is None:
            return await inner(websocket, buffer, client_id, backlog_done_message)
        sock, buf = stream._producer_args(websocket, buffer, client_id)
        broadcast = isinstance(buf, _GatedBuffer) and not buf.own
        try:
            if broadcast:  # the broadcast buffer, gated: one encoding per window for all clients
                return await _broadcast_producer(sock, buf, client_id, backlog_done_message, stream.encoder, sock.stats)
            return await inner(sock, buf, client_id, backlog_done_message)
        finally:
            if broadcast:  # the broadcast producer ends with the connection
                stream.clients.pop(client_id, None)

    return producer


def _serves(stream: Stream, buffer, client_id) -> bool:
    server = stream.server
    return buffer is viser_compat.broadcast_buffer(server) or buffer is viser_compat.client_buffer(server, client_id)


def set_plot_data(handle: viser.GuiUplotHandle, data: tuple[np.ndarray, ...]) -> None:
    """``handle.data = data`` as float32 on the wire (viser's setter casts to float64, twice the bytes): the
    page builds its arrays from the dtype it is sent, and uPlot reads any typed array."""
    data = tuple(np.ascontiguousarray(a, dtype=np.float32) for a in data)
    old = handle.data
    if len(old) == len(data) and all(a.dtype == b.dtype and np.array_equal(a, b) for a, b in zip(old, data)):
        return  # unchanged (paused): nothing to send
    viser_compat.set_prop_uncast(handle, "data", data)
