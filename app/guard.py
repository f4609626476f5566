"""What a client may do: the demo's guard on viser's websocket server (see ``docs/security.md``).

Every browser (or anything else that speaks the protocol) is a *client*. The guard decides, before viser sees it:

- **who connects**: a websocket whose ``Origin`` is not the demo's own page is refused (403), as is a ``Host``
  that is not an address or this machine's name (DNS rebinding), as is a request with two ``Host``, ``Origin`` or
  ``Upgrade`` headers (400); past ``max_clients`` connections, 503. With a token, one of them is the presenter's
  (``PRESENTER_SLOTS``: viewers filling theirs do not lock the presenter out), and one address holds at most
  ``max_per_address`` viewers;
- **who controls**: bound beyond loopback, only a client that opened the presenter URL (``/<token>/``) may
  change anything; the others are *viewers*: they watch live, their controls are disabled and their control
  messages are refused and logged (``is_presenter``). On loopback every client is a presenter, unless
  ``wvc-demo --require-token`` (``token=True``);
- **what a message may say**: only a person's actions on the page pass: an input's ``value`` (right type,
  inside its range, text at most ``MAX_TEXT`` characters, not while disabled), a button click, a drag of the
  gizmo, the camera. Each message's fields are checked against the shape of viser's message class
  (``shape_error``) before viser deserializes it (viser warns quoting a misshapen value whole, and Python keeps
  every distinct warning). Anything else (``removed``, ``update_cb``, ``ShareUrlRequest``, uploads, unknown
  elements) is dropped and logged once per client and kind (at most ``MAX_LOGGED`` kinds), quoting at most
  ``QUOTE`` characters of it;
- **how much**: frames of at most ``MAX_FRAME_BYTES``; ``MESSAGE_RATE`` messages and ``CONTROL_RATE`` control
  messages per second per client (token buckets, twice that in a burst); a client whose send has not
  completed, or whose oldest ping is unanswered, after ``SEND_STALL_S`` (it stopped reading) is dropped, and may
  reconnect;
- **which files**: the UI names delay traces and operator traces by name only (``ui_file``).

The page it serves is viser's, with the page's script (``app/page.js``, added by ``app/page.py``).

Hooks into viser (``app/viser_compat.py``; a server built outside ``Guard.serving()`` keeps viser's behaviour):
``install_serve`` (viser's server thread calls ``_serve``: our handshake check, frame cap and handler wrapper) and
``screen_messages`` (each received frame is screened before it is deserialized and dispatched).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import functools
import hmac
import http
import io
import ipaddress
import logging
import math
import os
import re
import reprlib
import secrets
import socket
import stat
import threading
import time
import typing
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import viser
import websockets
import websockets.asyncio.server
from websockets.http11 import Request

from wvc_sim import resources
from wvc_sim.params import ParamError

from . import viser_compat
from .flags import PortBusy
from .page import SESSION_CHARS, SESSION_LENGTH, SOFTWARE_RENDER_SCALE, IndexPage

log = logging.getLogger("wvc_demo.guard")

MAX_CLIENTS = 64
"""Connections served at once: a classroom with room to spare, and a bound on the work of the UI process, which
serves every viewer (what 60 viewers cost the sim: docs/security.md)."""
PRESENTER_SLOTS = 1
"""With a token, connections of the ``max_clients`` that only a presenter may take."""
MAX_PER_ADDRESS = 8
"""Viewers served at once from one address: a classroom's devices have an address each, and one machine cannot
take every slot."""
MAX_FRAME_BYTES = 64 * 1024
"""Largest frame a client may send: the page's own messages are a few hundred bytes."""
MAX_TEXT = 200
"""Longest text value a client may set (characters), so nothing long is broadcast."""
MESSAGE_RATE = 150.0
"""Messages per second per client (the page throttles the camera to 50/s, inputs to 20/s)."""
CONTROL_RATE = 40.0
"""Control messages (inputs, clicks, drags) per second per client."""
SEND_STALL_S = 10.0
"""A client whose pending send has not completed, or whose oldest ping has no pong, after this long has stopped
reading: it is dropped. (The stream holds a lagging client's frames, so a stuck one shows as unanswered pings.)"""
SEND_BUFFER_BYTES = 512 * 1024
"""Kernel send buffer per connection (bounds what a stuck client can hold)."""
QUOTE = 40
"""Refusal messages quote at most this many characters of the offending input."""
MAX_LOGGED = 32
"""Kinds of refusal logged per client; that client's later ones are counted (``refused``), not logged."""
MAX_DROPPED = 100
"""Reasons of dropped connections kept (``Guard.dropped``), the newest."""
MAX_INT = 1 << 31
"""Bound of a whole number in a client's message (the camera's image size)."""
NOTIFY_EVERY_S = 5.0
"""A refused client is told at most this often."""
TRACE_MAX_BYTES = 4 << 20
"""Largest trace file the UI may load."""
FILE_FIELDS = {"delay_trace": "delay_traces", "trace_file": None}
"""Parameters naming a file, and the shipped asset kind each may also name (``wvc_sim.resources``)."""

