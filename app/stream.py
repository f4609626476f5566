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

The hook: ``install()`` wraps viser 1.1.1's per-connection producer (``viser.infra._infra._message_producer``,
called once for the client's own buffer and once for the broadcast buffer) and hands it a websocket whose
``send`` counts bytes and pings, and a broadcast buffer whose window generator waits at the gate. It wraps
whatever producer is installed, so another wrapper (e.g. a server guard) can chain with it in either order.
A client that stops reading altogether stays held (dropping it is the server guard's job).

Each broadcast window is encoded once for every client that is sent it (``SharedEncoder``): viser encodes a
window per client (each message to a dict, msgpack, zstd), so thirty viewers cost thirty encodings of the same
frame; clients at the same cursor get the same window, the same message objects, and now the same bytes. The
broadcast producer is this module's copy of viser's loop around that encoder (its wire format: 16-byte header,
zstd msgpack, 8-byte-aligned raw buffers); the per-client buffer still goes through viser's producer.

One more fix of viser's buffers (``_LoopOnlyEvent``): ``push()`` sets their asyncio event from the publisher's
thread, which races the event loop's list of waiters; with 30 viewers waiting it raised "deque mutated during
iteration" in the publisher within a minute and the demo stopped.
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
from viser.infra import _infra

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


class _LoopOnlyEvent(asyncio.Event):
    """An asyncio.Event whose ``set()`` from another thread does nothing. viser's ``push()`` calls ``set()`` in
    the caller's thread (asyncio is not thread-safe) and also has it called on the loop (at once outside
    ``atomic()``, else at ``atomic_end``): that second call is the one that wakes the producers."""

    def __init__(self, loop_thread: int):
        super().__init__()
        self._loop_thread = loop_thread

    def set(self) -> None:
        if threading.get_ident() == self._loop_thread:
            super().set()


def _loop_only(buffer, loop_thread: int) -> None:
    """Give a viser message buffer a _LoopOnlyEvent (before any producer waits on its event)."""
    if not isinstance(buffer.message_event, _LoopOnlyEvent):
        buffer.message_event = _LoopOnlyEvent(loop_thread)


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
    """The broadcast buffer as the producer sees it: its windows are taken only while the client keeps up."""

    def __init__(self, buffer, stats: ClientStream, stream: Stream):
        if not buffer.persistent_messages:
            raise ValueError("the gate walks viser's persistent broadcast buffer only")
        self._buffer, self._stats, self._stream = buffer, stats, stream

    @property
    def done(self) -> bool:
        return self._buffer.done

    def window_generator(self, client_id, backlog_done_message=None):
        """viser's ``window_generator``: the end of the backlog is the newest message now."""
        return self._windows(client_id, self._buffer.message_counter - 1, backlog_done_message)

    async def _hold(self) -> None:
        """Wait while the client is behind (``ClientStream.open``), counting the frames it skips meanwhile."""
        s = self._stats
        s.held += 1
        s.held_since = self._stream.frames
        while not s.open() and not self._buffer.done:
            if s._pending:
                await asyncio.wait([s._pending[0][1]], timeout=WAIT_POLL_S)
            else:  # (only unpinged bytes: a window above PING_EVERY_BYTES is always pinged)
                await asyncio.sleep(WAIT_POLL_S)
        s.frames_skipped += self._stream.skipped_since(s.held_since)
        s.held_since = None

    async def _windows(self, client_id, backlog_last_id, backlog_done_message):
        """viser 1.1.1's window loop (``AsyncMessageBuffer._window_loop``, persistent buffer) with the gate before
        each window. viser waits ``window_duration_sec`` (1/60 s) or a flush after every window and after every
        wake, to batch what comes next: a timer per window and client (a third of the server's CPU per viewer),
        and 1/60 s added to every frame. Here a window waits only when it would follow the last one sooner than
        that, so windows keep at most 60 a second and the publisher's 30 a second go out at once."""
        b, s = self._buffer, self._stats
        loop = asyncio.get_running_loop()
        last_sent_id, last_window = -1, -float("inf")
        backlog_pending = backlog_done_message is not None
        flush = None
        b.generator_cursors[client_id] = last_sent_id
        try:
            while not b.done:
                if not s.open():
                    await self._hold()
                    continue
                newest = b.message_counter - 1
                if backlog_pending:
                    newest = min(newest, backlog_last_id)
                if last_sent_id >= newest and not (backlog_pending and b.atomic_counter == 0):
                    await b.message_event.wait()  # set by viser at each push outside atomic(), and at its end
                    b.message_event.clear()
                    continue
                early = b.window_duration_sec - (loop.time() - last_window)
                if early > 0 and not b.flush_event.is_set():
                    if flush is None or flush.done():
                        flush = asyncio.ensure_future(b.flush_event.wait())
                    await asyncio.wait([flush], timeout=early)
                if b.flush_event.is_set():
                    b.flush_event.clear()
                window = []
                while last_sent_id < newest and len(window) < b.max_window_size and b.atomic_counter == 0:
                    last_sent_id += 1
                    message = b.message_from_id.get(last_sent_id)
                    if message is not None and message.excluded_self_client != client_id:
                        window.append(message)
                b.generator_cursors[client_id] = last_sent_id
                if backlog_pending and last_sent_id >= backlog_last_id and b.atomic_counter == 0:
                    backlog_pending = False
                    window.append(backlog_done_message)
                if window:
                    last_window = loop.time()
                    yield window
                elif b.atomic_counter != 0:  # a frame being written: its end sets the event
                    await b.message_event.wait()
                    b.message_event.clear()
        finally:
            b.generator_cursors.pop(client_id, None)
            if flush is not None:
                flush.cancel()


class SharedEncoder:
    """A broadcast window's wire bytes, encoded once for every client sent the same window (the same message
    objects in the same order); the newest ``CACHE_WINDOWS`` windows are kept. Used on the event loop only."""

    def __init__(self):
        self._cache: collections.OrderedDict[tuple[int, ...], tuple[tuple, bytes]] = collections.OrderedDict()
        self._zstd = _infra.zstandard.ZstdCompressor(level=1)
        self.encoded = 0
        self.shared = 0

    def encode(self, outgoing) -> bytes:
        key = tuple(map(id, outgoing))
        hit = self._cache.get(key)
        if hit is not None and all(a is b for a, b in zip(hit[0], outgoing)):
            self.shared += 1
            return hit[1]
        data = self._encode(outgoing)
        self.encoded += 1
        self._cache[key] = (tuple(outgoing), data)  # the messages held: their ids are not reused meanwhile
        while len(self._cache) > CACHE_WINDOWS:
            self._cache.popitem(last=False)
        return data

    def _encode(self, outgoing) -> bytes:
        """viser 1.1.1's wire format (``_infra._message_producer``): sizes, zstd msgpack, aligned buffers."""
        binary_buffers: list[memoryview] = []
        messages = tuple(m.as_serializable_dict(binary_buffers) for m in outgoing)
        inner = _infra.msgspec.msgpack.encode(
            {
                "messages": messages,
                "timestampSec": time.perf_counter(),
                "binaryBufferLengths": tuple(b.nbytes for b in binary_buffers),
            }
        )
        compressed = self._zstd.compress(inner)
        parts: list = [len(inner).to_bytes(8, "little"), len(compressed).to_bytes(8, "little"), compressed]
        _infra._append_aligned_buffers(parts, binary_buffers, 16 + len(compressed))
        return b"".join(parts)


async def _broadcast_producer(websocket, buffer, client_id, backlog_done_message, encoder: SharedEncoder) -> None:
    """viser's producer loop for the broadcast buffer, each window's bytes from the shared encoder."""
    windows = buffer.window_generator(client_id, backlog_done_message=backlog_done_message)
    try:
        while not buffer.done:
            try:
                outgoing = await windows.__anext__()
            except StopAsyncIteration:
                break
            await websocket.send(encoder.encode(outgoing))
    finally:
        await windows.aclose()


class Stream:
    """Per-client gates and counters for one viser server; ``frame()`` wraps one publisher frame."""

    def __init__(self, server: viser.ViserServer):
        self.server = server
        self.clients: dict[int, ClientStream] = {}
        self.frames = 0
        self.encoder = SharedEncoder()
        install()
        ws = server._websock_server
        _loop_only(ws._broadcast_buffer, ws._server_thread.ident)  # no client yet: nobody waits on it
        _STREAMS[id(ws)] = self

    @contextlib.contextmanager
    def frame(self) -> Iterator[None]:
        """One publisher frame: its updates land together (``server.atomic()``), and it is counted."""
        with self.server.atomic():
            yield
        self.frames += 1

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
        if buffer is self.server._websock_server._broadcast_buffer:
            buffer = _GatedBuffer(buffer, stats, self)
        else:  # the client's own buffer, new with the connection: this runs on the loop's thread
            _loop_only(buffer, threading.get_ident())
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
    inner = _infra._message_producer

    async def producer(websocket, buffer, client_id, backlog_done_message=None):
        stream = next((s for s in list(_STREAMS.values()) if _serves(s, buffer, client_id)), None)
        if stream is None:
            return await inner(websocket, buffer, client_id, backlog_done_message)
        sock, buf = stream._producer_args(websocket, buffer, client_id)
        try:
            if buf is not buffer:  # the broadcast buffer, gated: one encoding per window for all clients
                return await _broadcast_producer(sock, buf, client_id, backlog_done_message, stream.encoder)
            return await inner(sock, buf, client_id, backlog_done_message)
        finally:
            if buf is not buffer:  # the broadcast producer ends with the connection
                stream.clients.pop(client_id, None)

    _infra._message_producer = producer
    _INSTALLED = True


def _serves(stream: Stream, buffer, client_id) -> bool:
    ws = stream.server._websock_server
    if buffer is ws._broadcast_buffer:
        return True
    state = ws._client_state_from_id.get(client_id)
    return state is not None and state.message_buffer is buffer


def set_plot_data(handle: viser.GuiUplotHandle, data: tuple[np.ndarray, ...]) -> None:
    """``handle.data = data`` as float32 on the wire (viser's setter casts to float64, twice the bytes): the
    page builds its arrays from the dtype it is sent, and uPlot reads any typed array."""
    data = tuple(np.ascontiguousarray(a, dtype=np.float32) for a in data)
    old = handle._impl.props.data
    if len(old) == len(data) and all(a.dtype == b.dtype and np.array_equal(a, b) for a, b in zip(old, data)):
        return  # unchanged (paused): nothing to send
    handle._impl.props.data = data  # what a late joiner is sent comes from the buffer, not from here
    handle._queue_update("data", data)
