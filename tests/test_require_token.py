"""``wvc-demo --require-token`` on 127.0.0.1, the command itself (``tests.served``): the token model on loopback,
the presenter's reserved slot, and what a hostile viewer's camera messages cost the UI's memory (issue 24's
acceptance checks)."""

from __future__ import annotations

import time

import pytest
from websockets.exceptions import InvalidStatus

from .browser import wait_for
from .served import served
from .wsclient import CAMERA, Client

pytestmark = pytest.mark.slow

TEXT_BOX = "KEY=VALUE"
"""The label of the panel's text box: a value a presenter types there is broadcast to every page."""


def refused_note(viewer: Client) -> bool:
    """Send a control as ``viewer`` until the guard's "Refused" notification comes back (False: closed first)."""
    uuid = viewer.uuid_of(TEXT_BOX)
    if viewer.closed is not None or uuid is None:
        return viewer.closed is not None
    viewer.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": "x"}})
    return any(n.startswith("Refused") for n in viewer.notes())


def test_require_token_on_loopback_prints_the_presenter_url_first_and_makes_viewers(tmp_path):
    with served("--require-token", cwd=tmp_path) as s:
        token = s.presenter_path.strip("/")
        assert len(token) >= 16
        assert s.stdout[0] == f"wvc-demo: presenter (controls): http://127.0.0.1:{s.port}/{token}/"
        assert s.stdout[1] == f"wvc-demo: viewers (watch only): http://127.0.0.1:{s.port}/"
        assert "keep the presenter URL private" in s.stdout[2]
        viewer, presenter = Client(s.port), Client(s.port, path=s.presenter_path)
        try:
            assert viewer.wait_message(lambda m: m.get("updates") == {"disabled": True})
            assert wait_for(lambda: refused_note(viewer))
            assert viewer.closed is None and any("from a viewer (no presenter token)" in n for n in viewer.notes())
            assert presenter.wait_registered(s.port)  # its text reaches another page: it controls
            assert not any(m.get("updates") == {"disabled": True} for m in presenter.messages)
        finally:
            viewer.close()
            presenter.close()


def test_viewers_filling_every_slot_do_not_lock_the_presenter_out(tmp_path):
    with served("--require-token", "--max-clients", "8", cwd=tmp_path) as s:
        viewers = []
        try:
            for _ in range(7):
                viewers.append(Client(s.port))
            with pytest.raises(InvalidStatus) as e:
                Client(s.port)
            assert e.value.response.status_code == 503
            assert b"at most 7 viewers (the other connection is kept for the presenter)" in e.value.response.body
            presenter = Client(s.port, path=s.presenter_path)
            try:
                assert presenter.wait_registered(s.port, observer=viewers[0])  # it controls
            finally:
                presenter.close()
        finally:
            for v in viewers:
                v.close()


def test_malformed_camera_messages_from_a_viewer_do_not_fill_the_ui_memory(tmp_path):
    """300 camera messages of 20 000-number positions (20 kB frames, inside the frame cap, sent under the rate
    limit), each one different: the UI grows by less than 40 MB (viser's warnings quoting each whole, kept by
    Python's warning registry, grew it by 45 MB here), and its log quotes none of them whole."""
    with served("--require-token", "--max-clients", "8", cwd=tmp_path) as s:
        viewer = Client(s.port)
        try:
            assert viewer.wait_message(lambda m: m.get("updates") == {"disabled": True})
            rss0 = s.rss()
            t0 = time.monotonic()
            for i in range(300):  # at 100/s, under the guard's 150 messages/s: each one is screened
                time.sleep(max(0.0, t0 + i / 100 - time.monotonic()))
                viewer.send({**CAMERA, "position": [i, *([-31] * 19_999)]})
            assert wait_for(lambda: refused_note(viewer))  # frames are screened in order: the 300 were
            grown = s.rss() - rss0
            assert grown < 40e6, f"the UI grew by {grown / 1e6:.1f} MB"
            log = s.log()
            assert "ViewerCameraMessage refused: position must be 3 finite numbers" in log
            assert "0, 0, 0, 0, 0, 0, 0, 0" not in log and len(log) < 100_000
            assert "messages/s" not in log  # none was dropped by the rate limit before it was screened
        finally:
            viewer.close()
