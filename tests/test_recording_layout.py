"""What a recording shows in rerun's viewer (issue 23 item 7), read back from the file with rerun's own reader: its
blueprint lays out the demo's plots (``app/plots.py``: groups, titles, legends) and each plot's legend lists only
that plot's series; notes, bookmarks and lesson captions are on the timeline, in a view of their own; a plot's
line goes through every extreme of the 1 kHz signal it shows; the reader reads the stored signals as before."""

from __future__ import annotations

import uuid

import numpy as np
import pytest

pytest.importorskip("rerun")
from rerun.chunk import RrdReader

from wvc_demo import plots as demo_plots
from wvc_sim import Params
from wvc_sim.lessons import load_lesson, plan_log
from wvc_sim.realtime import Note, SetGhosts, SetParams, replay_session
from wvc_sim.recording import NOTES, STORED, plots, read_recording, write_recording
from wvc_sim.recording.layout import GHOST_SERIES, envelope, ghost_entity
from wvc_sim.signals import INDEX

STEPS = 1500
PANEL_EXPANDED, PANEL_COLLAPSED = 3, 2  # rerun.blueprint.components.PanelState


def _record(tmp_path, structure: str, log=(), steps: int = STEPS, name: str = "rec.rrd"):
    p = Params(structure=structure)
    log = list(log)
    rows, ghosts = replay_session(p, log, steps)
    return write_recording(tmp_path / name, p, log, rows, ghosts=ghosts), p, log, rows


def _one(v):
    while isinstance(v, list) and len(v) == 1:
        v = v[0]
    return v


def blueprint_of(path) -> tuple[list[dict], dict[str, dict]]:
    """The file's blueprint: its views (class, name, origin, contents query, time ranges) in the order the viewport
    lays them out (its containers, depth first), and every blueprint entity's fields."""
    reader = RrdReader(path)
    (bp,) = reader.blueprints()
    fields: dict[str, dict] = {}
    for chunk in reader.stream(store=bp).to_chunks():
        b = chunk.to_record_batch()
        ent = fields.setdefault(str(chunk.entity_path).lstrip("/"), {})
        ent.update({n.split(":")[-1]: b.column(n).to_pylist()[-1] for n in b.schema.names if ":" in n})

    def laid_out(ent: str) -> list[str]:
        kids = fields[ent].get("contents") if ent.startswith("container/") else None
        return [ent] if kids is None else [v for k in kids for v in laid_out(k)]

    root = f"container/{uuid.UUID(bytes=bytes(_one(fields['viewport']['root_container'])))}"
    views = []
    for ent in laid_out(root):
        f = fields[ent]
        if ent.startswith("view/"):
            query = fields.get(f"{ent}/ViewContents", {}).get("query", ["$origin/**"])
            views.append(
                {
                    "class": _one(f["class_identifier"]),
                    "name": _one(f["display_name"]),
                    "origin": _one(f["space_origin"]),
                    "query": list(query),
                    "time_ranges": fields.get(f"{ent}/VisibleTimeRanges", {}).get("ranges"),
                }
            )
    return views, fields


def series_names(path) -> dict[str, list[str]]:
    """Entity -> the names of its series (its static SeriesLines), for every entity of the recording with data."""
    names: dict[str, list[str]] = {}
    data: set[str] = set()
    for chunk in RrdReader(path).stream().to_chunks():
        ent = str(chunk.entity_path)
        b = chunk.to_record_batch()
        if chunk.is_static and "SeriesLines:names" in b.schema.names:
            names[ent] = [_one([n]) for n in b.column("SeriesLines:names").to_pylist()[-1]]
        elif not chunk.is_static:
            data.add(ent)
    return {e: n for e, n in names.items() if e in data}


