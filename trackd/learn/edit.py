"""Editing demonstrations: cut non-optimal spans, keep a span, merge runs — only at idle states.

The robot is stable only in the idle state (arm middle, no steering, stopped: ID 4), so removing
a span of a demo or joining two demos is sound only where the robot was idle at both ends: the
states around the joint then match and the missing time does not change the dynamics. Any other
cut is refused with the action found there.

A span is ``START:END``; each end is seconds from the run's first record (``12.5``), a
``trackctl mark`` label (``@label``, or ``@label#2`` for its second occurrence), or empty for the
run's start or end. The state at a time is the applied action of the first tick at or after it.

The edited run is continuous: later records are shifted back over a removed span, a merged run's
records follow the previous run's, ticks are renumbered, marks inside removed spans disappear,
and the header records the provenance (sources, their run IDs, the operations).
"""

from __future__ import annotations

import dataclasses
import secrets
from collections.abc import Sequence
from typing import Any

from trackd.errors import InputError, UsageError
from trackd.learn.dataset import Run
from trackd.model.actions import IDLE_ID, PrimitiveTable
from trackd.model.records import Record, Tick

#: Gap left between merged runs, in tick periods (so the tick clock stays regular).
MERGE_GAP_TICKS = 1


def _start_time(run: Run) -> float:
    if not run.records:
        raise InputError(f"{run.name}: the run holds no records")
    return min(r.t for r in run.records)


def _mark_time(run: Run, label: str, origin: float) -> float:
    name, _, nth = label.partition("#")
    try:
        wanted = int(nth) if nth else 1
    except ValueError:
        raise UsageError(f"mark {label!r}: expected @label or @label#N") from None
    seen = 0
    for e in run.events:
        if e.kind == "mark" and (e.message == name or e.data.get("label") == name):
            seen += 1
            if seen == wanted:
                return e.t - origin
    marks = sorted({e.message or str(e.data.get("label", "")) for e in run.events if e.kind == "mark"})
    raise InputError(f"{run.name}: no mark {label!r} (marks in this run: {', '.join(marks) or 'none'})")


def parse_span(run: Run, spec: str) -> tuple[float, float]:
    """``START:END`` → (start, end) seconds from the run's first record; END may be ``inf``."""
    if ":" not in spec:
        raise UsageError(f"span {spec!r}: expected START:END (seconds, @mark or empty), e.g. 12.5:20 or @bad:@good")
    origin = _start_time(run)
    ends: list[float] = []
    for part, default in zip(spec.split(":", 1), (0.0, float("inf"))):
        part = part.strip()
        if not part or part == "end":
            ends.append(default)
        elif part.startswith("@"):
            ends.append(_mark_time(run, part[1:], origin))
        else:
            try:
                ends.append(float(part))
            except ValueError:
                raise UsageError(f"span {spec!r}: {part!r} is neither seconds nor @mark") from None
    start, end = ends
    if not start < end:
        raise UsageError(f"span {spec!r} of {run.name}: start {start:g} s is not before end {end:g} s")
    return start, end


def _state_at(ticks: Sequence[Tick], t: float) -> Tick | None:
    for tick in ticks:
        if tick.t >= t:
            return tick
    return None


def _require_idle(run: Run, ticks: Sequence[Tick], t_abs: float, what: str, table: PrimitiveTable | None) -> None:
    tick = _state_at(ticks, t_abs)
    if tick is None or tick.applied == IDLE_ID:
        return
    name = table.describe(tick.applied) if table is not None and 0 <= tick.applied < table.num_classes else str(tick.applied)
    raise InputError(
        f"{run.name}: refusing to {what} at {t_abs - _start_time(run):.2f} s: the robot is not idle there "
        f"(tick {tick.tick} applied action {name}); cut where the applied action is {IDLE_ID} (idle)"
    )


def snap_span(run: Run, span: tuple[float, float]) -> tuple[tuple[float, float], list[str]]:
    """``span`` with each end that is not at an idle state moved to the nearest idle tick, and a
    line per move saying how far it went. Raises InputError when the run has no idle tick."""
    origin = _start_time(run)
    ticks = run.ticks
    idle = [tick.t - origin for tick in ticks if tick.applied == IDLE_ID]
    moved: list[str] = []
    ends = list(span)
    for i, (t, which) in enumerate(zip(span, ("start", "end"))):
        state = _state_at(ticks, origin + t) if t != float("inf") else None
        if state is None or state.applied == IDLE_ID:
            continue
        if not idle:
            raise InputError(f"{run.name}: no idle tick to snap the span's {which} to; the robot never stood idle")
        ends[i] = min(idle, key=lambda candidate: (abs(candidate - t), candidate))
        moved.append(f"{run.name}: span {which} {t:.2f} s moved to the idle state at {ends[i]:.2f} s "
                     f"({ends[i] - t:+.2f} s)")
    if not ends[0] < ends[1]:
        raise InputError(f"{run.name}: span {span[0]:g}:{span[1]:g} snaps to an empty span at {ends[0]:.2f} s; "
                         "widen it so an idle state lies inside")
    return (ends[0], ends[1]), moved


