"""The end-of-run summary ``trackd run --demo`` prints: outcome, time, deadlines, the log."""

from __future__ import annotations

from typing import Any


def _fmt(value: Any, spec: str = ".2f") -> str:
    return format(value, spec) if isinstance(value, (int, float)) else "?"


def summary_lines(result: Any) -> list[str]:
    """Lines for a :class:`trackd.runtime.daemon.RunResult`."""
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
    faults = ", ".join(f"{k} ×{v}" for k, v in sorted(result.faults.items())) or "none"
    lines.append(f"  safe stops    {faults}")
    if result.crashes:
        lines.append("  crashed tasks " + "; ".join(f"{n}: {e}" for n, e in result.crashes))
    acked = {True: "acknowledged", False: "NOT acknowledged", None: "not sent"}[result.safe_stop_acked]
    lines.append(f"  final stop    {acked}")
    failed = [s for s in result.stages if not s.ok]
    if failed:
        lines.append("  shutdown      " + "; ".join(f"{s.name}: {s.detail}" for s in failed))
    lines.append("  log           " + (", ".join(result.log_paths) or "none (no frame sink configured)"))
    return lines