def resolve(view: dict, entities) -> set[str]:
    """The entities a view's contents query takes (rerun's rules: ``+``/``-`` an entity, ``/**`` its subtree)."""

    def hits(expr: str) -> set[str]:
        expr = expr.replace("$origin", view["origin"].rstrip("/"))
        if expr.endswith("/**"):
            root = expr[:-3]
            return {e for e in entities if e == root or e.startswith(root + "/")}
        return {e for e in entities if e == expr}

    rules = [(r[0], r[1:].strip()) if r[:1] in "+-" else ("+", r.strip()) for r in view["query"]]
    took = set().union(*(hits(x) for s, x in rules if s == "+"))
    return took - set().union(*(hits(x) for s, x in rules if s == "-"))


def demo_layout(structure: str) -> list[tuple[str, list[str]]]:
    """The demo's Plots tab for ``structure``: (title, series labels) of each plot shown, in order."""
    out = []
    for name in demo_plots.PLOTS:
        lay = demo_plots.layout(name, structure)
        if lay is not None:
            out.append((lay.title, [s["label"] for s in lay.series]))
    return out


@pytest.mark.parametrize(("structure", "ghost"), [("wvc", "wvt"), ("tdpa", "wvc"), ("wvt", "wvc")])
def test_each_plot_is_the_demos_and_its_legend_lists_only_its_own_series(tmp_path, structure, ghost):
    path, *_ = _record(tmp_path, structure, [(0, SetGhosts((ghost,)))])
    views, _ = blueprint_of(path)
    names = series_names(path)
    shown = [v for v in views if v["class"] == "TimeSeries"]
    assert [v["name"] for v in shown] == [t for t, _ in demo_layout(structure)]  # the demo's plots, in its order
    for v, (title, labels) in zip(shown, demo_layout(structure)):
        ents = resolve(v, names)
        legend = [n for e in sorted(ents) for n in names[e]]
        extra = GHOST_SERIES.get(v["origin"])
        expected = labels + ([f"{extra[1]} {ghost}"] if extra else [])
        assert sorted(legend) == sorted(expected), f"{title}: the legend lists {legend}"
        assert v["time_ranges"] and v["time_ranges"][0]["range"]["start"] == -10_000_000_000  # the demo's 10 s
    # every series of the recording with a name and data is in exactly one plot, or in none (the stored lane)
    seen = [e for v in shown for e in resolve(v, names)]
    assert len(seen) == len(set(seen))
    assert "/signals/lane" not in seen


def test_notes_bookmarks_and_captions_are_on_the_timeline(tmp_path):
    p, log, _ = plan_log(load_lesson("b_wvc_reservoirs"), 8.0)
    log = [e for e in log if e[0] < STEPS] + [
        (400, Note("note", "look at E'_s")),
        (900, Note("bookmark", "bookmark 1")),
    ]
    log.sort(key=lambda e: e[0])
    rows, ghosts = replay_session(p, log, STEPS)
    path = write_recording(tmp_path / "lesson.rrd", p, log, rows, ghosts=ghosts)
    views, fields = blueprint_of(path)
    entities = {str(c.entity_path) for c in RrdReader(path).stream().to_chunks()}
    notes = [v for v in views if v["class"] == "TextLog" and resolve(v, entities) == {NOTES}]
    assert len(notes) == 1, f"no view of the notes alone: {views}"
    (commands,) = [v for v in views if v["class"] == "TextLog" and v is not notes[0]]
    assert resolve(commands, entities) == {"/events"}  # the commands, without the notes
    # the time panel is open on sim_time: the notes are marks on the timeline, not only rows in a list
    assert (
        _one(fields["time_panel"]["state"]) == PANEL_EXPANDED and _one(fields["time_panel"]["timeline"]) == "sim_time"
    )
    # each note, bookmark and caption is a TextLog row at its step's sim time, its kind as the level
    got = []
    for chunk in RrdReader(path).stream().to_chunks():
        if str(chunk.entity_path) == NOTES and not chunk.is_static:
            b = chunk.to_record_batch()
            ns = b.column("sim_time").to_numpy(zero_copy_only=False).astype("timedelta64[ns]").astype(np.int64)
            got += zip(
                ns.tolist(),
                map(_one, b.column("TextLog:level").to_pylist()),
                map(_one, b.column("TextLog:text").to_pylist()),
            )
    want = [(at * 1_000_000, c.kind.upper(), c.text) for at, c in log if isinstance(c, Note)]
    assert sorted(got) == sorted(want) and {k for _, k, _ in want} == {"CAPTION", "NOTE", "BOOKMARK"}