def snap_joint_ends(run: Run, *, start: bool, end: bool) -> tuple[Run, list[str]]:
    """``run`` trimmed so that, where it is joined to another, it begins (``start``) and ends
    (``end``) at an idle tick; a line per trim saying how much it removed."""
    ticks = run.ticks
    idle = [tick.t for tick in ticks if tick.applied == IDLE_ID]
    if not ticks or (ticks[0].applied == IDLE_ID or not start) and (ticks[-1].applied == IDLE_ID or not end):
        return run, []
    if not idle:
        raise InputError(f"{run.name}: no idle tick to join at; the robot never stood idle")
    origin = _start_time(run)
    a = idle[0] if start and ticks[0].applied != IDLE_ID else origin
    b = idle[-1] if end and ticks[-1].applied != IDLE_ID else float("inf")
    notes = []
    if a != origin:
        notes.append(f"{run.name}: joint moved to its first idle state, {a - origin:.2f} s in (removed {a - origin:.2f} s)")
    if b != float("inf"):
        last = max(r.t for r in run.records)
        notes.append(f"{run.name}: joint moved to its last idle state at {b - origin:.2f} s (removed {last - b:.2f} s)")
        b += 1e-6  # keep that idle tick itself
    kept = [r for r in run.records if a <= r.t < b]
    return _edited(run.name, run.header, _renumber(kept), [_source(run)], [f"snap {a - origin:g}:{b - origin:g}"]), notes


def _shift(record: Record, dt: float) -> Record:
    return dataclasses.replace(record, t=record.t + dt)  # type: ignore[type-var]


def remove_spans(run: Run, spans: Sequence[tuple[float, float]], table: PrimitiveTable | None = None) -> Run:
    """``run`` without each span [start, end) (seconds from its start); both ends must be idle."""
    origin = _start_time(run)
    ticks = run.ticks
    absolute = sorted((origin + a, origin + b) for a, b in spans)
    for (a, b), (c, _) in zip(absolute, absolute[1:]):
        if c < b:
            raise UsageError(f"{run.name}: cut spans overlap near {c - origin:.2f} s; merge them into one span")
    for a, b in absolute:
        _require_idle(run, ticks, a, "cut", table)
        _require_idle(run, ticks, b, "cut", table)
    kept: list[Record] = []
    for record in run.records:
        removed_before = 0.0
        drop = False
        for a, b in absolute:
            if record.t >= b:
                removed_before += b - a
            elif record.t >= a:
                drop = True
                break
        if not drop:
            kept.append(_shift(record, -removed_before) if removed_before else record)
    label = ", ".join(f"{a - origin:g}:{b - origin:g}" for a, b in absolute)
    return _edited(run.name, run.header, _renumber(kept), [_source(run)], [f"cut {label}"])


def keep_span(run: Run, span: tuple[float, float], table: PrimitiveTable | None = None) -> Run:
    """Only [start, end) of ``run``; both ends must be idle (or the run's own ends)."""
    origin = _start_time(run)
    a, b = origin + span[0], origin + span[1]
    ticks = run.ticks
    _require_idle(run, ticks, a, "keep a span starting", table)
    _require_idle(run, ticks, b, "keep a span ending", table)
    kept = [r for r in run.records if a <= r.t < b]
    return _edited(run.name, run.header, _renumber(kept), [_source(run)], [f"keep {span[0]:g}:{span[1]:g}"])


def merge_runs(runs: Sequence[Run], tick_period_s: float = 0.1, table: PrimitiveTable | None = None) -> Run:
    """The runs one after another; each joint must be idle on both sides."""
    if not runs:
        raise UsageError("nothing to merge")
    for left, right in zip(runs, runs[1:]):
        lt, rt = left.ticks, right.ticks
        if lt and lt[-1].applied != IDLE_ID:
            _require_idle(left, lt, lt[-1].t, f"merge {right.name} after its end", table)
        if rt and rt[0].applied != IDLE_ID:
            _require_idle(right, rt, rt[0].t, f"merge it after {left.name} at its start", table)
    merged: list[Record] = []
    end = None
    for run in runs:
        if not run.records:
            continue
        start = _start_time(run)
        offset = 0.0 if end is None else end + MERGE_GAP_TICKS * tick_period_s - start
        merged.extend(_shift(r, offset) if offset else r for r in run.records)
        end = max(r.t for r in merged)
    operations = ["merge " + " + ".join(r.name for r in runs)]
    return _edited("+".join(r.name for r in runs), runs[0].header, _renumber(merged), [_source(r) for r in runs], operations)


def _renumber(records: list[Record]) -> list[Record]:
    out: list[Record] = []
    n = 0
    for record in records:
        if isinstance(record, Tick):
            record = dataclasses.replace(record, tick=n)
            n += 1
        out.append(record)
    return out


def _source(run: Run) -> dict[str, Any]:
    prov = run.header.get("edit") or {}
    return {"name": run.name, "run_id": run.run_id, "digest": run.digest(), "edit": prov or None}


def _edited(name: str, header: dict[str, Any], records: list[Record], sources: list[dict[str, Any]],
            operations: list[str]) -> Run:
    new_header = {k: v for k, v in header.items() if k not in ("run_id", "salt", "edit")}
    new_header["run_id"] = secrets.token_hex(8)
    new_header["salt"] = secrets.token_hex(16)
    new_header["edit"] = {"sources": sources, "operations": operations}
    return Run(name, new_header, records)


def write_run(run: Run, path: str) -> None:
    """Write an edited run as a log file (a fresh header from this trackd, with the edit provenance)."""
    from trackd.log.header import make_header
    from trackd.log.writer import LogWriter

    header = make_header(None)
    # What the source run was recorded with still describes the data; the rest is this file's own.
    header.update({k: v for k, v in run.header.items() if k in ("config", "plugins", "models", "course", "seed")})
    header["edit"] = run.header.get("edit", {})
    with LogWriter(path, header) as writer:
        for record in run.records:
            writer.write(record)