LAB_PLACE = re.compile(
    rf"^/(?P<kind>s|watch)/(?P<id>{SESSION_CHARS}{{{SESSION_LENGTH[0]},{SESSION_LENGTH[1]}}})(?:/(?P<rest>.*))?$"
)
"""A lab's session addresses (the token split off): ``/s/<id>/`` a session's own page, ``/watch/<id>/`` a teacher
watching it; the page's files are served below them as at the root (``app/page.js`` makes the address)."""

PRESENTER, VIEWER = "presenter", "viewer"
_CONTROL = (viser_compat.GuiUpdateMessage, *viser_compat.GIZMO_MESSAGES)
_ALLOWED = {cls.__name__: cls for cls in (viser_compat.ViewerCameraMessage, *_CONTROL)}
"""The messages a client may send, by their ``type``."""
DUPLICATE_CHECKED = ("Host", "Origin", "Upgrade")
"""Headers a request may carry once only (each one the handshake decides by)."""

_SHORT = reprlib.Repr()  # a bounded repr of anything a client sent: a few levels and items, however deep or long
_SHORT.maxlevel, _SHORT.maxtuple, _SHORT.maxlist, _SHORT.maxdict = 3, 6, 6, 4
_SHORT.maxstring = _SHORT.maxother = _SHORT.maxlong = QUOTE


def quote(value: Any, n: int = QUOTE) -> str:
    """A short printable prefix of ``value`` for a refusal message (the work bounded, too: ``reprlib``)."""
    s = value[: n + 1] if isinstance(value, str) else _SHORT.repr(value)
    s = "".join(c if c.isprintable() else "?" for c in s)
    return repr(s[:n] + "…" if len(s) > n else s)


def is_loopback(host: str) -> bool:
    """Does binding ``host`` keep the server on this machine? ("" and 0.0.0.0 mean every interface.)"""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class _Bucket:
    """Token bucket: ``rate`` per second, at most ``2 * rate`` saved up."""

    def __init__(self, rate: float):
        self.rate, self.level, self.t = rate, 2 * rate, time.monotonic()

    def take(self) -> bool:
        now = time.monotonic()
        self.level = min(2 * self.rate, self.level + (now - self.t) * self.rate)
        self.t = now
        if self.level < 1.0:
            return False
        self.level -= 1.0
        return True


@dataclass
class _Client:
    """What the guard knows of one connection."""

    guard: Guard
    role: str
    address: str  # host:port, for the log
    host: str  # the peer's address, for the limit per address
    connection: Any
    messages: _Bucket
    controls: _Bucket
    client_id: int | None = None
    logged: set[str] = field(default_factory=set)
    told_at: float = -1e9
    refused: int = 0
    sending_since: float | None = None  # monotonic time the send in progress began (None: none in progress)
    place: tuple[str, str | None] = ("", None)  # a lab's page: ("s" or "watch", session id), ("", None) at the root


