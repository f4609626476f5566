"""``wvc-demo --require-token`` on 127.0.0.1, the command itself (``tests.served``): the token model on loopback."""

from __future__ import annotations

import pytest

from .browser import wait_for
from .served import served
from .wsclient import Client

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
