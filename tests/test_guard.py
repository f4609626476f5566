"""The guard (app/guard.py) against a raw websocket client: each hostile message is refused and logged, the demo
keeps serving and the sim keeps its value; foreign Origin, viewer without the token, trace-file probes, the
connection cap, an oversized frame, a stuck client, a command flood."""

from __future__ import annotations

import gc
import logging
import os
import socket
import threading
import time
import urllib.error
import urllib.request
import weakref
from contextlib import contextmanager
from types import SimpleNamespace

import psutil
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus

from wvc_demo.guard import MAX_FRAME_BYTES, MAX_LOGGED, MAX_PER_ADDRESS, MAX_TEXT, QUOTE, Guard
from wvc_demo.viser_compat import element_id, input_state, share_tunnel, update_callbacks
from wvc_sim.realtime import SetParams

from .browser import guard_of, running_demo, wait_for
from .wsclient import CAMERA, Client

pytestmark = pytest.mark.slow


class Records(logging.Handler):
    def __init__(self):
        super().__init__()
        self.lines: list[str] = []

    def emit(self, record):
        self.lines.append(record.getMessage())

    def has(self, text: str) -> bool:
        return any(text in line for line in list(self.lines))


@contextmanager
def live(guard: Guard | None = None, **kw):
    """A Demo with its publisher thread; the guard's log collected in ``demo.records``."""
    records = Records()
    logger = logging.getLogger("wvc_demo")
    logger.addHandler(records)
    logger.setLevel(logging.INFO)
    try:
        with running_demo(guard=guard or Guard("127.0.0.1"), **kw) as d:
            d.records = records
            yield d
    finally:
        logger.removeHandler(records)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    traces = tmp_path_factory.mktemp("traces")
    (traces / "mine.csv").write_text("t,f_h\n0,0\n1,0.5\n2,0\n")
    os.mkfifo(traces / "fifo.csv")
    with live(Guard("127.0.0.1", traces_dir=traces), recordings_dir=str(tmp_path_factory.mktemp("rec"))) as d:
        yield d


def joined(demo, **kw) -> Client:
    """A raw client once viser has registered it (its first camera message in): until then the guard drops its
    controls as early (``Guard.screen``). Waiting for "at least one client" instead raced with the previous test's
    client, still listed while it closed: a control sent then was dropped (seen on a loaded CI machine)."""
    before = set(demo.server.get_clients())
    c = Client(demo.port, **kw)
    assert wait_for(lambda: set(demo.server.get_clients()) - before)
    return c


@pytest.fixture
def client(demo):
    c = joined(demo)
    yield c
    c.close()


def serving(demo) -> bool:
    """The publisher still runs (frames advance) and a new client still gets the page's state."""
    f0 = demo._frame
    if not wait_for(lambda: demo._frame > f0 + 5, 10):
        return False
    c = Client(demo.port)
    try:
        return wait_for(lambda: any(m.get("type") == "GuiSliderMessage" for m in c.messages), 10)
    finally:
        c.close()


def sim(demo, field):
    return getattr(demo.runner.snapshot.params, field)


def shown(demo, field):
    """The value the panel's widgets show (the parameters the publisher last wrote back)."""
    p = demo.ui.shown
    return None if p is None else getattr(p, field)


def test_a_client_cannot_remove_or_rewire_an_element(demo, client):
    ui = demo.ui
    client.send({"type": "GuiUpdateMessage", "uuid": element_id(ui.pause), "updates": {"removed": True}})
    client.send({"type": "GuiUpdateMessage", "uuid": element_id(ui.k_p), "updates": {"update_cb": []}})
    client.send({"type": "GuiUpdateMessage", "uuid": element_id(ui.k_f), "updates": {"value": 3.0, "label": "x"}})
    assert wait_for(lambda: demo.records.has("only 'value' may come from a client"))
    assert not input_state(ui.pause).removed and update_callbacks(ui.k_p) and sim(demo, "k_f") == 2.0
    assert serving(demo)
    client.value(demo.ui.k_p, 0.7)  # k_p still reaches the sim
    assert wait_for(lambda: sim(demo, "k_p") == 0.7)
    assert wait_for(lambda: shown(demo, "k_p") == 0.7)  # the publisher has written it back into the panel
    client.value(demo.ui.k_p, 0.5)
    assert wait_for(lambda: sim(demo, "k_p") == 0.5)


