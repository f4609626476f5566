"""Every use the demo makes of viser's private parts, in one module, written for one viser version.

The demo needs a few things viser 1.1.1 does not offer: a check of what a client may send, per-client
backpressure, one encoding of a broadcast window for every client, float32 plot data, a per-client property of a
shared GUI element, a thread-safe ``push()``. Each hook below stands in for one of them; its docstring names
what viser lacks. The policy that uses them stays with its owner: the guard's rules in ``app/guard.py``, the
stream's gate and encoding cache in ``app/stream.py``. The page's own script (``app/page.js``) is the one other
place that reaches into viser, its browser client. ``docs/live-page.md`` ("What viser lacks") lists the hooks as
the case for adding those features upstream.

viser's private parts change without notice between releases, so the module checks at import that viser is
the version it was written for (``ViserVersionError``, an ImportError; ``wvc-demo`` turns it into one line and
exit status 2). Nothing private of viser is imported before that check.
"""

from __future__ import annotations

import asyncio
import dataclasses
import importlib
import threading
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from typing import Any, Protocol

import viser

VISER_VERSION = "1.1.1"
"""The viser release this module was written for (``pyproject.toml`` pins it)."""


class ViserVersionError(ImportError):
    """The installed viser is not ``VISER_VERSION``: the hooks below would reach into parts that may differ."""

    def __init__(self, found: str):
        self.viser_found = found
        super().__init__(f"needs viser {VISER_VERSION}, found {found}: run pip install 'viser=={VISER_VERSION}'")


if viser.__version__ != VISER_VERSION:
    raise ViserVersionError(viser.__version__)

_infra = importlib.import_module("viser.infra._infra")
_messages = importlib.import_module("viser._messages")

# The client messages the guard lets through (viser's message classes; their fields are the wire protocol's).
ViewerCameraMessage = _messages.ViewerCameraMessage
GuiUpdateMessage = _messages.GuiUpdateMessage
GIZMO_MESSAGES = (
    _messages.TransformControlsUpdateMessage,
    _messages.TransformControlsDragStartMessage,
    _messages.TransformControlsDragEndMessage,
)

Producer = Callable[..., Awaitable[None]]
"""viser's per-connection producer: ``(websocket, buffer, client_id, backlog_done_message=None)``."""


# --- GUI elements and clients ----------------------------------------------------------------------------------


def read_icons_once() -> None:
    """viser reads a button's or a tab's icon by opening its zip of ~5000 icons anew (``_icons.svg_from_icon``): the
    zip's directory is parsed for each icon, ~0.1 s, so the demo's 17 icons cost 1.7 s of its start. Here one
    zip, opened once, serves every icon (the same text; idempotent). viser imports the function by name into
    the two modules that call it."""
    import functools
    import zipfile

    icons = importlib.import_module("viser._icons")
    if getattr(icons.svg_from_icon, "reads_once", False):
        return
    archive = zipfile.ZipFile(icons.ICONS_DIR / "tabler-icons.zip")
    lock = threading.Lock()  # a ZipFile is not safe to read from two threads at once

    @functools.cache
    def svg_from_icon(icon_name: str) -> str:
        assert isinstance(icon_name, str)
        with lock, archive.open(f"{icon_name}.svg") as f:
            return f.read().decode("utf-8")

    svg_from_icon.reads_once = True
    for name in ("viser._icons", "viser._gui_api", "viser._gui_handles"):
        importlib.import_module(name).svg_from_icon = svg_from_icon


def element_id(handle: Any) -> str:
    """viser has no public id of a GUI element (the uuid its messages carry and its input's DOM id)."""
    return handle._impl.uuid


def gui_input(server: viser.ViserServer, uuid: str, client: viser.ClientHandle | None = None) -> Any | None:
    """viser has no public lookup of a GUI input by the uuid a client's message names (the server's inputs, then
    ``client``'s own)."""
    handle = server.gui._gui_input_handle_from_uuid.get(uuid)
    if handle is None and client is not None:
        handle = client.gui._gui_input_handle_from_uuid.get(uuid)
    return handle


def gui_input_ids(api: viser.ViserServer | viser.ClientHandle) -> list[str]:
    """viser has no public list of the GUI inputs (of the server, or of one client: to disable each for a client)."""
    return list(api.gui._gui_input_handle_from_uuid)


@dataclasses.dataclass(frozen=True)
class InputState:
    """What viser keeps of a GUI input that its handle does not show: is it a button, is it removed, its props."""

    value: Any
    is_button: bool
    removed: bool
    props: Any  # read only: the element's properties as sent (label, disabled, min, max, options, ...)


def input_state(handle: Any) -> InputState:
    """viser has no public "is this input a button (a click, not a value)" or "was it removed" of a handle."""
    impl = handle._impl
    return InputState(impl.value, impl.is_button, impl.removed, impl.props)


