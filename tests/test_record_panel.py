"""The Record panel against what a recordings folder may hold (issue 24): any entry, even a broken symlink, leaves
the listing and the publisher's frame going; a file deleted while recording is said lost, not "saved"."""

from __future__ import annotations

from types import SimpleNamespace

from wvc_demo.record import listing

from .browser import wait_for


class Told:
    """A client that keeps its notifications (title, body)."""

    def __init__(self):
        self.said: list[tuple[str, str]] = []

    def add_notification(self, title, body, **_):
        self.said.append((title, body))


def test_the_listing_survives_any_entry(tmp_path):
    (tmp_path / "good.rrd").write_bytes(b"RRF2")
    (tmp_path / "dangling.rrd").symlink_to(tmp_path / "gone.rrd")  # a broken symlink
    (tmp_path / "folder.rrd").mkdir()
    (tmp_path / "loop.rrd").symlink_to(tmp_path / "loop.rrd")  # a symlink to itself
    assert [f.name for f, _ in listing(tmp_path)] == ["good.rrd"]
    assert listing(tmp_path / "missing") == []


def test_a_broken_symlink_in_the_folder_leaves_the_frame_and_the_unstable_notice_going(demo):
    panel = demo.ui.record
    (panel.folder / "dangling.rrd").symlink_to(panel.folder / "gone.rrd")
    try:
        panel._recent_at = 0.0
        panel.refresh([])  # raised FileNotFoundError on every frame: the frame's later parts never ran
        frames = demo._frame
        assert wait_for(lambda: demo._frame > frames + 3)
        assert not demo.errors, demo.errors
    finally:
        (panel.folder / "dangling.rrd").unlink()


def test_a_recording_deleted_while_recording_is_said_lost(demo):
    panel, client = demo.ui.record, Told()
    event = SimpleNamespace(client=client)
    panel.name.value = "to-be-deleted"
    panel._on_click(event)  # Record
    rec = panel.recorder
    assert wait_for(lambda: rec.rows_written > 100)
    rec.path.unlink()
    panel._on_click(event)  # Stop
    title, body = client.said[-1]
    assert title == "Recording lost" and "removed while recording" in body, client.said