def test_a_click_on_a_button_group_is_one_of_its_buttons(demo, client):
    """The real-time factor is a button group: a click sends the label of the button, which the guard passes (and
    the sim runs at that factor); a label that is not one of the buttons is refused."""
    client.value(demo.ui.rate, "nonsense")
    assert wait_for(lambda: demo.records.has("is not one of the buttons"))
    client.value(demo.ui.rate, "2×")
    assert wait_for(lambda: demo.runner.snapshot.rate == 2.0)


def test_values_of_the_wrong_type_or_range_are_refused(demo, client):
    before = demo.runner.snapshot.params
    client.value(demo.ui.k_p, 1e9)  # outside the slider's [0, 2]
    client.value(demo.ui.k_p, "0.9")
    client.value(demo.ui.k_p, float("nan"))
    client.value(demo.ui.ideal, 1)
    client.value(demo.ui.structure, "no such structure")
    client.value(demo.ui.delay, -5.0)  # right type: refused by the demo's own validation (delay_s range)
    client.send({"type": "GuiUpdateMessage", "uuid": "not-an-element", "updates": {"value": 1.0}})
    assert wait_for(lambda: client.wait_note("delay_s", 10) is not None)
    # one connection's frames are screened in order: once the last one is logged, the earlier ones were dropped
    assert wait_for(lambda: demo.records.has("outside [0.0, 2.0]") and demo.records.has("no such input"))
    p = demo.runner.snapshot.params
    assert (p.k_p, p.delay_s, p.ideal_slave, p.structure) == (before.k_p, before.delay_s, False, before.structure)
    assert demo.ui.k_p.value == before.k_p and wait_for(lambda: demo.ui.delay.value == before.delay_s * 1e3)


def test_a_client_without_a_camera_message_changes_nothing(demo):
    c = Client(demo.port, camera=False)
    try:
        c.value(demo.ui.k_p, 1.9)
        assert wait_for(lambda: demo.records.has("before the page's first camera message"))  # dropped, not queued
        assert sim(demo, "k_p") == 0.5 and demo.ui.k_p.value == 0.5
    finally:
        c.close()


def test_long_text_is_refused_before_it_is_broadcast(demo, client):
    client.value(demo.ui.expert, "k_p=" + "9" * (MAX_TEXT + 10))
    assert wait_for(lambda: demo.records.has(f"text longer than {MAX_TEXT}"))
    assert demo.ui.expert.value == ""
    big = Client(demo.port)  # a 5 MB value: the frame itself is refused and the connection closed (1009)
    try:
        big.value(demo.ui.expert, "x" * (5 << 20))
        assert wait_for(lambda: big.closed is not None, 10)
    except ConnectionClosed:
        pass
    finally:
        big.close()
    assert demo.ui.expert.value == "" and serving(demo)


def test_a_refusal_quotes_a_short_prefix(demo, client):
    text = "k_p=" + "x" * 150
    client.value(demo.ui.expert, text)
    assert wait_for(lambda: demo.ui.expert.value == text)
    n = len(client.notes())
    client.value(demo.ui.apply_expert, True)
    assert wait_for(lambda: len(client.notes()) > n)
    note = client.notes()[-1]
    assert "refused" in note and "x" * 41 not in note and "allowed (0, 1000]" in note


def test_oversized_and_malformed_frames(demo, client):
    c = Client(demo.port)
    c.ws.send(b"\x00" * (MAX_FRAME_BYTES + 1))
    assert wait_for(lambda: c.closed is not None, 10)
    c.close()
    client.ws.send(b"\xc1\xc1 not msgpack")
    client.ws.send("a text frame")
    assert wait_for(lambda: demo.records.has("malformed frame") and demo.records.has("a text frame"))
    client.value(demo.ui.k_f, 2.5)  # the connection that sent garbage still works
    assert wait_for(lambda: sim(demo, "k_f") == 2.5)
    assert wait_for(lambda: shown(demo, "k_f") == 2.5)
    client.value(demo.ui.k_f, 2.0)
    assert wait_for(lambda: sim(demo, "k_f") == 2.0), (sim(demo, "k_f"), demo.ui.k_f.value, client.notes()[-3:])
    assert serving(demo)