def update_callbacks(handle: Any) -> list:
    """viser has no public view of an input's ``on_update`` callbacks (a test checks none was rewired)."""
    return list(handle._impl.update_cb)


def has_gizmo(server: viser.ViserServer, name: str, client: viser.ClientHandle | None = None) -> bool:
    """viser has no public lookup of transform controls by the name a client's drag message carries (the server's,
    or ``client``'s own)."""
    if name in server.scene._handle_from_transform_controls_name:
        return True
    return client is not None and name in client.scene._handle_from_transform_controls_name


def send_gui_update(client: viser.ClientHandle, uuid: str, updates: dict[str, Any]) -> None:
    """viser has no per-client property of a shared GUI element (one viewer's controls disabled, a value restored)."""
    client._websock_connection.queue_message(_messages.GuiUpdateMessage(uuid, updates))


def client_id_of(server: viser.ViserServer, connection: Any) -> int | None:
    """viser has no client id of a websocket connection (the guard sees connections, viser's API client ids)."""
    for cid, conn in list(server._websock_server._live_connections.items()):
        if conn is connection:
            return cid
    return None


def connection_of(server: viser.ViserServer, client_id: int) -> Any | None:
    """viser has no public websocket connection of a client (a test reads its transport's write buffer)."""
    return server._websock_server._live_connections.get(client_id)


def share_tunnel(server: viser.ViserServer) -> Any | None:
    """viser has no public "is a share tunnel open" (a test checks a client's share request opened none)."""
    return server._share_tunnel


def set_position(handle: Any, xyz: tuple[float, float, float]) -> None:
    """viser's position setter compares the new value with ``np.allclose`` (~0.1 ms a call, most of a scene
    update's time): the same write and message, compared as three floats (sent on any change)."""
    current = handle._impl.position
    if current[0] == xyz[0] and current[1] == xyz[1] and current[2] == xyz[2]:
        return
    current[:] = xyz
    handle._impl.api._queue_scene_message(_messages.SetPositionMessage(handle._impl.name, tuple(map(float, xyz))))


def set_prop_uncast(handle: Any, name: str, value: Any) -> None:
    """viser's property setters cast arrays (a uPlot's data to float64, twice the bytes): set and send as given."""
    setattr(handle._impl.props, name, value)  # what a late joiner is sent comes from the buffer, not from here
    handle._queue_update(name, value)


# --- what a client sends: the handshake, the frame cap, each message ----------------------------------------------


class _Websockets:
    """viser has no hook for the websocket handshake, a client frame cap or a connection wrapper: its ``serve``."""

    def __init__(self, real: Any, serve: Callable):
        self._real = real
        server = {"serve": staticmethod(serve), "ServerConnection": real.asyncio.server.ServerConnection}
        self.asyncio = type("asyncio", (), {"server": type("server", (), server)})

    def __getattr__(self, name: str):
        return getattr(self._real, name)


def install_serve(serve: Callable) -> None:
    """viser has no hook for the handshake (Origin, Host, path), frame cap or handler: it calls ``serve`` instead."""
    if not isinstance(_infra.websockets, _Websockets):
        _infra.websockets = _Websockets(_infra.websockets, serve)


def decode(raw: bytes) -> Any:
    """viser has no check of a message's shape before it deserializes it (and warns, quoting a misshapen value
    whole): a client's frame as its wire format's plain msgpack, for the guard to check first."""
    return _infra.msgspec.msgpack.decode(raw)


Screen = Callable[[Any, Callable[[bytes], Any]], Any]
"""``screen(raw frame, deserialize) -> message to dispatch, or None (dropped)``."""

_REAL_CONSUMER = _infra._message_consumer
_screener: Callable[[Any], Screen | None] | None = None


async def _consumer(websocket, handle_message, message_class) -> None:
    """viser has no message validation (it applies any property a client names): each frame screened first."""
    screen = _screener(websocket) if _screener is not None else None
    if screen is None:
        return await _REAL_CONSUMER(websocket, handle_message, message_class)
    while True:
        msg = screen(await websocket.recv(), message_class.deserialize)
        if msg is not None:
            handle_message(msg)


def screen_messages(screener: Callable[[Any], Screen | None]) -> None:
    """viser has no message validation: ``screener(connection)`` gives each connection's screen (None: as viser)."""
    global _screener
    _screener = screener
    _infra._message_consumer = _consumer


# --- what the server sends: buffers, windows, the wire format ---------------------------------------------------


def wrap_producer(wrap: Callable[[Producer], Producer]) -> None:
    """viser has no per-client backpressure: its per-connection producer becomes ``wrap(producer)``."""
    _infra._message_producer = wrap(_infra._message_producer)


