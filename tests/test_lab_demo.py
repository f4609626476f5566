"""``wvc-demo --lab`` with raw websocket clients (``tests.wsclient``): each page's session is its own (a change reaches
no other, nor can a page reach another's inputs), a reload returns to it, a closed page's session is freed after its
grace, the teacher's push reaches every session, a teacher watches read-only, and the 41st page is told the lab is
full. The lab runs as ``wvc-demo --lab --require-token`` builds it: the teacher at the token URL, the students not."""

from __future__ import annotations

import threading

import pytest

from wvc_sim.presets import make_params
from wvc_sim.realtime import Reset

from .browser import wait_for
from .wsclient import Client

K_P = "k_p (motion scale)"


def lab_of(tmp_path, **kw):
    from wvc_demo.guard import Guard
    from wvc_demo.lab import Lab
    from wvc_demo.main import DEFAULT

    guard = Guard("127.0.0.1", token=True, lab=True, max_per_address=64)
    return Lab(DEFAULT, port=0, recordings_dir=str(tmp_path / "recordings"), guard=guard, **kw)


class Running:
    """A lab with its publisher thread, stopped on exit."""

    def __init__(self, lab):
        self.lab = lab
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lab.publish, args=(self._stop.is_set,), daemon=True)

    def __enter__(self):
        self.lab.start()
        self._thread.start()
        return self.lab

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(10)
        self.lab.close()


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    with Running(lab_of(tmp_path_factory.mktemp("lab"), grace_s=1.0)) as lab:
        yield lab


def student(lab, sid: str) -> Client:
    """A student's page at its session's address, once its panel arrived."""
    c = Client(lab.port, f"/s/{sid}/")
    assert c.wait_message(lambda m: m.get("props", {}).get("label") == K_P, 60), "no panel"
    return c


def session(lab, sid: str):
    assert wait_for(lambda: sid in lab.sessions and lab.sessions[sid].client_id is not None, 60)
    return lab.sessions[sid]


def shows(message: dict, value) -> bool:
    """Does a server message give its element this value (as it is created, or updated)?"""
    return message.get("props", {}).get("value") == value or message.get("updates", {}).get("value") == value


def set_value(c: Client, label: str, value) -> None:
    c.send({"type": "GuiUpdateMessage", "uuid": c.uuid_of(label), "updates": {"value": value}})


def test_a_change_on_one_page_reaches_its_session_alone(lab):
    a, b = student(lab, "iso-aaaaaaaa"), student(lab, "iso-bbbbbbbb")
    try:
        sa, sb = session(lab, "iso-aaaaaaaa"), session(lab, "iso-bbbbbbbb")
        assert sa.runner is not sb.runner and sa.runner.ring is not sb.runner.ring
        set_value(a, K_P, 1.3)
        assert wait_for(lambda: sa.runner.snapshot.params.k_p == 1.3, 30)
        b.send({"type": "GuiUpdateMessage", "uuid": a.uuid_of(K_P), "updates": {"value": 0.1}})  # a's input, from b
        set_value(b, "k_f (force scale)", 3.0)  # b's own input, sent after: once it applies, b's 0.1 was refused
        assert wait_for(lambda: sb.runner.snapshot.params.k_f == 3.0, 30)
        assert sa.runner.snapshot.params.k_p == 1.3 and sa.runner.snapshot.params.k_f == 2.0
        assert sb.runner.snapshot.params.k_p == 0.5
        assert [type(c).__name__ for _, c in sb.runner.log] == ["SetParams"]  # b's own change alone
        assert a.uuid_of(K_P) != b.uuid_of(K_P)
        steps = {s.sid: s.runner.snapshot.steps for s in (sa, sb)}
        assert wait_for(lambda: all(s.runner.snapshot.steps > steps[s.sid] + 200 for s in (sa, sb)), 30)
    finally:
        a.close()
        b.close()