def test_share_and_other_messages_are_refused(demo, client):
    client.send({"type": "ShareUrlRequest"})
    client.send({"type": "GuiFormSubmitMessage", "uuid": element_id(demo.ui.k_p)})
    assert wait_for(lambda: demo.records.has("'ShareUrlRequest' (not something this page sends)"))
    assert wait_for(lambda: demo.records.has("GuiFormSubmitMessage"))  # screened and dropped, never dispatched
    assert share_tunnel(demo.server) is None
    themes = [m for m in client.messages if m.get("type") == "ThemeConfigurationMessage"]
    assert themes and themes[-1]["show_share_button"] is False  # the button is hidden, too


def test_gizmo_drag_is_checked(demo, client):
    name = demo.scene.gizmo.name
    msg = {"type": "TransformControlsUpdateMessage", "name": name, "wxyz": [1.0, 0, 0, 0], "owner": ""}
    client.send({**msg, "position": [0.0, 0.0, float("inf")]})
    client.send({**msg, "name": "/nowhere", "position": [0.0, 0.0, 0.0]})
    assert wait_for(lambda: demo.records.has("position must be 3 finite numbers") and demo.records.has("no such gizmo"))


def test_ids_that_are_not_text_are_refused_and_the_connection_kept(demo, client):
    """A uuid or gizmo name that is a list or a map (unhashable: viser's lookups raised, the connection closed
    with 1011 and a traceback) is refused by its shape; the connection keeps working."""
    name = demo.scene.gizmo.name
    client.send({"type": "GuiUpdateMessage", "uuid": [1, 2], "updates": {"value": 1.0}})
    client.send({"type": "GuiUpdateMessage", "uuid": {"a": 1}, "updates": {"value": 1.0}})
    drag = {"type": "TransformControlsUpdateMessage", "wxyz": [1.0, 0, 0, 0], "position": [0.0, 0, 0]}
    client.send({**drag, "name": [name]})
    client.send({"type": "TransformControlsDragStartMessage", "name": {"x": name}})
    assert wait_for(lambda: demo.records.has("GuiUpdateMessage refused: uuid must be text"))
    assert wait_for(lambda: demo.records.has("TransformControlsDragStartMessage refused: name must be text"))
    assert demo.records.has("TransformControlsUpdateMessage refused: name must be text")
    client.value(demo.ui.k_f, 2.5)
    assert wait_for(lambda: sim(demo, "k_f") == 2.5) and client.closed is None
    client.value(demo.ui.k_f, 2.0)
    assert wait_for(lambda: sim(demo, "k_f") == 2.0)


def test_a_misshapen_message_is_refused_before_viser_sees_it_quoting_a_prefix(demo, client):
    """Each field checked against viser's message class before viser deserializes it: a wrong length, a missing
    or unknown field, a value of the wrong type; the log quotes at most a short prefix of any of it."""
    cases = {
        "look_at must be 3 finite numbers": {**CAMERA, "look_at": list(range(5000))},
        "fov must be a finite number": {**CAMERA, "fov": "y" * 5000},
        "image_width must be a whole number": {**CAMERA, "image_width": 1.5},
        "far is missing": {k: v for k, v in CAMERA.items() if k != "far"},
        "no field 'zz": {**CAMERA, "z" * 5000: 1},
    }
    for why, msg in cases.items():
        client.send(msg)
        assert wait_for(lambda why=why: demo.records.has(f"ViewerCameraMessage refused: {why}")), why
    client.send({"type": "Q" * 5000})
    assert wait_for(lambda: demo.records.has("(not something this page sends)"))
    longest = max(len(line) for line in demo.records.lines)
    assert longest < 300 and not demo.records.has("z" * (QUOTE + 1)) and not demo.records.has("Q" * (QUOTE + 1))
    assert client.closed is None and serving(demo)


def test_what_is_logged_of_a_client_is_bounded(demo, client):
    """A client that sends ever new kinds of refused message (here, inputs that do not exist) has at most
    MAX_LOGGED of them logged and kept; the others are counted."""
    n = MAX_LOGGED + 20
    assert client.wait_registered(demo.port)  # else its first controls are refused as early, a kind of their own
    for i in range(n):
        client.send({"type": "GuiUpdateMessage", "uuid": f"no-such-input-{i}", "updates": {"value": 1.0}})
    assert wait_for(lambda: kept(demo, client).refused >= n)
    assert len(kept(demo, client).logged) == MAX_LOGGED
    assert sum("no-such-input-" in line for line in demo.records.lines) == MAX_LOGGED


