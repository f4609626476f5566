"""``wvc-sim view``'s page without a browser (``wvc_sim.viewer``): rerun's page, its welcome page hidden and the
viewer's debug console output dropped before any of rerun's scripts run, every other file passed through from
rerun's server, all on loopback and all closed by ``stop``. (The browser test is in test_browser_lesson.py.)"""

from __future__ import annotations

import socket
import urllib.error
import urllib.parse
import urllib.request

import pytest

pytest.importorskip("rerun")

from wvc_sim import Params
from wvc_sim.realtime import replay_session
from wvc_sim.recording import write_recording
from wvc_sim.viewer import PRELUDE, WebViewer


def _get(url: str):
    with urllib.request.urlopen(url, timeout=60) as r:
        return r.status, dict(r.headers.items()), r.read()


def test_the_page_opens_on_the_recording_and_passes_reruns_files_through(tmp_path):
    p = Params()
    rows, _ = replay_session(p, [], 200)
    path = write_recording(tmp_path / "short.rrd", p, [], rows)
    v = WebViewer(path)
    url = v.start()
    try:
        page = urllib.parse.urlsplit(url)
        assert page.hostname == "127.0.0.1" and v.rerun_url is not None
        own = urllib.parse.urlsplit(v.rerun_url)
        assert page.port != own.port  # wvc-sim's page, next to rerun's
        query = urllib.parse.parse_qs(page.query, keep_blank_values=True)
        assert query["url"] == urllib.parse.parse_qs(own.query)["url"]  # the relay serving the file
        assert query["url"][0].startswith("rerun+http://") and query["url"][0].endswith("/relay")
        assert "hide_welcome_screen" in query and query["persist"] == ["0"]
        base = f"{page.scheme}://{page.netloc}"
        status, _, html = _get(url)
        assert status == 200 and b"Rerun" in html
        assert html.index(PRELUDE) < html.index(b"<script", html.index(PRELUDE) + len(PRELUDE))  # before rerun's
        assert html.index(PRELUDE) > html.lower().index(b"<head")
        status, headers, wasm = _get(f"{base}/re_viewer_bg.wasm")
        assert status == 200 and wasm[:4] == b"\0asm" and int(headers["rerun-final-length"]) == len(wasm)
        assert _get(f"{base}/re_viewer.js")[2] == _get(f"http://{own.netloc}/re_viewer.js")[2]
        with pytest.raises(urllib.error.HTTPError) as e:
            _get(f"{base}/no-such-file")
        assert e.value.code == 404
    finally:
        v.stop()
    assert not v.running
    with pytest.raises(OSError), socket.create_connection(("127.0.0.1", page.port), timeout=5):
        pass
    v.stop()  # idempotent
