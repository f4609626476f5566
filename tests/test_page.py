"""The page as served (``app/page.py``): viser's index.html gets the page's script, nothing else changes; a
scale outside its range is refused by name. (That the script takes effect in a browser: ``test_browser.py``.)"""

from __future__ import annotations

import gzip
import http

import pytest
from websockets.datastructures import Headers
from websockets.http11 import Response

from wvc_demo.main import _parse
from wvc_demo.page import SCALE_RANGE, IndexPage, script

HTML = b"<!doctype html><html><head><title>viser</title></head><body></body></html>"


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
    assert b"0.5 * (window.devicePixelRatio" in tag and b'"fixedDpr"' in tag


def test_other_files_and_errors_pass_unchanged_and_full_scale_gets_only_the_background_fix():
    js = _response(b"console.log(1)", "application/javascript", True)
    assert IndexPage(0.5)(js) is js
    full = IndexPage(1.0)(_response(HTML, "text/html; charset=utf-8", False)).body
    assert b"backgroundMaterial" in full and b"fixedDpr" not in full  # at full scale only the background fix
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