def kept(demo, client: Client):
    """What the guard keeps of ``client``'s connection."""
    port = client.ws.local_address[1]
    return next(c for c in list(demo.guard._clients.values()) if c.connection.remote_address[1] == port)


def test_a_client_that_went_away_leaves_nothing_behind(demo):
    """Once a client has disconnected, nothing keeps its connection or viser's handle of it (the guard's map of
    connections kept each one for good, a weak map whose values held their keys: ~16 kB a connection,
    ``python -m tests.benchmarks.measure churn``)."""
    c = joined(demo)
    connection = weakref.ref(kept(demo, c).connection)
    assert wait_for(lambda: demo.guard._client_id(kept(demo, c)) in demo.server.get_clients())
    handle = weakref.ref(demo.server.get_clients()[demo.guard._client_id(kept(demo, c))])
    c.close()
    assert wait_for(lambda: collected(connection) and collected(handle), 20)


def collected(ref: weakref.ref) -> bool:
    """Is the object of ``ref`` gone, once the garbage collector has run?"""
    gc.collect()
    return ref() is None


def test_two_host_or_origin_headers_are_refused_cleanly(demo):
    """A handshake with a header the guard decides by given twice is refused with 400 and a reason (it raised,
    a 500 with a traceback); the demo keeps serving."""
    errors = Records()
    logging.getLogger("websockets").addHandler(errors)
    try:
        for name, value in (("Host", "127.0.0.1"), ("Origin", f"http://127.0.0.1:{demo.port}")):
            head = raw_handshake(demo.port, f"{name}: {value}\r\n{name}: {value}\r\n")
            assert head.startswith(b"HTTP/1.1 400"), head[:200]
            assert f"more than one {name} header".encode() in head
        page = raw_handshake(demo.port, "Host: a\r\nHost: b\r\n", websocket=False)
        assert page.startswith(b"HTTP/1.1 400")
    finally:
        logging.getLogger("websockets").removeHandler(errors)
    assert not errors.lines, errors.lines[:3]
    assert serving(demo)


def raw_handshake(port: int, headers: str, websocket: bool = True) -> bytes:
    """The server's answer (head and body) to a GET with ``headers`` (CRLF-terminated lines)."""
    upgrade = (
        "Upgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
        "Sec-WebSocket-Version: 13\r\n"
        if websocket
        else ""
    )
    with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
        s.sendall(f"GET / HTTP/1.1\r\n{headers}{upgrade}\r\n".encode())
        answer = b""
        while chunk := s.recv(4096):  # a refusal closes the connection
            answer += chunk
        return answer


def test_a_foreign_origin_is_refused(demo):
    with pytest.raises(InvalidStatus) as e:
        Client(demo.port, origin="http://evil.example:1234")
    assert e.value.response.status_code == 403
    with pytest.raises(InvalidStatus):
        Client(demo.port, origin=f"http://attacker.test:{demo.port}")  # DNS rebinding: Host is the page's, too
    own = Client(demo.port, origin=f"http://127.0.0.1:{demo.port}")
    own.close()
    assert wait_for(lambda: demo.records.has("is not this demo's page"))


def test_ui_traces_are_names_in_their_folders(demo, client, tmp_path):
    secret = tmp_path / "secret.csv"
    secret.write_text("API_KEY=hunter2\n0,0\n")
    for text in (f"trace_file={secret}", "trace_file=/nonexistent/x.csv", f"delay_trace={secret}", "trace_file=fifo"):
        n = len(client.notes())
        client.value(demo.ui.expert, text)
        assert wait_for(lambda text=text: demo.ui.expert.value == text)
        client.value(demo.ui.apply_expert, True)
        assert wait_for(lambda n=n: len(client.notes()) > n)
        note = client.notes()[-1]
        assert "refused" in note and "hunter2" not in note and "API_KEY" not in note
    assert sum("a name, not a path" in n for n in client.notes()) >= 3  # exists or not: the same answer
    assert "not a regular file" in client.notes()[-1]  # the FIFO, refused without being opened
    assert sim(demo, "trace_file") == "" and sim(demo, "delay_trace") == ""
    client.value(demo.ui.expert, "trace_file=mine")  # a name from --traces-dir is accepted
    assert wait_for(lambda: demo.ui.expert.value == "trace_file=mine")
    client.value(demo.ui.apply_expert, True)
    assert wait_for(lambda: sim(demo, "trace_file").endswith("mine.csv"))
    client.value(demo.ui.expert, "trace_file=")
    assert wait_for(lambda: demo.ui.expert.value == "trace_file=")
    client.value(demo.ui.apply_expert, True)
    assert wait_for(lambda: sim(demo, "trace_file") == "")