_BY_CONNECTION: dict[Any, _Client] = {}  # each guarded connection while it is open (its _Client holds it: not weak)
_PENDING: list[Guard] = []  # the guard of the server being built (Guard.serving)
_BUILD_LOCK = threading.Lock()
_REAL_SERVE = websockets.asyncio.server.serve


class Guard:
    """The policy for one demo server; build the server inside ``serving()``, then ``attach`` it."""

    def __init__(
        self,
        host: str,
        *,
        token: bool | None = None,
        max_clients: int = MAX_CLIENTS,
        max_per_address: int = MAX_PER_ADDRESS,
        max_frame: int = MAX_FRAME_BYTES,
        send_stall_s: float = SEND_STALL_S,
        message_rate: float = MESSAGE_RATE,
        control_rate: float = CONTROL_RATE,
        traces_dir: str | os.PathLike | None = None,
        software_render_scale: float = SOFTWARE_RENDER_SCALE,
        lab: bool = False,
    ):
        self.host = host
        self.lab = lab
        self.page = IndexPage(software_render_scale, lab)
        self.token = secrets.token_urlsafe(16) if (token if token is not None else not is_loopback(host)) else None
        self.max_clients, self.max_per_address = max_clients, max_per_address
        self.max_frame, self.send_stall_s = max_frame, send_stall_s
        self.message_rate, self.control_rate = message_rate, control_rate
        self.traces_dir = Path(traces_dir) if traces_dir else None
        self.server: viser.ViserServer | None = None
        self._clients: dict[Any, _Client] = {}
        self.dropped: collections.deque[str] = collections.deque(maxlen=MAX_DROPPED)  # why each dropped one went
        name = socket.gethostname().lower()
        self._names = {"localhost", name, f"{name}.local", socket.getfqdn().lower(), host.lower()}
        """Host names a page may use (besides any IP address): against DNS rebinding."""

    # --- the public side: roles, URLs ----------------------------------------------------------------

    def role(self, client: viser.ClientHandle | int) -> str | None:
        """``"presenter"`` or ``"viewer"`` for a connected client (handle or id); None if unknown."""
        cid = client if isinstance(client, int) else client.client_id
        for c in list(self._clients.values()):
            if self._client_id(c) == cid:
                return c.role
        return None

    def place(self, client: viser.ClientHandle | int) -> tuple[str, str | None]:
        """Where a lab's page is (its address, ``LAB_PLACE``): ("s", id) a session's own page, ("watch", id) a
        teacher watching one, ("", None) the lab's root (or not a lab)."""
        cid = client if isinstance(client, int) else client.client_id
        for c in list(self._clients.values()):
            if self._client_id(c) == cid:
                return c.place
        return ("", None)

    def is_presenter(self, client: viser.ClientHandle | int | None) -> bool:
        """May this client change the session? (None: the server itself, yes; without a token, everyone.)"""
        return client is None or self.token is None or self.role(client) == PRESENTER

    def urls(self, shown_host: str, port: int) -> tuple[str, str | None]:
        """(presenter URL, viewer URL or None when everyone presents)."""
        base = f"http://{shown_host}:{port}/"
        return (f"{base}{self.token}/", base) if self.token else (base, None)

    def counts(self) -> dict[str, int]:
        roles = [c.role for c in list(self._clients.values())]
        return {PRESENTER: roles.count(PRESENTER), VIEWER: roles.count(VIEWER)}

    # --- building the server ---------------------------------------------------------------------------

    @contextlib.contextmanager
    def serving(self) -> Iterator[None]:
        """Build the viser server inside this context: its websocket server gets this guard."""
        install()
        with _BUILD_LOCK:
            _PENDING.append(self)
            try:
                yield
            finally:
                _PENDING.remove(self)

    def build_server(self, host: str, port: int) -> viser.ViserServer:
        """The viser server, built under this guard and attached (``PortBusy`` if the port was taken between the
        flag's check and the bind). viser prints its banner (its plain URL: a viewer's, beyond loopback) even with
        verbose=False; ``wvc-demo`` prints its own URLs, the presenter's first."""
        with self.serving(), contextlib.redirect_stdout(io.StringIO()):
            server = viser.ViserServer(host=host, port=port, verbose=False)
        if port and server.get_port() != port:
            server.stop()
            raise PortBusy(f"--port={port} refused: port {port} on {host} is busy: stop the other server, or --port 0")
        self.attach(server)
        viser_compat.read_icons_once()  # 1.7 s of the start otherwise
        return server

    def attach(self, server: viser.ViserServer) -> None:
        """The built server: disable the controls of each viewer that connects (the share button is hidden by
        the theme, ``Ui``; a share request is refused in ``screen`` either way)."""
        self.server = server
        server.on_client_connect(self._on_connect)

    def _on_connect(self, client: viser.ClientHandle) -> None:
        if self.lab or self.is_presenter(client):  # a lab's page controls its own session
            return
        for uuid in viser_compat.gui_input_ids(self.server):
            viser_compat.send_gui_update(client, uuid, {"disabled": True})
        client.add_notification(
            "Watching",
            "You are a viewer: everything is live, the controls are the presenter's.",
            auto_close_seconds=6.0,
            color="blue",
        )

    # --- handshake (websockets' process_request) -------------------------------------------------------

    def _split(self, path: str) -> tuple[bool, str]:
        """(the path carries the presenter token, the path without it)."""
        if self.token:
            head, _, rest = path.lstrip("/").partition("/")
            if hmac.compare_digest(head.encode(), self.token.encode()):
                return True, "/" + rest
        return False, path

    def _host_ok(self, host_header: str) -> bool:
        host = urlsplit("//" + host_header).hostname or ""
        try:
            ipaddress.ip_address(host)
            return True
        except ValueError:
            return host.lower() in self._names

    def _lab_place(self, rest: str) -> tuple[tuple[str, str], str] | None:
        """In a lab, a path (the token split off) below a session's address: ((kind, id), the path below it);
        else None."""
        if not self.lab:
            return None
        m = LAB_PLACE.match(rest)
        return ((m["kind"], m["id"]), "/" + (m["rest"] or "")) if m else None

    def _role(self, path: str) -> str:
        """The role of a websocket opened at ``path``."""
        token, _ = self._split(path.partition("?")[0].rstrip("/") + "/")
        return PRESENTER if (token or self.token is None) else VIEWER

    def _no_room(self, role: str, host: str) -> str | None:
        """Why one more ``role`` connection from address ``host`` is refused for want of room (None: it is not)."""
        clients = list(self._clients.values())
        if len(clients) >= self.max_clients:
            return f"the demo serves at most {self.max_clients} clients"
        if role == PRESENTER:
            return None
        viewers = [c for c in clients if c.role == VIEWER]
        slots = self.max_clients - PRESENTER_SLOTS
        if len(viewers) >= slots:
            return f"the demo serves at most {slots} viewers (the other connection is kept for the presenter)"
        if sum(c.host == host for c in viewers) >= self.max_per_address:
            return f"the demo serves at most {self.max_per_address} viewers from one address"
        return None

    def _refusal(self, request: Request, peer_host: str) -> tuple[http.HTTPStatus, str] | None:
        headers = request.headers
        origin, host = headers.get("Origin"), headers.get("Host", "")
        if not self._host_ok(host):
            return http.HTTPStatus.FORBIDDEN, f"refused: Host {quote(host)} is not this machine"
        if origin is not None:
            o = urlsplit(origin)
            if o.scheme not in ("http", "https") or o.netloc.lower() != host.lower():
                return http.HTTPStatus.FORBIDDEN, f"refused: Origin {quote(origin)} is not this demo's page"
        path = request.path.partition("?")[0].rstrip("/")
        _, rest = self._split(path + "/")
        below = self._lab_place(rest)
        if rest.rstrip("/") != "" and (below is None or below[1] != "/"):
            return http.HTTPStatus.NOT_FOUND, f"refused: no websocket at {quote(path)}"
        why = self._no_room(self._role(request.path), peer_host)
        if why is not None:
            return http.HTTPStatus.SERVICE_UNAVAILABLE, f"refused: {why}"
        return None

    def _process_request(self, inner: Callable | None) -> Callable:
        def process_request(connection, request: Request):
            twice = [name for name in DUPLICATE_CHECKED if len(request.headers.get_all(name)) > 1]
            if twice:
                why = f"refused: the request has more than one {twice[0]} header"
                log.warning("request from %s %s", _peer(connection), why)
                return connection.respond(http.HTTPStatus.BAD_REQUEST, why)
            if request.headers.get("Upgrade", "").lower() == "websocket":
                refusal = self._refusal(request, _host(connection))
                if refusal is not None:
                    log.warning("websocket from %s %s", _peer(connection), refusal[1])
                    return connection.respond(*refusal)
                return None
            path, q, query = request.path.partition("?")
            _, rest = self._split(path)
            below = self._lab_place(rest)
            if below is not None:  # a lab's session page: the same files under .../s/<id>/
                rest = below[1]
            if rest != path:  # the presenter page: serve the same files under /<token>/
                request = Request(rest + q + query, request.headers)
            return self.page(inner(connection, request)) if inner is not None else None

        return process_request

    # --- the connection --------------------------------------------------------------------------------

    def _wrap(self, handler: Callable) -> Callable:
        async def guarded(connection) -> None:
            role, host = self._role(connection.request.path), _host(connection)
            why = self._no_room(role, host)
            if why is not None:  # raced past the handshake check (the 503) with others
                await connection.close(1013, why)
                return
            c = _Client(
                self,
                role,
                _peer(connection),
                host,
                connection,
                _Bucket(self.message_rate),
                _Bucket(self.control_rate),
            )
            _, rest = self._split(connection.request.path.partition("?")[0].rstrip("/") + "/")
            below = self._lab_place(rest)
            if below is not None:
                c.place = below[0]
            self._clients[connection] = _BY_CONNECTION[connection] = c
            sock = connection.transport.get_extra_info("socket")
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
            connection.send = self._bounded_send(c, connection.send)
            pings = self._tracked_pings(connection)
            watchdog = asyncio.ensure_future(self._watch_pings(c, pings))
            log.info("%s connected from %s", role, c.address)
            try:
                await handler(connection)
            finally:
                watchdog.cancel()
                self._clients.pop(connection, None)
                _BY_CONNECTION.pop(connection, None)

        return guarded

    @staticmethod
    def _bounded_send(c: _Client, send: Callable) -> Callable:
        """``send`` that marks when it began (``c.sending_since``): the client's watchdog drops a client whose
        send has waited ``send_stall_s``. (Not a timeout per send, ``asyncio.wait_for``: that is a timer and a task
        per send and client, dear at 30 sends a second per viewer.)"""

        async def bounded_send(message, *args, **kwargs):
            c.sending_since = time.monotonic()
            try:
                await send(message, *args, **kwargs)
            finally:
                c.sending_since = None

        return bounded_send

    @staticmethod
    def _tracked_pings(connection) -> collections.deque:
        """(sent at, pong waiter) of every ping the server sends on ``connection`` (the stream pings after each
        frame and holds a lagging client's frames, so a client that stops reading shows as pings left unanswered
        rather than as a stalled send)."""
        pings: collections.deque = collections.deque()
        ping = connection.ping

        async def tracked_ping(*args, **kwargs):
            waiter = await ping(*args, **kwargs)
            pings.append((time.monotonic(), waiter))
            return waiter

        connection.ping = tracked_ping
        return pings

    async def _watch_pings(self, c: _Client, pings: collections.deque) -> None:
        """Drop the client once its oldest unanswered ping, or the send in progress, is older than
        ``send_stall_s`` (checked every quarter of it, at most every second)."""
        while True:
            await asyncio.sleep(min(1.0, self.send_stall_s / 4))
            while pings and pings[0][1].done():
                pings.popleft()
            now, since = time.monotonic(), c.sending_since
            if since is not None and now - since > self.send_stall_s:
                self._drop_stuck(c, f"a send stalled for {self.send_stall_s:g} s")
                return
            if pings and now - pings[0][0] > self.send_stall_s:
                self._drop_stuck(c, f"no answer to pings for {self.send_stall_s:g} s")
                return

    def _drop_stuck(self, c: _Client, what: str) -> None:
        why = f"{c.role} {c.address} dropped: {what} (not reading)"
        log.warning(why)
        self.dropped.append(why)
        c.connection.transport.abort()

    def _client_id(self, c: _Client) -> int | None:
        if c.client_id is None and self.server is not None:
            c.client_id = viser_compat.client_id_of(self.server, c.connection)
        return c.client_id

    # --- each frame -------------------------------------------------------------------------------------

    def screen(self, c: _Client, raw: Any, deserialize: Callable[[bytes], Any]) -> Any:
        """The message to dispatch, or None (dropped, logged once per client and kind)."""
        if not isinstance(raw, bytes):
            return self._drop(c, "text frame", "a text frame (the protocol is binary msgpack)")
        if not c.messages.take():
            return self._drop(c, "flood", f"more than {self.message_rate:g} messages/s", tell=True)
        try:
            fields = viser_compat.decode(raw)
        except Exception:  # not msgpack, or nested beyond the decoder's depth
            fields = None
        kind = fields.get("type") if isinstance(fields, dict) else None
        if not isinstance(kind, str):
            return self._drop(c, "malformed", f"a malformed frame of {len(raw)} bytes")
        if kind not in _ALLOWED:
            return self._drop(c, quote(kind), f"{quote(kind)} (not something this page sends)")
        why = shape_error(fields, _ALLOWED[kind])
        if why is not None:
            return self._drop(c, f"{kind} {why}", f"{kind} refused: {why}")
        msg = deserialize(raw)
        if isinstance(msg, viser_compat.ViewerCameraMessage):
            return msg
        if c.role != PRESENTER and not self.lab:  # in a lab, a page controls its own session (its own inputs)
            self._restore(c, msg)
            return self._drop(c, "viewer control", f"{kind} from a viewer (no presenter token)", tell=True)
        if self.server is None or self._client_id(c) not in self.server.get_clients():
            return self._drop(c, "early control", f"{kind} before the page's first camera message")
        if not c.controls.take():
            self._restore(c, msg)
            return self._drop(c, "control flood", f"more than {self.control_rate:g} controls/s", tell=True)
        gui = isinstance(msg, viser_compat.GuiUpdateMessage)
        client = self.server.get_clients().get(self._client_id(c))
        why = self._check_gui(msg, client) if gui else self._check_gizmo(msg, client)
        if why is not None:
            self._restore(c, msg)
            target = msg.uuid if gui else msg.name
            return self._drop(c, f"{kind} {target}", f"{kind} refused: {why}")
        return msg

    def _check_gui(self, msg: Any, client: viser.ClientHandle | None) -> str | None:
        """Why an input's message is refused: the server's inputs, or that client's own (None: it is not)."""
        handle = viser_compat.gui_input(self.server, msg.uuid, client)
        state = None if handle is None else viser_compat.input_state(handle)
        if state is None or state.removed:
            return f"no such input {quote(msg.uuid)}"
        if list(msg.updates) != ["value"]:  # a map of names (shape_error)
            return f"only 'value' may come from a client, not {quote(list(msg.updates))}"
        props = state.props
        if getattr(props, "disabled", False):
            return f"{quote(getattr(props, 'label', msg.uuid))} is disabled"
        return value_error(state.value, msg.updates["value"], state.is_button, props)

    def _check_gizmo(self, msg: Any, client: viser.ClientHandle | None) -> str | None:
        if not viser_compat.has_gizmo(self.server, msg.name, client):
            return f"no such gizmo {quote(msg.name)}"
        return None

    def _restore(self, c: _Client, msg: Any) -> None:
        """After a refused input: send that client the value the server kept, so its page does not show the
        refused one."""
        if not isinstance(msg, viser_compat.GuiUpdateMessage) or self.server is None:
            return
        client = self.server.get_clients().get(self._client_id(c))
        handle = viser_compat.gui_input(self.server, msg.uuid, client)
        state = None if handle is None else viser_compat.input_state(handle)
        if state is not None and client is not None and not state.is_button:
            viser_compat.send_gui_update(client, msg.uuid, {"value": state.value})

    def _drop(self, c: _Client, key: str, what: str, tell: bool = False) -> None:
        c.refused += 1
        if key not in c.logged and len(c.logged) < MAX_LOGGED:
            c.logged.add(key)
            last = "; no further kind is logged for it" if len(c.logged) == MAX_LOGGED else ""
            log.warning("refused from %s %s: %s (logged once per client%s)", c.role, c.address, what, last)
        now = time.monotonic()
        if tell and self.server is not None and now - c.told_at > NOTIFY_EVERY_S:
            client = self.server.get_clients().get(self._client_id(c))
            if client is not None:
                c.told_at = now
                client.add_notification("Refused", f"{what}.", auto_close_seconds=5.0, color="red")
        return None

    # --- files named in the UI --------------------------------------------------------------------------

    def ui_files(self, changes: dict[str, Any]) -> dict[str, Any]:
        """``changes`` with each file field resolved by ``ui_file`` (raises ``ParamError``)."""
        return {k: (self.ui_file(k, v) if k in FILE_FIELDS and v else v) for k, v in changes.items()}

    def ui_file(self, key: str, name: Any) -> str:
        """A trace named in the UI: a shipped asset (``FILE_FIELDS``) or a regular file of ``traces_dir``, by
        name only. Checked before anything is opened; the messages name the field, never the file's content."""
        kind = FILE_FIELDS[key]
        where = f"{self.traces_dir}/" if self.traces_dir else "no folder (start wvc-demo with --traces-dir)"
        shipped = resources.names(kind) if kind else []
        allowed = f"allowed: a name from {', '.join(shipped) or 'nothing shipped'} or a .csv file in {where}"
        if not isinstance(name, str) or not name or len(name) > 100 or not name.isprintable():
            raise ParamError(f"{key}={quote(name)} refused: {allowed}")
        if "/" in name or "\\" in name or name.startswith(".") or "\x00" in name:
            raise ParamError(f"{key}={quote(name)} refused: a name, not a path; {allowed}")
        if kind and resources.find(kind, name) is not None:
            return name
        if self.traces_dir is not None:
            f = self.traces_dir / (name if name.endswith(".csv") else name + ".csv")
            try:
                st = os.lstat(f)
            except OSError:
                st = None
            if st is not None and stat.S_ISREG(st.st_mode) and st.st_size <= TRACE_MAX_BYTES:
                return str(f.resolve())
            if st is not None:
                raise ParamError(f"{key}={quote(name)} refused: not a regular file of at most {TRACE_MAX_BYTES} B")
        raise ParamError(f"{key}={quote(name)} refused: no such trace; {allowed}")


