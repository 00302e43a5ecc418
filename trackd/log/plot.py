"""The paper's run figure (``trackd log plot``): sensors against time, shaded by the applied action.

Top: yaw, pitch, roll and distance, each on its own axis, with the applied action of every tick as
coloured shading and mode changes as dashed lines; a strip shows the mode. Bottom: the policy's
proposed action against the applied one, with crosses where they differ (an operator's correction,
an override, a safe stop). Raw IMU and sonar samples are drawn when the log has them, otherwise
the ticks' observations.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from trackd.colors import ACTION_ALPHA, EVENT_COLOURS, MODE_COLOURS, SIGNAL_COLOUR, UNKNOWN_MODE, action_colour
from trackd.log.export import read_records
from trackd.log.reader import LogReader
from trackd.model.actions import ArmPrimitive, PrimitiveTable
from trackd.model.records import Event, ImuSample, Record, SonarSample, Tick

#: Axis labels of the observation features (trackd.model.records.OBSERVATION_FEATURES).
OBSERVATION_LABELS = {"yaw_rel_deg": "yaw − ref (°)", "pitch_deg": "pitch (°)", "roll_deg": "roll (°)",
                      "distance_cm": "distance (cm)"}
MARKED_EVENTS = ("estop", "mark", "fault", "override", "safe-stop")
#: What a figure (or the viewer's page) writes of any text a log holds: an event's message, an
#: action's or mode's name. A record may carry megabytes of it, which no axis can show; the cut
#: says how long the text was.
LABEL_CHARS = 60
#: Events drawn as lines across the axes: a log of a million marks would be a million artists.
MAX_DRAWN_EVENTS = 200


def clip_label(text: Any, limit: int = LABEL_CHARS) -> str:
    """``text`` as drawn: whole when short, else its start and how long it was."""
    text = str(text)
    return text if len(text) <= limit else f"{text[:limit]}… ({len(text)} characters)"


def action_names(header: dict[str, Any]) -> PrimitiveTable:
    """The primitive table the run used (from the header when it says), to name action IDs."""
    listed = header.get("primitives")
    if isinstance(listed, list) and listed:
        try:
            return PrimitiveTable([
                ArmPrimitive(str(p["name"]), tuple(p["joints"]), float(p["moving_time_s"]), float(p["duration_s"]))
                for p in listed
            ])
        except Exception:
            pass
    return PrimitiveTable.default()


def describe(table: PrimitiveTable, ident: int) -> str:
    try:
        return clip_label(table.describe(ident))  # the header names the primitives: any length
    except (ValueError, IndexError):
        return f"{ident}"


def event_label(event: Event) -> str:
    """What a figure writes at an event: a mark's own label, else the event's kind."""
    if event.kind == "mark":
        label = event.message or str((event.data or {}).get("label", "") if isinstance(event.data, dict) else "")
        return f"mark: {clip_label(label)}" if label else "mark"
    return clip_label(event.kind)


def runs(times: list[float], values: list[Any], end: float) -> list[tuple[float, float, Any]]:
    """(start, stop, value) for each stretch of equal consecutive values; each holds until the next."""
    out: list[tuple[float, float, Any]] = []
    for i, (t, v) in enumerate(zip(times, values)):
        stop = times[i + 1] if i + 1 < len(times) else end
        if out and out[-1][2] == v and out[-1][1] == t:
            out[-1] = (out[-1][0], stop, v)
        else:
            out.append((t, stop, v))
    return out


def plot_run(paths: Sequence[str | Path], out: str | Path, *, title: str | None = None,
             report: Callable[[LogReader], None] | None = None) -> dict[str, Any]:
    """Draw the figure of the logs at ``paths`` into ``out`` (PNG, SVG or PDF by its suffix);
    returns what was drawn."""
    header, records = read_records(paths, report)
    return plot_records(header, records, out, title=title or ", ".join(Path(p).name for p in paths))


def plot_records(header: dict[str, Any], records: Sequence[Record], out: str | Path, *, title: str,
                 table: PrimitiveTable | None = None) -> dict[str, Any]:
    """The figure of records already read (``trackd learn plot --run``, the reproduction's
    figures); ``table`` names the actions, by default the one the header lists."""
    import matplotlib.pyplot as plt

    fig, drawn = draw_records(header, records, title=title, table=table)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return drawn


def no_echo_cm(header: dict[str, Any]) -> float:
    """The distance a sonar read with no echo stands for: the run's ``[sonar] max_cm`` (the sonar
    filter's far limit, what the policy's o_t holds), 400 cm when the header does not say."""
    from trackd.core.filters import SonarFilter

    sonar = (header.get("config") or {}).get("sonar") if isinstance(header.get("config"), dict) else None
    value = sonar.get("max_cm") if isinstance(sonar, dict) else None
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0
    return float(value) if ok else SonarFilter().max_cm


def draw_records(header: dict[str, Any], records: Sequence[Record], *, title: str,
                 table: PrimitiveTable | None = None) -> tuple[Any, dict[str, Any]]:
    """The matplotlib figure of :func:`plot_records`, not yet saved, and what was drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    imu = [r for r in records if isinstance(r, ImuSample)]
    sonar = [r for r in records if isinstance(r, SonarSample)]
    ticks = [r for r in records if isinstance(r, Tick)]
    events = [r for r in records if isinstance(r, Event) and r.kind in MARKED_EVENTS]
    t0 = min((r.t for r in records), default=0.0)
    t_end = max((r.t for r in records), default=1.0) - t0
    table = table or action_names(header)

    fig = plt.figure(figsize=(13, 10), constrained_layout=True)
    grid = fig.add_gridspec(6, 1, height_ratios=[1, 1, 1, 1, 0.22, 1.4])
    axes = [fig.add_subplot(grid[0])]
    axes += [fig.add_subplot(grid[i], sharex=axes[0]) for i in range(1, 6)]
    sensor_axes, mode_ax, action_ax = axes[:4], axes[4], axes[5]

    if imu:
        ts = [r.t - t0 for r in imu]
        series = [[r.yaw_deg for r in imu], [r.pitch_deg for r in imu], [r.roll_deg for r in imu]]
        labels = ["yaw (°)", "pitch (°)", "roll (°)"]
    else:
        ts = [r.t - t0 for r in ticks]
        series = [[r.obs[k] for r in ticks] for k in range(3)]
        labels = ["yaw − ref (°)", "pitch (°)", "roll (°)"]
    for ax, ys, label in zip(sensor_axes[:3], series, labels):
        ax.plot(ts, ys, color=SIGNAL_COLOUR, linewidth=0.9)
        ax.set_ylabel(label)
    if sonar:
        sonar_t, sonar_d = [r.t - t0 for r in sonar], [r.distance_cm for r in sonar]
    else:
        sonar_t, sonar_d = [r.t - t0 for r in ticks], [r.obs[3] for r in ticks]
    sensor_axes[3].plot(sonar_t, sonar_d, color=SIGNAL_COLOUR, linewidth=0.9)
    no_echo = [t for t, d in zip(sonar_t, sonar_d) if isinstance(d, float) and math.isnan(d)]
    if no_echo:
        # Where the policy reads it (the sonar filter's far limit), as `log view` draws it: at 0 a
        # missing echo would look like an obstacle against the bumper.
        far = no_echo_cm(header)
        sensor_axes[3].plot(no_echo, [far] * len(no_echo), "|", color="grey", label=f"no echo (reads {far:g} cm)")
    sensor_axes[3].set_ylabel("distance (cm)")

    # Applied actions as shading behind every sensor curve.
    tick_t = [r.t - t0 for r in ticks]
    applied_runs = runs(tick_t, [r.applied for r in ticks], t_end)
    used = sorted({r.applied for r in ticks} | {r.proposed for r in ticks if r.proposed is not None})
    colour = {ident: action_colour(ident) for ident in used}
    for ax in sensor_axes:
        for ident in {v for _, _, v in applied_runs}:
            spans = [(a, b - a) for a, b, v in applied_runs if v == ident]
            ax.broken_barh(spans, (0, 1), transform=ax.get_xaxis_transform(), color=colour[ident], alpha=ACTION_ALPHA,
                           linewidth=0)
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelbottom=False)
    handles = [matplotlib.patches.Patch(color=colour[i], alpha=0.5, label=describe(table, i)) for i in sorted({v for _, _, v in applied_runs})]
    if handles:  # beside the figure, so that a long action list never squeezes an axis
        fig.legend(handles=handles, title="applied action", loc="outside right upper", fontsize=8, title_fontsize=8)

    # The mode: a strip, and a dashed line across the sensor axes at each change.
    mode_runs = runs(tick_t, [r.mode for r in ticks], t_end)
    for a, b, mode in mode_runs:
        mode_ax.broken_barh([(a, b - a)], (0, 1), color=MODE_COLOURS.get(mode, UNKNOWN_MODE))
        if b - a > 0.04 * max(t_end, 1e-9):
            mode_ax.text((a + b) / 2, 0.5, clip_label(mode, 20), ha="center", va="center", color="white", fontsize=8)
    for a, _, _ in mode_runs[1:]:
        for ax in sensor_axes:
            ax.axvline(a, color="black", linestyle="--", linewidth=0.8)
    mode_ax.set_yticks([])
    mode_ax.set_ylabel("mode", rotation=0, ha="right", va="center")
    mode_ax.tick_params(labelbottom=False)
    for event in events[:MAX_DRAWN_EVENTS]:
        x = event.t - t0
        ink = EVENT_COLOURS.get(event.kind, "red")
        for ax in sensor_axes:
            ax.axvline(x, color=ink, linewidth=0.8, alpha=0.7)
        sensor_axes[0].annotate(event_label(event), (x, 1.0), xycoords=("data", "axes fraction"), fontsize=7,
                                color=ink, rotation=90, va="bottom", ha="center")

    # Proposed against applied.
    differ = [r for r in ticks if r.proposed is not None and r.proposed != r.applied]
    proposed = [r for r in ticks if r.proposed is not None]
    # Actions as categories, evenly spaced, so that neighbouring IDs stay readable.
    row = {ident: k for k, ident in enumerate(used)}
    action_ax.step(tick_t, [row[r.applied] for r in ticks], where="post", color="black", linewidth=1.0, label="applied")
    if proposed:
        action_ax.plot([r.t - t0 for r in proposed], [row[r.proposed] for r in proposed], ".", color="#4c72b0",
                       markersize=3, label="proposed by the policy")
    if differ:
        action_ax.plot([r.t - t0 for r in differ], [row[r.proposed] for r in differ], "x", color="red", markersize=5,
                       label=f"proposed ≠ applied ({len(differ)} ticks)")
        flags = [r.proposed is not None and r.proposed != r.applied for r in ticks]
        for a, b, flagged in runs(tick_t, flags, t_end):
            if flagged:
                action_ax.axvspan(a, b, color="red", alpha=0.1, linewidth=0)
    action_ax.set_ylim(-0.6, max(len(used) - 0.4, 0.6))
    action_ax.set_yticks(range(len(used)))
    action_ax.set_yticklabels([describe(table, i) for i in used], fontsize=7)
    action_ax.set_ylabel("action")
    action_ax.set_xlabel("time (s)")
    action_ax.grid(True, alpha=0.3)
    sources = sorted({r.source for r in differ})
    note = f"applied from: {', '.join(sources)}" if sources else (
        "no policy proposals in this log" if not proposed else "policy and applied agree on every tick")
    action_ax.set_title(f"proposed vs applied — {note}", fontsize=9, loc="left")
    if ticks:
        fig.legend(handles=action_ax.get_legend_handles_labels()[0], loc="outside right lower", fontsize=8)
    action_ax.set_xlim(0, max(t_end, 1e-3))

    name = title
    what = [f"{t_end:.1f} s", f"{len(ticks)} ticks"]
    course = header.get("course")
    if isinstance(course, dict):  # the simulator logs the whole course description
        course = course.get("name")
    if course:
        what.append(f"course {clip_label(course)}")
    if len(events) > MAX_DRAWN_EVENTS:
        what.append(f"the first {MAX_DRAWN_EVENTS} of {len(events)} events drawn")
    fig.suptitle(f"{name} ({', '.join(what)})", fontsize=10)
    return fig, {"ticks": len(ticks), "imu": len(imu), "sonar": len(sonar), "differ": len(differ), "actions": used,
                 "events": len(events), "events_drawn": min(len(events), MAX_DRAWN_EVENTS),
                 "no_echo": len(no_echo)}