def test_a_trace_refusal_never_echoes_content(tmp_path):
    from wvc_sim.channel import load_delay_trace
    from wvc_sim.inputs import load_trace
    from wvc_sim.params import ParamError

    f = tmp_path / "t.csv"
    f.write_text("0,0.1,0.1\n1,0.1,0.1\nAPI_KEY=hunter2\n")
    for load in (load_delay_trace, load_trace):
        with pytest.raises(ParamError) as e:
            load(str(f))
        assert "hunter2" not in str(e.value) and "line 3" in str(e.value)


def test_a_flood_of_valid_changes_keeps_the_sim_consistent_and_memory_bounded(demo, client):
    proc = psutil.Process()
    rss0, log0 = proc.memory_info().rss, len(demo.runner.log)
    t0 = time.monotonic()
    for i in range(20000):
        client.value(demo.ui.k_p, round(0.4 + (i % 100) * 0.001, 3))
    assert wait_for(lambda: demo.records.has("controls/s"))
    # a last value, sent again until a bucket with a token again lets it through: one connection's frames are
    # screened and applied in order, so once it is applied every accepted value of the flood was too
    last = 0.55
    assert wait_for(lambda: client.value(demo.ui.k_p, last) or sim(demo, "k_p") == last)
    done = time.monotonic() - t0
    values = [dict(c.changes).get("k_p") for _, c in demo.runner.log[log0:] if isinstance(c, SetParams)]
    accepted = sum(v is not None and v != last for v in values)
    rate = demo.guard.control_rate
    assert 0 < accepted <= rate * done + 2 * rate  # the bucket, not the flood, sets the pace
    assert wait_for(lambda: demo.ui.k_p.value == last)  # the panel shows what the sim has
    assert proc.memory_info().rss - rss0 < 60e6
    assert wait_for(lambda: client.value(demo.ui.k_p, 0.5) or sim(demo, "k_p") == 0.5)  # (the bucket may be empty)


def test_a_viewer_without_the_token_cannot_change_anything():
    with live(guard_of("--require-token")) as d:
        viewer = Client(d.port)
        presenter = Client(d.port, path=f"/{d.guard.token}")
        try:
            assert wait_for(lambda: len(d.server.get_clients()) == 2)
            assert d.guard.counts() == {"presenter": 1, "viewer": 1}
            cids = {c.client_id: d.guard.role(c) for c in d.server.get_clients().values()}
            assert sorted(cids.values()) == ["presenter", "viewer"]
            assert wait_for(lambda: any(m.get("updates") == {"disabled": True} for m in viewer.messages))
            assert not any(m.get("updates") == {"disabled": True} for m in presenter.messages)
            viewer.value(d.ui.k_p, 1.2)
            viewer.value(d.ui.reset, True)
            assert wait_for(lambda: d.records.has("from a viewer (no presenter token)"))
            assert viewer.wait_note("from a viewer") is not None  # both refused by the guard, never dispatched
            assert sim(d, "k_p") == 0.5 and d.ui.k_p.value == 0.5
            presenter.value(d.ui.k_p, 1.2)
            assert wait_for(lambda: sim(d, "k_p") == 1.2)
            base = f"http://127.0.0.1:{d.port}"
            for path in ("/", f"/{d.guard.token}/"):
                with urllib.request.urlopen(base + path, timeout=10) as r:
                    assert r.status == 200 and b"<html" in r.read(2000).lower()
            with pytest.raises(urllib.error.HTTPError):
                urllib.request.urlopen(base + "/not-the-token/", timeout=10)
            with pytest.raises(InvalidStatus):
                Client(d.port, path="/not-the-token")
        finally:
            viewer.close()
            presenter.close()


