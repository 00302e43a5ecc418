"""``trackctl status`` as text: the daemon's status dict → lines. Missing keys show as "?"."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

Describe = Callable[[int], str]


def _num(value: Any, fmt: str = ".1f", unit: str = "") -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return "?"
    return f"{value:{fmt}}{unit}"


def duration(seconds: Any) -> str:
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)):
        return "?"
    seconds = int(seconds)
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}h{minutes:02d}m{secs:02d}s" if hours else f"{minutes}m{secs:02d}s"


def _action(ident: Any, describe: Describe | None) -> str:
    if ident is None:
        return "none"
    if isinstance(ident, bool) or not isinstance(ident, int):
        return "?"
    if describe is not None:
        try:
            return describe(ident)
        except (ValueError, IndexError):
            pass
    return str(ident)


def _table(value: Any) -> Mapping[str, Any]:
    return value if isinstance(value, Mapping) else {}


def _counters(counters: Mapping[str, Any], nonzero: bool = False) -> str:
    shown = {k: v for k, v in counters.items() if not nonzero or v}
    text = " ".join(f"{k}={v}" for k, v in shown.items())
    if not text:
        return "counters all 0" if counters else "-"
    return text


def _wrap(prefix: str, text: str, width: int = 100) -> list[str]:
    """``prefix`` + ``text`` broken at spaces; continuation lines indented under the text."""
    lines, current = [], prefix
    for word in text.split(" "):
        if len(current) + len(word) + 1 > width and current.strip() != prefix.strip():
            lines.append(current.rstrip())
            current = " " * len(prefix)
        current += word + " "
    lines.append(current.rstrip())
    return lines


def _spread(value: Any) -> str:
    """A jitter figure: a number, or {p50, p99, max}."""
    if isinstance(value, Mapping):
        return "/".join(_num(value.get(k), ".2f") for k in ("p50", "p99", "max"))
    return _num(value, ".2f")


def render_tasks(tasks: Mapping[str, Any]) -> list[str]:
    rows = [f"  {'task':<10} {'rate Hz':>13} {'jitter ms p50/p99/max':>22} {'work ms mean/max':>17} {'overruns':>9} {'skipped':>8}"]
    for name, raw in tasks.items():
        t = _table(raw)
        rate = f"{_num(t.get('rate_hz'))}/{_num(t.get('target_hz'), 'g')}"
        jitter = _spread(t.get("jitter_ms", t.get("period_error_ms")))
        work = _table(t.get("work_ms"))
        busy = f"{_num(work.get('mean'), '.2f')}/{_num(work.get('max'), '.2f')}" if work else "?"
        rows.append(
            f"  {name:<10} {rate:>13} {jitter:>22} {busy:>17} {_num(t.get('overruns'), 'd'):>9} {_num(t.get('skipped'), 'd'):>8}"
        )
    return rows


def render_status(status: Mapping[str, Any], describe: Describe | None = None) -> list[str]:
    """The lines ``trackctl status`` prints (and ``watch`` redraws)."""
    lines = []
    head = f"trackd {status.get('version', '?')}  pid {status.get('pid', '?')}  up {duration(status.get('uptime_s'))}"
    lines.append(head)
    # The core controller's own status says operator_mode / mode (the mission's); accept both.
    if "operator_mode" in status:
        operator, mission = status.get("operator_mode"), status.get("mode")
    else:
        operator, mission = status.get("mode", "?"), status.get("mission_mode")
    lines.append(f"mode      {operator}" + (f"  (mission: {mission})" if mission else ""))

    estop = status.get("estop")
    if isinstance(estop, Mapping):
        latched, estop_reason = bool(estop.get("latched")), estop.get("reason")
    else:  # the reason, or None when clear
        latched, estop_reason = bool(estop), estop
    health = _table(status.get("health"))
    if health:
        ok = health.get("ok")
        reasons = [str(r) for r in health.get("reasons", []) or []]
    elif "faults" in status or "estop" in status:
        reasons = [str(f) for f in status.get("faults") or []] + ([f"e-stop: {estop_reason}"] if latched else [])
        ok = not reasons
    else:
        ok, reasons = None, []
    if latched and not any("e-stop" in r for r in reasons):
        reasons.append("e-stop latched")
    state = "ok" if ok is True else ("STOPPED" if ok is False else "?")
    lines.extend(_wrap("health    ", state + (f": {'; '.join(reasons)}" if reasons else "")))
    for warning in (health.get("warnings") or []) if health else []:
        lines.extend(_wrap("warning   ", str(warning)))
    if latched:
        lines.append(f"e-stop    LATCHED: {estop_reason or '?'}  (trackctl resume)")
    else:
        lines.append("e-stop    clear" if "estop" in status else "e-stop    ?")

    raw_link = status.get("link")
    link = _table(raw_link) if isinstance(raw_link, Mapping) else {"state": raw_link or "?"}
    counters = _table(link.get("counters")) or _table(status.get("link_counters"))
    reason = f" ({link['reason']})" if link.get("reason") else ""
    lines.append(f"link      {link.get('state', '?')}{reason}")
    # A link keeps dozens of counters; the ones that moved are the news.
    lines.extend(_wrap("          ", _counters(counters, nonzero=True)))

    action = _table(status.get("action")) or status
    lines.append(
        f"action    applied {_action(action.get('applied'), describe)} from {action.get('source') or '?'}"
        f"  proposed {_action(action.get('proposed'), describe)}"
    )
    override = _table(status.get("override"))
    if override:
        left = override.get("remaining_s")
        if left is None and isinstance(override.get("until"), (int, float)) and isinstance(status.get("now"), (int, float)):
            left = override["until"] - status["now"]
        lines.append(
            f"override  {_action(override.get('action_id', override.get('action')), describe)}"
            f" for {_num(left)} s more"
        )
    teleop = _table(status.get("teleop"))
    if teleop:
        lines.append(
            f"teleop    {teleop.get('source', '?')}  "
            f"{'connected' if teleop.get('connected') else 'absent'}  dead-man {'held' if teleop.get('deadman') else 'released'}"
        )
    policy = _table(status.get("policy"))
    lines.append(
        f"policy    {policy.get('name', '?')}  latency {_num(policy.get('latency_ms'), '.1f', ' ms')}"
        f"  p99 {_num(policy.get('latency_p99_ms'), '.1f', ' ms')}"
    )
    for channel, sensor in sorted(_table(status.get("sensors")).items()):
        sensor = _table(sensor)
        detail = sensor.get("error") or _counters(_table(sensor.get("counters")))
        lines.append(f"sensor    {channel} ({sensor.get('plugin', '?')}): {detail}")
    errors = {k: v for k, v in _table(status.get("plugin_errors")).items() if v}
    loop_errors = sum(v for v in _table(status.get("loop_errors")).values() if isinstance(v, int))
    if errors or status.get("sink_errors") or loop_errors:
        errors = {**errors, **({"sinks": status["sink_errors"]} if status.get("sink_errors") else {}),
                  **({"event-loop": loop_errors} if loop_errors else {})}
        lines.extend(_wrap("errors    ", _counters(errors) + "  (the first of each is in the daemon's log)"))
    log = _table(status.get("log"))
    lines.append(f"log       {log.get('file') or '-'}" + (f"  {_counters({k: v for k, v in log.items() if k != 'file'})}" if len(log) > 1 else ""))
    control = _table(status.get("control"))
    if control:
        lines.append(f"control   {_counters(control)}")
    tasks = _table(status.get("tasks"))
    if tasks:
        lines.append("tasks")
        lines.extend(render_tasks(tasks))
    return lines