def value_error(current: Any, v: Any, is_button: bool, props: Any) -> str | None:
    """Why ``v`` cannot be what a person set on an input now holding ``current`` (None: it can)."""
    options = getattr(props, "options", None)
    if is_button and options is not None:  # a button group: a click sends the label of the button clicked
        return None if isinstance(v, str) and v in options else f"{quote(v)} is not one of the buttons"
    if is_button:
        return None if v is True else "a click is value true"
    if isinstance(current, bool):
        return None if isinstance(v, bool) else f"a checkbox takes true/false, not {quote(v)}"
    if isinstance(current, (int, float)):
        if not _finite(v):
            return f"a finite number is needed, not {quote(v)}"
        lo, hi = getattr(props, "min", None), getattr(props, "max", None)
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            return f"{quote(v)} is outside [{lo}, {hi}]"
        return None
    if isinstance(current, str):
        if not isinstance(v, str):
            return f"text is needed, not {quote(v)}"
        if len(v) > MAX_TEXT:
            return f"text longer than {MAX_TEXT} characters ({len(v)})"
        if options is not None and v not in options:
            return f"{quote(v)} is not one of the choices"
        return None
    if isinstance(current, tuple):
        if not (isinstance(v, (list, tuple)) and len(v) == len(current) and all(_finite(x) for x in v)):
            return f"{len(current)} finite numbers are needed"
        return None
    return "this input takes nothing from a client"


