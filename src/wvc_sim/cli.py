"""`wvc-sim`: one run, every structure compared, the paper's study reproduced, maps, the tuner, benchmarks.

Bad input (unknown key, non-number, NaN/inf, out of range, a missing or unreadable file, an output path that
cannot be written, a run or map that would not fit under --max-memory) is refused with one line naming the key
or file and what is allowed, exit status 2, and nothing written; all of it is checked before a run starts.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

from . import budget, compiler, memory, warmup
from .catalog import RESERVOIRS
from .explain import passivity_note
from .params import (
    FIELDS,
    NOT_IMPLEMENTED,
    RECONSTRUCTED,
    STRUCTURES,
    ParamError,
    Params,
    condition_notes,
    parse_overrides,
)
from .presets import make_params, preset_names
from .simulate import run_streaming
from .stability import E_TOL, VOID, void_tracking
from .structures import LABELS

SUMMARY_KEYS = (
    "steps",
    "diverged",
    "rmse_velocity",
    "rmse_position",
    "rmse_force",
    "rmse_position_now",
    "rmse_force_now",
    "peak_contact_force",
    "E_m_final",
    "E_s_final",
    "channel_energy_final",
    "channel_energy_min",
    "energy_generated",
    "scaling_energy_final",
    "scaling_energy_min",
    "achieved_k_p_mean",
    "achieved_k_p_std",
    "achieved_k_f_mean",
    "achieved_k_f_std",
)
PAPER_B = {"bate2011": 600.0}  # the paper's wave impedance for [36] (section 5.2.4)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own errors: exit 2 with one line, as ours
        self.exit(2, f"wvc-sim: error: {message}\n")


def _summary(p: Params, m: dict) -> dict[str, Any]:
    """One run's figures; a diverged run's tracking figures None (``stability.void_tracking``)."""
    out: dict[str, Any] = {"structure": p.structure, "label": LABELS[p.structure]}
    out["reconstructed"] = p.structure in RECONSTRUCTED
    m = void_tracking(m, m["diverged"])
    for key in SUMMARY_KEYS:
        out[key] = m[key]
    out["diverged_reason"] = m["diverged"]
    out["diverged"] = m["diverged"] is not None
    return out


def _params(args) -> Params:
    over = parse_overrides([kv for group in (args.set or []) for kv in group])
    return make_params(args.preset, over)


def _notes(p: Params) -> None:
    for note in condition_notes(p):
        print(note, file=sys.stderr)


def check_out_file(path: str, flag: str = "--out") -> None:
    """Refuse an output file that cannot be written (a folder, a missing or read-only folder), before any run."""
    f = os.path.abspath(path)
    parent = os.path.dirname(f)
    allowed = "allowed a file in an existing, writable folder"
    if os.path.isdir(f):
        raise ParamError(f"{flag} {path!r} refused: it is a folder; {allowed}")
    if not os.path.isdir(parent):
        raise ParamError(f"{flag} {path!r} refused: folder {parent!r} does not exist; {allowed}")
    if not os.access(parent, os.W_OK) or (os.path.exists(f) and not os.access(f, os.W_OK)):
        raise ParamError(f"{flag} {path!r} refused: not writable; {allowed}")


def prepare_out_dir(path: str, flag: str) -> Path:
    """Create an output folder (and its parents) or refuse it with one line, before any run."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ParamError(
            f"{flag} {path!r} refused: cannot create the folder ({e.strerror}); allowed a writable folder"
        ) from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise ParamError(f"{flag} {path!r} refused: the folder is not writable; allowed a writable folder")
    return out


def cmd_run(args) -> int:
    p = _params(args)
    if args.out:
        check_out_file(args.out)
    memory.check(memory.run_estimate(p, keep=False), args.max_memory, "run")
    _notes(p)
    if args.out:
        with open(args.out, "w") as fh:
            m, _ = run_streaming(p, fh)
    else:
        m, _ = run_streaming(p)
    s = _summary(p, m)
    if s["diverged"]:
        from .impedance import divergence_hint

        hint = divergence_hint(p)
        if hint:
            print(f"note: {hint}", file=sys.stderr)
        measured = passivity_note(p, s["diverged_reason"])
        if measured:
            print(f"note: {measured}", file=sys.stderr)
    if args.json:
        print(json.dumps(s, allow_nan=False, default=_finite))
    else:
        label = s["label"] + (" [reconstructed: see docs/model.md §5]" if s["reconstructed"] else "")
        print(
            f"{label}: {s['steps']} steps of {p.dt * 1e3:g} ms"
            + (f"; DIVERGED: {s['diverged_reason']}" if s["diverged"] else "")
        )
        for key in SUMMARY_KEYS[2:]:
            print(f"  {key:24s} {_fmt(s[key])}")
    return 0


