"""The end-of-run summary ``trackd run --demo`` prints: outcome, time, deadlines, the log."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any


@dataclass
class Stage:
    name: str
    ok: bool
    seconds: float
    detail: str = ""


@dataclass
class RunResult:
    """What a run did: for ``--demo``, the bench and the tests."""

    reason: str = ""
    outcome: str | None = None
    started: float = 0.0
    ready_after_s: float | None = None
    duration_s: float = 0.0
    ticks: int = 0
    tasks: dict[str, Any] = field(default_factory=dict)
    faults: dict[str, int] = field(default_factory=dict)
    #: Faults raised after READY (those before it are the start-up wait for link and samples).
    faults_after_ready: dict[str, int] = field(default_factory=dict)
    stages: list[Stage] = field(default_factory=list)
    log_paths: list[str] = field(default_factory=list)
    safe_stop_acked: bool | None = None
    crashes: list[tuple[str, str]] = field(default_factory=list)
    sources: dict[str, int] = field(default_factory=dict)


def finish_result(
    result: RunResult,
    now: float,
    keepers: Mapping[str, Any],
    crashes: list[tuple[str, str]],
    controller: Any,
    trips_at_ready: Mapping[str, int],
) -> None:
    """Fill in what a run did from the daemon's parts as they are at its end."""
    result.duration_s = now - result.started
    result.tasks = {name: keeper.stats() for name, keeper in keepers.items()}
    result.crashes = list(crashes)
    if controller is not None:
        result.ticks = controller.tick_count
        result.faults = dict(controller.watchdog.trips)
        result.faults_after_ready = {
            k: n - trips_at_ready.get(k, 0) for k, n in result.faults.items() if n > trips_at_ready.get(k, 0)
        }


def _fmt(value: Any, spec: str = ".2f") -> str:
    return format(value, spec) if isinstance(value, (int, float)) else "?"


def summary_lines(result: RunResult) -> list[str]:
    """Lines for a :class:`RunResult`."""
    outcome = result.outcome or "unfinished"
    verdict = "DELIVERED" if outcome == "delivered" else f"NOT DELIVERED ({outcome})"
    lines = [
        f"trackd run: {verdict}",
        f"  ended         {result.reason or '?'}",
        f"  time          {_fmt(result.duration_s, '.1f')} s, {result.ticks} policy ticks; "
        f"READY after {_fmt(result.ready_after_s, '.2f')} s",
    ]
    if result.sources:
        lines.append("  applied from  " + ", ".join(f"{k} {v}" for k, v in sorted(result.sources.items())))
    lines.append("  deadlines     task      rate Hz (target)   period error ms p50/p99/max   skipped  overruns")
    for name, s in result.tasks.items():
        err = s.get("period_error_ms", {})
        lines.append(
            f"                {name:<9} {_fmt(s.get('rate_hz')):>7} ({_fmt(s.get('target_hz'), 'g'):>4})"
            f"        {_fmt(err.get('p50'))}/{_fmt(err.get('p99'))}/{_fmt(err.get('max'))}"
            f"{s.get('skipped', 0):>17}{s.get('overruns', 0):>10}"
        )
    faults = ", ".join(f"{k} ×{v}" for k, v in sorted(result.faults_after_ready.items())) or "none"
    lines.append(f"  safe stops    {faults} after READY (before it: waiting for the link and first samples)")
    if result.crashes:
        lines.append("  crashed tasks " + "; ".join(f"{n}: {e}" for n, e in result.crashes))
    acked = {True: "acknowledged", False: "NOT acknowledged", None: "not sent"}[result.safe_stop_acked]
    lines.append(f"  final stop    {acked}")
    failed = [s for s in result.stages if not s.ok]
    if failed:
        lines.append("  shutdown      " + "; ".join(f"{s.name}: {s.detail}" for s in failed))
    lines.append("  log           " + (", ".join(result.log_paths) or "none (no frame sink configured)"))
    return lines
