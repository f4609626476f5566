"""``wvc-demo``: serve the live session (or run it headless), publish scene, plots and panel from one thread.

The 1 kHz sim runs in a child process (``wvc_sim.realtime.process_runner``: no UI thread can hold its GIL), its signal
ring in shared memory. Here: viser's own server thread and callback pool; the publisher (the main thread),
which reads the runner's snapshot and ring buffer and pushes one ``server.atomic()`` frame at 30 Hz (each plot
at 10 Hz, text at 5 Hz; what a frame sends and how a slow viewer is served: ``docs/live-page.md``); and,
while recording, the recorder, one more reader of ``runner.ring`` and ``runner.log``.
``--in-process`` runs the sim as a thread of this process instead (``wvc_sim.realtime.Runner``).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import logging
import math
import signal
import socket
import sys
import time
from collections.abc import Callable

try:  # first: viser's version is checked at this import, before anything of the demo is loaded or started
    from . import viser_compat
except ImportError as e:
    if getattr(e, "viser_found", None) is None:
        raise
    print(f"wvc-demo: {e}", file=sys.stderr)  # one line, not a traceback
    raise SystemExit(2) from None

import numpy as np
import viser

from wvc_sim.explain import explain
from wvc_sim.inputs import check_files
from wvc_sim.lessons import load_lesson
from wvc_sim.params import STRUCTURES, ParamError, Params, parse_overrides
from wvc_sim.presets import load_preset, preset_names
from wvc_sim.realtime import GHOST_INDEX, GHOST_SLOT, RATE_RANGE, Runner, read_with_ghosts, set_ghosts_command
from wvc_sim.realtime.bridge import DevicePort
from wvc_sim.realtime.process_runner import ProcessRunner
from wvc_sim.recording import RecordingError
from wvc_sim.signals import INDEX

from .compare import COLORS, SHORT, Scores
from .flags import MAX_CLIENTS_RANGE, FlagError, Parser, PortBusy, check_port, check_udp_port
from .flags import check as check_flags
from .guard import MAX_CLIENTS, MAX_PER_ADDRESS, Guard
from .lesson import LAYOUTS
from .notices import Notices
from .page import SCALE_RANGE, SOFTWARE_RENDER_SCALE
from .plots import BUCKETS, GHOST_COLS, MAIN_COLS, PlotWindow
from .scene import Scene
from .stream import Stream
from .ui import Ui, panel_label

DEFAULT = Params(structure="wvc", k_p=0.5, k_f=2.0)
"""The paper's set-up, scaled WVC (k_p, k_f) = (0.5, 2), scripted sinusoid f_h = sin(t)."""
FRAME_HZ = 30.0
PLOT_GROUPS = (("energy", "position"), ("velocity", "gains"), ("force",))
"""The plots each frame refreshes, in turn: every plot at FRAME_HZ / 3 = 10 Hz, the bytes spread over frames."""
TEXT_EVERY = 6  # frames
WINDOW_S = 10.0
RESTARTS = 3
"""Sim child deaths survived (restarted from the last parameters) before the demo gives up."""

log = logging.getLogger("wvc_demo")


def finite_rows(rows: np.ndarray) -> np.ndarray:
    """Drop rows holding a non-finite value (a diverging step), so no NaN or inf reaches a browser."""
    return rows[np.isfinite(rows).all(axis=1)]


def divergence_message(snap, row) -> str:
    """Why the run stopped (``explain.explain``: the words come from the library) and what to do."""
    e_ch = row[INDEX["E_ch"]] if row is not None else 0.0
    why = explain(snap.params, snap.diverged, e_ch, snap.energy)
    return f"{why} The simulation paused itself; press Reset to recover."


class SimDied(RuntimeError):
    """The sim child died more often than the demo restarts it."""