def compare_rows(p: Params, b_given: bool) -> list[dict[str, Any]]:
    rows = []
    for structure in STRUCTURES:
        q = p.replace(structure=structure)
        if structure in PAPER_B and not b_given:
            q = q.replace(b=PAPER_B[structure])
        s = _summary(q, run_streaming(q)[0])
        s["b"] = q.b
        rows.append(s)
    for name, why in NOT_IMPLEMENTED.items():
        rows.append({"structure": name, "label": why, "not_implemented": True})
    return rows


def cmd_compare(args) -> int:
    p = _params(args)
    memory.check(memory.run_estimate(p, keep=False), args.max_memory, "compare")
    _notes(p)
    over_keys = {kv.split("=", 1)[0].strip() for group in (args.set or []) for kv in group}
    rows = compare_rows(p, "b" in over_keys)
    if args.json:
        print(json.dumps(rows, allow_nan=False, default=_finite))
        return 0
    cols = ("rmse_velocity", "rmse_position", "rmse_force", "rmse_position_now", "rmse_force_now")
    cols += ("peak_contact_force", "energy_generated")
    print(f"{'structure':46s} {'b':>6s} {'diverged':>8s} " + " ".join(f"{c:>18s}" for c in cols))
    for r in rows:
        if r.get("not_implemented"):
            print(f"{r['structure']:46s} {r['label']}")
            continue
        print(
            f"{r['label']:46s} {r['b']:6g} {'yes' if r['diverged'] else 'no':>8s} "
            + " ".join(f"{_fmt(r[c]):>18s}" for c in cols)
        )
    print("shifted RMSE: xdot_sd(i) - k_p xdot_m(i-N) [m/s], x_sd(i) - k_p x_m(i-N) [m], f_md(i) - f_s(i-N) [N]")
    print(f"{VOID}: a diverged run has no tracking figures (its peak force and energy are those at its stop)")
    for line in compare_notes(rows):
        print(line)
    return 0


def compare_notes(rows: list[dict[str, Any]]) -> list[str]:
    """What ``compare`` says under its table: why each diverged structure stopped, and which of the others
    generated energy (E_ch < 0; docs/passivity.md)."""
    out = []
    for r in rows:
        if r.get("not_implemented"):
            continue
        g = r["energy_generated"]
        if r["diverged"]:
            out.append(f"unstable: {r['label']}: {r['diverged_reason']}")
        elif g is not None and g > E_TOL:
            within = (
                ", within what its reservoirs allowed"
                if r["structure"] in RESERVOIRS
                else " (it has no reservoir: not passive, judged by growth and the force limit)"
            )
            out.append(f"generated energy: {r['label']}: {g:.3g} J{within}")
    return out


def say(text: str) -> None:
    """A progress line on stderr (``compiler.say_if_cold``)."""
    print(f"wvc-sim: {text}", file=sys.stderr, flush=True)


def cmd_paper(args) -> int:
    from .paper import reproduce
    from .structures import REGISTRY

    out = prepare_out_dir(args.out_dir, "OUT_DIR")
    compiler.say_if_cold(REGISTRY, say)
    for path in reproduce(out):
        print(path)
    return 0


def cmd_bench(args) -> int:
    from .bench import bench_params, measure

    if args.lanes < 1:
        raise ParamError(f"--lanes={args.lanes} refused: allowed a whole number >= 1")
    if args.workers < 1:
        raise ParamError(f"--workers={args.workers} refused: allowed a whole number >= 1")
    if not (math.isfinite(args.batch_seconds) and args.batch_seconds > 0):
        raise ParamError(f"--batch-seconds={args.batch_seconds:g} refused: allowed a number of seconds > 0")
    from .params import check_value

    check_value("duration_s", args.batch_seconds)
    memory.check(memory.batch_estimate([bench_params(args.batch_seconds)], lanes=args.lanes), args.max_memory, "bench")
    r = measure(lanes=args.lanes, batch_seconds=args.batch_seconds, workers=args.workers)
    if args.json:
        print(json.dumps(r))
    else:
        for k, v in r.items():
            print(f"{k:30s} {_fmt(v)}")
    return 0


