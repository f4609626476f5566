"""The stream to each viewer (wvc_demo.stream), counted at the websocket: the bytes a default session sends a
client per second of sim stay under the budget, and a client that stops reading gets frames skipped while what
the server holds for it stays bounded. Counts of bytes and frames only; no wall-clock figure is asserted."""

from __future__ import annotations

import time

import pytest

from tests.browser import running_demo
from tests.viewers import RawViewer, ReadingViewers, StalledViewer, wait_for
from wvc_demo.main import FRAME_HZ, WINDOW_S, Demo
from wvc_demo.stream import MAX_IN_FLIGHT, PING_EVERY_BYTES, PING_EVERY_S
from wvc_demo.viser_compat import LoopOnlyEvent, connection_of, is_loop_only, message_buffers

pytestmark = pytest.mark.slow
BUDGET = 300e3
"""Bytes per second of sim a viewer may be sent at the default settings (issue: <= 300 kB/s)."""


def _delivered(demo: Demo, viewer: RawViewer, cid: int) -> bool:
    """Every message pushed so far went out in a window to ``cid`` (sent, not only taken into a window), and the
    viewer read all that was sent."""
    return demo.stream.delivered(cid) and viewer.counts()[1] == demo.stream.clients[cid].bytes_sent


def test_bytes_per_second_of_sim_at_the_defaults_stay_under_the_budget(tmp_path):
    """90 frames (3 s of sim at 1x) with a full 10 s plot window, each frame delivered before the next is made
    (so none is merged into another and under-counted)."""
    demo = Demo(port=0, recordings_dir=str(tmp_path), rate=10.0)  # fill the plot window quickly, then 1x
    demo.start()
    viewer = None
    try:
        n_full = round(WINDOW_S / demo.runner.snapshot.params.dt)
        assert wait_for(lambda: demo.runner.snapshot.ring_count - demo.runner.snapshot.epoch_start > n_full, 60)
        demo.runner.set_rate(1.0)
        viewer = RawViewer(demo.port, decode=True)
        assert wait_for(lambda: len(demo.stream.clients) == 1)
        cid = next(iter(demo.stream.clients))
        demo.frame()  # the first frame after connecting: the backlog and the whole plot window
        assert wait_for(lambda: _delivered(demo, viewer, cid))
        _, b0 = viewer.counts()
        kinds0 = dict(viewer.by_type)
        s = demo.stream.clients[cid]
        pings0, sent0 = s.pings, s.bytes_sent
        n = 90
        t0 = time.perf_counter()
        for k in range(n):
            demo.frame()
            assert wait_for(lambda: _delivered(demo, viewer, cid))
            time.sleep(max(0.0, t0 + (k + 1) / FRAME_HZ - time.perf_counter()))
        elapsed = time.perf_counter() - t0
        per_s = (viewer.counts()[1] - b0) * FRAME_HZ / n
        kinds = {k: (v - kinds0.get(k, 0)) * FRAME_HZ / n for k, v in viewer.by_type.items()}
        print(
            f"\n[stream] {per_s / 1e3:.1f} kB/s per viewer: "
            + ", ".join(f"{k} {v / 1e3:.1f}" for k, v in kinds.items() if v)
        )
        assert per_s <= BUDGET
        assert kinds["GuiUpdateMessage.data"] > 0 and kinds["SceneNodeUpdateMessage.points"] > 0  # plots, waves
        assert kinds["SetPositionMessage"] > 0  # the tool and the master move
        # a ping per PING_EVERY_BYTES sent or PING_EVERY_S passed, whichever comes first, not one per window
        pings = s.pings - pings0
        assert 1 <= pings <= 1 + (s.bytes_sent - sent0) / PING_EVERY_BYTES + elapsed / PING_EVERY_S
    finally:
        if viewer is not None:
            viewer.close()
        demo.close()