class Demo:
    """One live session: runner + viser server + scene + panel + plots, and the publisher loop."""

    def __init__(
        self,
        params: Params = DEFAULT,
        host: str = "127.0.0.1",
        port: int = 8080,
        rate: float = 1.0,
        max_steps: int | None = None,
        recordings_dir: str = "recordings",
        in_process: bool = False,
        guard: Guard | None = None,
        layout: str = "default",
        device_port: int | None = None,
    ):
        check_port(host, port)
        self.guard = guard or Guard(host)
        device = None
        if device_port is not None:  # the presenter's token asked of a device wherever it is asked of a page
            check_udp_port(host, device_port)
            device = DevicePort(host, device_port, self.guard.token)
        runner_type = Runner if in_process else ProcessRunner
        self.runner = runner_type(params, rate=rate, max_steps=max_steps, device=device)
        # viser prints its banner (its plain URL: a viewer's, beyond loopback) even with verbose=False; main() prints
        # the demo's own URLs, the presenter's first.
        with self.guard.serving(), contextlib.redirect_stdout(io.StringIO()):
            self.server = viser.ViserServer(host=host, port=port, verbose=False)
        if port and self.server.get_port() != port:  # taken between the check and the bind
            self.server.stop()
            raise PortBusy(f"--port={port} refused: port {port} on {host} is busy: stop the other server, or --port 0")
        self.guard.attach(self.server)
        self.server.gui.set_panel_label(panel_label(params.structure))  # Ui.sync follows a new structure
        viser_compat.read_icons_once()  # 1.7 s of the start otherwise
        self.stream = Stream(self.server)
        self.scene = Scene(self.server)
        self.ui = Ui(self.server, self.runner, self.scene, recordings_dir, self.guard, layout)
        self.notices = Notices()  # the lasting ones, taken down at each lesson step and once a run is reset
        self.ui.lesson.on_step = self.notices.clear
        self.server.on_client_disconnect(self.notices.forget)
        self.restarts = 0
        self.errors: dict[str, int] = {}  # publisher exceptions by message (each logged once)
        self.scores = Scores()
        self.window = PlotWindow(MAIN_COLS, GHOST_COLS)
        self.scene.add_ghosts(STRUCTURES, COLORS, SHORT)
        self._ghost_xs: dict[str, float] = {}
        self._ghosts_seen: tuple[str, ...] = ()
        self._score_pos = 0
        self._epoch = 0
        self._frame = 0
        self._notified: str | None = None
        self._device_fault: str | None = None
        self.last_frame_wall = 0.0
        self.server.on_client_connect(self._on_connect)

    @property
    def port(self) -> int:
        return self.server.get_port()

    def _on_connect(self, client: viser.ClientHandle) -> None:
        snap = self.runner.snapshot
        if snap.diverged:
            self.notices.show(
                client,
                "Unstable: the simulation paused itself",
                divergence_message(snap, snap.row),
                color="red",
                with_close_button=True,
            )

    def publish(self, until: Callable[[], bool]) -> None:
        """Frames at FRAME_HZ on absolute deadlines until ``until()`` is true. A frame that raises is logged
        (once per message) and the next one is tried: the publisher never takes the server down. A sim child
        that died is announced and restarted (``recover``) before ``until`` is asked."""
        period = 1.0 / FRAME_HZ
        t0 = time.perf_counter()
        k = 0
        while True:
            if self.runner.died is not None:
                self.recover()
            if until():
                break
            try:
                self.frame()
            except Exception as e:
                key = f"{type(e).__name__}: {e}"
                if key not in self.errors:
                    log.exception("publisher frame failed (the demo keeps serving)")
                self.errors[key] = self.errors.get(key, 0) + 1
            k += 1
            wait = t0 + k * period - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            else:
                t0, k = time.perf_counter(), 0

    def frame(self) -> None:
        snap = self.runner.snapshot
        self.ui.lesson.tick(snap)
        active = tuple(s for s, _ in snap.ghosts)
        clients = self.server.get_clients()  # drawn for the pages viser counts: with none, the bookkeeping alone
        text_due = self._frame % TEXT_EVERY == 0 or (bool(clients) and snap.params is not self.ui.shown)
        if text_due:  # the indicators follow a change at once
            self._score(snap, active)
        row = self._draw(snap, active, text_due) if clients else None
        if snap.diverged and self._notified != snap.diverged and clients:
            body = divergence_message(snap, row)
            for client in clients.values():
                self.notices.show(client, "Unstable: the simulation paused itself", body, color="red")
        elif self._notified and not snap.diverged:  # reset: its "press Reset" is done with
            self.notices.clear()
        self._notified = snap.diverged
        fault = snap.device.fault if snap.device is not None else None
        if fault and fault != self._device_fault:
            for client in clients.values():
                self.notices.show(
                    client,
                    "Master device lost: the session paused",
                    f"{fault[:1].upper()}{fault[1:]}. Its force was ramped to 0; the model operator drives the master "
                    "until a device sends again. Press Resume to go on.",
                    color="yellow",
                    with_close_button=True,
                )
        self._device_fault = fault
        self._frame += 1
        self.last_frame_wall = time.perf_counter()

    def _draw(self, snap, active: tuple[str, ...], text_due: bool) -> np.ndarray | None:
        """One frame of the scene, the plots, the widgets and the texts, in one message batch (``Stream.frame``).
        Returns the newest finite signal row (None before the first)."""
        p = snap.params
        ring, gring = self.runner.ring, self.runner.ghost_ring
        recent, _ = ring.read(max(snap.epoch_start, snap.ring_count - max(p.n_fwd, p.n_back) - 1), snap.ring_count)
        recent = finite_rows(recent)
        row = recent[-1] if recent.shape[0] else None
        self._ghost_xs = {s: x for s, x in self._ghost_xs.items() if s in active}
        if active and snap.ring_count > snap.epoch_start:  # the ghost tools: their newest finite position
            last = gring.read(snap.ring_count - 1, snap.ring_count)[0]
            values = last[-1].tolist() if last.shape[0] else []
            for s in active:
                x = values[GHOST_SLOT[s] + GHOST_INDEX["x_s"]] if values else math.nan
                if math.isfinite(x):
                    self._ghost_xs[s] = x
        dragging = time.monotonic() - self.ui.drag_time < 0.5
        with self.stream.frame():
            self.ui.sync(p)
            self.ui.compare.sync(snap)
            if row is not None:
                self.scene.update(snap, recent, None if dragging else p.hand_x)
            self.scene.update_ghosts(self._ghost_xs)
            n = round(WINDOW_S / p.dt)
            a, b = max(snap.epoch_start, snap.ring_count - n), snap.ring_count
            t, main, ghost = self.window.update(ring, gring, a, b, -(-n // BUCKETS))
            which = PLOT_GROUPS[self._frame % len(PLOT_GROUPS)]
            self.ui.plots.update(t, main, ghost, p, active, COLORS, SHORT, which)
            if text_due:
                self.ui.compare.refresh(self.scores, snap)
                self.ui.refresh(snap, row, self.scores.main.scaling_energy)
                self.ui.plots.set_readout(self.scores.main, self.runner.stats())
                self.ui.record.refresh(self.server.get_clients().values())
        return row

    def recover(self) -> None:
        """The sim child died: tell every page at once, close the recording, restart the sim from its last
        parameters, rate and ghosts (``SimDied`` after ``RESTARTS`` deaths)."""
        r = self.runner
        why, snap = r.died, r.snapshot
        rec = self.ui.record.recorder
        was_recording = rec is not None and rec.recording
        self.ui.record.stop()
        closed = "and is complete" if rec is not None and rec.error is None else f"({rec.error if rec else ''})"
        saved = f" The recording {rec.path} was closed {closed}." if was_recording else ""
        self.restarts += 1
        give_up = self.restarts > RESTARTS
        body = f"The 1 kHz simulation process {why}.{saved} " + (
            f"It died {self.restarts} times: the demo stops."
            if give_up
            else "Restarting it from the last parameters that ran."
        )
        log.error(body)
        for client in self.server.get_clients().values():
            client.add_notification("Simulation process died", body, color="red", with_close_button=True)
        self.ui.status.content = f"⛔ **{body}**"
        self.server.flush()
        if give_up:
            raise SimDied(body)
        # an error's cause may be the last change: back to what last ran (a killed child's is its last snapshot)
        r.restart(r.good_params or snap.params, r.good_rate or snap.rate, snap.ghosts)
        self._score_pos = self._epoch = 0
        self.scores.reset()
        self.window = PlotWindow(MAIN_COLS, GHOST_COLS)
        self._notified = None
        for client in self.server.get_clients().values():
            client.add_notification(
                "Simulation restarted", "Running again from the last parameters.", auto_close_seconds=6.0, color="green"
            )

    def _score(self, snap, active: tuple[str, ...]) -> None:
        """Feed the scores every ring row since the last call (at the text rate: a call's cost is mostly per call,
        not per row, so fewer calls with more rows each cost less)."""
        if snap.epoch_start != self._epoch:
            self._epoch, self._score_pos = snap.epoch_start, snap.epoch_start
            self.scores.reset()
        r = self.runner
        new, gnew, start = read_with_ghosts(
            r.ring, r.ghost_ring, max(self._score_pos, snap.epoch_start), snap.ring_count
        )
        self._score_pos = start + new.shape[0]
        for s in set(active) - set(self._ghosts_seen):  # (re-)added: scored from now on
            self.scores.ghosts[s].reset()
        self._ghosts_seen = active
        self.scores.update(new, gnew, snap.params, active)

    def start(self) -> None:
        self.runner.start()

    def close(self) -> None:
        """Stop the sim first (after the inputs that arrived), then the recorder (so it keeps every step up to the
        stop), then the server."""
        self.ui.close()
        self.runner.stop()
        self.ui.analysis.close()
        try:
            self.ui.record.stop()
        finally:
            self.server.stop()
            self.runner.close()


def _parse(argv: list[str] | None) -> argparse.Namespace:
    ap = Parser(prog="wvc-demo", description=__doc__.splitlines()[0])
    _session_flags(ap)
    _serving_flags(ap)
    _lesson_flags(ap)
    args = ap.parse_args(argv)
    if args.headless and args.duration is None and not args.lesson:
        ap.error("--headless needs --duration (or --lesson: then the lesson's length)")
    try:  # each flag's range, before anything starts
        check_flags(args)
    except FlagError as e:
        ap.error(str(e))
    return args


def _session_flags(ap: argparse.ArgumentParser) -> None:
    """Where and how the session runs: address, length, rate, set-up, recording, ghosts."""
    ap.add_argument("--host", default="127.0.0.1", help="interface to bind (default loopback only)")
    ap.add_argument("--port", default=8080, help="port, 0..65535 (0: any free port; a busy port is an error)")
    ap.add_argument("--headless", action="store_true", help="no browser needed: run, publish, write stats, exit")
    ap.add_argument("--duration", default=None, help="stop after this many sim seconds (> 0)")
    ap.add_argument("--stats-json", default=None, help="write pacing statistics here at exit")
    ap.add_argument("--rate", default=1.0, help="real-time factor at start ({:g}..{:g})".format(*RATE_RANGE))
    ap.add_argument(
        "--preset",
        metavar="NAME|FILE.toml",
        help=f"start from a shipped preset ({', '.join(preset_names())}) or a TOML file, as wvc-sim --preset",
    )
    ap.add_argument(
        "--set",
        nargs="+",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override parameters, as wvc-sim --set (--set a=1 b=2, or --set a=1 --set b=2)",
    )
    ap.add_argument("--in-process", action="store_true", help="run the 1 kHz sim as a thread of this process")
    ap.add_argument("--record", metavar="FILE.rrd", help="record the session (rerun) from the start to the stop")
    ap.add_argument(
        "--device-port",
        default=None,
        metavar="PORT",
        help="listen for a master haptic device on this UDP port, on --host (docs/device.md; 0: any free port)",
    )
    ap.add_argument(
        "--ghosts",
        default="",
        metavar="S1,S2|all",
        help="start with these ghost lanes (structures side by side; 'all' = every structure)",
    )


def _serving_flags(ap: argparse.ArgumentParser) -> None:
    """What the server keeps and allows: folders, the presenter token, connections, the render scale."""
    ap.add_argument(
        "--recordings-dir", default="recordings", help="folder of the UI's recordings (default ./recordings)"
    )
    ap.add_argument(
        "--traces-dir",
        default=None,
        help="folder whose .csv delay/operator traces the UI may pick by name (default: shipped traces only)",
    )
    ap.add_argument(
        "--require-token",
        action="store_true",
        help="a presenter URL with a token and watch-only viewers on loopback too (a shared machine's loopback is "
        "not private: every local user reaches it); beyond loopback always",
    )
    ap.add_argument(
        "--max-clients",
        default=MAX_CLIENTS,
        help="connections at once ({}..{}; default {}); with a presenter token one of them is kept for the presenter, "
        "and one address holds at most {} viewers".format(*MAX_CLIENTS_RANGE, MAX_CLIENTS, MAX_PER_ADDRESS),
    )
    ap.add_argument(
        "--software-render-scale",
        default=SOFTWARE_RENDER_SCALE,
        metavar="S",
        help=f"3-D view's render scale in a browser without a GPU ({SCALE_RANGE[0]:g}..1; 1: full resolution; "
        f"default {SOFTWARE_RENDER_SCALE:g})",
    )


def _lesson_flags(ap: argparse.ArgumentParser) -> None:
    """A lesson, its layout and its pace without a presenter."""
    ap.add_argument(
        "--lesson",
        metavar="NAME|FILE.toml",
        help="load this lesson (shipped name or TOML file): it waits at step 1, paused, for the presenter's Start "
        "(--headless: it runs at once)",
    )
    ap.add_argument(
        "--layout",
        choices=LAYOUTS,
        default=LAYOUTS[0],
        help="presenter: the lesson's caption in a narrow panel left of the 3-D view and the panel's folders closed, "
        "so caption, scene and a plot fit a 1280x720 projector",
    )
    ap.add_argument(
        "--next-after",
        default=8.0,
        metavar="S",
        help="--headless --lesson: hold each Next step this many sim seconds (no presenter; default 8)",
    )


def guard_from(args: argparse.Namespace) -> Guard:
    """The guard the checked flags ask for (``--require-token``: a token on loopback too)."""
    return Guard(
        args.host,
        token=True if args.require_token else None,
        max_clients=args.max_clients,
        traces_dir=args.traces_dir,
        software_render_scale=args.software_render_scale,
    )


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    try:
        preset = load_preset(args.preset) if args.preset else {}
        params = check_files(DEFAULT.replace(**{**preset, **parse_overrides([kv for g in args.set for kv in g])}))
    except (ParamError, TypeError) as e:
        print(f"wvc-demo: error: {e}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.WARNING, format="wvc-demo: %(name)s: %(message)s", stream=sys.stderr)
    logging.getLogger("wvc_demo").setLevel(logging.INFO)  # connections and refusals (app/guard.py)
    lesson = None
    if args.lesson:
        try:
            lesson = load_lesson(args.lesson)
        except ParamError as e:
            print(f"wvc-demo: --lesson refused: {e}", file=sys.stderr)
            return 2
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # run the finally below, as Ctrl-C does
    max_steps = max(1, round(args.duration / params.dt)) if args.duration is not None else None
    guard = guard_from(args)
    try:
        demo = Demo(
            params,
            args.host,
            args.port,
            args.rate,
            max_steps,
            args.recordings_dir,
            args.in_process,
            guard,
            args.layout,
            args.device_port,
        )
    except PortBusy as e:
        print(f"wvc-demo: error: {e}", file=sys.stderr)
        return 2
    if args.record:
        try:
            rec = demo.ui.record.start(path=args.record)
        except (ParamError, RecordingError) as e:
            print(f"wvc-demo: --record refused: {e}", file=sys.stderr)
            demo.close()
            return 2
        print(f"wvc-demo: recording to {rec.path}", flush=True)
    if args.ghost_names:  # checked by check_flags
        try:
            demo.runner.submit(set_ghosts_command(args.ghost_names))
        except ParamError as e:
            print(f"wvc-demo: --ghosts refused: {e}", file=sys.stderr)
            demo.close()
            return 2
    code = 0
    if lesson is not None:
        if args.headless:  # nobody presents: the lesson runs at once
            demo.ui.lesson.start(args.lesson, args.next_after)
        else:  # step 1's set-up, paused at t = 0, until the presenter's Start
            demo.ui.lesson.prepare(args.lesson)
    sim_s = args.duration
    if sim_s is None and args.headless:  # the lesson's length (a diverged Next step advances at once)
        sim_s = lesson.sim_seconds(args.next_after)
    try:
        shown = socket.gethostname() if args.host in ("0.0.0.0", "::") else args.host
        presenter, viewer = guard.urls(shown, demo.port)
        if viewer is None:  # no token (loopback without --require-token): every page of this machine presents
            print(f"wvc-demo: serving http://{args.host}:{demo.port}/", flush=True)
        else:  # the presenter's URL first: the one to open at the lectern
            print(f"wvc-demo: presenter (controls): {presenter}", flush=True)
            print(f"wvc-demo: viewers (watch only): {viewer}", flush=True)
            print(f"wvc-demo: serving on {args.host} port {demo.port}; keep the presenter URL private", flush=True)
        demo.start()  # the page loads meanwhile; returns once the sim is stepping
        dev = demo.runner.snapshot.device
        if dev is not None:
            token = f", its first datagram carrying the token {guard.token}" if guard.token else ""
            print(f"wvc-demo: master device: UDP {args.host} port {dev.port}{token} (docs/device.md)", flush=True)
        t_end = time.monotonic() + (sim_s / args.rate * 1.5 + 5.0 if sim_s is not None else 1e18)
        lesson_over = (lambda: demo.ui.lesson.done) if args.headless and lesson is not None else (lambda: False)
        demo.publish(until=lambda: demo.runner.finished.is_set() or lesson_over() or time.monotonic() > t_end)
    except KeyboardInterrupt:
        pass
    except SimDied as e:
        print(f"wvc-demo: stopped: {e}", file=sys.stderr)
        code = 3
    finally:
        demo.close()
        stats = demo.runner.stats()
        if args.stats_json:
            with open(args.stats_json, "w") as fh:
                json.dump(stats, fh, indent=2)
        print("wvc-demo: " + ", ".join(f"{k}={v:.4g}" for k, v in stats.items()), flush=True)
    return code


if __name__ == "__main__":
    sys.exit(main())