def cmd_replay(args) -> int:
    over = parse_overrides([kv for group in (args.set or []) for kv in group])
    placeholder = _replay_out(args.out)
    try:
        return _replay(args, over, placeholder)
    except BaseException:
        if placeholder is not None and placeholder.is_file() and placeholder.stat().st_size == 0:
            placeholder.unlink()  # refused or interrupted before the re-run was written: no empty file left
        raise


def _replay_out(out: str | None) -> Path | None:
    """``--out``: a new .rrd in a writable folder, created empty now (so a place that cannot be written, such as
    /proc, is refused before the re-run), or None."""
    if out is None:
        return None
    from .recording.files import RecordingError, prepare

    check_out_file(out)
    if not out.endswith(".rrd"):
        raise ParamError(f"--out {out!r} refused: allowed a new file ending in .rrd")
    try:
        return prepare(Path(out), overwrite=False)
    except RecordingError as e:
        raise ParamError(f"--out {out!r} refused: {e}; allowed a new .rrd file in a writable folder") from None


def _read_recording(file: str):
    """The recording, or a ``ParamError`` line: missing, not a regular file, not an .rrd, not one of ours."""
    from . import recording as recmod

    try:
        return recmod.read_recording(file)
    except ParamError:
        raise
    except (OSError, ValueError, RuntimeError, KeyError, TypeError) as e:
        why = " ".join(str(e).split())[:300]
        raise ParamError(f"cannot read {file!r}: {why}; allowed a .rrd recording of wvc-demo") from None


def _replay(args, over: dict[str, Any], placeholder: Path | None) -> int:
    from . import recording as recmod

    rec = _read_recording(args.file)
    memory.check(memory.replay_estimate(rec.end_step), args.max_memory, "replay")
    orig, new, p_new, ghost_rows = recmod.replay_recording(rec, over or None, ghost_rows=True)
    notes = rec.notes  # placed on the session clock once
    before = recmod.session_figures(rec.initial_params, rec.commands, rec.steps, orig)
    out: dict[str, Any] = {
        "file": str(rec.path),
        "rows": int(rec.steps.size),
        "first_step": rec.first_step,
        "end_step": rec.end_step,
        "sim_seconds": rec.steps.size * rec.dt,
        "commands": len(rec.commands),
        "notes": [
            {
                "step": n.step,
                "sim_time": n.step * rec.dt,
                "run": n.when.run,
                "session_time": n.when.t,
                "kind": n.kind,
                "text": n.text,
            }
            for n in notes
        ],
        "gaps": rec.gaps,
        "footer": rec.has_footer,
        "blueprint": rec.has_blueprint,
        "recorded": before,
    }
    if not over:
        dev = recmod.deviation_by_group(orig, new)
        out["max_abs_deviation"] = dev
        out["reproduces"] = max(dev.values(), default=0.0) <= args.tol
    else:
        out["overrides"] = over
        out["replayed"] = recmod.session_figures(p_new, recmod.override_log(rec.commands, over), rec.steps, new)
    if args.out:
        path = recmod.write_recording(
            placeholder,
            p_new,
            recmod.replay_log(rec, over or None)[1],
            new,
            int(rec.steps[0]) if rec.steps.size else 0,
            info={"replay_of": str(rec.path), "overrides": over},
            ghosts=ghost_rows,
            overwrite=True,  # the placeholder _replay_out made
        )
        out["out"] = str(path)
    if args.json:
        print(json.dumps(out, allow_nan=False, default=_finite))
        return 0 if (over or out["reproduces"]) else 1
    print(
        f"{rec.path}: {out['rows']} rows ({out['sim_seconds']:.3f} s sim, "
        f"steps {out['first_step']}..{out['end_step'] - 1}), "
        f"{out['commands']} commands, gaps {len(rec.gaps)}, footer {'yes' if rec.has_footer else 'NO'}"
    )
    if not over:
        print(
            ("reproduces" if out["reproduces"] else "DOES NOT reproduce")
            + f" the recording (tolerance {args.tol:g}); max abs deviation:"
        )
        for g, d in out["max_abs_deviation"].items():
            print(f"  {g:8s} {d:.3g}")
        for k, v in before.items():
            print(f"  {k:24s} {_fmt(v)}")
    else:
        print(f"{'':24s} {'recorded':>14s} {'replayed':>14s}   ({', '.join(f'{k}={v}' for k, v in over.items())})")
        for k in before:
            print(f"  {k:22s} {_fmt(before[k]):>14s} {_fmt(out['replayed'][k]):>14s}")
    print("shifted RMSE pooled over the epochs between Resets, each with the parameters in effect at its end")
    if notes:
        print("notes, bookmarks and captions, on the session clock (t since the last Reset, as the page showed it):")
    for n in notes:
        line = " ".join(n.text.split())
        print(f"  {n.when.label():24s} {n.kind:9s} {line[:70] + ('…' if len(line) > 70 else '')}")
    if args.out:
        print(f"wrote {out['out']}")
    return 0 if (over or out["reproduces"]) else 1


