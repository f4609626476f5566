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
import json
import logging
import signal
import socket
import sys
import time
from collections.abc import Callable

try:  # first: viser's version is checked at this import, before anything of the demo is loaded or started
    from . import viser_compat  # noqa: F401 (imported for its check)
except ImportError as e:
    if getattr(e, "viser_found", None) is None:
        raise
    print(f"wvc-demo: {e}", file=sys.stderr)  # one line, not a traceback
    raise SystemExit(2) from None


from wvc_sim.inputs import check_files
from wvc_sim.lessons import load_lesson
from wvc_sim.params import ParamError, Params, parse_overrides
from wvc_sim.presets import load_preset, preset_names
from wvc_sim.realtime import RATE_RANGE, Runner, set_ghosts_command
from wvc_sim.realtime.bridge import DevicePort
from wvc_sim.realtime.process_runner import ProcessRunner
from wvc_sim.recording import RecordingError

from .flags import MAX_CLIENTS_RANGE, FlagError, Parser, PortBusy, check_port, check_udp_port
from .flags import check as check_flags
from .guard import MAX_CLIENTS, MAX_PER_ADDRESS, Guard
from .lab import GRACE_S, MAX_SESSIONS, Lab
from .lesson import LAYOUTS
from .page import SCALE_RANGE, SOFTWARE_RENDER_SCALE
from .stream import Stream
from .ui import panel_label
from .view import FRAME_HZ, WINDOW_S, View, divergence_message, guarded, paced

__all__ = ["DEFAULT", "FRAME_HZ", "RESTARTS", "WINDOW_S", "Demo", "SimDied", "divergence_message", "main"]

DEFAULT = Params(structure="wvc", k_p=0.5, k_f=2.0)
"""The paper's set-up, scaled WVC (k_p, k_f) = (0.5, 2), scripted sinusoid f_h = sin(t)."""
RESTARTS = 3
"""Sim child deaths survived (restarted from the last parameters) before the demo gives up."""

log = logging.getLogger("wvc_demo")


class SimDied(RuntimeError):
    """The sim child died more often than the demo restarts it."""


class Demo(View):
    """The shared session: runner + viser server + one ``View`` on the server's scene and panel (every page sees
    it; the guard decides who controls), and the publisher loop."""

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
        runner = runner_type(params, rate=rate, max_steps=max_steps, device=device)
        server = self.guard.build_server(host, port)
        server.gui.set_panel_label(panel_label(params.structure))  # Ui.sync follows a new structure
        super().__init__(server, server, runner, Stream(server), server.get_clients, recordings_dir, self.guard, layout)
        self.restarts = 0
        self.errors: dict[str, int] = {}  # publisher exceptions by message (each logged once)
        server.on_client_disconnect(self.notices.forget)
        server.on_client_connect(self.greet)

    @property
    def port(self) -> int:
        return self.server.get_port()

    def publish(self, until: Callable[[], bool]) -> None:
        """Frames at FRAME_HZ (``paced``) until ``until()`` is true. A frame that raises is logged (once per message)
        and the next one is tried (``guarded``). A sim child that died is announced and restarted (``recover``)
        before ``until`` is asked."""

        def step() -> bool:
            if self.runner.died is not None:
                self.recover()
            if until():
                return False
            guarded(self.frame, self.errors, "publisher frame failed (the demo keeps serving)")
            return True

        paced(FRAME_HZ, step)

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
        self.restarted()
        for client in self.server.get_clients().values():
            client.add_notification(
                "Simulation restarted", "Running again from the last parameters.", auto_close_seconds=6.0, color="green"
            )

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
    ap.add_argument(
        "--stats-json", default=None, help="write pacing statistics here at exit (--lab: every second, too)"
    )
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
        "--max-per-address",
        default=MAX_PER_ADDRESS,
        help=f"viewers (a lab's students) at once from one address (1..1000; default {MAX_PER_ADDRESS})",
    )
    ap.add_argument(
        "--lab",
        action="store_true",
        help="a lab: every page gets a session of its own (its own parameters, plots, lesson, recordings) and the "
        "presenter a Class tab of them all (docs/teaching.md)",
    )
    ap.add_argument(
        "--max-sessions",
        default=MAX_SESSIONS,
        help=f"--lab: sessions at once (1..1000; default {MAX_SESSIONS}); one more page is told the lab is full",
    )
    ap.add_argument(
        "--session-grace",
        default=GRACE_S,
        metavar="S",
        help=f"--lab: a closed page's session is kept this many seconds for a reload, then freed (default {GRACE_S:g})",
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
        max_per_address=args.max_per_address,
        lab=args.lab,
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
    if args.lab:
        return run_lab(args, params, guard_from(args))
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
        print_urls(guard, args.host, demo.port)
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


def print_urls(guard: Guard, host: str, port: int, who: tuple[str, str] = ("controls", "watch only")) -> None:
    """The addresses to open: the presenter's first (the one to keep private), then everyone else's."""
    shown = socket.gethostname() if host in ("0.0.0.0", "::") else host
    presenter, viewer = guard.urls(shown, port)
    if viewer is None:  # no token (loopback without --require-token): every page of this machine presents
        print(f"wvc-demo: serving http://{host}:{port}/", flush=True)
    else:
        print(f"wvc-demo: presenter ({who[0]}): {presenter}", flush=True)
        print(f"wvc-demo: viewers ({who[1]}): {viewer}", flush=True)
        print(f"wvc-demo: serving on {host} port {port}; keep the presenter URL private", flush=True)


def run_lab(args: argparse.Namespace, params: Params, guard: Guard) -> int:
    """``wvc-demo --lab``: serve the lab until Ctrl-C (or ``--duration`` seconds of wall time at the real-time
    factor), then print (and ``--stats-json``) the loop's pacing."""
    try:
        lab = Lab(
            params,
            args.host,
            args.port,
            args.rate,
            args.recordings_dir,
            guard,
            args.layout,
            args.max_sessions,
            args.session_grace,
        )
    except PortBusy as e:
        print(f"wvc-demo: error: {e}", file=sys.stderr)
        return 2
    try:
        print_urls(guard, args.host, lab.port, ("the Class tab, and a session", "a session each"))
        print(f"wvc-demo: lab of at most {args.max_sessions} sessions, one per page (docs/teaching.md)", flush=True)
        lab.stats_path = args.stats_json
        lab.start()
        t_end = time.monotonic() + (args.duration / args.rate if args.duration is not None else 1e18)
        lab.publish(until=lambda: time.monotonic() > t_end)
    except KeyboardInterrupt:
        pass
    finally:
        lab.close()
        stats = lab.stats()
        if args.stats_json:
            lab.write_stats(args.stats_json)
        print("wvc-demo: " + ", ".join(f"{k}={v:.4g}" for k, v in stats.items()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
