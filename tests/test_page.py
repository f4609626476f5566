"""The page as served (``app/page.py``): viser's index.html gets the page's script, nothing else changes; a
scale outside its range is refused by name. (That the script takes effect in a browser: ``test_browser.py``.)"""

from __future__ import annotations

import gzip
import http
import json

import pytest
from websockets.datastructures import Headers
from websockets.http11 import Response

from wvc_demo.main import _parse
from wvc_demo.page import GOVERNOR_ARGS, MARK, PAGE_JS, SCALE_RANGE, SOFTWARE_RENDERERS, IndexPage, script

HTML = b"<!doctype html><html><head><title>viser</title></head><body></body></html>"


def _served(tag: bytes) -> tuple[dict, str]:
    """The ``window.__wvcConfig`` a served script tag sets, and the script that follows it."""
    text = tag.decode()
    assert text.startswith("<script>window.__wvcConfig = ") and text.endswith("</script>")
    head, _, js = text.removeprefix("<script>window.__wvcConfig = ").removesuffix("</script>").partition(";\n")
    return json.loads(head), js


def _response(body: bytes, kind: str, zipped: bool) -> Response:
    payload = gzip.compress(body) if zipped else body
    headers = {"Content-Type": kind, "Content-Length": str(len(payload))}
    if zipped:
        headers["Content-Encoding"] = "gzip"
    return Response(http.HTTPStatus.OK, "OK", Headers(**headers), payload)


@pytest.mark.parametrize("zipped", [False, True])
def test_index_html_gets_the_script_first_in_its_head(zipped):
    out = IndexPage(0.5)(_response(HTML, "text/html; charset=utf-8", zipped))
    body = gzip.decompress(out.body) if zipped else out.body
    tag = script(0.5).encode()
    assert body == HTML.replace(b"<head>", b"<head>" + tag)
    assert out.headers.get_all("Content-Length") == [str(len(out.body))]
    assert (out.headers.get("Content-Encoding") == "gzip") is zipped
    cfg, js = _served(tag)
    assert cfg["scale"] == 0.5 and cfg["governor"] == list(GOVERNOR_ARGS) and cfg["mark"] == list(MARK)
    assert cfg["softwareRenderers"] == SOFTWARE_RENDERERS and cfg["pollMs"] > 0 and cfg["pollTries"] > 0
    assert js == PAGE_JS and "cfg.scale * (window.devicePixelRatio" in js  # the shipped file, as it is


def test_other_files_and_errors_pass_unchanged_and_full_scale_sets_no_render_scale():
    js = _response(b"console.log(1)", "application/javascript", True)
    assert IndexPage(0.5)(js) is js
    full = IndexPage(1.0)(_response(HTML, "text/html; charset=utf-8", False)).body
    cfg, _ = _served(full[full.index(b"<script>") : full.index(b"</script>") + len(b"</script>")])
    assert cfg["scale"] is None  # at full scale the render-scale part does nothing (the background fix runs)
    missing = Response(http.HTTPStatus.NOT_FOUND, "NOT FOUND", Headers(), b"")
    assert IndexPage(0.5)(missing) is missing
    assert IndexPage(0.5)(None) is None


@pytest.mark.parametrize("bad", [0.0, SCALE_RANGE[0] / 2, 1.5])
def test_a_scale_out_of_range_is_refused_by_name(bad, capsys):
    with pytest.raises(ValueError, match=r"software_render_scale must be in \[0.25, 1\]"):
        script(bad)
    with pytest.raises(SystemExit) as exit_:
        _parse(["--software-render-scale", str(bad)])
    assert exit_.value.code == 2
    assert "--software-render-scale" in capsys.readouterr().err
