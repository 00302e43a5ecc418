"""What ``trackd log info`` says about a log: span, counts, rates, gaps and what was skipped, and
for editing a demo: its marks, the spans where the robot stood idle (where `trackd learn edit`
may cut or join) and its outcome by name: a lockstep run's verdict, or how a run the daemon drove
ended (its shutdown event: the course's outcome when a simulated course ended it, else
``stopped`` and why)."""

from __future__ import annotations

import statistics
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trackd.log.reader import LogReader, SkippedRange
from trackd.model.actions import IDLE_ID
from trackd.model.records import Event, ImuSample, SonarSample, Tick

#: A gap is an interval this many times the type's median interval (and at least MIN_GAP_S).
GAP_FACTOR = 3.0
MIN_GAP_S = 0.2
STREAMS = (ImuSample, SonarSample, Tick)
#: The outcome of a daemon's run that no course ended (a duration, a signal, a fault)
STOPPED = "stopped"


@dataclass(frozen=True, slots=True)
class Gap:
    type: str
    start: float  # seconds from the log's first record
    end: float

    @property
    def length(self) -> float:
        return self.end - self.start


@dataclass
class LogSummary:
    path: str
    size: int
    header: dict[str, Any]
    counts: dict[str, int]
    first_t: float | None
    last_t: float | None
    median_interval_s: dict[str, float]
    gaps: list[Gap]
    missing_ticks: int
    events: dict[str, int]
    skipped: list[SkippedRange]
    unknown_records: int
    sources: dict[str, int] = field(default_factory=dict)
    header_problems: list[str] = field(default_factory=list)
    #: (seconds from the first record, label) of each ``mark`` event
    marks: list[tuple[float, str]] = field(default_factory=list)
    #: [start, end] seconds from the first record of each run of idle ticks (applied action 4)
    idle_spans: list[tuple[float, float]] = field(default_factory=list)
    #: the ``sim-outcome`` event's outcome ("delivered", "toppled", ...) and its reason; else the
    #: ``shutdown`` event's (its ``outcome``, or ``stopped``) and its reason
    outcome: tuple[str, str] | None = None

    @property
    def duration_s(self) -> float:
        return 0.0 if self.first_t is None or self.last_t is None else self.last_t - self.first_t

    @property
    def skipped_bytes(self) -> int:
        return sum(s.size for s in self.skipped)

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "bytes": self.size,
            "format_version": self.header.get("format_version"),
            "run_id": self.header.get("run_id"),
            "segment": self.header.get("segment"),
            "created_utc": (self.header.get("provenance") or {}).get("created_utc"),
            "duration_s": round(self.duration_s, 6),
            "counts": self.counts,
            "median_interval_s": self.median_interval_s,
            "gaps": [{"type": g.type, "start_s": round(g.start, 3), "end_s": round(g.end, 3)} for g in self.gaps],
            "missing_ticks": self.missing_ticks,
            "events": self.events,
            "tick_sources": self.sources,
            "skipped_bytes": self.skipped_bytes,
            "skipped": [{"start": s.start, "end": s.end, "reason": s.reason} for s in self.skipped],
            "unknown_records": self.unknown_records,
            "header_problems": self.header_problems,
            "marks": [{"t_s": round(t, 3), "label": label} for t, label in self.marks],
            "idle_spans": [{"start_s": round(a, 3), "end_s": round(b, 3)} for a, b in self.idle_spans],
            "outcome": None if self.outcome is None else {"outcome": self.outcome[0], "reason": self.outcome[1]},
        }


def skip_summary(reader: LogReader) -> str:
    """What the last full read of ``reader`` skipped, in one line ("" when nothing)."""
    parts = []
    if reader.skipped:
        parts.append(f"skipped {reader.skipped_bytes} bytes in {len(reader.skipped)} ranges")
        if reader.bad_records:
            parts.append(f"{len(reader.bad_records)} bad records (first at {reader.bad_records[0]})")
        else:
            parts.append(f"first: {reader.skipped[0]}")
    if reader.unknown_records:
        parts.append(f"{reader.unknown_records} records of types this version does not know")
    if reader.header_problems:
        parts.append(f"{len(reader.header_problems)} header keys ignored ({reader.header_problems[0]})")
    return "; ".join(parts)