def test_the_connection_cap_refuses_clearly():
    with live(Guard("127.0.0.1", max_clients=2)) as d:
        a, b = Client(d.port), Client(d.port)
        try:
            with pytest.raises(InvalidStatus) as e:
                Client(d.port)
            assert e.value.response.status_code == 503 and b"at most 2" in e.value.response.body
            a.close()
            assert wait_for(lambda: len(d.guard._clients) == 1)
            Client(d.port).close()  # room again
        finally:
            b.close()


def test_viewers_from_one_address_are_limited_and_the_presenter_still_gets_in():
    with live(guard_of("--require-token")) as d:
        viewers = [Client(d.port) for _ in range(MAX_PER_ADDRESS)]
        try:
            with pytest.raises(InvalidStatus) as e:
                Client(d.port)
            assert e.value.response.status_code == 503
            assert f"at most {MAX_PER_ADDRESS} viewers from one address".encode() in e.value.response.body
            presenter = Client(d.port, path=f"/{d.guard.token}")
            presenter.close()
            viewers.pop().close()
            assert wait_for(lambda: d.guard.counts()["viewer"] == MAX_PER_ADDRESS - 1)
            viewers.append(Client(d.port))  # room again
        finally:
            for v in viewers:
                v.close()


def test_the_handshake_and_a_raced_connection_are_refused_for_the_same_reasons():
    """``_no_room`` decides both the handshake's 503 and the close (1013) of a connection that raced past it: the
    presenter's reserved slot, the viewers' slots, the limit per address, the cap on every connection."""
    guard = guard_of("--require-token", "--max-clients", "4")
    guard.max_per_address = 2

    def connect(role: str, host: str) -> None:
        guard._clients[object()] = SimpleNamespace(role=role, host=host)

    connect("viewer", "peer 1")
    connect("viewer", "peer 1")
    assert guard._no_room("viewer", "peer 1") == "the demo serves at most 2 viewers from one address"
    assert guard._no_room("viewer", "peer 2") is None
    connect("viewer", "peer 2")
    why = "the demo serves at most 3 viewers (the other connection is kept for the presenter)"
    assert guard._no_room("viewer", "peer 3") == why
    assert guard._no_room("presenter", "peer 3") is None
    connect("presenter", "peer 3")
    assert guard._no_room("presenter", "peer 4") == "the demo serves at most 4 clients"


def test_a_client_that_stops_reading_is_dropped():
    with live(Guard("127.0.0.1", send_stall_s=2.0)) as d:
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        s.connect(("127.0.0.1", d.port))
        s.sendall(
            b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
            b"Sec-WebSocket-Protocol: viser-v1.1.1\r\n\r\n"
        )
        try:  # never read: the server's sends back up until one stalls
            assert wait_for(lambda: d.guard.dropped, 90), "the stuck client was never dropped"
            assert "not reading" in d.guard.dropped[0]
            assert wait_for(lambda: not d.guard._clients, 10)
            assert serving(d)
        finally:
            s.close()


def test_a_value_is_kept_though_a_write_back_lands_before_it_is_applied(demo, client):
    """The value an input arrives with is what reaches the sim and what the widget keeps, even when the publisher
    syncs the widgets (with an older applied value, or the first sync after a page connects, which writes every
    field) before the value is applied: ``Ui._asked`` is recorded on viser's event loop as the value arrives.
    Recorded later, on the UI's worker (as before), that first sync wrote the widget back (a fresh-clone CI run
    failed so); read later still (before that), the written-back value was applied and the client's lost."""
    gate = threading.Event()
    demo.ui._worker.submit(gate.wait, 30)  # the UI's worker busy: the arriving value must wait
    try:
        client.value(demo.ui.k_p, 0.3)
        assert wait_for(lambda: demo.ui.k_p.value == 0.3)  # viser applied it to the widget
        demo.ui.sync(demo.runner.snapshot.params.replace(k_p=0.9))  # a sync before the value is applied
        demo.ui.shown = None
        demo.ui.sync(demo.runner.snapshot.params)  # as the first sync with a page: every field written
        assert demo.ui.k_p.value == 0.3  # left as the page set it
    finally:
        gate.set()
    assert wait_for(lambda: sim(demo, "k_p") == 0.3)
    assert wait_for(lambda: demo.ui.shown.k_p == 0.3)  # the widget shows it again (the write-backs passed)
    client.value(demo.ui.k_p, 0.5)
    assert wait_for(lambda: sim(demo, "k_p") == 0.5)