def _plot_rows(path, entity) -> tuple[np.ndarray, np.ndarray]:
    steps, vals = [], []
    for chunk in RrdReader(path).stream().to_chunks():
        if str(chunk.entity_path) == entity and not chunk.is_static:
            b = chunk.to_record_batch()
            steps.append(b.column("sim_time").to_numpy(zero_copy_only=False).astype("timedelta64[ns]").astype(np.int64))
            vals.append(np.stack(b.column("Scalars:scalars").to_numpy(zero_copy_only=False)))
    s, v = np.concatenate(steps) // 1_000_000, np.concatenate(vals)
    order = np.argsort(s, kind="stable")
    return s[order], v[order]


def test_a_plot_goes_through_every_extreme_with_the_gains_in_force(tmp_path):
    """The position plot is k_p x_m in mm with the k_p in force at each step (changed mid-run), and over each 1/30 s
    its line holds the minimum and the maximum of the 1 kHz values there, at steps within that span."""
    log = [(0, SetGhosts(("wvt",))), (700, SetParams((("k_p", 2.0),)))]
    path, p, log, rows = _record(tmp_path, "wvc", log)
    k_p = np.where(np.arange(STEPS) >= 700, 2.0, p.k_p)
    expect = {
        "/plots/position": np.column_stack([1e3 * k_p * rows[:, INDEX["x_m"]], 1e3 * rows[:, INDEX["x_s"]]]),
        "/plots/velocity": np.column_stack([rows[:, INDEX["xm_dot"]], rows[:, INDEX["xsd_dot"]] / k_p]),
    }
    width = 33  # scene_every at dt = 1 ms
    for ent, full in expect.items():
        steps, vals = _plot_rows(path, ent)
        span = steps // width
        for b in np.unique(span):
            at = np.arange(b * width, min((b + 1) * width, STEPS))
            mine = vals[span == b]
            assert np.all((steps[span == b] >= at[0]) & (steps[span == b] <= at[-1]))
            np.testing.assert_allclose(mine.min(axis=0), full[at].min(axis=0), rtol=0, atol=1e-12)
            np.testing.assert_allclose(mine.max(axis=0), full[at].max(axis=0), rtol=0, atol=1e-12)
    # the ghost's velocity in the same plot, from the ghost's own rows
    steps, vals = _plot_rows(path, ghost_entity("/plots/velocity", "wvt"))
    assert steps.size and np.isfinite(vals).all()
    # the reader reads the stored signals as before; the viewer's plots are not among them
    got = read_recording(path)
    assert np.array_equal(got.signals[:, STORED], rows[:, STORED]) and got.commands == log


def test_envelope_keeps_extremes_in_order_and_skips_missing_values():
    v = np.array([[1.0, 5.0], [3.0, 4.0], [2.0, 6.0], [0.0, 1.0], [9.0, 9.0]])
    steps, out = envelope(2, v, 3)  # spans of steps 0-2, 3-5, 6-8: step 2 alone, then 3-5, then 6
    assert steps.tolist() == [2, 3, 5, 6]
    assert out.tolist() == [[1.0, 5.0], [3.0, 6.0], [0.0, 1.0], [9.0, 9.0]]  # 3-5: x max then min; y max then min
    v[1] = np.nan
    steps, out = envelope(2, v, 3)
    assert steps.tolist() == [2, 4, 5, 6] and out[1].tolist() == [2.0, 6.0]  # the span starts at its first value
    assert envelope(0, np.full((4, 2), np.nan), 3)[0].size == 0


def test_the_plots_follow_the_structure_the_recording_starts_with():
    assert [p.title for p in plots("wvc")] == [t for t, _ in demo_layout("wvc")]
    assert [list(p.series) for p in plots("tdpa")] == [s for _, s in demo_layout("tdpa")]
    assert [list(p.series) for p in plots("direct")] == [s for _, s in demo_layout("direct")]