def summarise(path: str | Path) -> LogSummary:
    reader = LogReader(path)
    times: dict[type, list[float]] = {cls: [] for cls in STREAMS}
    counts: Counter[str] = Counter()
    events: Counter[str] = Counter()
    sources: Counter[str] = Counter()
    tick_numbers: list[int] = []
    marks: list[tuple[float, str]] = []
    idle_ticks: list[tuple[float, bool]] = []
    outcome: tuple[str, str] | None = None
    shutdown: tuple[str, str] | None = None
    first = last = None
    for record in reader:
        counts[record.TYPE] += 1
        t = record.t
        first = t if first is None or t < first else first
        last = t if last is None or t > last else last
        if isinstance(record, Event):
            events[record.kind] += 1
            if record.kind == "mark":
                marks.append((t, record.message))
            elif record.kind == "sim-outcome":
                data = record.data if isinstance(record.data, dict) else {}
                outcome = (str(data.get("outcome", "?")), record.message)
            elif record.kind == "shutdown":
                data = record.data if isinstance(record.data, dict) else {}
                shutdown = (str(data.get("outcome") or STOPPED), record.message)
            continue
        times[type(record)].append(t)
        if isinstance(record, Tick):
            tick_numbers.append(record.tick)
            sources[record.source] += 1
            idle_ticks.append((t, record.applied == IDLE_ID))
    medians: dict[str, float] = {}
    gaps: list[Gap] = []
    origin = first or 0.0
    for cls, ts in times.items():
        if len(ts) < 2:
            continue
        intervals = [b - a for a, b in zip(ts, ts[1:])]
        median = statistics.median(intervals)
        medians[cls.TYPE] = median
        limit = max(GAP_FACTOR * median, MIN_GAP_S)
        gaps += [Gap(cls.TYPE, a - origin, b - origin) for a, b in zip(ts, ts[1:]) if b - a > limit]
    if outcome is None:
        # A run the daemon drove in real time (the robot, or the simulator at wall-clock speed) has
        # no lockstep verdict; its shutdown event says how it ended, and the course's outcome when
        # the simulated course ended it.
        outcome = shutdown
    missing = sum(max(0, b - a - 1) for a, b in zip(tick_numbers, tick_numbers[1:]))
    spans = idle_spans(sorted(idle_ticks), medians.get("tick"), origin)
    return LogSummary(
        path=str(path), size=reader.size, header=reader.header,
        counts={name: counts.get(name, 0) for name in ("imu", "sonar", "tick", "event")},
        first_t=first, last_t=last, median_interval_s=medians, gaps=sorted(gaps, key=lambda g: g.start),
        missing_ticks=missing, events=dict(events), skipped=list(reader.skipped),
        unknown_records=reader.unknown_records, sources=dict(sources), header_problems=list(reader.header_problems),
        marks=[(t - origin, label) for t, label in sorted(marks)], idle_spans=spans, outcome=outcome,
    )


def idle_spans(ticks: list[tuple[float, bool]], period: float | None, origin: float) -> list[tuple[float, float]]:
    """[first, last] idle tick times (from ``origin``) of each run of consecutive idle ticks. A
    non-idle tick, or a gap in the log longer than 1.5 tick periods, ends a run."""
    spans: list[tuple[float, float]] = []
    previous: tuple[float, bool] | None = None
    for t, idle in ticks:
        continues = previous is not None and previous[1] and period is not None and t - previous[0] <= 1.5 * period
        if idle:
            if continues and spans:
                spans[-1] = (spans[-1][0], t - origin)
            else:
                spans.append((t - origin, t - origin))
        previous = (t, idle)
    return spans


def format_summary(s: LogSummary, max_gaps: int = 10) -> str:
    h = s.header
    lines = [f"{s.path}: {s.size} bytes, format {h.get('format_version', '?')}, "
             f"run {h.get('run_id', '?')} segment {h.get('segment', '?')}"]
    created = (h.get("provenance") or {}).get("created_utc")
    if created:
        lines.append(f"  created   {created} on {(h.get('provenance') or {}).get('host', '?')}")
    lines.append(f"  duration  {s.duration_s:.3f} s")
    for name, n in s.counts.items():
        median = s.median_interval_s.get(name)
        rate = f"  ({1 / median:.1f} Hz median)" if median else ""
        lines.append(f"  {name:<9} {n}{rate}")
    if s.sources:
        lines.append("  sources   " + ", ".join(f"{k} {v}" for k, v in sorted(s.sources.items())))
    if s.events:
        lines.append("  events    " + ", ".join(f"{k} {v}" for k, v in sorted(s.events.items())))
    from trackd.log.plot import clip_label  # a record's text may be megabytes: printed cut, with its length

    if s.outcome is not None:
        lines.append(f"  outcome   {clip_label(s.outcome[0])} ({clip_label(s.outcome[1], 200)})")
    if s.marks:
        lines.append("  marks     " + ", ".join(f"{t:.2f} s {clip_label(repr(label), 200)}" for t, label in s.marks))
    lines.append(f"  idle      {len(s.idle_spans)} spans where `trackd learn edit` may cut or join")
    for a, b in s.idle_spans[:max_gaps * 2]:
        lines.append(f"    {a:9.2f} s .. {b:9.2f} s  ({b - a + (s.median_interval_s.get('tick') or 0):.2f} s)")
    if len(s.idle_spans) > max_gaps * 2:
        lines.append(f"    ... {len(s.idle_spans) - max_gaps * 2} more")
    if s.missing_ticks:
        lines.append(f"  missing   {s.missing_ticks} tick numbers")
    lines.append(f"  gaps      {len(s.gaps)}")
    for gap in s.gaps[:max_gaps]:
        lines.append(f"    {gap.type:<6} {gap.start:9.3f} s .. {gap.end:9.3f} s  ({gap.length:.3f} s)")
    if len(s.gaps) > max_gaps:
        lines.append(f"    ... {len(s.gaps) - max_gaps} more")
    lines.append(f"  skipped   {s.skipped_bytes} bytes in {len(s.skipped)} ranges")
    for skip in s.skipped:
        lines.append(f"    {skip}")
    for problem in s.header_problems:
        lines.append(f"  header    {problem}")
    if s.unknown_records:
        lines.append(f"  unknown   {s.unknown_records} records of types this version does not know")
    return "\n".join(lines)
