"""``trackd log view``: recorded runs in one self-contained HTML page (trackd.log.view_page).

This module gathers what the page shows, as one JSON document embedded in it:

- per run: its outcome by name (a simulated run's ``sim-outcome``), marks with their labels, idle
  spans and duration, as ``trackd log info`` reports them (trackd.log.summary);
- the ticks' four observations, applied and proposed actions and mode, against seconds from the
  run's first record (the times ``trackd learn edit`` takes), and the applied action as bands;
- where a cut is allowed: the stretches of time at which ``trackd learn edit`` accepts a span's
  end, decided by trackd.learn.edit itself (the state at a time is the first tick at or after
  it, which must be idle);
- on a simulated run, the robot's path (trackd.log.replay) and the course seen from above.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from trackd.errors import InputError
from trackd.log.reader import LogReader
from trackd.model.records import OBSERVATION_FEATURES, Event, Record, Tick

#: An event's message or a mark's label as the page shows it (trackd.log.plot.clip_label says how
#: long it was): a record may hold megabytes of text, which no row of the page can show.
MESSAGE_CHARS = 200


def _num(value: float | None, digits: int = 4) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return round(value, digits)


def cut_windows(run: Any, table: Any) -> list[tuple[float, float]]:
    """(after, upto) seconds from the run's first record: a span end in (after, upto] is accepted
    by ``trackd learn edit`` as it stands; anywhere else ``--snap`` moves it to the nearest idle
    state. ``run`` is a :class:`trackd.learn.dataset.Run`."""
    from trackd.learn.edit import _require_idle, _start_time

    ticks = run.ticks
    if not ticks:
        return []
    origin = _start_time(run)
    windows: list[tuple[float, float]] = []
    previous = origin - 1e-9  # the first tick decides every time from the run's start
    for k, tick in enumerate(ticks):
        try:
            # The tick that decides the state at its own time is itself: edit's rule, asked of it.
            _require_idle(run, ticks[k:k + 1], tick.t, "cut", table)
        except InputError:
            allowed = False
        else:
            allowed = True
        if allowed:
            after = max(previous, origin) - origin if k else 0.0
            if windows and abs(windows[-1][1] - after) < 1e-9:
                windows[-1] = (windows[-1][0], tick.t - origin)
            else:
                windows.append((after, tick.t - origin))
        previous = tick.t
    # After the last tick there is no state to refuse: a span may end there (or at the run's end).
    last = ticks[-1].t - origin
    end = max(r.t for r in run.records) - origin
    if end > last:
        if windows and abs(windows[-1][1] - last) < 1e-9:
            windows[-1] = (windows[-1][0], end)
        else:
            windows.append((last, end))
    return windows


def _bands(times: list[float], values: list[int], end: float) -> list[list[Any]]:
    from trackd.log.plot import runs

    return [[round(a, 4), round(b, 4), v] for a, b, v in runs(times, values, end)]


def _course_shape(header: dict[str, Any]) -> dict[str, Any] | None:
    from trackd.errors import TrackdError
    from trackd.log.plot import clip_label
    from trackd.sim.course import build_blocks, parse_course, stair_end_m

    description = header.get("course")
    if not isinstance(description, dict):
        return None
    try:
        course = parse_course(description, "header.course")
    except TrackdError:
        return None
    half = course.corridor_width_m / 2
    shapes: list[dict[str, Any]] = []
    for f in course.features:
        if f.kind == "slip":
            shapes.append({"kind": "slip", "rect": [f.x_m, -half, f.length_m, 2 * half]})
        elif f.kind == "stair":
            shapes.append({"kind": "stair", "rect": [f.x_m, -half, stair_end_m(f) - f.x_m, 2 * half]})
        elif f.kind in ("push", "topple"):
            shapes.append({"kind": f.kind, "x": f.x_m})
        for b in build_blocks((f,), course.corridor_width_m) if f.kind in ("small", "large") else ():
            corners = []
            for du, dv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                u, v = du * b.length / 2, dv * min(b.width, 2 * half) / 2
                corners.append([round(b.cx + u * b.cos - v * b.sin, 4), round(b.cy + u * b.sin + v * b.cos, 4)])
            shapes.append({"kind": f.kind, "polygon": corners})
    return {"name": clip_label(course.name), "length_m": course.length_m, "half_width_m": half, "wall_x": course.wall_x,
            "features": shapes}


def run_data(path: str | Path, report: Callable[[LogReader], None] | None = None) -> dict[str, Any]:
    """What the page shows of one run's log file."""
    from trackd.colors import action_colour
    from trackd.learn.dataset import Run
    from trackd.log.plot import action_names, clip_label, describe
    from trackd.log.replay import replay_path
    from trackd.log.summary import skip_summary, summarise

    summary = summarise(path)
    reader = LogReader(path)
    records: list[Record] = list(reader)
    if report is not None:
        report(reader)
    header = reader.header
    table = action_names(header)
    run = Run(Path(path).name, dict(header), records)
    ticks = [r for r in records if isinstance(r, Tick)]
    origin = summary.first_t or 0.0
    duration = summary.duration_s
    tick_t = [round(t.t - origin, 4) for t in ticks]
    used = sorted({t.applied for t in ticks} | {t.proposed for t in ticks if t.proposed is not None})
    events = [{"t_s": round(e.t - origin, 4), "kind": e.kind, "message": clip_label(e.message, MESSAGE_CHARS)}
              for e in records if isinstance(e, Event) and e.kind in ("mark", "estop", "safe-stop", "fault",
                                                                       "override", "mode", "sim-outcome")]
    data: dict[str, Any] = {
        "name": Path(path).name,
        "path": str(path),
        "run_id": header.get("run_id"),
        "created_utc": (header.get("provenance") or {}).get("created_utc")
        if isinstance(header.get("provenance"), dict) else None,
        "outcome": None if summary.outcome is None else {"outcome": clip_label(summary.outcome[0]),
                                                         "reason": clip_label(summary.outcome[1], MESSAGE_CHARS)},
        "duration_s": round(duration, 4),
        "counts": summary.counts,
        "marks": [{"t_s": round(t, 4), "label": clip_label(label, MESSAGE_CHARS)} for t, label in summary.marks],
        "idle_spans": [[round(a, 4), round(b, 4)] for a, b in summary.idle_spans],
        "cuts": [[round(a, 4), round(b, 4)] for a, b in (cut_windows(run, table) if ticks else [])],
        "events": events,
        "skipped": skip_summary(reader),
        "features": list(OBSERVATION_FEATURES),
        "ticks": {
            "t": tick_t,
            "obs": [[_num(t.obs[k]) if k < len(t.obs) else None for t in ticks] for k in range(len(OBSERVATION_FEATURES))],
            "applied": [t.applied for t in ticks],
            "proposed": [t.proposed for t in ticks],
            "mode": [t.mode for t in ticks],
            "source": [t.source for t in ticks],
        },
        "bands": _bands(tick_t, [t.applied for t in ticks], round(duration, 4)),
        "action_names": {str(a): describe(table, a) for a in used},
        "action_colours": {str(a): action_colour(a) for a in used},
        "course": _course_shape(header),
        "path_xy": None,
        "path_note": "",
    }
    replayed = replay_path(header, records, table) if ticks else None
    if replayed is not None:
        data["path_note"] = replayed.note
        if replayed.t:
            data["path_xy"] = {"t": [round(t - origin, 4) for t in replayed.t], "x": [round(v, 4) for v in replayed.x],
                               "y": [round(v, 4) for v in replayed.y],
                               "yaw_deg": [round(v, 2) for v in replayed.yaw_deg]}
    return data


def view_data(paths: Sequence[str | Path], report: Callable[[LogReader], None] | None = None) -> dict[str, Any]:
    """The page's whole JSON document: the shared palette and each run's data."""
    from trackd import __version__
    from trackd.colors import palette

    if not paths:
        raise InputError("no log files given; pass the runs to view")
    return {"trackd": __version__, "palette": palette(), "runs": [run_data(p, report) for p in paths]}


def write_view(paths: Sequence[str | Path], out: str | Path,
               report: Callable[[LogReader], None] | None = None) -> dict[str, Any]:
    """Write the page to ``out``; returns its JSON document."""
    from trackd.log.view_page import render_page

    data = view_data(paths, report)
    Path(out).write_text(render_page(data), encoding="utf-8")
    return data