def test_viewers_sent_the_same_window_share_one_encoding_and_decode_it_alike(tmp_path):
    """Two viewers at the same cursor: each frame is encoded once for both (``SharedEncoder``), and each decodes
    the same messages from it, in viser's wire format."""
    demo = Demo(port=0, recordings_dir=str(tmp_path))
    demo.start()
    viewers: list[RawViewer] = []
    try:
        assert wait_for(lambda: demo.runner.snapshot.ring_count > demo.runner.snapshot.epoch_start, 60)
        viewers = [RawViewer(demo.port, decode=True) for _ in range(2)]
        assert wait_for(lambda: len(demo.stream.clients) == 2)
        cids = list(demo.stream.clients)

        def delivered() -> bool:
            return all(_delivered(demo, v, c) for v, c in zip(viewers, cids))

        demo.frame()
        assert wait_for(delivered)
        kinds0 = [dict(v.by_type) for v in viewers]
        enc0, shared0 = demo.stream.encoder.encoded, demo.stream.encoder.shared
        n = 30
        for _ in range(n):  # each frame after the sim stepped: with no new rows a frame has nothing to send
            rows = demo.runner.snapshot.ring_count
            assert wait_for(lambda rows=rows: demo.runner.snapshot.ring_count > rows)
            demo.frame()
            assert wait_for(delivered)
        encoded, shared = demo.stream.encoder.encoded - enc0, demo.stream.encoder.shared - shared0
        # each window (a frame, or a frame's windows when it holds more than viser's window of messages) is
        # encoded once and shared with the other viewer: without sharing, 0 shared and twice the encodings
        assert shared == encoded >= n, (encoded, shared)
        got = [{k: v - k0.get(k, 0) for k, v in viewer.by_type.items()} for viewer, k0 in zip(viewers, kinds0)]
        assert got[0] == got[1] and got[0]["SetPositionMessage"] > 0 and got[0]["GuiUpdateMessage.data"] > 0
    finally:
        for v in viewers:
            v.close()
        demo.close()


def test_the_classrooms_reading_viewers_read_every_frame_each_is_sent(tmp_path):
    """The classroom benchmark's viewers (one thread, plain sockets): each reads all the bytes and frames the
    server sent it, so the kB/s they report is the stream's."""
    demo = Demo(port=0, recordings_dir=str(tmp_path))
    demo.start()
    viewers = None
    try:
        assert wait_for(lambda: demo.runner.snapshot.ring_count > demo.runner.snapshot.epoch_start, 60)
        viewers = ReadingViewers(demo.port, 3)
        assert wait_for(lambda: len(demo.stream.clients) == 3)

        def delivered() -> bool:
            sent = sorted((s.windows, s.bytes_sent) for s in demo.stream.clients.values())
            return all(demo.stream.delivered(c) for c in list(demo.stream.clients)) and sorted(viewers.counts()) == sent

        for _ in range(30):  # each frame after the sim stepped: with no new rows a frame has nothing to send
            rows = demo.runner.snapshot.ring_count
            assert wait_for(lambda rows=rows: demo.runner.snapshot.ring_count > rows)
            demo.frame()
            assert wait_for(delivered)
        assert min(frames for frames, _ in viewers.counts()) >= 30
    finally:
        if viewers is not None:
            viewers.close()
        demo.close()


def test_a_client_that_stops_reading_gets_frames_skipped_and_a_bounded_queue(tmp_path):
    with running_demo(str(tmp_path)) as demo:
        stalled = StalledViewer(demo.port)
        reader = None
        try:
            assert wait_for(lambda: len(demo.stream.clients) == 1)
            sid = next(iter(demo.stream.clients))
            reader = RawViewer(demo.port)
            assert wait_for(lambda: len(demo.stream.clients) == 2)
            s = demo.stream.clients[sid]
            f0 = demo.stream.frames
            assert wait_for(lambda: demo.stream.frames >= f0 + 30 and s.held_since is not None, 30)
            windows, sent = s.windows, s.bytes_sent
            f1, (r1, _) = demo.stream.frames, reader.counts()
            assert wait_for(lambda: demo.stream.frames >= f1 + 90, 30)
            assert (s.windows, s.bytes_sent) == (windows, sent)  # no frame went to it ...
            assert demo.stream.skipped(sid) >= 90  # ... all were skipped
            assert s.queued <= MAX_IN_FLIGHT + s.max_window  # what it holds unacknowledged, bounded
            transport = connection_of(demo.server, sid).transport
            assert transport.get_write_buffer_size() <= s.queued
            assert reader.counts()[0] - r1 >= 15  # the other viewer kept getting frames
            buffers = message_buffers(demo.server)
            assert len(buffers) == 3 and all(is_loop_only(b) for b in buffers)  # broadcast + one per client
        finally:
            stalled.close()
            if reader is not None:
                reader.close()


def test_a_buffer_event_is_set_only_on_the_loop_thread():
    """viser's push() also sets its buffer's asyncio event from the publisher's thread (racing the loop's
    waiters: it crashed the publisher with 30 viewers); off the loop's thread that set does nothing."""
    import threading

    off, on = LoopOnlyEvent(loop_thread=-1), LoopOnlyEvent(loop_thread=threading.get_ident())
    off.set()
    on.set()
    assert not off.is_set() and on.is_set()