@functools.cache
def _fields(cls: type) -> tuple[dict[str, Any], frozenset[str]]:
    """(the annotation of each field of viser's message class ``cls``, the fields without a default)."""
    hints = typing.get_type_hints(cls)
    init = [f for f in dataclasses.fields(cls) if f.init]
    no_default = {f.name for f in init if f.default is f.default_factory is dataclasses.MISSING}
    return {f.name: hints[f.name] for f in init}, frozenset(no_default)


def shape_error(fields: dict, cls: type) -> str | None:
    """Why a client's decoded message does not have the shape of viser's message class ``cls`` (None: it has):
    every field of ``cls`` without a default, no other, each of its annotated type (a tuple of floats: that many
    finite numbers; text: at most ``MAX_TEXT`` characters). The reason quotes nothing longer than ``QUOTE``."""
    annotations, no_default = _fields(cls)
    names = [name for name in fields if name != "type"]
    unknown = [name for name in names if name not in annotations]
    if unknown:
        return f"no field {quote(unknown[0])}"
    missing = sorted(no_default - set(names))
    if missing:
        return f"{missing[0]} is missing"
    for name in names:
        wanted = _wanted(fields[name], annotations[name])
        if wanted is not None:
            return f"{name} must be {wanted}"
    return None


def _wanted(value: Any, annotation: Any) -> str | None:
    """What a field annotated ``annotation`` must be, if ``value`` is not that (None: it is)."""
    if annotation is float:
        return None if _finite(value) else "a finite number"
    if annotation is int:
        whole = isinstance(value, int) and not isinstance(value, bool) and abs(value) < MAX_INT
        return None if whole else f"a whole number below {MAX_INT} in size"
    if annotation is str:
        return None if isinstance(value, str) and len(value) <= MAX_TEXT else f"text of at most {MAX_TEXT} characters"
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) is tuple and all(a is float for a in args):
        n = len(args)
        ok = isinstance(value, (list, tuple)) and len(value) == n and all(_finite(x) for x in value)
        return None if ok else f"{n} finite numbers"
    if typing.get_origin(annotation) is dict:
        return None if isinstance(value, dict) and all(isinstance(k, str) for k in value) else "a map of names"
    return "absent (not a field a client sets)"


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _peer(connection) -> str:
    addr = connection.remote_address
    return f"{addr[0]}:{addr[1]}" if addr else "?"


def _host(connection) -> str:
    """The peer's address, without its port."""
    addr = connection.remote_address
    return addr[0] if addr else "?"


# --- the hooks (installed through app/viser_compat.py) -----------------------------------------------------------


def _serve(handler, host, port, **kwargs):
    """``websockets.asyncio.server.serve`` as viser's server thread calls it, with the pending guard's checks."""
    guard = _PENDING[-1] if _PENDING else None
    if guard is None:
        return _REAL_SERVE(handler, host, port, **kwargs)
    kwargs["max_size"] = guard.max_frame
    kwargs["process_request"] = guard._process_request(kwargs.get("process_request"))
    return _REAL_SERVE(guard._wrap(handler), host, port, **kwargs)


def _screen_for(connection) -> Callable[[Any, Callable[[bytes], Any]], Any] | None:
    """The screen of a guarded connection's frames (None: a server without a guard, viser's own consumer)."""
    c = _BY_CONNECTION.get(connection)
    return None if c is None else functools.partial(c.guard.screen, c)


def install() -> None:
    """Put the hooks in place (idempotent)."""
    viser_compat.install_serve(_serve)
    viser_compat.screen_messages(_screen_for)