def broadcast_buffer(server: viser.ViserServer) -> Any:
    """viser has no public view of its shared state's buffer (the one every connection walks with a cursor)."""
    return server._websock_server._broadcast_buffer


def client_buffer(server: viser.ViserServer, client_id: int) -> Any | None:
    """viser has no public view of a connection's own message buffer (messages for that client only)."""
    state = server._websock_server._client_state_from_id.get(client_id)
    return None if state is None else state.message_buffer


def message_buffers(server: viser.ViserServer) -> list:
    """viser has no public list of its message buffers (a test checks each got a ``LoopOnlyEvent``)."""
    ws = server._websock_server
    return [ws._broadcast_buffer, *(c.message_buffer for c in list(ws._client_state_from_id.values()))]


def newest_id(buffer: Any) -> int:
    """viser has no public id of a buffer's newest message (what "delivered" is measured against)."""
    return buffer.message_counter - 1


def window_cursor(buffer: Any, client_id: int) -> int:
    """viser has no public cursor of a connection's walk: the newest message id taken into a window (-1: none)."""
    return buffer.generator_cursors.get(client_id, -1)


def buffer_done(buffer: Any) -> bool:
    """viser has no public "this buffer is closed" (the connection or the server ended)."""
    return buffer.done


class Gate(Protocol):
    """What ``windows`` asks before each window: is the client open, and if not, wait until it is."""

    def open(self) -> bool: ...

    async def hold(self) -> None: ...


def windows(buffer: Any, client_id: int, backlog_done_message: Any, gate: Gate) -> AsyncIterator[Sequence[Any]]:
    """viser has no per-client backpressure and waits 1/60 s after each window: its window loop, gated (the
    persistent broadcast buffer, whose messages stay for later clients; or a client's own, whose messages go as
    they are sent: while the gate holds, a newer message replaces an older one of the same key in both)."""
    # the end of the backlog is the newest message now (captured at the call, as viser's window_generator does)
    return _window_loop(buffer, client_id, buffer.message_counter - 1, backlog_done_message, gate)


async def _window_loop(b, client_id, backlog_last_id, backlog_done_message, gate: Gate):
    """viser has no per-client backpressure: its ``AsyncMessageBuffer._window_loop`` with ``gate`` before a window."""
    # viser waits ``window_duration_sec`` (1/60 s) or a flush after every window and after every wake, to batch what
    # comes next: a timer and an ``asyncio.wait`` per window and client, and 1/60 s added to every frame. Here a
    # window waits only when it would follow the last one sooner than that, so windows stay at most 60 a second and
    # each publisher frame goes out as soon as it ends.
    loop = asyncio.get_running_loop()
    last_sent_id, last_window = -1, -float("inf")
    backlog_pending = backlog_done_message is not None
    flush = None
    b.generator_cursors[client_id] = last_sent_id
    try:
        while not b.done:
            if not gate.open():
                await gate.hold()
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
                if b.persistent_messages:
                    message = b.message_from_id.get(last_sent_id)
                else:
                    with b.buffer_lock:
                        message = b.pop_message_locked(last_sent_id)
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


class WindowEncoder:
    """viser has no shared encoding (it encodes each window once per client): a window's bytes, made once."""

    def __init__(self):
        self._zstd = _infra.zstandard.ZstdCompressor(level=1)

    def encode(self, outgoing: Sequence[Any]) -> bytes:
        """viser 1.1.1's wire format (``_infra._message_producer``): sizes, zstd msgpack, 8-byte-aligned buffers."""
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


# --- viser's buffer events, set from the publisher's thread ------------------------------------------------------


class LoopOnlyEvent(asyncio.Event):
    """viser's ``push()`` sets an asyncio.Event from the caller's thread (not thread-safe): here that set is a no-op."""

    # viser also has the set called on the loop (at once outside ``atomic()``, else at ``atomic_end``): that call
    # wakes the producers. The one from another thread races the loop's list of waiters (asyncio is not thread-safe).

    def __init__(self, loop_thread: int):
        super().__init__()
        self._loop_thread = loop_thread

    def set(self) -> None:
        if threading.get_ident() == self._loop_thread:
            super().set()


def loop_only(buffer: Any, loop_thread: int) -> None:
    """viser's ``push()`` is not thread-safe: give its buffer a ``LoopOnlyEvent`` (before any producer waits on it)."""
    if not isinstance(buffer.message_event, LoopOnlyEvent):
        buffer.message_event = LoopOnlyEvent(loop_thread)


def is_loop_only(buffer: Any) -> bool:
    """viser's ``push()`` is not thread-safe: has this buffer's event been replaced (``loop_only``)?"""
    return isinstance(buffer.message_event, LoopOnlyEvent)


def loop_thread(server: viser.ViserServer) -> int:
    """viser has no public event-loop thread of its server (the one thread whose event sets may wake producers)."""
    return server._websock_server._server_thread.ident