def test_a_reload_returns_to_its_session(lab):
    c = student(lab, "reload-aaaa")
    s = session(lab, "reload-aaaa")
    runner = s.runner
    set_value(c, K_P, 0.7)
    assert wait_for(lambda: runner.snapshot.params.k_p == 0.7, 30)
    c.close()
    assert wait_for(lambda: s.client_id is None, 30)
    again = student(lab, "reload-aaaa")  # within the grace
    try:
        s2 = session(lab, "reload-aaaa")
        assert s2 is s and s2.runner is runner and runner.snapshot.params.k_p == 0.7
        assert not runner.finished.is_set()
        assert again.wait_message(lambda m: m.get("uuid") == again.uuid_of(K_P) and shows(m, 0.7))  # its panel too
    finally:
        again.close()


def test_a_closed_page_frees_its_session_after_the_grace(lab):
    c = student(lab, "gone-aaaaaa")
    s = session(lab, "gone-aaaaaa")
    c.close()
    assert wait_for(lambda: "gone-aaaaaa" not in lab.sessions, 30)
    assert wait_for(lambda: s.runner.finished.is_set() and "gone-aaaaaa" not in lab.sim.sessions, 30)
    assert s.runner.snapshot.steps > 0  # it stepped, then its lane left the loop


def test_a_page_that_stops_reading_holds_up_no_one_else(lab):
    """A page that reads nothing gets a session whose own messages wait at the stream's gate (they replace each other
    meanwhile); another student's page keeps getting its frames and its changes keep applying."""
    from .viewers import StalledViewer

    stalled = StalledViewer(lab.port)  # at the lab's root: a session of its own, with an id the server makes
    c = student(lab, "reader-aaaaa")
    try:
        s = session(lab, "reader-aaaaa")
        assert wait_for(lambda: any(st.held > 0 for cid, st in lab.stream.clients.items() if cid != s.client_id), 30)
        n = len(c.messages)
        assert wait_for(lambda: len(c.messages) > n + 100, 30)  # its frames keep coming
        set_value(c, K_P, 0.45)
        assert wait_for(lambda: s.runner.snapshot.params.k_p == 0.45, 30)
    finally:
        stalled.close()
        c.close()


def teacher(lab, sid: str) -> Client:
    c = Client(lab.port, f"/{lab.guard.token}/s/{sid}/")
    assert c.wait_message(lambda m: m.get("props", {}).get("label") == "Push preset to all", 60), "no Class tab"
    return c


def test_the_teachers_push_reaches_every_session(lab):
    students = [student(lab, f"push-{i}aaaaaa") for i in range(3)]
    t = teacher(lab, "teacher-aaaa")
    try:
        sessions = [session(lab, f"push-{i}aaaaaa") for i in range(3)] + [session(lab, "teacher-aaaa")]
        assert not any(c.uuid_of("Push preset to all") for c in students)  # a student has no Class tab
        name = "paper_fig13_wvt"
        want = make_params(name)
        set_value(t, "Preset to push", name)
        assert wait_for(lambda: lab.classes[session(lab, "teacher-aaaa").client_id].preset.value == name, 30)
        set_value(t, "Push preset to all", True)
        assert wait_for(lambda: all(s.runner.snapshot.params == want for s in sessions), 30)
        assert all(isinstance(s.runner.log[-1][1], Reset) for s in sessions)
        assert t.wait_note("Pushed: preset")
    finally:
        for c in (*students, t):
            c.close()


def test_a_teacher_watches_read_only_and_a_student_cannot(lab):
    c = student(lab, "watched-aaaa")
    w = Client(lab.port, f"/{lab.guard.token}/watch/watched-aaaa/")
    nosy = Client(lab.port, "/watch/watched-aaaa/")
    try:
        s = session(lab, "watched-aaaa")
        assert w.wait_message(lambda m: m.get("props", {}).get("label") == K_P, 60)
        assert w.wait_note("Watching")
        assert wait_for(lambda: len(s.watchers) == 1, 30)
        set_value(w, K_P, 1.9)  # disabled: the guard refuses it
        set_value(c, "k_f (force scale)", 2.5)  # the student's own, after it
        assert wait_for(lambda: s.runner.snapshot.params.k_f == 2.5, 30)
        assert s.runner.snapshot.params.k_p == 0.5
        assert nosy.wait_note("Only the teacher's page may watch a session")
        assert "watched-aaaa" in lab.sessions and len(s.watchers) == 1
    finally:
        for x in (c, w, nosy):
            x.close()