def check_viewable(path: Path) -> None:
    """What ``view`` serves: a regular .rrd file under the recordings' cap that starts as rerun's files do (rerun's
    viewer reads it itself; ``replay`` checks the rest)."""
    from .userfiles import CAPS, read_head

    allowed = f"an existing .rrd recording of at most {CAPS['recording'] >> 30} GiB"
    if path.suffix != ".rrd":
        raise ParamError(f"cannot view {str(path)!r}: not an .rrd file; allowed {allowed}")
    if read_head(path, 4, "recording", allowed, CAPS["recording"]) != b"RRF2":
        raise ParamError(f"cannot view {str(path)!r}: not a rerun recording (no RRF2 header); allowed {allowed}")


def cmd_view(args) -> int:
    """Serve ``args.file`` in rerun's web viewer on loopback until Ctrl-C (or SIGTERM)."""
    import signal
    import webbrowser

    from .viewer import ViewerError, WebViewer

    path = Path(args.file)
    check_viewable(path)
    viewer = WebViewer(path)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # stop the viewer in the finally below
    try:
        url = viewer.start()
        print(f"wvc-sim: {path} in rerun's web viewer at {url} (loopback only; Ctrl-C stops it)", flush=True)
        if not args.no_open:
            webbrowser.open(url)
        return viewer.wait()
    except ViewerError as e:
        print(f"wvc-sim: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
    finally:
        viewer.stop()


PLOT_TIMEOUT_S = 600.0
"""How long ``wvc-sim map`` waits for its drawing process."""


class MapPlan(NamedTuple):
    """A map's axes and metrics, checked (``_plan_map``)."""

    ax: Any
    ay: Any
    metric_keys: tuple[str, ...]


def cmd_map(args) -> int:
    from . import maps

    over = parse_overrides([kv for group in (args.set or []) for kv in group])
    base = make_params(None, over)
    plan = _plan_map(args, base)  # refused before any thread or process starts
    drawing = maps.plotting_process()  # imports matplotlib on the other core meanwhile
    try:
        return _map(args, base, plan, drawing)
    finally:
        if drawing is not None:
            drawing.terminate()
            drawing.join()


def _plan_map(args, base: Params) -> MapPlan:
    """The map's flags checked, each refusal one ``ParamError`` line: axes, run length, metrics, workers, and what
    it would hold (``--max-memory``) and run (``--max-lane-steps``)."""
    from . import maps

    ax = maps.make_axis(args.x, args.log_x, "x")
    ay = maps.make_axis(args.y, args.log_y, "y")
    if args.duration is not None:
        from .params import check_value

        check_value("duration_s", args.duration)
    metric_keys = tuple(args.metric) if args.metric else maps.MAP_METRICS
    for key in metric_keys:
        if key not in maps.METRIC_CHOICES:
            raise ParamError(f"--metric {key!r} refused: allowed {', '.join(maps.METRIC_CHOICES)}")
    if args.workers is None:
        args.workers = os.cpu_count() or 1
    if args.workers < 1:
        raise ParamError(f"--workers={args.workers} refused: allowed a whole number >= 1")
    memory.check(memory.map_estimate(base, ax, ay, args.duration), args.max_memory, "map", "fewer cells")
    steps = round((base.duration_s if args.duration is None else args.duration) / base.dt)
    budget.check(ax.n * ay.n * steps, args.max_lane_steps, "map", "fewer cells or shorter runs")
    return MapPlan(ax, ay, metric_keys)


def _map(args, base: Params, plan: MapPlan, drawing) -> int:
    """``wvc-sim map`` once its drawing process (``maps.plotting_process``, or None) has started."""
    from . import maps

    ax, ay, metric_keys = plan
    compiler.say_if_cold([base.structure], say)
    loading = threading.Thread(target=warmup.load_batch, args=(base.structure,), daemon=True)
    loading.start()  # the compiled batch loads from the disk cache while the cells are built
    cells = maps.cell_params(base, ax, ay, args.duration)  # every cell validated before anything runs or is written
    client = None
    if args.scheduler is not None:
        from .cluster import client_for

        client = client_for(args.scheduler)  # refused (one line) before anything is written
    try:
        out = prepare_out_dir(args.out, "--out")
        _notes(base)
        m = maps.compute_map(
            base, ax, ay, args.duration, workers=args.workers, metric_keys=metric_keys, scheduler=client, cells=cells
        )
    finally:
        if client is not None:
            client.close()
    stem = f"map_{base.structure}_{ax.key}_{ay.key}"
    png = None if drawing is None else drawing.apply_async(maps.plot_map, (m, out / f"{stem}.png"))
    maps.write_csv(m, out / f"{stem}.csv")  # meanwhile
    if png is None:
        maps.plot_map(m, out / f"{stem}.png")
    else:
        png.get(timeout=PLOT_TIMEOUT_S)
    rate = m["runs"] / m["wall_s"] if m["wall_s"] > 0 else math.inf
    summary = {
        "csv": str(out / f"{stem}.csv"),
        "png": str(out / f"{stem}.png"),
        "runs": m["runs"],
        "diverged": int(m["diverged"].sum()),
        "lane_steps": m["lane_steps"],
        "wall_s": m["wall_s"],
        "runs_per_s": rate,
        "lane_steps_per_s": m["lane_steps"] / m["wall_s"] if m["wall_s"] > 0 else None,
    }
    if args.json:
        print(json.dumps(summary, allow_nan=False, default=_finite))
    else:
        print(
            f"{m['runs']} runs ({ax.n} {ax.key} x {ay.n} {ay.key}, {m['duration_s']:g} s each) in {m['wall_s']:.1f} s: "
            f"{rate:.3g} runs/s, {summary['lane_steps_per_s'] / 1e6:.2f} M lane-steps/s; {summary['diverged']} diverged"
        )
        print(f"wrote {summary['csv']}\nwrote {summary['png']}")
    return 0


def cmd_tune(args) -> int:
    from . import tune

    over = parse_overrides([kv for group in (args.set or []) for kv in group])
    base = make_params(args.preset, over)
    bounds = list(args.param or [])
    if not bounds:
        bounds = [f"{k}:{lo:g}:{hi:g}" for k, (lo, hi) in tune.DEFAULT_BOUNDS.items() if k != "b" or args.with_b]
    elif args.with_b and not any(b.split(":")[0].strip() == "b" for b in bounds):
        lo, hi = tune.DEFAULT_BOUNDS["b"]
        bounds.append(f"b:{lo:g}:{hi:g}")
    if args.workers is None:
        args.workers = os.cpu_count() or 1
    if args.workers < 1:
        raise ParamError(f"--workers={args.workers} refused: allowed a whole number >= 1")
    _notes(base)
    same = ("metric", "seed", "popsize", "maxiter", "workers", "scheduler", "max_energy", "max_lane_steps")
    r = tune.tune(base, bounds, duration_s=args.duration, say=say, **{k: getattr(args, k) for k in same})
    if args.json:
        print(json.dumps(r.to_dict(), allow_nan=False, default=_finite))
    else:
        print("\n".join(r.lines()))
    return 0


def _fmt(v) -> str:
    if v is None:
        return VOID
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _finite(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="wvc-sim", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    keys = ", ".join(FIELDS)
    _add_run_compare(sub, keys)
    _add_replay_view(sub, keys)
    _add_paper_bench(sub, keys)
    _add_map(sub, keys)
    _add_tune(sub, keys)
    return ap


def _add_run_compare(sub, keys: str) -> None:
    """run: one run of one structure; compare: every structure on one set-up."""
    for name, fn, helptext in (
        ("run", cmd_run, "one run of one structure"),
        ("compare", cmd_compare, "every structure on the same set-up (like the paper's Table 2)"),
    ):
        sp = sub.add_parser(name, help=helptext)
        _preset(sp)
        sp.add_argument("--set", nargs="+", action="append", metavar="KEY=VALUE", help=f"override; keys: {keys}")
        sp.add_argument("--json", action="store_true", help="print one JSON document")
        if name == "run":
            sp.add_argument("--out", metavar="FILE.csv", help="write every signal at every step (streamed)")
        _max_memory(sp)
        sp.set_defaults(fn=fn)


def _add_replay_view(sub, keys: str) -> None:
    """replay: re-simulate a recording; view: play one in rerun's viewer."""
    sp = sub.add_parser("replay", help="re-simulate a recorded session (.rrd) exactly, or with changed parameters")
    sp.add_argument("file", metavar="FILE.rrd")
    sp.add_argument(
        "--set", nargs="+", action="append", metavar="KEY=VALUE", help=f"re-run with overrides; keys: {keys}"
    )
    sp.add_argument("--json", action="store_true", help="print one JSON document")
    sp.add_argument("--out", metavar="NEW.rrd", help="write the re-run as a new recording (same layout)")
    sp.add_argument(
        "--tol",
        type=_typed(_number("--tol", 0, "a finite number >= 0")),
        default=1e-9,
        help="max abs deviation that counts as reproduced (>= 0)",
    )
    _max_memory(sp)
    sp.set_defaults(fn=cmd_replay)
    sp = sub.add_parser(
        "view",
        help="play a recording (.rrd) back in rerun's web viewer, served on this machine only: the way to view one",
        description="wvc-sim view FILE.rrd plays a recording back in rerun's web viewer, served on this machine only "
        "(loopback), laid out like the demo's Plots tab with the notes on the timeline; Ctrl-C stops it.",
    )
    sp.add_argument("file", metavar="FILE.rrd")
    sp.add_argument("--no-open", action="store_true", help="print the page's URL, do not open a browser")
    sp.set_defaults(fn=cmd_view)


def _add_paper_bench(sub, keys: str) -> None:
    """paper: the paper's figures and table; bench: throughput."""
    sp = sub.add_parser("paper", help="reproduce the paper's simulation figures and table")
    sp.add_argument("out_dir")
    sp.set_defaults(fn=cmd_paper)
    sp = sub.add_parser("bench", help="throughput of one lane and of a batch")
    sp.add_argument("--json", action="store_true")
    sp.add_argument("--lanes", type=int, default=10_000)
    sp.add_argument("--batch-seconds", type=float, default=2.0)
    sp.add_argument("--workers", type=int, default=1)
    _max_memory(sp)
    sp.set_defaults(fn=cmd_bench)


def _add_map(sub, keys: str) -> None:
    """map: sweep two parameters, a PNG and a CSV per metric."""
    sp = sub.add_parser("map", help="stability/transparency map: sweep two parameters, write PNG and CSV")
    sp.add_argument("--x", required=True, metavar="KEY:LO:HI:N", help="x axis: a numeric field (or E0 = E_m0 and E_s0)")
    sp.add_argument("--y", required=True, metavar="KEY:LO:HI:N", help="y axis, as --x")
    sp.add_argument("--set", nargs="+", action="append", metavar="KEY=VALUE", help=f"fixed overrides; keys: {keys}")
    sp.add_argument("--out", default="out/map", metavar="DIR", help="output folder (default out/map)")
    sp.add_argument("--duration", type=float, default=None, metavar="S", help="seconds per run (default: duration_s)")
    sp.add_argument(
        "--metric",
        nargs="+",
        metavar="NAME",
        help="metrics to map (default: peak_contact_force rmse_velocity rmse_force energy_generated)",
    )
    sp.add_argument("--log-x", action="store_true", help="log-spaced x values (lo > 0)")
    sp.add_argument("--log-y", action="store_true", help="log-spaced y values (lo > 0)")
    sp.add_argument("--workers", type=int, default=None, help="cores for the batch (default: all)")
    sp.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the cells on a Dask cluster (tcp://host:8786; pip install 'wvc-sim[dask]'; docs/cluster.md)",
    )
    sp.add_argument("--json", action="store_true", help="print a JSON summary")
    _max_memory(sp)
    _max_lane_steps(sp)
    sp.set_defaults(fn=cmd_map)


def _add_tune(sub, keys: str) -> None:
    """tune: the regulator settings with the lowest RMSE within the energy rule."""
    sp = sub.add_parser(
        "tune", help="the regulator settings (beta, E'(0), b) with the lowest force RMSE, within the reservoirs' energy"
    )
    _preset(sp)
    sp.add_argument("--set", nargs="+", action="append", metavar="KEY=VALUE", help=f"the set-up; keys: {keys}")
    bounds = "a parameter to tune and its bounds, repeatable (default reg_beta:0:2 and E0:0.1:50)"
    sp.add_argument("--param", action="append", metavar="KEY:LO:HI", help=bounds)
    sp.add_argument("--with-b", action="store_true", help="tune the wave impedance b too (b:1:200 unless --param b)")
    sp.add_argument("--metric", default="rmse_force", help="what to minimise (default rmse_force)")
    sp.add_argument("--duration", type=float, default=None, metavar="S", help="seconds per run (default: duration_s)")
    sp.add_argument(
        "--max-energy",
        type=float,
        default=None,
        metavar="J",
        help="at most J generated by the channel, instead of the default rule: the reservoirs never negative and "
        "no more generated than E'(0) plus what they collected (docs/analysis.md)",
    )
    sp.add_argument("--seed", type=int, default=0, help="seed of the search (default 0)")
    sp.add_argument("--popsize", type=int, default=15, help="candidates per parameter per generation (default 15)")
    sp.add_argument("--maxiter", type=int, default=30, help="generations at most (default 30)")
    sp.add_argument("--workers", type=int, default=None, help="cores for each batch (default: all)")
    sp.add_argument("--scheduler", metavar="ADDRESS", help="run the batches on a Dask cluster (docs/cluster.md)")
    sp.add_argument("--json", action="store_true", help="print one JSON document")
    _max_lane_steps(sp)
    sp.set_defaults(fn=cmd_tune)


def _preset(sp: argparse.ArgumentParser) -> None:
    sp.add_argument(
        "--preset", metavar="NAME|FILE.toml", help=f"a shipped preset ({', '.join(preset_names())}) or a TOML file"
    )


def _typed(parse: Callable[[str], Any]) -> Callable[[str], Any]:
    """An argparse ``type`` from a parser that raises ``ParamError``: argparse prints its line, exit status 2."""

    def typed(text: str) -> Any:
        try:
            return parse(text)
        except ParamError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    return typed


def _number(flag: str, lo: float, allowed: str) -> Callable[[str], float]:
    """A finite number >= ``lo`` for ``flag``, else refused naming the flag and ``allowed``."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if not (math.isfinite(v) and v >= lo):
            raise ParamError(f"{flag}={text!r} refused: allowed {allowed}")
        return v

    return parse


def _max_memory(sp: argparse.ArgumentParser) -> None:
    sp.add_argument(
        "--max-memory",
        type=_typed(memory.parse_size),
        default=memory.DEFAULT_LIMIT,
        metavar="SIZE",
        help=f"refuse what would hold more (e.g. 512M, 8G; default {memory.fmt(memory.DEFAULT_LIMIT)})",
    )


def _max_lane_steps(sp: argparse.ArgumentParser) -> None:
    lane_steps = _number("--max-lane-steps", 1, "a number of lane-steps >= 1, such as 1e12")
    sp.add_argument(
        "--max-lane-steps",
        type=_typed(lambda text: int(lane_steps(text))),
        default=budget.DEFAULT_MAX_LANE_STEPS,
        metavar="N",
        help=f"refuse a job of more lane-steps (default {budget.DEFAULT_MAX_LANE_STEPS:.0e}, about 30 min here)",
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.fn(args)
    except ParamError as e:
        print(f"wvc-sim: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # the disk or a file failed mid-way (full, removed): one line, no traceback
        print(f"wvc-sim: error: {e.strerror or e}: {e.filename or ''}".rstrip(": "), file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C in a long map, tune or replay: one line, the shell's code for SIGINT
        print("wvc-sim: interrupted", file=sys.stderr)
        return 130


def script() -> int:
    """The ``wvc-sim`` command: ``main``, then what is still alive is left to the process's exit (``gc.freeze``):
    a last collector pass over a map's or a study's many objects would only delay the exit (docs/performance.md)."""
    rc = main()
    gc.freeze()
    return rc


if __name__ == "__main__":
    sys.exit(script())
