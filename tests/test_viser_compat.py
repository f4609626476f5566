"""viser's private parts are reached from one module (``app/viser_compat.py``) and the page's script
(``app/page.js``), and that module refuses a viser it was not written for: ``wvc-demo`` then stops at start with
one line naming the version it needs and what to run, exit status 2, before anything of the demo is loaded."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from wvc_demo import viser_compat

ROOT = Path(__file__).resolve().parents[1]
PRIVATE = re.compile(
    r"\._impl\b|_websock_server|_websock_connection|_broadcast_buffer|_connected_clients|_live_connections"
    r"|_client_state_from_id|_gui_input_handle_from_uuid|_handle_from_transform_controls_name|_queue_update"
    r"|_share_tunnel|_server_thread|generator_cursors|message_from_id|message_counter|atomic_counter"
    r"|_message_producer|_message_consumer|_append_aligned_buffers|viser\.infra|\b_infra\b|viser\._messages"
    r"|from viser import _|__viserMutable|__r3f"
)
"""Names of viser's private parts (Python server and browser client) the demo uses."""


def test_only_the_compat_module_and_the_page_script_name_visers_private_parts():
    files = [*sorted((ROOT / "src").rglob("*.py")), *sorted((ROOT / "app").glob("*.py")), ROOT / "app" / "page.js"]
    touching = {str(f.relative_to(ROOT)) for f in files if PRIVATE.search(f.read_text(encoding="utf-8"))}
    assert touching == {"app/viser_compat.py", "app/page.js"}


def test_a_viser_of_another_version_stops_wvc_demo_at_start_with_one_line_and_status_2(tmp_path):
    code = (
        "import sys, viser\n"
        "viser.__version__ = '1.2.0'\n"
        "sys.argv = ['wvc-demo', '--headless', '--duration', '0.1', '--port', '0']\n"
        "try:\n"
        "    from wvc_demo.main import main\n"
        "    main()\n"
        "finally:\n"  # what of the demo and the library was loaded by then
        "    print(sorted(m for m in sys.modules if m.split('.')[0] in ('wvc_demo', 'wvc_sim')))\n"
    )
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("PYTHONPATH", None)
    run = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120
    )
    need = viser_compat.VISER_VERSION
    assert run.returncode == 2, (run.returncode, run.stdout, run.stderr)
    assert run.stderr.splitlines() == [f"wvc-demo: needs viser {need}, found 1.2.0: run pip install 'viser=={need}'"], (
        run.stderr
    )
    assert run.stdout.splitlines() == ["['wvc_demo']"]  # neither the demo's modules nor the library had loaded


def test_icons_are_read_from_one_open_zip_with_visers_own_text(monkeypatch):
    """``read_icons_once``: the SVG text in viser's icon zip, and no zip opened per icon (viser opened its 5000-icon
    zip for each: 1.7 s of the demo's start)."""
    import zipfile

    import viser
    from viser import _gui_api, _gui_handles, _icons

    from wvc_demo import viser_compat

    icons = [viser.Icon.PLAYER_RECORD, viser.Icon.NOTE, viser.Icon.SCHOOL, viser.Icon.ADJUSTMENTS]
    with zipfile.ZipFile(_icons.ICONS_DIR / "tabler-icons.zip") as z:  # the oracle: the zip itself
        expected = [z.read(f"{i}.svg").decode("utf-8") for i in icons]
    viser_compat.read_icons_once()
    for module in (_icons, _gui_api, _gui_handles):
        module.svg_from_icon.cache_clear()  # so each is read again below (the test's icons may be cached already)
    opened = []
    real = zipfile.ZipFile.__init__
    monkeypatch.setattr(zipfile.ZipFile, "__init__", lambda self, *a, **k: opened.append(a) or real(self, *a, **k))
    for module in (_icons, _gui_api, _gui_handles):
        assert [module.svg_from_icon(i) for i in icons] == expected
    assert opened == []