def test_the_teacher_stops_a_session(lab):
    c = student(lab, "stopped-aaaa")
    try:
        s = session(lab, "stopped-aaaa")
        assert lab.stop_session("stopped-aaaa")
        assert c.wait_note("Session ended: The teacher stopped this session")
        assert wait_for(lambda: s.runner.finished.is_set(), 30)
        assert "stopped-aaaa" not in lab.sessions and "stopped-aaaa" not in lab.sim.sessions
    finally:
        c.close()


@pytest.mark.slow
def test_the_41st_page_is_told_the_lab_is_full(tmp_path):
    """The default cap: 40 sessions run, the 41st page gets no session and a message saying why and what to do."""
    from wvc_demo.lab import MAX_SESSIONS

    assert MAX_SESSIONS == 40
    with Running(lab_of(tmp_path)) as lab:
        pages = []
        try:
            for i in range(MAX_SESSIONS):
                pages.append(Client(lab.port, f"/s/full-{i:02d}-aaaa/"))
            assert wait_for(lambda: len(lab.sessions) == MAX_SESSIONS, 120)
            extra = Client(lab.port, "/s/full-41-aaaaa/")
            pages.append(extra)
            note = extra.wait_note("No session", 60)
            assert note is not None and "The lab is full: it runs 40 sessions" in note and "reload" in note
            assert len(lab.sessions) == MAX_SESSIONS and "full-41-aaaaa" not in lab.sessions
            assert all(s.runner.snapshot.steps > 0 for s in lab.sessions.values())  # the 40 keep stepping
        finally:
            for c in pages:
                c.close()


def test_a_session_address_serves_the_page_and_nothing_else_opens_a_websocket(lab):
    """``/s/<id>/`` serves the page (its script told it is a lab's: it makes a session's address); a websocket opens
    at a session's address only, never below it or at a malformed one (404)."""
    import urllib.request

    from websockets.exceptions import InvalidStatus

    with urllib.request.urlopen(f"http://127.0.0.1:{lab.port}/s/http-aaaaaaaa/", timeout=30) as r:
        html = r.read().decode()
    assert r.status == 200 and '"session":{"chars"' in html
    for path in ("/s/short/", "/s/http-aaaaaaaa/more/", "/s/../../etc/", "/elsewhere/"):
        with pytest.raises(InvalidStatus) as e:
            Client(lab.port, path)
        assert e.value.response.status_code == 404, path


def test_a_killed_sim_process_restarts_every_session_from_its_parameters(tmp_path):
    """The lab's sim process killed: every page is told, and every session steps again in a new one from the
    parameters it last ran (its own, not another's)."""
    with Running(lab_of(tmp_path)) as lab:
        a, b = student(lab, "kill-aaaaaaaa"), student(lab, "kill-bbbbbbbb")
        try:
            sa, sb = session(lab, "kill-aaaaaaaa"), session(lab, "kill-bbbbbbbb")
            set_value(a, K_P, 0.4)
            assert wait_for(lambda: sa.runner.snapshot.params.k_p == 0.4 and sb.runner.snapshot.steps > 3000, 30)
            before = {s.sid: s.runner.snapshot.steps for s in (sa, sb)}
            lab.sim._proc.kill()
            assert a.wait_note("Simulation process died", 60) and b.wait_note("Simulation process died", 60)
            for s in (sa, sb):  # stepping again, from 0 in the new process
                assert wait_for(lambda s=s: 200 < s.runner.snapshot.steps < before[s.sid], 60)
            assert lab.restarts == 1
            assert sa.runner.snapshot.params.k_p == 0.4 and sb.runner.snapshot.params.k_p == 0.5
            assert sa.sid in lab.sim.sessions and sb.sid in lab.sim.sessions
        finally:
            a.close()
            b.close()
